"""Sweeps: the grid, the process pool, skipping finished runs, resuming partial ones."""

from __future__ import annotations

import csv
import importlib.util
import json
from pathlib import Path

import pytest

from idsrl.cli import main
from idsrl.errors import ConfigError
from idsrl.experiments.sweep import PRESETS, SweepArgs, expand
from idsrl.experiments.sweep_runs import run_state

OVERRIDES = (
    '{"learning_starts": 40, "eval_every": 40, "eval_episodes": 1, "hidden_sizes": [8], '
    '"batch_size": 8, "buffer_size": 400, "num_members": 2, "tensorboard": false}'
)


def test_grid_expands_to_one_run_per_cell(tmp_path: Path) -> None:
    args = SweepArgs(out=tmp_path, preset="figure1")
    configs = expand(args)
    assert len(configs) == 4 * 3 * 2 * 4
    sparse = [c for c in configs if c.sparsity == 0.9]
    assert len(sparse) == 48 and all("sparse0.9" in str(c.out) for c in sparse)
    assert len({c.out for c in configs}) == len(configs)
    with pytest.raises(ConfigError, match="bogus"):
        expand(SweepArgs(out=tmp_path, overrides={"bogus": 1}))


def test_process_pool_sweep_trains_skips_and_resumes(tmp_path: Path) -> None:
    flags = [
        "sweep",
        "--out",
        str(tmp_path),
        "--envs",
        "Pendulum-v1",
        "--algos",
        "ids",
        "sac",
        "--seeds",
        "0",
        "1",
        "--steps",
        "80",
        "--workers",
        "2",
        "--overrides",
        OVERRIDES,
    ]
    assert main(flags) == 0
    configs = expand(
        SweepArgs(
            out=tmp_path,
            envs=["Pendulum-v1"],
            algos=["ids", "sac"],
            seeds=[0, 1],
            steps=80,
            overrides=json.loads(OVERRIDES),
        )
    )
    assert all(run_state(c) == "done" for c in configs)
    for c in configs:
        assert c.out is not None
        with open(Path(c.out) / "metrics.csv") as handle:
            assert [int(r["step"]) for r in csv.DictReader(handle)] == [40, 80]
    if importlib.util.find_spec("matplotlib") is not None:
        assert (tmp_path / "Pendulum-v1" / "curves.png").is_file()
    # A longer goal resumes every run from its checkpoint instead of starting over.
    assert main([*flags[:-4], "--steps", "120", "--workers", "1", "--overrides", OVERRIDES]) == 0
    with open(tmp_path / "Pendulum-v1" / "ids" / "seed0" / "metrics.csv") as handle:
        assert [int(r["step"]) for r in csv.DictReader(handle)] == [40, 80, 120]


def test_ray_backend_without_ray_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # as if ray were not installed
    code = main(
        [
            "sweep",
            "--out",
            str(tmp_path),
            "--envs",
            "Pendulum-v1",
            "--seeds",
            "0",
            "--steps",
            "80",
            "--backend",
            "ray",
            "--overrides",
            OVERRIDES,
        ]
    )
    assert code == 2 and "pip install" in capsys.readouterr().err


def test_variants_add_an_axis_and_runs_start_seed_by_seed(tmp_path: Path) -> None:
    variants = {"eta0": {"ids_eta": 0.0}, "lam1": {"ids_lambda": 1.0, "ids_eta": 10.0}}
    configs = expand(SweepArgs(out=tmp_path, algos=["ids"], seeds=[0, 1], variants=variants))
    assert [(Path(str(c.out)).relative_to(tmp_path).parts, c.ids_eta, c.ids_lambda)
            for c in configs] == [
        (("eta0", "Hopper-v5", "ids", "seed0"), 0.0, 0.1),
        (("lam1", "Hopper-v5", "ids", "seed0"), 10.0, 1.0),
        (("eta0", "Hopper-v5", "ids", "seed1"), 0.0, 0.1),
        (("lam1", "Hopper-v5", "ids", "seed1"), 10.0, 1.0),
    ]  # fmt: skip
    with pytest.raises(ConfigError, match=r"unknown config key.*in lam1: ids_etta"):
        expand(SweepArgs(out=tmp_path, variants={"lam1": {"ids_etta": 1}}))
    with pytest.raises(ConfigError, match="plain directory names"):
        expand(SweepArgs(out=tmp_path, variants={"a/b": {"ids_eta": 1}}))
    # The preset: eta over decades on sparse Hopper, 2 seeds, float32, seed-major order.
    preset = expand(SweepArgs(out=tmp_path, preset="sensitivity-eta"))
    assert [c.ids_eta for c in preset] == [0.0, 1.0, 10.0, 100.0] * 2
    assert [c.seed for c in preset] == [0] * 4 + [1] * 4
    assert {(c.sparsity, c.steps, c.matmul_dtype, c.eval_episodes) for c in preset} == {
        (0.9, 50_000, "float32", 10)
    }
    assert str(preset[2].out).endswith("eta10/Hopper-v5-sparse0.9/ids/seed0")
    # --overrides apply under the preset's own overrides, variants over both.
    mixed = expand(
        SweepArgs(
            out=tmp_path,
            preset="sensitivity-eta",
            overrides={"matmul_dtype": "bfloat16", "ids_eta": 5.0},
        )
    )
    assert {c.matmul_dtype for c in mixed} == {"bfloat16"}
    assert [c.ids_eta for c in mixed][:4] == [0.0, 1.0, 10.0, 100.0]


def test_variant_sweep_plots_one_line_per_variant(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    flags = ["sweep", "--out", str(tmp_path), "--envs", "Pendulum-v1", "--algos", "ids",
             "--seeds", "0", "--steps", "40", "--overrides", OVERRIDES.replace(
                 '"learning_starts": 40', '"learning_starts": 20'),
             "--variants", '{"eta0": {"ids_eta": 0}, "eta10": {"ids_eta": 10}}']  # fmt: skip
    assert main(flags) == 0
    for variant in ("eta0", "eta10"):
        with open(tmp_path / variant / "Pendulum-v1" / "ids" / "seed0" / "metrics.csv") as f:
            rows = list(csv.DictReader(f))
        assert [int(r["step"]) for r in rows] == [40] and float(rows[0]["critic_updates"]) > 0
        config = json.loads((tmp_path / variant / "Pendulum-v1" / "ids" / "seed0" /
                             "config.json").read_text())["config"]  # fmt: skip
        assert config["ids_eta"] == float(variant[3:])
    assert (tmp_path / "Pendulum-v1-variants.png").stat().st_size > 1000


def test_seeds_per_process_packs_a_cell_and_matches_lone_runs(tmp_path: Path) -> None:
    """Seeds trained two to a process give their lone runs' metrics, bit for bit."""
    import torch

    torch.set_num_threads(1)
    overrides = OVERRIDES.replace("}", ', "matmul_dtype": "float32"}')  # bitwise: float32
    flags = ["sweep", "--envs", "Pendulum-v1", "--algos", "sac", "--seeds", "0", "1", "2",
             "--steps", "80", "--threads-per-run", "1", "--overrides", overrides]  # fmt: skip
    assert main([*flags, "--out", str(tmp_path / "lone")]) == 0
    packed = tmp_path / "packed"
    # Seed 2 alone first: the sweep then packs seeds 0 and 1 and skips seed 2.
    assert main([*flags[:6], "2", *flags[9:], "--out", str(packed)]) == 0
    assert main([*flags, "--seeds-per-process", "2", "--out", str(packed)]) == 0
    timing = {"wall_time", "env_steps_per_s"}
    for seed in (0, 1, 2):
        runs = []
        for root in ("lone", "packed"):
            with open(tmp_path / root / "Pendulum-v1" / "sac" / f"seed{seed}" / "metrics.csv") as f:
                runs.append([{k: v for k, v in r.items() if k not in timing}
                             for r in csv.DictReader(f)])  # fmt: skip
        assert runs[0] == runs[1] and [int(r["step"]) for r in runs[0]] == [40, 80]


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="needs the ray extra")
def test_ray_backend_runs_a_sweep_with_a_multi_seed_process(tmp_path: Path) -> None:
    """A local Ray (127.0.0.1 only) runs two jobs: seeds 0 and 1 in one --seeds process and
    seed 2 alone; every run finishes and a second sweep skips them all."""
    import ray

    flags = ["sweep", "--out", str(tmp_path), "--envs", "Pendulum-v1", "--algos", "sac",
             "--seeds", "0", "1", "2", "--steps", "80", "--seeds-per-process", "2",
             "--backend", "ray", "--ray-cpus-per-run", "1", "--overrides", OVERRIDES]  # fmt: skip
    try:
        assert main(flags) == 0
        configs = expand(SweepArgs(out=tmp_path, envs=["Pendulum-v1"], algos=["sac"],
                                   seeds=[0, 1, 2], steps=80,
                                   overrides=json.loads(OVERRIDES)))  # fmt: skip
        assert [run_state(c) for c in configs] == ["done"] * 3
        for c in configs:
            with open(Path(str(c.out)) / "metrics.csv") as handle:
                assert [int(r["step"]) for r in csv.DictReader(handle)] == [40, 80]
        assert main(flags) == 0  # nothing left to train
    finally:
        ray.shutdown()


def test_a_run_kept_as_metrics_only_counts_as_done(tmp_path: Path) -> None:
    """The results tree keeps finished runs as config.json + metrics.csv: a sweep over it
    skips them, and a run whose metrics stop short is new (it has no checkpoint)."""
    (config,) = expand(SweepArgs(out=tmp_path, envs=["Pendulum-v1"], algos=["sac"], seeds=[0],
                                 steps=80, overrides=json.loads(OVERRIDES)))  # fmt: skip
    run = Path(str(config.out))
    run.mkdir(parents=True)
    assert run_state(config) == "new"
    (run / "metrics.csv").write_text("step,eval_return_mean\n40,1.0\n")
    assert run_state(config) == "new"
    (run / "metrics.csv").write_text("step,eval_return_mean\n40,1.0\n80,2.0\n")
    assert run_state(config) == "done"


def test_study_preset_runs_stage_by_stage_with_the_sb3_reference(tmp_path: Path) -> None:
    from idsrl.experiments.sweep_runs import external_algo

    configs = expand(SweepArgs(out=tmp_path, preset="study"))
    names = [str(c.out.relative_to(tmp_path)) for c in configs if c.out is not None]
    # Stage 1 (ids, sac; dense and sparse Hopper), seed-major inside the stage ...
    assert names[:4] == ["Hopper-v5/ids/seed0", "Hopper-v5/sac/seed0",
                         "Hopper-v5-sparse0.9/ids/seed0",
                         "Hopper-v5-sparse0.9/sac/seed0"]  # fmt: skip
    assert names[4] == "Hopper-v5/ids/seed1"
    assert len(configs) == 12 + 3 + 12 + 6 + 18 + 6 + 3 + 12
    # ... then the SB3 reference on dense Hopper, sunrise and ids-fixed, sparse Walker2d ...
    assert names[12:15] == [f"Hopper-v5/sb3-sac/seed{k}" for k in range(3)]
    assert {n.split("/")[1] for n in names[15:27]} == {"sunrise", "ids-fixed"}
    assert {n.split("/")[0] for n in names[27:33]} == {"Walker2d-v5-sparse0.9"}
    # ... then the rest of Figure 1: dense Walker2d and Ant (ids, sac, sunrise), ids-fixed
    # there, sunrise on sparse Walker2d, and every algorithm on sparse Ant.
    cells = [tuple(n.split("/")[:2]) for n in names]
    assert set(cells[33:51]) == {(task, algo) for task in ("Walker2d-v5", "Ant-v5")
                                 for algo in ("ids", "sac", "sunrise")}  # fmt: skip
    assert set(cells[51:57]) == {("Walker2d-v5", "ids-fixed"), ("Ant-v5", "ids-fixed")}
    assert set(cells[57:60]) == {("Walker2d-v5-sparse0.9", "sunrise")}
    assert set(cells[60:]) == {("Ant-v5-sparse0.9", a) for a in
                               ("ids", "sac", "sunrise", "ids-fixed")}  # fmt: skip
    assert len(set(names)) == len(names)  # no run twice
    sb3 = configs[12]
    assert sb3.algo == "sac" and external_algo(sb3) == "sb3-sac"
    assert external_algo(configs[0]) is None
    assert {(c.steps, c.eval_every, c.eval_episodes, c.tensorboard) for c in configs} == {
        (100_000, 5000, 10, False)
    }
    # Every algorithm of the comparison in one precision, float32 (SB3's).
    assert {c.matmul_dtype for c in configs} == {"float32"}


def test_ablations_preset_varies_members_and_bootstrap_around_the_ids_preset(
    tmp_path: Path,
) -> None:
    configs = expand(SweepArgs(out=tmp_path, preset="ablations"))
    arms = {str(c.out.relative_to(tmp_path)).split("/")[0]: (c.num_members, c.bootstrap_prob)
            for c in configs if c.out is not None}  # fmt: skip
    assert arms == {"default": (8, 1.0), "N4": (4, 1.0), "N16": (16, 1.0),
                    "beta0.5": (8, 0.5), "beta0.8": (8, 0.8)}  # fmt: skip
    assert len(configs) == 5 * 3
    assert {(c.algo, c.env, c.sparsity, c.steps, c.utd) for c in configs} == {
        ("ids", "Hopper-v5", None, 50_000, "dynamic")
    }


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_preset_pins_one_precision_for_every_cell(tmp_path: Path, preset: str) -> None:
    configs = expand(SweepArgs(out=tmp_path, preset=preset))  # type: ignore[arg-type]
    assert len({c.matmul_dtype for c in configs}) == 1
    assert configs[0].matmul_dtype in ("float32", "bfloat16")
    # A variant that changes the precision of some cells is refused.
    with pytest.raises(ConfigError, match="one pinned precision"):
        expand(
            SweepArgs(
                out=tmp_path,
                preset=preset,  # type: ignore[arg-type]
                variants={"a": {"matmul_dtype": "bfloat16"}, "b": {}},
            )
        )


def test_results_keeps_finished_runs_and_counts_them_done(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    out, kept = tmp_path / "runs", tmp_path / "results"
    flags = ["sweep", "--out", str(out), "--results", str(kept), "--envs", "Pendulum-v1",
             "InvertedPendulum-v5", "--algos", "sac", "--seeds", "0", "--steps", "40",
             "--overrides", OVERRIDES.replace('"learning_starts": 40', '"learning_starts": 20'),
             ]  # fmt: skip
    assert main(flags) == 0
    runs = [Path("Pendulum-v1/sac/seed0"), Path("InvertedPendulum-v5/sac/seed0")]
    for run in runs:
        assert sorted(p.name for p in (kept / run).iterdir()) == ["config.json", "metrics.csv"]
        assert (kept / run / "metrics.csv").read_bytes() == (out / run / "metrics.csv").read_bytes()
    # The figures come from the results tree: one per task, and the grid over both tasks.
    assert (kept / "figure.png").stat().st_size > 1000
    assert (kept / "Pendulum-v1" / "curves.png").is_file()
    # A later sitting without the run directories: the kept runs are done, nothing trains.
    import shutil

    shutil.rmtree(out)
    assert main([*flags, "--dry-run"]) == 0
    overrides = json.loads(OVERRIDES.replace('"learning_starts": 40', '"learning_starts": 20'))
    configs = expand(SweepArgs(out=out, envs=["Pendulum-v1", "InvertedPendulum-v5"],
                               algos=["sac"], seeds=[0], steps=40,
                               overrides=overrides))  # fmt: skip
    assert [run_state(c, kept / r) for c, r in zip(configs, runs, strict=True)] == ["done"] * 2
    assert [run_state(c) for c in configs] == ["new", "new"]


def test_only_trains_the_runs_its_patterns_pick(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "runs"
    flags = ["sweep", "--out", str(out), "--envs", "Pendulum-v1", "InvertedPendulum-v5",
             "--algos", "sac", "ids", "--seeds", "0", "1", "--steps", "40",
             "--overrides", OVERRIDES.replace('"learning_starts": 40', '"learning_starts": 20'),
             ]  # fmt: skip
    assert main([*flags, "--only", "Pendulum-v1/sac/*", "--dry-run"]) == 0
    listed = dict(line.split()[1::-1] for line in capsys.readouterr().out.splitlines()
                  if line.split()[0] in ("new", "skip"))  # fmt: skip
    picked = sorted(Path(p).relative_to(out).as_posix() for p, s in listed.items() if s == "new")
    assert picked == ["Pendulum-v1/sac/seed0", "Pendulum-v1/sac/seed1"] and len(listed) == 8
    # A real sitting trains the picked run only and leaves every other directory alone;
    # --no-figures draws no curves.
    assert main([*flags, "--only", "InvertedPendulum-v5/sac/seed0", "--no-figures"]) == 0
    assert (out / "InvertedPendulum-v5/sac/seed0/metrics.csv").is_file()
    assert not list(out.rglob("*.png"))
    assert sorted(p.relative_to(out).as_posix() for p in out.glob("*/*/seed*")) == [
        "InvertedPendulum-v5/sac/seed0"
    ]
    # A pattern that picks nothing is a clear error, not a silent no-op.
    assert main([*flags, "--only", "Hopper-v5/*"]) == 2
    assert "matches no run of the grid" in capsys.readouterr().err


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie, exited but not yet reaped, does not count)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    return "\nState:\tZ" not in status


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
def test_sigterm_to_a_sweep_stops_its_workers_with_a_checkpoint(tmp_path: Path) -> None:
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "runs"
    run = out / "Pendulum-v1" / "sac" / "seed0"
    overrides = OVERRIDES.replace('"eval_every": 40', '"eval_every": 1000000')
    command = [sys.executable, "-c", "import sys; from idsrl.cli import main; sys.exit(main())",
               "sweep", "--out", str(out), "--envs", "Pendulum-v1", "--algos", "sac", "--seeds",
               "0", "--steps", "1000000", "--workers", "1", "--threads-per-run", "1",
               "--overrides", overrides]  # fmt: skip
    sweep = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, start_new_session=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not (run / "config.json").is_file():
            assert sweep.poll() is None, sweep.communicate()
            assert time.monotonic() < deadline, "the sweep's run never started"
            time.sleep(0.2)
        time.sleep(3)  # well into the training loop (a tiny SAC on Pendulum)
        children_file = Path(f"/proc/{sweep.pid}/task/{sweep.pid}/children")
        workers = [int(pid) for pid in children_file.read_text().split()]
        assert workers, "the sweep has no worker process"
        sweep.send_signal(signal.SIGTERM)
        _, err = sweep.communicate(timeout=120)
    finally:
        if sweep.poll() is None:
            sweep.kill()
    assert sweep.returncode == 143, err
    assert "sweep stopped by SIGTERM" in err
    deadline = time.monotonic() + 30
    while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(_alive(pid) for pid in workers), "a worker outlived the sweep"
    from idsrl.training.checkpoint import list_checkpoints

    assert list_checkpoints(run), "the stopped run wrote no checkpoint to resume from"
