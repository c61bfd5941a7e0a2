"""The Figure 1 layout of ``idsrl plot``: panels by task, dense above sparse."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from idsrl.experiments.plot import PlotArgs, plot_curves, run_task


def write_run(root: Path, env: str, algo: str, seed: int, sparsity: float | None,
              values: list[float]) -> Path:  # fmt: skip
    task = env if not sparsity else f"{env}-sparse{sparsity:g}"
    run = root / task / algo / f"seed{seed}"
    run.mkdir(parents=True)
    config = {"algo": algo, "env": env, "sparsity": sparsity, "sparse_threshold": None}
    (run / "config.json").write_text(json.dumps({"config": config}))
    rows = "".join(f"{10 * (i + 1)},{v}\n" for i, v in enumerate(values))
    (run / "metrics.csv").write_text("step,eval_return_mean\n" + rows)
    return run


def test_run_task_names_dense_sparse_and_threshold_runs(tmp_path: Path) -> None:
    dense = write_run(tmp_path, "Hopper-v5", "ids", 0, None, [1.0])
    sparse = write_run(tmp_path, "Hopper-v5", "ids", 0, 0.9, [1.0])
    assert run_task(dense) == ("Hopper-v5", "") and run_task(sparse) == ("Hopper-v5", "0.9")
    config = json.loads((dense / "config.json").read_text())
    config["config"]["sparse_threshold"] = 1.5
    (dense / "config.json").write_text(json.dumps(config))
    assert run_task(dense) == ("Hopper-v5", "tau=1.5")
    config["config"].update(sparse_threshold=None, action_cost=0.1)
    (dense / "config.json").write_text(json.dumps(config))
    assert run_task(dense) == ("Hopper-v5, action cost 0.1", "")


def test_runs_of_several_tasks_get_the_figure_1_grid(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib", reason="the plot extra (matplotlib) is not installed")
    import matplotlib.pyplot as plt

    runs = [
        write_run(tmp_path, "Walker2d-v5", "sac", 0, 0.9, [0.0, 2.0]),
        write_run(tmp_path, "Hopper-v5", "ids", 0, None, [1.0, 3.0]),
        write_run(tmp_path, "Hopper-v5", "ids", 1, None, [3.0, 5.0]),
        write_run(tmp_path, "Hopper-v5", "sac", 0, None, [0.0, 1.0]),
        write_run(tmp_path, "Hopper-v5", "ids", 0, 0.9, [4.0, 8.0]),
    ]
    saved = []
    real_subplots = plt.subplots

    def subplots(*args: object, **kwargs: object):  # record the axes the figure was made of
        fig, axes = real_subplots(*args, **kwargs)
        saved.append(axes)
        return fig, axes

    png = tmp_path / "figure1.png"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(plt, "subplots", subplots)
        curves = plot_curves(PlotArgs(runs=runs, out=png))
    assert png.stat().st_size > 1000
    by_panel = {(c.task, c.label): c for c in curves}
    # Labels carry no "(sparse)": the row says it. Walker2d comes first (named first).
    assert sorted(by_panel) == [
        ("Hopper-v5", "ids"), ("Hopper-v5", "sac"), ("Hopper-v5-sparse0.9", "ids"),
        ("Walker2d-v5-sparse0.9", "sac"),
    ]  # fmt: skip
    ids = by_panel[("Hopper-v5", "ids")]
    # Two runs, 1 and 3 then 3 and 5: mean 2 and 4; sample std (ddof 1) sqrt(2) at both steps.
    assert ids.runs == 2 and ids.mean.tolist() == [2.0, 4.0]
    assert ids.std.tolist() == pytest.approx([2**0.5, 2**0.5])
    (axes,) = saved
    assert axes.shape == (2, 2)  # dense row, sparse row; Walker2d, Hopper
    titles = [[ax.get_title() for ax in row] for row in axes]
    assert titles == [["", "Hopper-v5"], ["Walker2d-v5, sparse 0.9", "Hopper-v5, sparse 0.9"]]
    assert not axes[0][0].axison  # no dense Walker2d run: an empty slot, not an empty plot
    # One group, one colour, in every panel.
    ids_colors = {line.get_color() for row in axes for ax in row for line in ax.get_lines()
                  if line.get_label().startswith("ids")}  # fmt: skip
    assert len(ids_colors) == 1
    # The one legend says how many runs each curve averages: ids has 2 dense and 1 sparse.
    (legend,) = axes[0][0].figure.legends
    texts = [text.get_text() for text in legend.get_texts()]
    assert texts == ["sac (1 run)", "ids (1-2 runs per panel)"]  # in the order runs came


def test_one_task_keeps_one_panel_and_single_forces_it(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib", reason="the plot extra (matplotlib) is not installed")
    dense = [write_run(tmp_path, "Hopper-v5", a, 0, None, [1.0, 2.0]) for a in ("ids", "sac")]
    curves = plot_curves(PlotArgs(runs=dense, out=tmp_path / "one.png"))
    assert [(c.task, c.label) for c in curves] == [("", "ids"), ("", "sac")]
    sparse = write_run(tmp_path, "Hopper-v5", "ids", 1, 0.9, [0.0, 1.0])
    single = plot_curves(PlotArgs(runs=[*dense, sparse], out=tmp_path / "s.png", layout="single"))
    assert [c.label for c in single] == ["ids", "sac", "ids (sparse)"]


def test_rename_names_the_groups_and_refuses_an_unknown_one(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib", reason="the plot extra (matplotlib) is not installed")
    from idsrl.errors import ConfigError

    runs = [write_run(tmp_path, "Hopper-v5", a, 0, None, [1.0, 2.0]) for a in ("ids", "sac")]
    curves = plot_curves(PlotArgs(runs=runs, out=tmp_path / "r.png", rename=("sac", "SAC")))
    assert [c.label for c in curves] == ["ids", "SAC"]
    with pytest.raises(ConfigError, match="--rename 'td3': no group of that name"):
        plot_curves(PlotArgs(runs=runs, out=tmp_path / "x.png", rename=("td3", "TD3")))
    with pytest.raises(ConfigError, match="--rename takes OLD NEW pairs"):
        plot_curves(PlotArgs(runs=runs, out=tmp_path / "y.png", rename=("sac",)))
