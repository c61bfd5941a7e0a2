"""The README's bench table from saved ``idsrl bench`` JSON files (``docs/results/bench-*.json``).

    python scripts/bench_table.py docs/results/bench-quiet-83f3883-dtypes.json \
        docs/results/bench-quiet-83f3883-redq.json

One row per algorithm, in the order of the files and of each file's ``results``: float32
env-steps/s, GFLOP per env step, the fraction of the float32 matmul rate measured in the same
process, bfloat16 env-steps/s, and bfloat16 / float32 (the median over the alternating rounds,
``ratio_to_first``); then Stable-Baselines3's SAC of a file that timed it. An algorithm whose
realised update-to-data ratio is not 1 says it in its label. Markdown, from the files only.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def label(row: dict[str, Any]) -> str:
    utd = round(float(row["utd"]), 2)
    return row["algo"] if utd == 1 else f"{row['algo']} (UTD {utd:g})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="+", type=Path, help="idsrl bench --json outputs")
    args = parser.parse_args()
    print("| algo | float32 env-steps/s | GFLOP per env step | fraction of the float32 matmul "
          "rate | bfloat16 env-steps/s | bfloat16 / float32 (median of rounds) |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|")
    peers = []
    for path in args.files:
        bench = json.loads(path.read_text())
        results: dict[str, dict[str, Any]] = bench["results"]
        algos = list(dict.fromkeys(row["algo"] for row in results.values()))
        for algo in algos:
            fp32 = results.get(f"{algo}/float32")
            bf16 = results.get(f"{algo}/bfloat16")
            if fp32 is None:
                raise SystemExit(f"{path}: {algo} has no float32 row")
            cells = [label(fp32), f"{fp32['steps_per_s']:.1f}",
                     f"{fp32['flops_per_step'] / 1e9:.2f}",
                     f"{100 * fp32['fraction_of_matmul']:.0f}%"]  # fmt: skip
            if bf16 is not None:
                cells += [f"{bf16['steps_per_s']:.1f}", f"{bf16['ratio_to_first']:.2f}"]
            else:
                cells += ["", ""]
            print(f"| {' | '.join(cells)} |")
        if bench.get("sb3_sac"):
            peers.append(bench["sb3_sac"])
    for peer in peers:
        print(f"| Stable-Baselines3 SAC, same run | {peer['steps_per_s']:.1f} | | | | |")


if __name__ == "__main__":
    main()
