"""The command line: train, evaluate, resume, and clean errors for bad input."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from idsrl.cli import main

TINY = [
    "--env", "Pendulum-v1", "--steps", "120", "--learning-starts", "60", "--eval-every", "60",
    "--eval-episodes", "1", "--hidden-sizes", "8", "--batch-size", "8", "--buffer-size", "500",
    "--num-members", "2", "--no-progress", "--no-tensorboard",
]  # fmt: skip


def test_train_then_evaluate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(["train", "--algo", "ids", *TINY, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "final evaluation at step 120" in printed
    # --no-tensorboard: the closing line lists what the directory holds, without tb/
    assert "(metrics.csv, checkpoints/)" in printed
    with open(out / "metrics.csv") as handle:
        assert [int(r["step"]) for r in csv.DictReader(handle)] == [60, 120]
    assert main(["evaluate", str(out), "--episodes", "1"]) == 0
    assert "ids on Pendulum-v1: return" in capsys.readouterr().out


def test_resume_from_the_cli_extends_the_run(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main(["train", "--algo", "sac", *TINY, "--out", str(out)]) == 0
    assert main(["train", "--resume", str(out), "--steps", "180"]) == 0
    with open(out / "metrics.csv") as handle:
        assert [int(r["step"]) for r in csv.DictReader(handle)] == [60, 120, 180]


def test_existing_run_is_refused_without_resume_or_overwrite(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    assert main(["train", *TINY, "--out", str(out)]) == 0
    before = (out / "metrics.csv").read_bytes()
    assert main(["train", *TINY, "--out", str(out)]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert (out / "metrics.csv").read_bytes() == before  # nothing written was lost
    assert main(["train", *TINY, "--out", str(out), "--overwrite", "--seed", "5"]) == 0


def test_resume_refuses_a_changed_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    out = tmp_path / "run"
    assert main(["train", *TINY, "--out", str(out)]) == 0
    assert main(["train", "--resume", str(out), "--steps", "180", "--gamma", "0.5"]) == 2
    assert "gamma" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--env", "Hoper-v5"], "Hopper-v5"),
        (["--env", "CartPole-v1"], "Box"),
        (["--num-members", "0"], "num_members"),
        (["--target-subset", "5", "--num-members", "2"], "target_subset"),
        (["--ids-eta", "-1"], "ids_eta"),
        (["--ids-lambda", "-0.5"], "ids_lambda"),
        (["--candidates-per-actor", "0"], "candidates_per_actor"),
        (["--learning-starts", "500"], "learning_starts"),
        (["--sparsity", "1.5"], "sparsity"),
        (["--device", "cuda:7"], "device"),
        (["--resume", "/nonexistent/run"], "no checkpoint"),
    ],
)
def test_bad_input_gets_a_clear_error(
    flags: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    code = main(["train", *TINY, "--out", str(out), *flags])
    err = capsys.readouterr().err
    assert code == 2
    assert message in err and "Traceback" not in err
    assert not (out / "metrics.csv").exists()


def test_calibrate_help_lists_its_flags(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", "--help"])
    assert exc.value.code == 0
    assert "--sparsity" in capsys.readouterr().out


def test_plot_aggregates_seeds(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("matplotlib", reason="the plot extra (matplotlib) is not installed")
    runs = []
    for seed in (0, 1):
        out = tmp_path / f"s{seed}"
        assert main(["train", "--algo", "sac", *TINY, "--seed", str(seed), "--out", str(out)]) == 0
        runs.append(str(out))
    from idsrl.experiments.plot import aggregate, read_run

    loaded = [read_run(Path(r), "eval_return_mean") for r in runs]
    (curve,) = aggregate([(label, steps, values) for label, _, steps, values in loaded])
    values = [v for _, _, _, v in loaded]
    assert curve.runs == 2 and curve.steps.tolist() == [60.0, 120.0]
    assert curve.mean[-1] == pytest.approx((values[0][-1] + values[1][-1]) / 2)
    # the sample std (ddof 1) of two values: their distance over sqrt(2)
    assert curve.std[-1] == pytest.approx(abs(values[0][-1] - values[1][-1]) / 2**0.5)
    png = tmp_path / "curves.png"
    assert main(["plot", "--runs", *runs, "--out", str(png)]) == 0
    assert png.stat().st_size > 1000


def test_plot_groups_by_config_fields(tmp_path: Path) -> None:
    import json

    from idsrl.errors import ConfigError
    from idsrl.experiments.plot import aggregate, read_run

    runs = []
    for i, dtype in enumerate(["float32", "float32", "bfloat16"]):
        run = tmp_path / f"r{i}"
        run.mkdir()
        config = {"algo": "ids", "env": "Hopper-v5", "matmul_dtype": dtype, "sparsity": None}
        (run / "config.json").write_text(json.dumps({"config": config}))
        (run / "metrics.csv").write_text(f"step,eval_return_mean\n10,{i}\n20,{2 * i}\n")
        runs.append(run)
    fields = ("algo", "matmul_dtype")
    loaded = [read_run(r, "eval_return_mean", fields) for r in runs]
    curves = {c.label: c for c in aggregate([(lab, s, v) for lab, _, s, v in loaded])}
    assert sorted(curves) == ["ids bfloat16", "ids float32"]
    assert curves["ids float32"].runs == 2 and curves["ids float32"].mean.tolist() == [0.5, 1.0]
    assert [c.label for c in aggregate([(lab, s, v) for lab, _, s, v in
                                        [read_run(r, "eval_return_mean") for r in runs]])] == [
        "ids"
    ]  # fmt: skip
    with pytest.raises(ConfigError, match="no field 'nope'"):
        read_run(runs[0], "eval_return_mean", ("nope",))


def test_table_command_prints_and_writes_markdown(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    runs = tmp_path / "runs"
    for seed in (0, 1):
        out = runs / "Pendulum-v1" / "sac" / f"seed{seed}"
        assert main(["train", "--algo", "sac", *TINY, "--seed", str(seed), "--out", str(out)]) == 0
    capsys.readouterr()
    table = tmp_path / "table.md"
    assert main(["table", str(runs), "--steps", "120", "--out", str(table)]) == 0
    printed = capsys.readouterr().out
    assert "| sac |" in printed and "(n=2)" in printed and "Pendulum-v1 @120" in printed
    assert table.read_text() in printed
    assert main(["table", str(tmp_path / "nothing")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_evaluate_video_flag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("imageio", reason="the video extra (imageio) is not installed")
    out = tmp_path / "run"
    tiny = [*TINY[:1], "InvertedPendulum-v5", *TINY[2:]]
    assert main(["train", "--algo", "sac", *tiny, "--out", str(out)]) == 0
    assert main(["evaluate", str(out), "--video", str(tmp_path / "a.avi")]) == 2
    assert "must end in .gif or .mp4" in capsys.readouterr().err
    from idsrl.errors import EnvError
    from idsrl.experiments.gl import select_gl_backend

    try:
        select_gl_backend()
    except EnvError as exc:
        pytest.skip(f"no offscreen OpenGL here: {exc}")
    gif = tmp_path / "a.gif"
    code = main(["evaluate", str(out), "--episodes", "1", "--video", str(gif),
                 "--video-size", "64", "48"])  # fmt: skip
    assert code == 0 and gif.stat().st_size > 0
    assert f"wrote {gif}" in capsys.readouterr().out


def test_evaluate_names_a_sparse_task_and_its_dense_return(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    assert (
        main(["train", "--algo", "sac", *TINY, "--sparse-threshold", "-1.5", "--out", str(out)])
        == 0
    )
    capsys.readouterr()
    assert main(["evaluate", str(out), "--episodes", "1"]) == 0
    printed = capsys.readouterr().out
    assert "sac on Pendulum-v1, tau=-1.5: return" in printed and "(dense " in printed


def test_the_resume_help_names_exactly_the_fields_a_resume_may_change() -> None:
    """--resume's help lists the session's fields (idsrl.algo.config.RESUMABLE_FIELDS), the
    split that decides what a resumed run may change."""
    import inspect
    import re

    from idsrl.algo.config import RESUMABLE_FIELDS
    from idsrl.cli import TrainCommand

    source = inspect.getsource(TrainCommand)
    help_text = source[source.index("resume: Path | None = None") :].split('"""')[1]
    named = set(re.findall(r"--([a-z-]+)", help_text))
    assert named == {name.replace("_", "-") for name in RESUMABLE_FIELDS}
