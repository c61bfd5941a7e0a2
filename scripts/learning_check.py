"""Compare two groups of runs (e.g. float32 against bfloat16): final return, mean over evaluations,
mean over the last 20% of steps, Q statistics, and the bootstrap interval of each difference.
Prints Markdown.

    python scripts/learning_check.py --a docs/results/bf16/fp32-s* --b docs/results/bf16/bf16-s* \
        --labels float32 bfloat16 --plot docs/results/bf16/curves.png

``--brief`` prints only one table of chosen ``--statistics`` (for the generated tables of the
docs, ``idsrl docs-tables``), with one ``--task NAME --a ... --b ...`` per task to put several
tasks in one table. Every ± is the sample std over the runs (ddof = 1).

The default rule (issue 11, ``--rule equivalent``): B may replace A when the 95% interval of
``B - A`` includes 0 for both return statistics and B's point estimate is not more than 10% below
A's. ``--rule no-worse`` (issue 25's "does not do worse") asks only that the interval reach 0 or
above, so a B that is clearly better passes; ``--max-q-ratio R`` adds a bound on the critics:
B's final q_mean within R times A's (``idsrl.experiments.rules``). ``--verdict`` prints the
verdicts under a ``--brief`` table too.
"""

from __future__ import annotations

import argparse
import csv
import math
import statistics
from pathlib import Path

from idsrl.experiments.claims import late_return
from idsrl.experiments.rules import RULES, q_bound_passes, rule_description, rule_passes
from idsrl.experiments.stats import bootstrap_mean_difference

RULE_STATISTICS = ("final return", "mean return over evaluations")
"""The two statistics the replacement rule reads (issue 11's learning check)."""

LATE = "mean return, last 20% of steps"
"""Mean of the evaluations at steps >= 80% of the run's last (80K-100K of 100K: five): less
noisy than the single final evaluation, which moves by ~1000 between evaluations on Hopper."""


#: The statistics of one run that :func:`summary` computes, in its order.
STATISTICS = ("steps", *RULE_STATISTICS, LATE, "final q_mean", "final q_std", "mean q_mean",
              "final utd", "env-steps/s (mean of rows)")  # fmt: skip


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
        LATE: late_return([int(r["step"]) for r in rows], [r["eval_return_mean"] for r in rows]),
        "final q_mean": rows[-1]["q_mean"],
        "final q_std": rows[-1]["q_std"],
        "mean q_mean": statistics.fmean(r["q_mean"] for r in trained),
        "final utd": rows[-1]["utd"],
        "env-steps/s (mean of rows)": statistics.fmean(r["env_steps_per_s"] for r in trained),
    }


def spread(values: list[float], digits: int) -> str:
    """``mean ± std`` of the runs' values: the sample std (ddof = 1), the project's one spread
    convention; one run shows its value alone."""
    mean = f"{statistics.fmean(values):.{digits}f}"
    return mean if len(values) < 2 else f"{mean} ± {statistics.stdev(values):.{digits}f}"


def compared(a_runs: list[Path], b_runs: list[Path]) -> tuple[list[dict[str, float]], list[
        dict[str, float]], list[dict[str, float]], int | None]:  # fmt: skip
    """Each run's summary over the evaluation steps all runs of both groups share, and how many
    those are when some run has others (None when all runs have the same steps)."""
    tables = {run: read_rows(run) for run in [*a_runs, *b_runs]}
    common = set.intersection(*({r["step"] for r in rows} for rows in tables.values()))
    shared = len(common) if any(len(rows) != len(common) for rows in tables.values()) else None
    tables = {run: [r for r in rows if r["step"] in common] for run, rows in tables.items()}
    a, b = [summary(tables[r]) for r in a_runs], [summary(tables[r]) for r in b_runs]
    return a, b, [*a, *b], shared


def verdicts(a: list[dict[str, float]], b: list[dict[str, float]], labels: list[str], rule: str,
             max_q_ratio: float | None) -> list[str]:  # fmt: skip
    """The rule's verdict on the return statistics, and the q_mean bound's when asked."""
    la, lb = labels
    ok = []
    for key in RULE_STATISTICS:
        xa, xb = [s[key] for s in a], [s[key] for s in b]
        _, low, high = bootstrap_mean_difference(xa, xb)
        ok.append(rule_passes(rule, statistics.fmean(xa), statistics.fmean(xb), low, high))
    lines = [f"{rule_description(rule, la, lb)}: " + ("PASSES" if all(ok) else "FAILS")]
    if max_q_ratio is not None:
        qa = statistics.fmean(s["final q_mean"] for s in a)
        qb = statistics.fmean(s["final q_mean"] for s in b)
        if math.isnan(qa) or math.isnan(qb):
            lines.append("q_mean bound: not logged by every run")
        else:
            ratio = f"{qb / qa:.2f}" if qa else "n/a"
            lines.append(
                f"q_mean bound ({lb}'s mean final q_mean within {max_q_ratio:g}x "
                f"{la}'s in magnitude; {lb} / {la} = {ratio}): "
                + ("PASSES" if q_bound_passes(qa, qb, max_q_ratio) else "FAILS")
            )
    return lines


def brief(args: argparse.Namespace) -> None:
    """One table of the chosen statistics, one row per statistic and pair of groups (task)."""
    la, lb = args.labels
    d = args.digits
    pairs = [compared(a, b) for a, b in zip(args.a, args.b, strict=True)]
    tasks = args.task or []
    ns_a = {len(a) for a, _, _, _ in pairs}
    ns_b = {len(b) for _, b, _, _ in pairs}
    head_a = f"{la} (n = {ns_a.pop()})" if len(ns_a) == 1 else la
    head_b = f"{lb} (n = {ns_b.pop()})" if len(ns_b) == 1 else lb
    header = ["statistic", *(["task"] if tasks else []), head_a, head_b,
              f"{lb} − {la} [95% CI]", *([f"{lb} / {la}"] if args.ratio else [])]  # fmt: skip
    print("| " + " | ".join(header) + " |")
    print("|---" * (1 + bool(tasks)) + "|---:" * (len(header) - 1 - bool(tasks)) + "|")
    notes = []
    for i, (a, b, _, shared) in enumerate(pairs):
        task = [tasks[i]] if tasks else []
        if shared is not None:
            notes.append(f"{' '.join(task) or 'these runs'}: only the {shared} evaluation "
                         "steps all runs share are compared.")  # fmt: skip
        for key in args.statistics:
            xa, xb = [s[key] for s in a], [s[key] for s in b]
            if any(math.isnan(x) for x in (*xa, *xb)):
                cells = ["not logged by every run"] + [""] * (len(header) - 2 - len(task))
                print("| " + " | ".join([key, *task, *cells]) + " |")
                continue
            diff, low, high = bootstrap_mean_difference(xa, xb)
            ca, cb = spread(xa, d), spread(xb, d)
            if len(ns_a | {len(a)}) > 1 or len(ns_b | {len(b)}) > 1:
                ca, cb = f"{ca} (n = {len(xa)})", f"{cb} (n = {len(xb)})"
            row = [key, *task, ca, cb, f"{diff:+.{d}f} [{low:+.{d}f}, {high:+.{d}f}]"]
            if args.ratio:
                ma = statistics.fmean(xa)
                row.append(f"{statistics.fmean(xb) / ma:.3f}" if ma else "n/a")
            print("| " + " | ".join(row) + " |")
    print()
    print(f"mean ± std over the runs (the sample std, ddof = 1); {lb} − {la}: the difference of "
          "the means and its 95% percentile bootstrap interval (10,000 resamples of the runs "
          "of each group, seed 0)." + "".join(" " + n for n in notes))  # fmt: skip
    if args.verdict:
        for i, (a, b, _, _) in enumerate(pairs):
            for line in verdicts(a, b, args.labels, args.rule, args.max_q_ratio):
                print()
                print(f"{tasks[i]}: {line}" if tasks else line)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--a",
        nargs="+",
        type=Path,
        action="append",
        required=True,
        help="run dirs of group A (with --brief: once per --task)",
    )
    parser.add_argument("--b", nargs="+", type=Path, action="append", required=True,
                        help="run dirs of group B (with --brief: once per --task)")  # fmt: skip
    parser.add_argument("--labels", nargs=2, default=["A", "B"])
    parser.add_argument("--plot", type=Path, help="also write the two curves (idsrl plot)")
    parser.add_argument("--title", help="the plot's title (default: 'A vs B' from --labels)")
    parser.add_argument(
        "--brief",
        action="store_true",
        help="print only one table of --statistics, mean ± std of each group "
        "and B − A with its interval (no per-run table, no rule)",
    )
    parser.add_argument(
        "--statistics",
        nargs="+",
        metavar="NAME",
        default=[*RULE_STATISTICS, LATE],
        help="--brief: the statistics to show, in order, from: "
        + "; ".join(STATISTICS).replace("%", "%%"),
    )
    parser.add_argument(
        "--task",
        action="append",
        help="--brief: name of the task of the next --a/--b pair; give one "
        "--task, --a and --b per task to put several tasks in one table",
    )
    parser.add_argument("--ratio", action="store_true", help="--brief: add a B / A column")
    parser.add_argument("--rule", choices=RULES, default="equivalent",
                        help="the return rule: 'equivalent' (issue 11: the interval includes 0) "
                        "or 'no-worse' (issue 25: the interval reaches 0 or above)")  # fmt: skip
    parser.add_argument("--max-q-ratio", type=float, metavar="R",
                        help="also require B's mean final q_mean within R times A's "
                        "(in magnitude): a bound on runaway critics")  # fmt: skip
    parser.add_argument("--verdict", action="store_true",
                        help="--brief: print the rule's verdict (and the q_mean bound's) "
                        "under the table")  # fmt: skip
    parser.add_argument("--digits", type=int, default=1, help="--brief: decimals")
    args = parser.parse_args()
    if len(args.a) != len(args.b):
        parser.error("give as many --a as --b")
    if args.task and len(args.task) != len(args.a):
        parser.error("give one --task per --a/--b pair")
    unknown = [name for name in args.statistics if name not in STATISTICS]
    if unknown:
        parser.error(f"unknown statistic {unknown[0]!r}; known: {'; '.join(STATISTICS)}")
    if args.max_q_ratio is not None and args.max_q_ratio < 1:
        parser.error(f"--max-q-ratio must be >= 1, got {args.max_q_ratio:g}")
    if args.verdict and not args.brief:
        parser.error("--verdict is for --brief (the full report always prints the verdict)")
    if args.brief:
        if args.plot is not None:
            parser.error("--brief prints a table only: drop --plot")
        brief(args)
        return
    if len(args.a) > 1 or args.task:
        parser.error("several --a/--b pairs (--task) need --brief")
    args.a, args.b = args.a[0], args.b[0]
    la, lb = args.labels
    a, b, _, shared = compared(args.a, args.b)
    if shared is not None:
        print(f"(only the {shared} evaluation steps all runs share are compared)\n")
    print(f"| run | {' | '.join(a[0])} |")
    print("|---" * (len(a[0]) + 1) + "|")
    for label, runs, stats in ((la, args.a, a), (lb, args.b, b)):
        for run, s in zip(runs, stats, strict=True):
            print(f"| {label} {run.name} | " + " | ".join(f"{v:.4g}" for v in s.values()) + " |")
    print()
    print(f"| statistic | {la} mean ± std (n={len(a)}) | {lb} mean ± std (n={len(b)}) "
          f"| {lb} − {la} | 95% bootstrap CI | {lb} / {la} |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    for key in a[0]:
        xa, xb = [s[key] for s in a], [s[key] for s in b]
        if any(math.isnan(x) for x in (*xa, *xb)):  # e.g. Q statistics of an SB3 run
            print(f"| {key} | not logged by every run | | | | |")
            continue
        diff, low, high = bootstrap_mean_difference(xa, xb)
        ma, mb = statistics.fmean(xa), statistics.fmean(xb)
        ratio = mb / ma if ma else float("nan")
        print(f"| {key} | {spread(xa, 1)} | {spread(xb, 1)} | {diff:+.1f} "
              f"| [{low:+.1f}, {high:+.1f}] | {ratio:.3f} |")  # fmt: skip
    print()
    print("(mean ± std over the runs: the sample std, ddof = 1)")
    print()
    for line in verdicts(a, b, args.labels, args.rule, args.max_q_ratio):
        print(line)
    if args.plot is not None:
        from idsrl.experiments.plot import PlotArgs, plot_curves

        plot_curves(PlotArgs(runs=[*args.a, *args.b], out=args.plot,
                             group_by=("algo", "matmul_dtype"),
                             title=args.title or f"{la} vs {lb}"))  # fmt: skip


if __name__ == "__main__":
    main()
