"""idsrl.experiments.table: Markdown tables of mean ± std (n) per group and task, from run
directories."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import tyro

from idsrl.errors import ConfigError
from idsrl.experiments.table import TableArgs, build_table, run_table
from idsrl.experiments.table_format import format_step
from idsrl.experiments.table_runs import find_runs, task_name, task_title

SPARSE = "Hopper-v5-sparse0.9"


def write_run(
    root: Path,
    algo: str,
    seed: int,
    points: dict[int, float],
    *,
    env: str = "Hopper-v5",
    sparsity: float | None = None,
    sparse_threshold: float | None = None,
    **extra: object,
) -> Path:
    """A run directory as the sweep lays it out: ROOT/<task>/<algo>/seed<k>."""
    task = env if not sparsity else f"{env}-sparse{sparsity:g}"
    run = root / task / algo / f"seed{seed}"
    run.mkdir(parents=True)
    with open(run / "metrics.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=["step", "eval_return_mean", "utd"])
        writer.writeheader()
        for step, value in points.items():
            writer.writerow({"step": step, "eval_return_mean": value, "utd": 1.0})
    config = {
        "algo": algo,
        "env": env,
        "sparsity": sparsity,
        "sparse_threshold": sparse_threshold,
        "seed": seed,
        "steps": max(points),
        **extra,
    }
    (run / "config.json").write_text(json.dumps({"config": config, "version": 1}))
    return run


def linear(slope: float, offset: float, steps: list[int]) -> dict[int, float]:
    return {s: slope * s / 1000 + offset for s in steps}


QUARTERS = [25_000, 50_000, 75_000, 100_000]


@pytest.fixture
def grid(tmp_path: Path) -> Path:
    """Two algorithms x (dense, sparse) Hopper; sac has no sparse runs, and the two sparse ids
    seeds differ in length."""
    root = tmp_path / "runs"
    for seed in range(3):  # ids dense: 2 per 1000 steps + 10 per seed
        write_run(root, "ids", seed, linear(2, 10 * seed, QUARTERS))
    for seed in range(2):  # sac dense: 1 per 1000 steps + 5 per seed
        write_run(root, "sac", seed, linear(1, 5 * seed, QUARTERS))
    # ids sparse: uneven steps, not a straight line (the trapezoid mean differs from the mean
    # of the points), and seed 1 stops at 100K.
    write_run(root, "ids", 0, {10_000: 0, 50_000: 40, 100_000: 40, 150_000: 120}, sparsity=0.9)
    write_run(root, "ids", 1, {10_000: 0, 50_000: 20, 100_000: 60}, sparsity=0.9)
    return root


def runs_of(root: Path) -> list[Path]:
    return sorted(p.parent for p in root.rglob("config.json"))


# std is the sample std (ddof 1): sqrt(sum of squared deviations / (n - 1)).
# ids dense at 50K: 100, 110, 120 -> mean 110, std sqrt(200/2) = 10; at 100K: 200, 210, 220.
# Its AUC: a straight line's mean over 25K..100K is its value at 62.5K: 125, 135, 145.
# sac dense at 50K: 50, 55 -> 52.5 ± sqrt(12.5) = 3.536; at 100K: 100, 105; AUC at 62.5K:
# 62.5, 67.5 (two values a apart: std a / sqrt(2)).
# ids sparse at 50K: 40, 20 -> 30 ± 14.142; at 100K: 40, 60 -> 50 ± 14.142; at 150K: seed 0
# only (one value: no std).
# ids sparse AUC, seed 0: (20 * 40K + 40 * 50K + 80 * 50K) / 140K = 6.8M / 140K = 48.571
#                 seed 1: (10 * 40K + 40 * 50K) / 90K = 2.4M / 90K = 26.667
#   -> mean 37.619, std 21.905 / sqrt(2) = 15.489 (the mean of the points would give 50 for
#   seed 0).
EXPECTED = "\n".join(
    [
        "| algo | Hopper-v5 @50K | Hopper-v5 @100K | Hopper-v5 AUC | "
        f"{SPARSE} @50K | {SPARSE} @100K | {SPARSE} @150K | {SPARSE} AUC |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
        "| ids | 110.0 ± 10.0 (n=3) | 210.0 ± 10.0 (n=3) | 135.0 ± 10.0 (n=3) | "
        "30.0 ± 14.1 (n=2) | 50.0 ± 14.1 (n=2) | 120.0 (n=1) | 37.6 ± 15.5 (n=2) |",
        "| sac | 52.5 ± 3.5 (n=2) | 102.5 ± 3.5 (n=2) | 65.0 ± 3.5 (n=2) | — | — | — | — |",
        "",
        "Cells: mean ± std (n=runs) of eval_return_mean over the runs of each row and task; "
        "std is the sample std over the runs (ddof = 1), and a cell of one run shows its value "
        "alone.",
        "",
        "AUC: mean of the curve over training (trapezoid rule), each run from its first to its "
        "last evaluation step, then mean ± std over the runs.",
        "",
        f"n varies: runs differ in length (ids on {SPARSE}); each step cell averages the runs "
        "that reached that step.",
        "",
    ]
)


def test_table_cells_default_steps_missing_group_and_footnotes(grid: Path) -> None:
    # Default steps: dense 50K and 100K (multiples of 50K; 100K is also the last common step,
    # 25K and 75K are neither); sparse 50K, 100K, 150K (100K is ids' last common step).
    assert build_table(TableArgs(runs=runs_of(grid))) == EXPECTED


def test_runs_found_below_a_root_directory(grid: Path) -> None:
    assert find_runs([grid]) == runs_of(grid)
    assert build_table(TableArgs(runs=[grid])) == EXPECTED
    # A task folder stands for its runs only; a run named twice counts once.
    dense = grid / "Hopper-v5"
    found = find_runs([dense, dense / "ids" / "seed0"])
    assert found == runs_of(dense)
    assert len(found) == 5


def test_last_common_step_is_a_default_column(tmp_path: Path) -> None:
    # Both runs log 60K (not a multiple of 50K); only one reaches 70K.
    write_run(tmp_path, "sac", 0, {30_000: 1, 60_000: 2, 70_000: 3})
    write_run(tmp_path, "sac", 1, {30_000: 3, 60_000: 4})
    table = build_table(TableArgs(runs=[tmp_path], auc=False))
    assert table.splitlines()[0] == "| algo | Hopper-v5 @60K |"
    assert table.splitlines()[2] == "| sac | 3.0 ± 1.4 (n=2) |"  # 2, 4: sqrt(2)
    assert "n varies" not in table
    assert "AUC" not in table


def test_requested_steps(grid: Path) -> None:
    table = build_table(TableArgs(runs=[grid], steps=(75_000, 25_000), auc=False)).splitlines()
    assert table[0] == (
        f"| algo | Hopper-v5 @25K | Hopper-v5 @75K | {SPARSE} @25K | {SPARSE} @75K |"
    )
    # ids dense at 25K: 50, 60, 70; at 75K: 150, 160, 170. No sparse run logged either step.
    assert table[2] == "| ids | 60.0 ± 10.0 (n=3) | 160.0 ± 10.0 (n=3) | — | — |"
    assert table[3] == "| sac | 27.5 ± 3.5 (n=2) | 77.5 ± 3.5 (n=2) | — | — |"


def test_no_footnote_when_n_is_the_same_everywhere(grid: Path) -> None:
    table = build_table(TableArgs(runs=[grid / "Hopper-v5"]))
    assert "n varies" not in table
    assert "AUC: mean of the curve over training (trapezoid rule)" in table
    assert table.splitlines()[2].endswith("| 135.0 ± 10.0 (n=3) |")


def test_tasks_dense_first_then_by_name(tmp_path: Path) -> None:
    write_run(tmp_path, "sac", 0, {50_000: 1}, env="Walker2d-v5")
    write_run(tmp_path, "sac", 0, {50_000: 2}, env="Ant-v5", sparsity=0.9)
    write_run(tmp_path, "sac", 0, {50_000: 3}, env="Hopper-v5")
    write_run(tmp_path / "thr", "sac", 0, {50_000: 4}, env="Ant-v5", sparse_threshold=1.0)
    header = build_table(TableArgs(runs=[tmp_path], auc=False)).splitlines()[0]
    assert header == (
        "| algo | Hopper-v5 @50K | Walker2d-v5 @50K | Ant-v5-sparse0.9 @50K | Ant-v5-tau1 @50K |"
    )


def test_task_names() -> None:
    cost = {"env": "dm_control/cartpole-swingup_sparse-v0", "sparsity": None,
            "sparse_threshold": None, "action_cost": 0.1}  # fmt: skip
    assert task_name(cost) == "dm_control/cartpole-swingup_sparse-v0-cost0.1"
    assert task_title(cost) == "dense dm_control/cartpole-swingup_sparse-v0, action cost 0.1"
    assert task_name({**cost, "action_cost": 0.0}) == "dm_control/cartpole-swingup_sparse-v0"
    assert task_title({**cost, "sparsity": 0.9}).endswith("(0.9), action cost 0.1")
    assert task_name({"env": "Hopper-v5", "sparsity": None, "sparse_threshold": None}) == (
        "Hopper-v5"
    )
    assert task_name({"env": "Hopper-v5", "sparsity": 0.0, "sparse_threshold": None}) == (
        "Hopper-v5"
    )
    assert task_name({"env": "Hopper-v5", "sparsity": 0.9, "sparse_threshold": None}) == (
        "Hopper-v5-sparse0.9"
    )
    assert task_name({"env": "Hopper-v5", "sparsity": None, "sparse_threshold": 2.0}) == (
        "Hopper-v5-tau2"
    )
    # Two explicit thresholds are two tasks (4 significant digits name them).
    assert task_name({"env": "Hopper-v5", "sparsity": None, "sparse_threshold": 2.0963801}) == (
        "Hopper-v5-tau2.096"
    )


def test_step_headers() -> None:
    assert [format_step(s) for s in (50_000, 100_000, 1_500_000, 1_000_000, 3000)] == [
        "50K",
        "100K",
        "1.5M",
        "1M",
        "3K",
    ]
    assert format_step(12_345) == "12345"
    assert format_step(2500) == "2500"


def test_group_by_non_string_fields_sort_by_value(tmp_path: Path) -> None:
    for eta, value in ((10, 7.0), (2, 5.0)):
        write_run(tmp_path / f"eta{eta}", "ids", 0, {50_000: value}, ids_eta=eta)
    table = build_table(TableArgs(runs=[tmp_path], group_by=("algo", "ids_eta"), auc=False))
    lines = table.splitlines()
    assert lines[0] == "| algo ids_eta | Hopper-v5 @50K |"
    assert lines[2:4] == [
        "| ids ids_eta=2 | 5.0 (n=1) |",
        "| ids ids_eta=10 | 7.0 (n=1) |",
    ]


def test_nan_values_count_as_missing(tmp_path: Path) -> None:
    write_run(tmp_path, "sac", 0, {50_000: float("nan"), 100_000: 4})
    write_run(tmp_path, "sac", 1, {50_000: 3, 100_000: 7})
    table = build_table(TableArgs(runs=[tmp_path]))
    # AUC of seed 0 is over its one finite point (4); seed 1: (3 + 7) / 2 = 5. Sample std of
    # 4 and 7: 3 / sqrt(2) = 2.121; of 4 and 5: 0.707.
    assert table.splitlines()[2] == "| sac | 3.0 (n=1) | 5.5 ± 2.1 (n=2) | 4.5 ± 0.7 (n=2) |"
    assert "n varies: runs differ in length (sac on Hopper-v5)" in table


def test_other_metric(grid: Path) -> None:
    table = build_table(TableArgs(runs=[grid / "Hopper-v5"], metric="utd", auc=False))
    assert table.splitlines()[2] == "| ids | 1.0 ± 0.0 (n=3) | 1.0 ± 0.0 (n=3) |"
    assert "of utd over the runs" in table


def test_run_table_prints_and_writes_out_atomically(
    grid: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "tables" / "results.md"
    text = run_table(TableArgs(runs=[grid], out=out))
    assert text == EXPECTED
    assert out.read_text() == text
    assert capsys.readouterr().out == text
    assert [p.name for p in out.parent.iterdir()] == ["results.md"]  # no temporary left over


def test_cli_arguments_parse_with_tyro() -> None:
    args = tyro.cli(
        TableArgs, args=["a", "b/c", "--steps", "50000", "100000", "--no-auc", "--metric", "utd"]
    )
    assert args.runs == [Path("a"), Path("b/c")]
    assert args.steps == (50_000, 100_000)
    assert args.auc is False
    assert args.metric == "utd"
    assert args.group_by == ("algo",)


def test_bad_input(grid: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="give at least one run directory"):
        build_table(TableArgs(runs=[]))
    empty = tmp_path / "empty"
    (empty / "sub").mkdir(parents=True)
    with pytest.raises(ConfigError, match=r"no run directories .* in .*empty"):
        build_table(TableArgs(runs=[grid, empty]))
    with pytest.raises(ConfigError, match="does not exist"):
        build_table(TableArgs(runs=[tmp_path / "nowhere"]))
    with pytest.raises(ConfigError, match="has no column 'eval_nope'"):
        build_table(TableArgs(runs=[grid], metric="eval_nope"))
    with pytest.raises(ConfigError, match="no run has step 12345 "):
        build_table(TableArgs(runs=[grid], steps=(50_000, 12_345)))
    with pytest.raises(ConfigError, match="unknown group_by field 'colour'"):
        build_table(TableArgs(runs=[grid], group_by=("algo", "colour")))
    broken = write_run(tmp_path / "broken", "sac", 0, {50_000: 1})
    (broken / "config.json").write_text("{not json")
    with pytest.raises(ConfigError, match="is not an idsrl run config"):
        build_table(TableArgs(runs=[broken]))


def test_string_fields_other_than_algo_env_dtype_say_which_field_they_are(tmp_path: Path) -> None:
    for scale, value in (("none", 3.0), ("sigma", 4.0)):
        write_run(tmp_path / scale, "ids", 0, {50_000: value}, ids_scale=scale,
                  matmul_dtype="bfloat16")  # fmt: skip
    table = build_table(
        TableArgs(runs=[tmp_path], group_by=("algo", "matmul_dtype", "ids_scale"), auc=False)
    )
    assert table.splitlines()[2:4] == [
        "| ids bfloat16 ids_scale=none | 3.0 (n=1) |",
        "| ids bfloat16 ids_scale=sigma | 4.0 (n=1) |",
    ]


def test_final_layout_each_runs_value_in_seed_order(grid: Path) -> None:
    # The final value of each run: ids dense 200, 210, 220 (mean 210, std 10); sac 100, 105;
    # ids sparse: seed 0 ends at 150K (120), seed 1 at 100K (60): 90 ± 42.4 (60 / sqrt(2)).
    table = build_table(TableArgs(runs=[grid], layout="final", digits=0))
    assert table.splitlines() == [
        "| algo | dense Hopper-v5 | sparse Hopper-v5 (0.9) |",
        "|---|---:|---:|",
        "| ids | 210 ± 10 (200, 210, 220) | 90 ± 42 (120, 60) |",
        "| sac | 102 ± 4 (100, 105) | — |",  # 102.5 rounds half to even
        "",
        "Cells: each run's final eval_return_mean (its last evaluation, at steps 100K, 150K), "
        "mean ± std over the runs of each row and task, then each run's value in seed order; "
        "std is the sample std over the runs (ddof = 1), and a cell of one run shows its value "
        "alone.",
    ]
    # Seed order is by number (seed 10 after seed 2), a lone run shows its value alone, and
    # --rename names rows and tasks.
    write_run(grid, "sac", 10, linear(1, 50, QUARTERS), sparsity=0.9)
    write_run(grid, "sac", 2, linear(1, 0, QUARTERS), sparsity=0.9)
    write_run(grid, "redq", 0, linear(1, 0, QUARTERS))
    table = build_table(
        TableArgs(runs=[grid], layout="final", digits=1, notes=False,
                  rename=("sac", "SAC", "sparse Hopper-v5 (0.9)", "sparse"))
    )  # fmt: skip
    assert table.splitlines() == [
        "| algo | dense Hopper-v5 | sparse |",
        "|---|---:|---:|",
        "| ids | 210.0 ± 10.0 (200.0, 210.0, 220.0) | 90.0 ± 42.4 (120.0, 60.0) |",
        "| redq | 100.0 (n=1) | — |",
        "| SAC | 102.5 ± 3.5 (100.0, 105.0) | 125.0 ± 35.4 (100.0, 150.0) |",
    ]


def test_runs_layout_one_row_per_run(tmp_path: Path) -> None:
    write_run(tmp_path, "sac", 1, {5000: 1.25, 10_000: 3.5}, sparsity=0.9)
    write_run(tmp_path, "sac", 0, {5000: 2.0, 10_000: 4.0}, sparsity=0.9)
    write_run(tmp_path / "probe", "sac", 0, {5000: 0.0}, sparse_threshold=2.0963801)
    table = build_table(TableArgs(runs=[tmp_path], layout="runs", digits=1))
    assert table.splitlines() == [
        "| task | algo | seed | 5K | 10K |",
        "|---|---|---|---:|---:|",
        "| Hopper-v5-sparse0.9 | sac | 0 | 2.0 | 4.0 |",
        "| Hopper-v5-sparse0.9 | sac | 1 | 1.2 | 3.5 |",  # 1.25 rounds half to even
        "| Hopper-v5-tau2.096 | sac | 0 | 0.0 | — |",
        "",
        "Cells: each run's eval_return_mean at each evaluation step.",
    ]
    # A second metric in brackets; one task: no task column; chosen steps.
    table = build_table(
        TableArgs(runs=[tmp_path / "Hopper-v5-sparse0.9"], layout="runs", also="utd",
                  steps=(10_000,), digits=0, rename=("sac", "SAC"))
    )  # fmt: skip
    assert table.splitlines()[:4] == [
        "| algo | seed | 10K |",
        "|---|---|---:|",
        "| SAC | 0 | 4 (1) |",
        "| SAC | 1 | 4 (1) |",  # 3.5 rounds half to even
    ]
    assert table.splitlines()[5] == (
        "Cells: each run's eval_return_mean (utd in brackets) on Hopper-v5-sparse0.9 at each "
        "evaluation step."
    )


def test_layout_options_refused_where_they_do_not_apply(grid: Path) -> None:
    with pytest.raises(ConfigError, match="--also is for --layout runs"):
        build_table(TableArgs(runs=[grid], also="utd"))
    with pytest.raises(ConfigError, match="drop --steps"):
        build_table(TableArgs(runs=[grid], layout="final", steps=(50_000,)))
    with pytest.raises(ConfigError, match="OLD NEW pairs"):
        build_table(TableArgs(runs=[grid], rename=("sac",)))
    with pytest.raises(ConfigError, match="--rename 'td3': no row or task of that name"):
        build_table(TableArgs(runs=[grid], rename=("td3", "TD3")))
    with pytest.raises(ConfigError, match="--digits"):
        build_table(TableArgs(runs=[grid], digits=-1))


def test_group_by_what_ran_precision_mode_and_cpu(tmp_path: Path) -> None:
    """config.json's record of what ran names rows too; a run from before the record says
    so rather than guessing."""
    for seed, (mode, model, value) in enumerate(
        [("bf16-explicit", "AMD EPYC", 1.0), ("bf16-implicit", "Xeon", 3.0), (None, None, 5.0)]
    ):
        run = write_run(tmp_path, "ids", seed, {50_000: value}, matmul_dtype="bfloat16")
        if mode is not None:
            record = json.loads((run / "config.json").read_text())
            record["precision_mode"] = mode
            record["hardware"] = {"device": "cpu", "cpu": {"model": model}, "torch_threads": 1}
            (run / "config.json").write_text(json.dumps(record))
    table = build_table(TableArgs(runs=[tmp_path], group_by=("precision_mode", "cpu"),
                                  auc=False))  # fmt: skip
    rows = sorted(table.splitlines()[2:5])
    assert rows == [
        "| bf16-explicit AMD EPYC | 1.0 (n=1) |",
        "| bf16-implicit Xeon | 3.0 (n=1) |",
        "| bf16-unrecorded unrecorded | 5.0 (n=1) |",
    ]


def test_final_layout_counts_solved_runs_and_their_median_step(tmp_path: Path) -> None:
    """MountainCarContinuous-v0 ships a threshold of 90: seeds 0 and 1 reach it at 10K and
    20K, seed 2 never (median of 10K, 20K, never = 20K); sac solves 1 of 3, so its median is
    'never', shown as '> the last step'."""
    env = "MountainCarContinuous-v0"
    for seed, points in enumerate([{5000: 0.0, 10_000: 91.0, 15_000: 93.0},
                                   {5000: 0.0, 10_000: 50.0, 15_000: 40.0, 20_000: 95.0},
                                   {5000: 0.0, 10_000: 0.0, 20_000: 0.0}]):  # fmt: skip
        write_run(tmp_path, "ids", seed, points, env=env)
    for seed, points in enumerate([{5000: 92.0, 20_000: 80.0}, {20_000: 0.0}, {20_000: 1.0}]):
        write_run(tmp_path, "sac", seed, points, env=env)
    # A threshold of its own, recorded in config.json, wins over the shipped one.
    own = write_run(tmp_path / "own", "redq", 0, {5000: 60.0}, env=env, success_threshold=50.0)
    table = build_table(TableArgs(runs=[tmp_path], layout="final", digits=0))
    lines = table.splitlines()
    assert lines[0] == f"| algo | dense {env} | dense {env} solved |"
    assert lines[2] == "| ids | 63 ± 54 (93, 95, 0) | 2/3, median 20K |"
    assert lines[3] == "| redq | 60 (n=1) | 1/1, median 5K |"
    assert lines[4] == "| sac | 27 ± 46 (80, 0, 1) | 1/3, median > 20K |"
    assert "Solved: runs whose greedy evaluation return" in table and "50 on" in table
    assert own.is_dir()
    # Beside a metric that is not a return (here the UTD) there is no solved column.
    table = build_table(TableArgs(runs=[tmp_path], layout="final", metric="utd"))
    assert "solved" not in table.splitlines()[0] and "Solved:" not in table


def test_no_solved_column_without_a_threshold(grid: Path) -> None:
    table = build_table(TableArgs(runs=[grid], layout="final", digits=0))
    assert "solved" not in table.splitlines()[0] and "Solved:" not in table


def test_divide_by_scales_every_value_and_says_so(grid: Path) -> None:
    # ids dense ends at 200, 210, 220; divided by 10: 20, 21, 22 (mean 21, std 1).
    table = build_table(TableArgs(runs=[grid / "Hopper-v5"], layout="final", digits=1,
                                  divide_by=10))  # fmt: skip
    assert table.splitlines()[2] == "| ids | 21.0 ± 1.0 (20.0, 21.0, 22.0) |"
    assert "each run's final eval_return_mean / 10 (its last" in table
    steps = build_table(TableArgs(runs=[grid / "Hopper-v5"], steps=(50_000,), auc=True,
                                  divide_by=2))  # fmt: skip
    # ids at 50K: 100, 110, 120 -> 50, 55, 60; AUC 135 + 10 per seed -> 67.5 ± 5.
    assert steps.splitlines()[2] == "| ids | 55.0 ± 5.0 (n=3) | 67.5 ± 5.0 (n=3) |"
    for bad in (0.0, -60.0, float("nan")):
        with pytest.raises(ConfigError, match="--divide-by must be a positive number"):
            build_table(TableArgs(runs=[grid], divide_by=bad))
