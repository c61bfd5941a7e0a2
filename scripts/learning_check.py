"""Compare two groups of runs (e.g. float32 against bfloat16): final return, mean over evaluations,
mean over the last 20% of steps, Q statistics, and the bootstrap interval of each difference.
Prints Markdown.

    python scripts/learning_check.py --a docs/results/bf16/fp32-s* --b docs/results/bf16/bf16-s* \
        --labels float32 bfloat16 --plot docs/results/bf16/curves.png

The default rule (issue 11): B may replace A when the 95% interval of ``B - A`` includes 0
for both return statistics and B's point estimate is not more than 10% below A's.
"""

from __future__ import annotations

import argparse
import csv
import math
import statistics
from pathlib import Path

from idsrl.stats import bootstrap_mean_difference

RULE_STATISTICS = ("final return", "mean return over evaluations")
"""The two statistics the replacement rule reads (issue 11's learning check)."""

LATE_FROM = 0.8
LATE = "mean return, last 20% of steps"
"""Mean of the evaluations at steps >= 80% of the run's last (80K-100K of 100K: five): less
noisy than the single final evaluation, which moves by ~1000 between evaluations on Hopper."""


def read_rows(run: Path) -> list[dict[str, float]]:
    with open(run / "metrics.csv") as handle:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(handle)]
    if not rows:
        raise SystemExit(f"{run}/metrics.csv has no rows")
    return rows


def summary(rows: list[dict[str, float]]) -> dict[str, float]:
    """The statistics compared, of one run's metrics.csv rows."""
    trained = [r for r in rows if r["critic_updates"] > 1] or rows
    return {
        "steps": rows[-1]["step"],
        "final return": rows[-1]["eval_return_mean"],
        "mean return over evaluations": statistics.fmean(r["eval_return_mean"] for r in rows),
        LATE: statistics.fmean(
            r["eval_return_mean"] for r in rows if r["step"] >= LATE_FROM * rows[-1]["step"]
        ),
        "final q_mean": rows[-1]["q_mean"],
        "final q_std": rows[-1]["q_std"],
        "mean q_mean": statistics.fmean(r["q_mean"] for r in trained),
        "final utd": rows[-1]["utd"],
        "env-steps/s (mean of rows)": statistics.fmean(r["env_steps_per_s"] for r in trained),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--a", nargs="+", type=Path, required=True, help="run dirs of group A")
    parser.add_argument("--b", nargs="+", type=Path, required=True, help="run dirs of group B")
    parser.add_argument("--labels", nargs=2, default=["A", "B"])
    parser.add_argument("--plot", type=Path, help="also write the two curves (idsrl plot)")
    parser.add_argument("--title", help="the plot's title (default: 'A vs B' from --labels)")
    args = parser.parse_args()
    la, lb = args.labels
    tables = {run: read_rows(run) for run in [*args.a, *args.b]}
    common = set.intersection(*({r["step"] for r in rows} for rows in tables.values()))
    if any(len(rows) != len(common) for rows in tables.values()):
        print(f"(only the {len(common)} evaluation steps all runs share are compared)\n")
    tables = {run: [r for r in rows if r["step"] in common] for run, rows in tables.items()}
    a, b = [summary(tables[r]) for r in args.a], [summary(tables[r]) for r in args.b]
    print(f"| run | {' | '.join(a[0])} |")
    print("|---" * (len(a[0]) + 1) + "|")
    for label, runs, stats in ((la, args.a, a), (lb, args.b, b)):
        for run, s in zip(runs, stats, strict=True):
            print(f"| {label} {run.name} | " + " | ".join(f"{v:.4g}" for v in s.values()) + " |")
    print()
    print(f"| statistic | {la} mean ± std (n={len(a)}) | {lb} mean ± std (n={len(b)}) "
          f"| {lb} − {la} | 95% bootstrap CI | {lb} / {la} |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    verdict = []
    for key in a[0]:
        xa, xb = [s[key] for s in a], [s[key] for s in b]
        if any(math.isnan(x) for x in (*xa, *xb)):  # e.g. Q statistics of an SB3 run
            print(f"| {key} | not logged by every run | | | | |")
            continue
        diff, low, high = bootstrap_mean_difference(xa, xb)
        ma, mb = statistics.fmean(xa), statistics.fmean(xb)
        sa = statistics.stdev(xa) if len(xa) > 1 else 0.0
        sb = statistics.stdev(xb) if len(xb) > 1 else 0.0
        ratio = mb / ma if ma else float("nan")
        print(f"| {key} | {ma:.1f} ± {sa:.1f} | {mb:.1f} ± {sb:.1f} | {diff:+.1f} "
              f"| [{low:+.1f}, {high:+.1f}] | {ratio:.3f} |")  # fmt: skip
        if key in RULE_STATISTICS:
            verdict.append(low <= 0 <= high and ratio >= 0.9)
    print()
    print(f"replacement rule ({lb} may replace {la}: interval includes 0 and {lb} >= 90% of {la}, "
          "both return statistics): "
          + ("PASSES" if all(verdict) else "FAILS"))  # fmt: skip
    if args.plot is not None:
        from idsrl.plot import PlotArgs, plot_curves

        plot_curves(PlotArgs(runs=[*args.a, *args.b], out=args.plot,
                             group_by=("algo", "matmul_dtype"),
                             title=args.title or f"{la} vs {lb}"))  # fmt: skip


if __name__ == "__main__":
    main()
