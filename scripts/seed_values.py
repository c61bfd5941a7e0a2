"""Each seed's value of metrics.csv columns at chosen steps, side by side. Markdown.

    python scripts/seed_values.py --task dense docs/results/study/Hopper-v5/ids \
        --task sparse docs/results/study/Hopper-v5-sparse0.9/ids \
        --steps 10000 100000 --columns pick_sigma_share utd --digits 2

One row per task (a directory of ``seed<k>/`` runs, named by ``--task NAME DIR``) and step,
one column per metrics.csv column (a task none of whose runs logged a step has no row
there); a cell is the runs' values at that step in seed order,
joined by `` / `` (``—`` for a run without that step, with NaN there, or without the column,
which an option added after the run writes; a column no run has is an error). No mean and no
spread: the values as logged.
"""

from __future__ import annotations

import argparse
import csv
import math
import re
from pathlib import Path


def seed_number(run: Path) -> int:
    match = re.fullmatch(r"seed(\d+)", run.name)
    if match is None:
        raise SystemExit(f"{run} is not a seed<k> directory")
    return int(match.group(1))


def read_rows(run: Path) -> dict[int, dict[str, str]]:
    with open(run / "metrics.csv") as handle:
        return {int(float(r["step"])): r for r in csv.DictReader(handle)}


def value(rows: dict[int, dict[str, str]], step: int, column: str, digits: int, sig: int) -> str:
    row = rows.get(step)
    if row is None:
        return "—"
    if column not in row:
        return "—"  # a column added after this run (main() refuses one no run has)
    number = float(row[column])
    if not math.isfinite(number):
        return "—"
    return f"{number:.{sig}g}" if sig else f"{round(number, digits) + 0.0:.{digits}f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--task",
        nargs=2,
        action="append",
        required=True,
        metavar=("NAME", "DIR"),
        help="a task's name and its seed<k>/ runs, or one seed<k>/ run itself",
    )
    parser.add_argument("--steps", nargs="+", type=int, required=True)
    parser.add_argument("--columns", nargs="+", required=True, help="metrics.csv columns")
    parser.add_argument("--headers", nargs="+", help="the columns' headers (default: names)")
    parser.add_argument("--digits", type=int, default=2, help="digits after the point")
    parser.add_argument("--sig", type=int, default=0,
                        help="significant digits, not --digits (values near 0)")  # fmt: skip
    args = parser.parse_args()  # fmt: skip
    headers = args.headers or args.columns
    if len(headers) != len(args.columns):
        parser.error("give one --headers entry per --columns entry")
    print(f"| task | step | {' | '.join(headers)} |")
    print("|---|---" + "|---:" * len(headers) + "|")
    seeds: dict[str, str] = {}
    logged: set[int] = set()
    columns: set[str] = set()
    for name, directory in args.task:
        runs = sorted((p for p in Path(directory).glob("seed*")
                       if (p / "metrics.csv").is_file()), key=seed_number)  # fmt: skip
        if (Path(directory) / "metrics.csv").is_file():  # one run's own directory
            runs = [Path(directory)]
        if not runs:
            raise SystemExit(f"{directory} holds no seed<k>/metrics.csv")
        seeds[name] = " / ".join(str(seed_number(r)) for r in runs)
        tables = [read_rows(r) for r in runs]
        logged.update(step for rows in tables for step in rows)
        columns.update(c for rows in tables for row in rows.values() for c in row)
        for step in args.steps:
            if not any(step in rows for rows in tables):
                continue  # this task stopped earlier: no row (a step no task has is an error)
            label = f"{step // 1000}K" if step % 1000 == 0 else str(step)
            cells = [" / ".join(value(rows, step, c, args.digits, args.sig) for rows in tables)
                     for c in args.columns]  # fmt: skip
            print(f"| {name} | {label} | {' | '.join(cells)} |")
    if missing := sorted(set(args.steps) - logged):
        raise SystemExit(f"no run logged step {missing[0]}")
    if unknown := [c for c in args.columns if c not in columns]:
        raise SystemExit(f"no run's metrics.csv has a column {unknown[0]!r}")
    print()
    print(seeds_note(seeds))


def seeds_note(seeds: dict[str, str]) -> str:
    """The table's note: which seeds a cell's values are, per task where the tasks differ."""
    orders = set(seeds.values())
    if len(orders) == 1 and " / " not in next(iter(orders)):
        return f"Each cell: seed {next(iter(orders))}'s value in its metrics.csv row of that step."
    if len(orders) == 1:
        return (f"Each cell: the value of seeds {next(iter(seeds.values()))}, in that order, in "
                "their metrics.csv row of that step.")  # fmt: skip
    per_task = "; ".join(f"{name}: {order}" for name, order in seeds.items())
    return ("Each cell: one value per seed, in seed order, from its metrics.csv row of that step "
            f"(seeds {per_task}).")  # fmt: skip


if __name__ == "__main__":
    main()
