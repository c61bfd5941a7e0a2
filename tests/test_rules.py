"""The replacement rules of scripts/learning_check.py (idsrl.experiments.rules), by hand."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import pytest

from idsrl.experiments.rules import q_bound_passes, rule_passes, within_shortfall

ROOT = Path(__file__).resolve().parents[1]


def test_shortfall_reads_the_same_for_negative_means() -> None:
    # 10% of |100| = 10: 90 is the edge, 89.9 below it.
    assert within_shortfall(100.0, 90.0) and not within_shortfall(100.0, 89.9)
    # 10% of |-20| = 2: -22 is the edge (a ratio b / a >= 0.9 would wrongly reject -20.5).
    assert within_shortfall(-20.0, -22.0) and within_shortfall(-20.0, -20.5)
    assert not within_shortfall(-20.0, -22.1)


@pytest.mark.parametrize(
    ("rule", "mean_b", "low", "high", "expected"),
    [
        ("equivalent", 105.0, -10.0, 20.0, True),  # interval spans 0
        ("equivalent", 300.0, 190.0, 390.0, False),  # clearly better: not "the same"
        ("no-worse", 300.0, 190.0, 390.0, True),  # clearly better is no worse
        ("no-worse", 80.0, -30.0, -5.0, False),  # clearly worse
        ("no-worse", 85.0, -40.0, 10.0, False),  # interval reaches 0, but 15% below
        ("no-worse", 95.0, -40.0, 10.0, True),
        ("equivalent", 100.0, 0.0, 0.0, True),  # the edges count
    ],
)
def test_rule_passes(rule: str, mean_b: float, low: float, high: float, expected: bool) -> None:
    assert rule_passes(rule, 100.0, mean_b, low, high) is expected


def test_rule_errors() -> None:
    with pytest.raises(ValueError, match="unknown rule 'better'"):
        rule_passes("better", 1.0, 1.0, -1.0, 1.0)
    with pytest.raises(ValueError, match="low above high"):
        rule_passes("no-worse", 1.0, 1.0, 1.0, -1.0)
    with pytest.raises(ValueError, match="max_ratio must be >= 1"):
        q_bound_passes(1.0, 1.0, 0.5)


def test_q_bound() -> None:
    # Issue 25's dense Hopper, seeds 0-1: ids 218.2, members apart 2992.9 (13.7x).
    assert not q_bound_passes(218.2, 2992.9, 2.0)
    assert q_bound_passes(218.2, 436.4, 2.0) and not q_bound_passes(218.2, 436.5, 2.0)
    assert q_bound_passes(-50.0, -90.0, 2.0)  # magnitudes


def write_run(path: Path, returns: list[float], q_final: float) -> Path:
    path.mkdir(parents=True)
    names = ["step", "eval_return_mean", "q_mean", "q_std", "utd", "critic_updates",
             "env_steps_per_s"]  # fmt: skip
    with open(path / "metrics.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(names)
        for i, ret in enumerate(returns):
            q = q_final if i == len(returns) - 1 else 1.0
            writer.writerow([1000 * (i + 1), ret, q, 0.1, 1.0, 10 * (i + 1), 20.0])
    return path


def run_check(tmp_path: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    a = [write_run(tmp_path / f"a{i}", [10.0, 100.0 + i], 200.0) for i in range(2)]
    b = [write_run(tmp_path / f"b{i}", [12.0, 300.0 + i], 3000.0) for i in range(2)]
    cmd = [sys.executable, str(ROOT / "scripts" / "learning_check.py"), "--a", *map(str, a),
           "--b", *map(str, b), "--labels", "ids", "apart", *extra]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, check=False)


def test_learning_check_prints_both_verdicts(tmp_path: Path) -> None:
    out = run_check(tmp_path, "--rule", "no-worse", "--max-q-ratio", "2").stdout
    assert "rule 'no-worse'" in out and "for both return statistics): PASSES" in out
    assert "apart / ids = 15.00): FAILS" in out
    equivalent = run_check(tmp_path / "e", "--brief", "--verdict").stdout
    assert "rule 'equivalent'" in equivalent and equivalent.rstrip().endswith("FAILS")
    assert "q_mean bound" not in equivalent


def test_learning_check_refuses_bad_options(tmp_path: Path) -> None:
    low = run_check(tmp_path, "--max-q-ratio", "0.5")
    assert low.returncode == 2 and "--max-q-ratio must be >= 1, got 0.5" in low.stderr
    lone = run_check(tmp_path / "v", "--verdict")
    assert lone.returncode == 2 and "--verdict is for --brief" in lone.stderr
