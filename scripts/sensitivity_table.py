"""The table of a hyper-parameter study: one row per variant (a ``--variants`` directory of
``idsrl sweep``), mean ± std over its seeds of the returns and of what IDS chose. Markdown.

    python scripts/sensitivity_table.py docs/results/sensitivity/eta*/Hopper-v5-sparse0.9/ids

Each argument is a directory of ``seed<k>/`` runs; a row is named by the argument's variant
directory (the first path part under the study root that is not the task, algo or seed).
Returns: the final evaluation and the mean over the evaluations (the sparse return for a
sparse task, and its dense return beside it). Choice and collapse diagnostics (issue 13's
columns): averaged over the rows after the warm-up, weighted equally.
"""

from __future__ import annotations

import argparse
import csv
import math
import statistics
from pathlib import Path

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


def cell(values: list[float], digits: int) -> str:
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return "n/a"
    std = statistics.pstdev(finite) if len(finite) > 1 else 0.0
    return f"{statistics.fmean(finite):.{digits}f} ± {std:.{digits}f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cells", nargs="+", type=Path, help="directories of seed<k>/ runs")
    args = parser.parse_args()
    names = [*RETURNS, *DIAGNOSTICS]
    print(f"| variant | runs (steps) | {' | '.join(names)} |")
    print("|---" * (len(names) + 2) + "|")
    for directory in args.cells:
        runs = sorted(p for p in directory.glob("seed*") if (p / "metrics.csv").is_file())
        if not runs:
            raise SystemExit(f"{directory} holds no seed<k>/metrics.csv")
        stats = [run_summary(read_rows(r)) for r in runs]
        steps = sorted({int(s["steps"]) for s in stats})
        variant = directory.parent.parent.name
        cells = [cell([s[n] for s in stats], 1 if n in RETURNS else 3) for n in names]
        print(f"| {variant} | {len(runs)} ({', '.join(map(str, steps))}) | {' | '.join(cells)} |")


if __name__ == "__main__":
    main()
