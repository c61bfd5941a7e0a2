"""Each run's final q_mean against the largest value its stored rewards allow, from the run's
latest checkpoint (for runs logged before metrics.csv had ``value_bound``). Markdown.

    python scripts/value_bound.py RUN [RUN ...] [--labels NAME ...]

Per run: the checkpoint's step, the largest and smallest stored reward, ``value_bound`` (max r
/ (1 - gamma), :mod:`idsrl.training.value_bound`, gamma from the run's config), the q_mean of
the run's metrics.csv row at that step, and q_mean / value_bound (above 1: the critics value
the state-actions higher than any policy could collect from the rewards seen).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from idsrl.training.checkpoint import load_latest
from idsrl.training.value_bound import value_bound


def row(run: Path, label: str) -> str:
    state, _ = load_latest(run)
    rewards = state["buffer"]["tensors"]["reward"][: int(state["buffer"]["size"])]
    gamma = float(state["config"]["gamma"])
    bound = value_bound(rewards, gamma)
    step = int(state["step"])
    with open(run / "metrics.csv") as handle:
        logged = {int(float(r["step"])): r for r in csv.DictReader(handle)}
    if step not in logged:
        raise SystemExit(f"{run}/metrics.csv has no row at the checkpoint's step {step}")
    q_mean = float(logged[step]["q_mean"])
    high, low = float(rewards.max()), float(rewards.min())
    shown = f"{step // 1000}K" if step % 1000 == 0 else str(step)
    return (f"| {label} | {shown} | {high:.2f} | {low:.2f} | {bound:.0f} | {q_mean:.0f} "
            f"| {q_mean / bound:.2f} |")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run dirs with checkpoints")
    parser.add_argument("--labels", nargs="+", help="one name per run (default: the paths)")
    args = parser.parse_args()
    labels = args.labels or [str(run) for run in args.runs]
    if len(labels) != len(args.runs):
        parser.error(f"give one --labels name per run: {len(args.runs)} runs, {len(labels)} names")
    print("| run | step | max r | min r | value_bound | q_mean | q_mean / value_bound |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for run, label in zip(args.runs, labels, strict=True):
        print(row(run, label))


if __name__ == "__main__":
    main()
