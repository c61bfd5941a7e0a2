"""The README's table of the shipped sparse-reward thresholds (idsrl/envs/sparse_thresholds.json).

    python scripts/thresholds_table.py --sparsity 0.9 --envs Hopper-v5 Walker2d-v5

One row per env (``--envs`` in that order; default every shipped env, sorted): tau, the
achieved zero fraction of the calibration's random steps and its 95% confidence interval.
Markdown, from the installed package's table only.
"""

from __future__ import annotations

import argparse

from idsrl.envs.thresholds import shipped_entry, shipped_table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sparsity", type=float, default=0.9)
    parser.add_argument("--envs", nargs="+", help="env ids, in order (default: all, sorted)")
    args = parser.parse_args()
    envs = args.envs or sorted(shipped_table())
    print("| env | tau | zero fraction | 95% CI |")
    print("|---|---:|---:|---|")
    for env in envs:
        entry = shipped_entry(env, args.sparsity)
        if entry is None:
            raise SystemExit(f"no shipped threshold for {env} at sparsity {args.sparsity:g}")
        print(f"| {env} | {entry['threshold']:.4f} | {entry['zero_fraction']:.4f} | "
              f"[{entry['ci_low']:.4f}, {entry['ci_high']:.4f}] |")  # fmt: skip


if __name__ == "__main__":
    main()
