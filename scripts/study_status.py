"""What a sweep preset's grid has in a results tree: one Markdown row per cell (task and
algorithm, in the preset's order) with the seeds done and the seeds left, then the count.

    python scripts/study_status.py docs/results/study [--preset study]
    python scripts/study_status.py docs/results/exploration --preset exploration

A run is done when RESULTS/<task>/<algo>/seed<k>/ has its config.json and a metrics.csv whose
last row reaches the run's steps (as ``idsrl sweep --results`` counts it).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from idsrl.algo.config import Config
from idsrl.errors import ConfigError
from idsrl.experiments.sweep import SweepArgs, expand
from idsrl.experiments.sweep_presets import PRESETS
from idsrl.experiments.sweep_runs import last_row


def finished(run: Path, steps: int) -> bool:
    """Whether ``run`` holds a finished run of ``steps`` steps."""
    row = last_row(run)
    return (run / "config.json").is_file() and row is not None and float(row["step"]) >= steps


def cell_title(variant: list[str], config: Config) -> str:
    """A cell as the tables name it: ``dense Hopper-v5``, ``sparse Hopper-v5 (0.9)``,
    ``dense dm_control/cartpole-swingup_sparse-v0, action cost 0.1``, after its variant."""
    title = (
        f"sparse {config.env} ({config.sparsity:g})" if config.sparsity else f"dense {config.env}"
    )
    if config.action_cost:
        title += f", action cost {config.action_cost:g}"
    return " ".join([*variant, title])


def seeds_text(seeds: list[int]) -> str:
    return ", ".join(map(str, seeds)) if seeds else ""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path, help="the results tree (e.g. docs/results/study)")
    parser.add_argument("--preset", default="study", choices=sorted(PRESETS))
    args = parser.parse_args()
    if not args.results.is_dir():
        sys.exit(f"study_status.py: error: {args.results} is not a directory")
    out = Path("OUT")
    try:
        configs = expand(SweepArgs(preset=args.preset, out=out))
    except ConfigError as exc:
        sys.exit(f"study_status.py: error: {exc}")
    cells: dict[tuple[str, ...], tuple[list[int], list[int]]] = {}
    titles: dict[tuple[str, ...], str] = {}
    for config in configs:
        assert config.out is not None
        *cell, seed = Path(config.out).relative_to(out).parts
        titles[tuple(cell)] = cell_title(cell[:-2], config)
        done, left = cells.setdefault(tuple(cell), ([], []))
        run = args.results.joinpath(*cell, seed)
        (done if finished(run, config.steps) else left).append(int(seed.removeprefix("seed")))
    print("| cell | algo | seeds done | seeds left |")
    print("|---|---|---|---|")
    for cell, (done, left) in cells.items():
        print(f"| {titles[cell]} | {cell[-1]} | {seeds_text(done)} | "
              f"{seeds_text(left)} |")  # fmt: skip
    n_done = sum(len(d) for d, _ in cells.values())
    print(
        f"\n{n_done} of {len(configs)} runs of the `{args.preset}` preset are here; "
        "`idsrl sweep --preset ... --dry-run` gives the minutes each unfinished run takes."
    )


if __name__ == "__main__":
    main()
