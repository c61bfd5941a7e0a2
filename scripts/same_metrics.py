"""Whether two trees of runs logged the same numbers: every metrics.csv under A and the file
at the same path under B, every column but the timings (wall_time, env_steps_per_s).

    python scripts/same_metrics.py A B          # the behaviour check of issue 26
    python scripts/same_metrics.py A/x A/y --pairs seeds/seed0=lone/seed0 ...

Prints one line per pair and exits 1 on any difference."""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

TIMINGS = {"wall_time", "env_steps_per_s"}


def rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return [{k: v for k, v in r.items() if k not in TIMINGS} for r in csv.DictReader(f)]


def differences(a: Path, b: Path) -> list[str]:
    """What differs between the metrics.csv files ``a`` and ``b`` (empty: the same)."""
    if not b.is_file():
        return [f"{b} is missing"]
    ra, rb = rows(a), rows(b)
    if len(ra) != len(rb):
        return [f"{len(ra)} rows against {len(rb)}"]
    out = []
    for x, y in zip(ra, rb, strict=True):
        if set(x) != set(y):
            out.append(f"step {x.get('step')}: columns {sorted(set(x) ^ set(y))}")
        for k in sorted(set(x) & set(y)):
            if x[k] != y[k]:
                out.append(f"step {x.get('step')}: {k} {x[k]} != {y[k]}")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path)
    parser.add_argument("b", type=Path)
    parser.add_argument(
        "--pairs", nargs="*", default=None,
        help="X=Y: compare A/X/metrics.csv with B/Y/metrics.csv instead",
    )  # fmt: skip
    args = parser.parse_args(argv)
    if args.pairs is None:
        found = sorted(args.a.rglob("metrics.csv"))
        pairs = [(p, args.b / p.relative_to(args.a)) for p in found]
    else:
        pairs = []
        for item in args.pairs:
            x, _, y = item.partition("=")
            pairs.append((args.a / x / "metrics.csv", args.b / y / "metrics.csv"))
    if not pairs:
        print(f"no metrics.csv under {args.a}", file=sys.stderr)
        return 1
    bad = 0
    for x, y in pairs:
        diff = differences(x, y)
        bad += bool(diff)
        print(f"{'same' if not diff else 'DIFFERENT'}  {x}  {y}" + "".join(
            f"\n    {d}" for d in diff[:5]))  # fmt: skip
    print(f"{len(pairs) - bad} of {len(pairs)} identical")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
