"""The sweep listing's time estimates (:mod:`idsrl.experiments.sweep_sizes`), by hand."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from idsrl.cli import main
from idsrl.experiments.sweep_sizes import (
    Finished,
    describe,
    estimate,
    pool_minutes,
    read_finished,
    read_pace,
    summary,
    transfer,
)


def _done(path: str, steps: int, minutes: float, dtype: str = "float32") -> Finished:
    return Finished(tuple(path.split("/")), steps, minutes, "AMD EPYC AVX2", dtype)


DONE = [
    _done("Hopper-v5/ids/seed0", 100, 80.0),
    _done("Hopper-v5/ids/seed1", 100, 90.0),
    _done("Hopper-v5/ids/seed2", 100, 130.0),
    _done("Walker2d-v5/ids/seed0", 50, 30.0),
    _done("Hopper-v5/sac/seed0", 100, 40.0, dtype="bfloat16"),
]


def test_a_cell_with_finished_seeds_is_sized_by_their_median() -> None:
    found = estimate(("Hopper-v5", "ids", "seed3"), 100, "float32", DONE)
    assert found is not None and (found.minutes, found.basis, found.runs) == (90.0, "cell", 3)
    # Scaled to the run's own steps: twice the steps, twice the minutes.
    found = estimate(("Hopper-v5", "ids", "seed3"), 200, "float32", DONE)
    assert found is not None and found.minutes == pytest.approx(180.0)
    assert describe(found) == "~180 min (cell, 3 runs)"


def test_a_new_cell_is_sized_by_its_algorithm_per_step() -> None:
    # Ant has no finished ids run: the median per step of ids's four runs,
    # (0.8, 0.9, 1.3, 0.6 min a step) -> 0.85, times 100 steps.
    found = estimate(("Ant-v5", "ids", "seed0"), 100, "float32", DONE)
    assert found is not None and (found.basis, found.runs) == ("algo", 4)
    assert found.minutes == pytest.approx(85.0)


def test_runs_of_another_precision_are_used_only_without_any_of_its_own() -> None:
    found = estimate(("Hopper-v5", "sac", "seed1"), 100, "float32", DONE)
    assert found is not None and found.minutes == 40.0 and found.other_dtype
    assert describe(found) == "~40 min (cell, 1 run, another precision)"
    # An ids run in bfloat16 has only float32 runs to go by.
    found = estimate(("Hopper-v5", "ids", "seed3"), 100, "bfloat16", DONE)
    assert found is not None and found.other_dtype and found.minutes == 90.0
    assert estimate(("Hopper-v5", "sunrise", "seed0"), 100, "float32", DONE) is None
    assert describe(None) == "? min (no finished run of its algorithm)"


def test_runs_on_this_cpu_with_this_thread_count_come_first() -> None:
    """The cell's seeds ran on two machines: the listing sizes a run by the one that
    matches where it will run, and says so where none does."""
    done = [
        Finished(("T", "ids", "seed0"), 100, 140.0, "EPYC AVX512", "float32", 1),
        Finished(("T", "ids", "seed1"), 100, 150.0, "EPYC AVX2", "float32", 2),
        Finished(("U", "ids", "seed0"), 100, 300.0, "EPYC AVX2", "float32", 1),
    ]
    # AVX2 with 2 threads: seed 1 alone of the cell.
    found = estimate(("T", "ids", "seed2"), 100, "float32", done, ("EPYC AVX2", 2))
    assert found is not None and (found.minutes, found.basis, found.runs) == (150.0, "cell", 1)
    assert not found.elsewhere and describe(found) == "~150 min (cell, 1 run)"
    # AVX2 with 1 thread: no seed of the cell ran so, but the algorithm's run on U did;
    # this machine's pace comes before the cell's.
    found = estimate(("T", "ids", "seed2"), 100, "float32", done, ("EPYC AVX2", 1))
    assert found is not None and (found.minutes, found.basis) == (300.0, "algo")
    # A machine none ran on: the cell's median over both, and the listing says so.
    found = estimate(("T", "ids", "seed2"), 100, "float32", done, ("Xeon AVX512", 1))
    assert found is not None and (found.minutes, found.runs) == (145.0, 2) and found.elsewhere
    assert describe(found) == "~145 min (cell, 2 runs, none on this CPU and thread count)"
    # Unknown machine (Ray): as before, the cell's median, not flagged.
    found = estimate(("T", "ids", "seed2"), 100, "float32", done)
    assert found is not None and found.minutes == 145.0 and not found.elsewhere
    text = summary([found], done, workers=1, here=("EPYC AVX2", 1))
    assert text.endswith("(CPUs: EPYC AVX2, EPYC AVX512; this machine: EPYC AVX2, 1 thread a run)")


def test_an_estimate_from_another_setting_is_scaled_by_the_cells_that_ran_both_ways() -> None:
    """ids has run only in bfloat16 on an unrecorded machine; sunrise and ids-fixed ran there
    and in float32 on one AVX2 thread: their ratios carry ids's minutes over to float32."""
    bf16, avx2 = ("unrecorded", 0), ("EPYC AVX2", 1)

    def run(path: str, minutes: float, dtype: str, where: tuple[str, int]) -> Finished:
        return Finished(tuple(path.split("/")), 100, minutes, where[0], dtype, where[1])

    done = [
        run("H/ids/seed0", 80.0, "bfloat16", bf16),
        run("H/ids/seed1", 120.0, "bfloat16", bf16),
        # Hopper sunrise: 70 -> 91 (x1.3); ids-fixed: medians 75 and 120 (x1.6).
        run("H/sunrise/seed0", 70.0, "bfloat16", bf16),
        run("H/sunrise/seed1", 91.0, "float32", avx2),
        run("H/ids-fixed/seed0", 75.0, "bfloat16", bf16),
        run("H/ids-fixed/seed1", 110.0, "float32", avx2),
        run("H/ids-fixed/seed2", 130.0, "float32", avx2),
        # Ran float32 on AVX2 only: no ratio from it.
        run("W/sac/seed0", 60.0, "float32", avx2),
        # Float32 but on another machine: not the run's setting, not ids's either.
        run("A/sunrise/seed0", 500.0, "float32", ("Xeon AVX512", 1)),
    ]
    ids_runs = [d for d in done if d.path[1] == "ids"]
    scale, cells = transfer(ids_runs, "float32", avx2, done)
    assert cells == 2 and scale == pytest.approx((1.3 + 1.6) / 2)
    found = estimate(("W", "ids", "seed0"), 100, "float32", done, avx2)
    # The median of ids's two runs, 100 min, times 1.45.
    assert found is not None and found.minutes == pytest.approx(145.0)
    assert describe(found) == (
        "~145 min (algo, 2 runs, another precision, none on this CPU and thread count, "
        "x1.45 from 2 cells run both ways)"
    )
    # No cell ran both ways: unscaled, and the listing says nothing of a scale.
    assert transfer(ids_runs, "float32", ("Xeon AVX512", 2), done) == (1.0, 0)
    found = estimate(("W", "ids", "seed0"), 100, "float32", done, ("Xeon AVX512", 2))
    assert found is not None and found.minutes == 100.0 and "from" not in describe(found)
    # A run sized by its own setting's runs is not scaled.
    found = estimate(("H", "sunrise", "seed2"), 100, "float32", done, avx2)
    assert found is not None and (found.minutes, found.scale_cells) == (91.0, 0)


def test_a_partial_run_on_this_machine_is_sized_by_its_own_last_interval(tmp_path: Path) -> None:
    record = {"config": {"matmul_dtype": "float32", "learning_starts": 50},
              "hardware": {"cpu": {"model": "EPYC", "torch_capability": "AVX2"},
                           "torch_threads": 1}}  # fmt: skip
    (tmp_path / "config.json").write_text(json.dumps(record))
    (tmp_path / "metrics.csv").write_text("step,wall_time\n50,6.0\n100,606.0\n")
    # 50 steps in 600 s: 0.2 min a step; 300 steps left -> 60 min, before any finished run.
    assert read_pace(tmp_path, ("EPYC AVX2", 1)) == pytest.approx(0.2)
    found = estimate(("Hopper-v5", "ids", "seed3"), 300, "float32", DONE, None, 0.2)
    assert found is not None and found.minutes == pytest.approx(60.0)
    assert describe(found) == "~60 min (own pace)"
    # Another machine or thread count, or no machine told: no pace of its own.
    assert read_pace(tmp_path, ("EPYC AVX2", 2)) is None
    assert read_pace(tmp_path, None) is None
    # An interval that starts before learning_starts (random actions, no updates) is no pace.
    (tmp_path / "metrics.csv").write_text("step,wall_time\n25,3.0\n50,6.0\n")
    assert read_pace(tmp_path, ("EPYC AVX2", 1)) is None
    # One row, or none, is no interval.
    (tmp_path / "metrics.csv").write_text("step,wall_time\n50,6.0\n")
    assert read_pace(tmp_path, ("EPYC AVX2", 1)) is None
    (tmp_path / "metrics.csv").unlink()
    assert read_pace(tmp_path, ("EPYC AVX2", 1)) is None


def test_the_summary_adds_up_the_runs_and_names_the_cpus() -> None:
    a = estimate(("Hopper-v5", "ids", "seed3"), 100, "float32", DONE)
    b = estimate(("Hopper-v5", "sac", "seed1"), 100, "float32", DONE)
    text = summary([a, b, None], DONE, workers=2)
    # (90 + 40) min = 2.2 h in all; on two workers the 90-minute run is the wall clock.
    assert text.startswith("2 runs left ~2.2 h of training in all, ~1.5 h on 2 workers")
    assert "(CPUs: AMD EPYC AVX2)" in text and text.endswith("1 more with nothing to size them by")
    assert summary([], DONE, workers=1) == "nothing left to train"


def test_the_pool_hands_runs_out_in_listing_order_to_the_first_free_worker() -> None:
    # Two workers: 60 | 30 then 30 -> 60 min; 30 | 30 then 60 -> 90 min; one run is its own.
    assert pool_minutes([60.0, 30.0, 30.0], 2) == 60.0
    assert pool_minutes([30.0, 30.0, 60.0], 2) == 90.0
    assert pool_minutes([40.0], 4) == 40.0
    # One worker: the total; more workers than runs: the longest.
    assert pool_minutes([10.0, 20.0, 5.0], 1) == 35.0
    assert pool_minutes([10.0, 20.0, 5.0], 8) == 20.0
    assert pool_minutes([], 2) == 0.0


def test_read_finished_takes_the_last_row_and_the_recorded_cpu(tmp_path: Path) -> None:
    (tmp_path / "metrics.csv").write_text("step,wall_time\n50,600.0\n100,1500.0\n")
    record = {"config": {"matmul_dtype": "bfloat16"},
              "hardware": {"cpu": {"model": "Xeon", "torch_capability": "AVX512"},
                           "torch_threads": 2}}  # fmt: skip
    (tmp_path / "config.json").write_text(json.dumps(record))
    got = read_finished(("T", "ids", "seed0"), tmp_path)
    assert got == Finished(("T", "ids", "seed0"), 100, 25.0, "Xeon AVX512", "bfloat16", 2)
    (tmp_path / "config.json").write_text("{not json")
    got = read_finished(("T", "ids", "seed0"), tmp_path)
    assert got is not None and (got.cpu, got.dtype, got.threads) == ("unrecorded", "", 0)
    (tmp_path / "metrics.csv").write_text("step,eval_return_mean\n100,1.0\n")
    assert read_finished(("T", "ids", "seed0"), tmp_path) is None


def test_the_dry_run_lists_each_new_run_with_its_estimate(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A results tree with seed 0 finished (as git keeps it: config.json + metrics.csv): the
    dry run sizes seed 1 of the same cell by it, without training anything."""
    out, kept = tmp_path / "runs", tmp_path / "results"
    run = kept / "Pendulum-v1" / "sac" / "seed0"
    run.mkdir(parents=True)
    (run / "metrics.csv").write_text("step,wall_time\n20,60.0\n40,180.0\n")
    (run / "config.json").write_text(json.dumps({"config": {"matmul_dtype": "float32"}}))
    flags = ["sweep", "--out", str(out), "--results", str(kept), "--envs", "Pendulum-v1",
             "--algos", "sac", "ids", "--seeds", "0", "1", "--steps", "40", "--workers", "2",
             "--overrides", '{"matmul_dtype": "float32", "learning_starts": 20}',
             "--dry-run"]  # fmt: skip
    assert main(flags) == 0
    printed = capsys.readouterr().out
    lines = {line.split()[1]: line for line in printed.splitlines()
             if line.split()[0] in ("new", "done")}  # fmt: skip
    # A finished run is listed without an estimate; seed 1 of its cell gets its 3 minutes
    # (its config.json records no machine, so none ran on this one).
    assert lines[str(out / "Pendulum-v1/sac/seed0")].split()[0] == "done"
    assert len(lines[str(out / "Pendulum-v1/sac/seed0")].split()) == 2
    elsewhere = ", none on this CPU and thread count)"
    assert lines[str(out / "Pendulum-v1/sac/seed1")].endswith("~3 min (cell, 1 run" + elsewhere)
    unsized = "? min (no finished run of its algorithm)"
    assert lines[str(out / "Pendulum-v1/ids/seed1")].endswith(unsized)
    # 3 min in all is 0.05 h, on two workers too (one run).
    assert (
        "1 run left ~0.1 h of training in all, ~0.1 h on 2 workers, at the pace of 1 "
        "finished run (CPUs: unrecorded; this machine: "
    ) in printed
    assert " a run); 2 more with nothing to size them by\n" in printed
    assert not out.exists()
    # Seed 1 interrupted after a checkpoint at step 10: sized for its 30 steps left,
    # 180 s / 40 steps * 30 = 2.25 min.
    from idsrl.training.checkpoint import checkpoint_path

    step10 = checkpoint_path(out / "Pendulum-v1" / "sac" / "seed1", 10)
    step10.parent.mkdir(parents=True)
    step10.write_bytes(b"")
    assert main(flags) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "sac/seed1" in x)
    assert line.split()[0] == "partial" and line.endswith("~2 min (cell, 1 run" + elsewhere)
    # Its own log says this machine ran it, 20 steps in 240 s past learning_starts: its
    # own pace, 0.2 min a step, sizes its 30 steps left at 6 min.
    from idsrl.core.precision import cpu_record

    seed1 = out / "Pendulum-v1" / "sac" / "seed1"
    threads = max(1, (os.cpu_count() or 1) // 2)  # --workers 2 without --threads-per-run
    record = {"config": {"matmul_dtype": "float32", "learning_starts": 20},
              "hardware": {"cpu": cpu_record(), "torch_threads": threads}}  # fmt: skip
    (seed1 / "config.json").write_text(json.dumps(record))
    (seed1 / "metrics.csv").write_text("step,wall_time\n20,60.0\n40,300.0\n")
    assert main(flags) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "sac/seed1" in x)
    assert line.split()[0] == "partial" and line.endswith("~6 min (own pace)")
