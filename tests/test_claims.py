"""idsrl.experiments.claims: the paper's claims answered from a results tree."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import pytest

from idsrl.errors import ConfigError
from idsrl.experiments.claims import (
    AHEAD,
    BEHIND,
    NOISE,
    UNMEASURED,
    Comparison,
    RunResult,
    claim_status,
    claims_text,
    compare,
    late_return,
    learned,
    read_result,
)


def result(late: float, first: float = 0.0, algo: str = "ids", last: int = 100_000) -> RunResult:
    return RunResult(algo, "Hopper-v5", 8, 1.0, last, first, late)


def write_run(root: Path, task: str, algo: str, seed: int, returns: list[float],
              members: int = 8, beta: float = 1.0) -> Path:  # fmt: skip
    """A run of evaluations every 10K steps (10K, 20K, ...) with these returns."""
    env, _, sparsity = task.partition("-sparse")
    run = root / task / algo / f"seed{seed}"
    run.mkdir(parents=True)
    with open(run / "metrics.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["step", "eval_return_mean"])
        for i, value in enumerate(returns):
            writer.writerow([10_000 * (i + 1), value])
    config = {"algo": algo, "env": env, "sparsity": float(sparsity) if sparsity else None,
              "sparse_threshold": None, "seed": seed, "num_members": members,
              "bootstrap_prob": beta}  # fmt: skip
    (run / "config.json").write_text(json.dumps({"config": config}))
    return run


def test_late_return_is_the_mean_over_the_last_fifth_of_steps() -> None:
    steps = [10_000 * i for i in range(1, 11)]
    returns = [float(i) for i in range(1, 11)]
    # Steps >= 80K: 80K, 90K, 100K -> (8 + 9 + 10) / 3 = 9.
    assert late_return(steps, returns) == pytest.approx(9.0)
    assert late_return(steps, returns, start=0.5) == pytest.approx(7.5)  # 5..10
    with pytest.raises(ValueError):
        late_return([], [])


def test_read_result_takes_the_group_and_the_two_statistics(tmp_path: Path) -> None:
    run = write_run(tmp_path, "Hopper-v5-sparse0.9", "sac", 0, [5, 1, 2, 3, 4, 6, 7, 9, 11, 13],
                    members=1)  # fmt: skip
    r = read_result(run)
    assert (r.algo, r.task, r.num_members, r.last_step) == (
        "sac",
        "Hopper-v5-sparse0.9",
        1,
        100_000,
    )
    assert r.first == 5.0
    assert r.late == pytest.approx(11.0)  # (9 + 11 + 13) / 3


def test_compare_needs_two_seeds_a_side_and_reads_the_interval() -> None:
    one = compare("ids − sac", [result(1.0)], [result(5.0), result(6.0)])
    assert one.verdict == UNMEASURED and not one.holds
    ahead = compare("ids − sac", [result(1.0), result(2.0)], [result(10.0), result(11.0)])
    assert ahead.diff == pytest.approx(9.0)  # 10.5 - 1.5
    assert ahead.verdict == AHEAD and ahead.holds
    # Every resample of the means lies in [10 - 2, 11 - 1]: the interval is inside it.
    assert ahead.low is not None and ahead.high is not None
    assert 8.0 <= ahead.low <= ahead.high <= 10.0
    behind = compare("ids − sac", [result(10.0), result(11.0)], [result(1.0), result(2.0)])
    assert behind.verdict == BEHIND
    noise = compare("x", [result(0.0), result(10.0)], [result(1.0), result(9.0)])
    assert noise.verdict == NOISE
    assert "(2 and 2 seeds, within noise)" in noise.sentence()


def test_runs_of_different_lengths_are_refused() -> None:
    with pytest.raises(ConfigError, match="different steps"):
        compare("x", [result(1.0), result(2.0)], [result(3.0, last=50_000), result(4.0)])


def test_a_gain_is_paired_per_run() -> None:
    # Gains 10 - 0 and 14 - 2: mean 11, every resample within [10, 12].
    gain = learned("sac's gain", [result(10.0, 0.0), result(14.0, 2.0)], (NOISE, BEHIND))
    assert gain.paired and gain.diff == pytest.approx(11.0)
    assert gain.verdict == AHEAD and not gain.holds
    assert "(2 seeds, ahead)" in gain.sentence()


def c(verdict: str, expect: tuple[str, ...] = (AHEAD,)) -> Comparison:
    bounds = {AHEAD: (1.0, 2.0), BEHIND: (-2.0, -1.0), NOISE: (-1.0, 1.0)}
    if verdict == UNMEASURED:
        return Comparison("t", 1, 3, expect=expect)
    low, high = bounds[verdict]
    return Comparison("t", 3, 3, (low + high) / 2, low, high, expect)


@pytest.mark.parametrize(
    ("verdicts", "status"),
    [
        ([AHEAD, AHEAD], "supported"),
        ([AHEAD, UNMEASURED], "supported so far (1 of 2 comparisons measured)"),
        ([AHEAD, NOISE], "not supported"),
        ([NOISE, BEHIND], "contradicted"),
        ([UNMEASURED, UNMEASURED], "not measured"),
    ],
)
def test_claim_status(verdicts: list[str], status: str) -> None:
    assert claim_status([c(v) for v in verdicts]) == status


def test_a_claim_that_needs_no_difference_holds_within_noise() -> None:
    assert claim_status([c(NOISE, (NOISE, BEHIND)), c(BEHIND, (NOISE, BEHIND))]) == "supported"
    assert claim_status([c(AHEAD, (NOISE, BEHIND))]) == "contradicted"


def test_claims_text_answers_each_claim_from_a_tree(tmp_path: Path) -> None:
    flat, rising = [0.0] * 10, [float(10 * i) for i in range(10)]
    for seed in (0, 1):
        write_run(tmp_path, "Hopper-v5", "ids", seed, [r + 100 + seed for r in rising])
        write_run(tmp_path, "Hopper-v5", "sunrise", seed, [r + 50 + seed for r in rising], 5, 0.5)
        write_run(tmp_path, "Hopper-v5", "sac", seed, [r + seed for r in rising], 1)
        write_run(tmp_path, "Hopper-v5-sparse0.9", "sac", seed, [r + seed for r in flat], 1)
    text = claims_text([tmp_path])
    lines = text.splitlines()
    assert lines[0].startswith("- **(a) IDS > SUNRISE > SAC on the dense tasks: supported so far "
                               "(2 of 6 comparisons measured).**")  # fmt: skip
    # ids's late mean (80K-100K: 170, 180, 190 + 100.5) minus sunrise's (+ 50.5): +50.
    assert "ids − sunrise on dense Hopper-v5 +50 [+49, +51] (2 and 2 seeds, ahead)" in lines[0]
    # sac on sparse Hopper stays flat: gain 0, which is what claim (b) needs of it.
    assert lines[1].startswith("- **(b) only IDS learns the sparse tasks: supported so far")
    assert "sac's gain on sparse Hopper-v5 +0 [+0, +0] (2 seeds, within noise)" in lines[1]
    assert "(d) the return improves with N" in lines[3] and "not measured.**" in lines[3]


def test_claims_d_and_e_read_their_own_trees(tmp_path: Path) -> None:
    # The study's ids (N = 8, 100K steps) and the ablations' variants (50K steps): one tree each,
    # so that no comparison mixes the lengths; together as one tree they are refused.
    study, ablations = tmp_path / "study", tmp_path / "ablations"
    rising = [float(10 * i) for i in range(10)]
    for seed in (0, 1):
        write_run(study, "Hopper-v5", "ids", seed, [r + 100 + seed for r in rising])
        write_run(study, "Hopper-v5", "sunrise", seed, [r + 50 + seed for r in rising], 5, 0.5)
        write_run(ablations / "default", "Hopper-v5", "ids", seed, [30.0 + seed] * 5)
        write_run(ablations / "N4", "Hopper-v5", "ids", seed, [10.0 + seed] * 5, members=4)
    lines = claims_text([study], [ablations]).splitlines()
    assert "ids − sunrise on dense Hopper-v5 +50 [+49, +51] (2 and 2 seeds, ahead)" in lines[0]
    assert lines[3].startswith("- **(d) the return improves with N and saturates at N = 8 "
                               "(ids, dense Hopper-v5): supported so far")  # fmt: skip
    # N = 8's late means (40K-50K) 30 and 31 against N = 4's 10 and 11.
    assert "N = 8 − N = 4 +20 [+19, +21] (2 and 2 seeds, ahead)" in lines[3]
    assert "(runs of 100K steps; (d) and (e): runs of 50K steps)" in lines[-1]
    with pytest.raises(ConfigError, match="end at different steps"):
        claims_text([study, ablations])


def test_a_comparison_across_precisions_says_so() -> None:
    f32 = [result(1.0), result(2.0)]
    bf16 = [dataclasses.replace(r, precision="bf16-implicit") for r in (result(9.0), result(10.0))]
    assert compare("x", f32, f32).note == ""
    mixed = compare("ids − sac", f32, bf16)
    assert mixed.note == "precisions differ: bf16-implicit against float32"
    assert mixed.sentence().endswith("(2 and 2 seeds, ahead; precisions differ: bf16-implicit "
                                     "against float32)")  # fmt: skip
