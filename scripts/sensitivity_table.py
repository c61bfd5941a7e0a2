"""The table of a hyper-parameter study: one row per variant (a ``--variants`` directory of
``idsrl sweep``), mean ± std over its seeds of the returns and of what IDS chose. Markdown.

    python scripts/sensitivity_table.py docs/results/sensitivity/eta*/Hopper-v5-sparse0.9/ids

Each argument is a directory of ``seed<k>/`` runs; a row is named by the argument's variant
directory (the first path part under the study root that is not the task, algo or seed).
Returns: the final evaluation and the mean over the evaluations (the sparse return for a
sparse task, and its dense return beside it). Choice and collapse diagnostics (issue 13's
columns): averaged over the rows after the warm-up, weighted equally. Every ± is the sample
std over the seeds (ddof = 1). Options choose the columns, the rounding, the labels, and a
baseline row whose final return each other row is compared with (bootstrap interval), for
the generated tables of the docs (``idsrl docs-tables``).
"""

from __future__ import annotations

import argparse
import csv
import math
import statistics
from pathlib import Path

from idsrl.experiments.stats import bootstrap_mean_difference

RETURNS = {
    "final return": lambda rows: rows[-1]["eval_return_mean"],
    "final dense return": lambda rows: rows[-1]["eval_dense_return_mean"],
    "mean return over evaluations": lambda rows: statistics.fmean(
        r["eval_return_mean"] for r in rows
    ),
}
#: Diagnostics averaged over the rows that acted with the policy.
DIAGNOSTICS = ("pick_lcb_share", "pick_sigma_share", "pick_mean_share", "action_abs",
               "policy_std", "member_spread", "alpha", "utd")  # fmt: skip


def read_rows(run: Path) -> list[dict[str, float]]:
    with open(run / "metrics.csv") as handle:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(handle)]


def run_summary(rows: list[dict[str, float]]) -> dict[str, float]:
    out = {name: fn(rows) for name, fn in RETURNS.items()}
    acting = [r for r in rows if r.get("policy_steps", 0.0) > 0]
    for name in DIAGNOSTICS:
        values = [r[name] for r in acting if name in r and math.isfinite(r[name])]
        out[name] = statistics.fmean(values) if values else math.nan
    out["steps"] = rows[-1]["step"]
    return out


def cell(values: list[float], digits: int, spread: bool = True) -> str:
    """``mean ± std`` over the runs: the sample std (ddof = 1), the project's one spread
    convention; one run (or ``spread=False``) shows the mean alone."""
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return "n/a"
    mean = f"{statistics.fmean(finite):.{digits}f}"
    if len(finite) < 2 or not spread:
        return mean
    return f"{mean} ± {statistics.stdev(finite):.{digits}f}"


def variant_of(directory: Path) -> str:
    return directory.parent.parent.name


def seed_runs(directory: Path) -> list[Path]:
    runs = sorted(p for p in directory.glob("seed*") if (p / "metrics.csv").is_file())
    if not runs:
        raise SystemExit(f"{directory} holds no seed<k>/metrics.csv")
    return runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cells", nargs="+", type=Path, help="directories of seed<k>/ runs")
    names = [*RETURNS, *DIAGNOSTICS]
    parser.add_argument(
        "--columns",
        nargs="+",
        metavar="NAME",
        default=names,
        help=f"the columns, in order, from: {'; '.join(names)}",
    )
    parser.add_argument("--digits-returns", type=int, default=1)
    parser.add_argument("--digits-diagnostics", type=int, default=3)
    parser.add_argument(
        "--no-diagnostics-spread",
        action="store_true",
        help="show the diagnostics' mean over the runs without the ± std",
    )
    parser.add_argument("--no-runs", action="store_true", help="drop the 'runs (steps)' column")
    parser.add_argument("--header", default="variant", help="the first column's header")
    parser.add_argument(
        "--rename",
        nargs="+",
        default=[],
        metavar="OLD NEW",
        help="OLD NEW pairs: show variant OLD as NEW",
    )
    parser.add_argument(
        "--bold",
        nargs="+",
        default=[],
        metavar="VARIANT",
        help="rows (variants, before --rename) to print in bold",
    )
    parser.add_argument("--baseline", type=Path,
                        help="a cell directory: add the column 'final return − <its variant>' "
                        "with the 95%% bootstrap interval (blank on its own row)")  # fmt: skip
    args = parser.parse_args()
    unknown = [n for n in args.columns if n not in names]
    if unknown:
        parser.error(f"unknown column {unknown[0]!r}; known: {'; '.join(names)}")
    if len(args.rename) % 2:
        parser.error("--rename takes OLD NEW pairs")
    rename = dict(zip(args.rename[::2], args.rename[1::2], strict=True))
    variants = [variant_of(d) for d in args.cells]
    missing = [v for v in [*rename, *args.bold] if v not in variants]
    if missing:
        parser.error(f"no cell of variant {missing[0]!r} (cells: {', '.join(variants)})")
    header = [args.header, *([] if args.no_runs else ["runs (steps)"]), *args.columns]
    base: list[float] = []
    if args.baseline is not None:
        base = [run_summary(read_rows(r))["final return"] for r in seed_runs(args.baseline)]
        header.append(f"final return − {variant_of(args.baseline)} (95% bootstrap CI)")
    print(f"| {' | '.join(header)} |")
    labels = 1 + (not args.no_runs)
    print("|---" * labels + "|---:" * (len(header) - labels) + "|")
    d = args.digits_returns
    for directory, variant in zip(args.cells, variants, strict=True):
        runs = seed_runs(directory)
        stats = [run_summary(read_rows(r)) for r in runs]
        steps = sorted({int(s["steps"]) for s in stats})
        cells = [rename.get(variant, variant)]
        if not args.no_runs:
            cells.append(f"{len(runs)} ({', '.join(map(str, steps))})")
        for n in args.columns:
            values = [s[n] for s in stats]
            if n in RETURNS:
                cells.append(cell(values, d))
            else:
                cells.append(cell(values, args.digits_diagnostics,
                                  spread=not args.no_diagnostics_spread))  # fmt: skip
        if args.baseline is not None:
            if directory.resolve() == args.baseline.resolve():
                cells.append("")
            else:
                diff, low, high = bootstrap_mean_difference(base, [s["final return"]
                                                                   for s in stats])  # fmt: skip
                cells.append(f"{diff:+.{d}f} [{low:+.{d}f}, {high:+.{d}f}]")
        if variant in args.bold:
            cells = [f"**{c}**" if c else c for c in cells]
        print(f"| {' | '.join(cells)} |")
    print()
    print("mean ± std over the seeds of each row (the sample std, ddof = 1); the diagnostics: "
          "each run's mean over its rows after the warm-up, then over the seeds"
          + ("; the interval: percentile bootstrap over the seeds (10,000 resamples, seed 0)"
             if args.baseline is not None else "") + ".")  # fmt: skip


if __name__ == "__main__":
    main()
