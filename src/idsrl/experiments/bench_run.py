"""``idsrl bench``'s run and report: every algorithm timed (:mod:`idsrl.experiments.bench`),
Stable-Baselines3 SAC beside idsrl SAC when installed (:mod:`idsrl.experiments.bench_sb3`),
the printed table and the JSON."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from idsrl.core.io import atomic_write_bytes
from idsrl.core.precision import hardware_record
from idsrl.errors import ConfigError
from idsrl.experiments import bench_sb3
from idsrl.experiments.bench import (
    BenchArgs,
    bench_rounds,
    bench_seeds,
    matmul_dtypes,
    matmul_free_ceiling,
)
from idsrl.training.resources import resolve_device


def format_table(rows: Sequence[dict[str, Any]]) -> str:
    """The printed table: one line per algorithm."""
    head = (
        f"{'algo':<10} {'precision':<13} {'steps/s':>8} {'UTD':>5} {'GFLOP/step':>10} "
        f"{'GFLOP/s':>8} "
        f"{'matmul GFLOP/s':>14} {'fraction':>8} {'env+act ms':>10} {'update ms':>9} "
        f"{'matmul ms':>9} {'other ms':>8}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        if "flops_per_step" not in r:
            lines.append(f"{r['algo']:<10} {'float32':<13} {r['steps_per_s']:>8.2f}")
            continue
        lines.append(
            f"{r['algo']:<10} {r.get('precision_mode', r['matmul_dtype']):<13} "
            f"{r['steps_per_s']:>8.2f} {r['utd']:>5.2f} "
            f"{r['flops_per_step'] / 1e9:>10.3f} {r['achieved_gflops']:>8.1f} "
            f"{r['matmul_gflops']:>14.1f} {r['fraction_of_matmul']:>8.1%} "
            f"{r['env_and_acting_s_per_step'] * 1e3:>10.2f} {r['update_s_per_step'] * 1e3:>9.1f} "
            f"{r['matmul_s_per_step'] * 1e3:>9.1f} {r['other_s_per_step'] * 1e3:>8.1f}"
        )
    return "\n".join(lines)


def run_bench(args: BenchArgs) -> dict[str, Any]:
    """Benchmark every algorithm of ``args``; prints the table, writes JSON, returns it."""
    _check_args(args)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    rows, peer = _time_algos(args)
    several = len(matmul_dtypes(args)) > 1
    settings = {k: v for k, v in dataclasses.asdict(args).items() if k != "json"}
    settings.update(algos=list(args.algos), hidden_sizes=list(args.hidden_sizes),
                    matmul_dtype=list(matmul_dtypes(args)))  # fmt: skip
    result = {
        "settings": settings,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "hardware": hardware_record(resolve_device(args.device)),
        "results": {
            (f"{r['algo']}/{r['matmul_dtype']}" if several else r["algo"]): r for r in rows
        },
        "sb3_sac": peer,
    }
    print(format_table(rows + ([peer] if peer is not None else [])))
    _print_ratios(args, rows, peer)
    if args.seeds > 1:
        result["seeds"] = _bench_seed_counts(args)
    if args.json is not None:
        atomic_write_bytes(Path(args.json), json.dumps(result, indent=2).encode())
    return result


def _check_args(args: BenchArgs) -> None:
    """A ConfigError for a count of ``args`` out of range."""
    for name in ("steps", "rounds"):
        if getattr(args, name) < 1:
            raise ConfigError(f"bench --{name} must be at least 1, got {getattr(args, name)}")
    if args.seeds < 1:
        raise ConfigError(f"bench --seeds must be at least 1, got {args.seeds}")
    for name in ("fill", "warmup", "threads"):
        if getattr(args, name) < 0:
            raise ConfigError(f"bench --{name} must be >= 0, got {getattr(args, name)}")


def _time_algos(args: BenchArgs) -> tuple[list[dict[str, Any]], dict[str, Any] | None]:
    """The rows of every algorithm of ``args``, and Stable-Baselines3 SAC's row (paired with
    idsrl's sac when both run, else timed alone; None without ``args.sb3``)."""
    paired = args.sb3 and "sac" in args.algos and bench_sb3.sb3_available()
    rows: list[dict[str, Any]] = []
    peer: dict[str, Any] | None = None
    for algo in args.algos:
        sb3 = bench_sb3.SB3Timer(args) if algo == "sac" and paired else None
        algo_rows, algo_peer = bench_rounds(args, algo, sb3)
        rows += algo_rows
        peer = algo_peer or peer
    if args.sb3 and not paired:
        peer = bench_sb3.bench_sb3(args)
    return rows, peer


def _print_ratios(
    args: BenchArgs, rows: Sequence[dict[str, Any]], peer: dict[str, Any] | None
) -> None:
    """Print each precision's steps/s ratio to the first (and the ceiling free matmuls would
    reach), and idsrl sac's ratio to Stable-Baselines3 SAC."""
    for r in rows:
        if "ratio_to_first" in r:
            q = r["round_ratios"]
            print(
                f"{r['algo']} {r['matmul_dtype']} / {rows[0]['matmul_dtype']} steps/s: "
                f"{r['ratio_to_first']:.2f} (median of {len(q)} alternating rounds of "
                f"{args.steps} steps; min {min(q):.2f}, max {max(q):.2f})"
            )
            first = next(f for f in rows if f["algo"] == r["algo"])
            ceiling = matmul_free_ceiling(1.0 / first["steps_per_s"], r["other_s_per_step"])
            print(
                f"  {r['algo']} {r['matmul_dtype']}: matmuls at the probe rate "
                f"{r['matmul_s_per_step'] * 1e3:.1f} ms of a {1e3 / r['steps_per_s']:.1f} ms step "
                f"({first['matmul_dtype']}: {first['matmul_s_per_step'] * 1e3:.1f} of "
                f"{1e3 / first['steps_per_s']:.1f}); with its other "
                f"{r['other_s_per_step'] * 1e3:.1f} ms, even free products stay below "
                f"{ceiling:.2f}x"
            )
    if peer is not None and "idsrl_sac_ratio" in peer:
        q = peer["round_ratios"]
        print(
            f"idsrl sac / Stable-Baselines3 SAC steps/s: {peer['idsrl_sac_ratio']:.2f} "
            f"(median of {len(q)} alternating rounds of {args.steps} steps; "
            f"min {min(q):.2f}, max {max(q):.2f}; idsrl in {rows_dtype(rows, 'sac')})"
        )


def _bench_seed_counts(args: BenchArgs) -> list[dict[str, Any]]:
    """Time ``args.seeds`` seeds in one process against as many lone runs, for every
    algorithm and precision; prints each and returns their rows."""
    seed_rows: list[dict[str, Any]] = []
    for algo in args.algos:
        for dtype in matmul_dtypes(args):
            r = bench_seeds(args, algo, dtype)
            seed_rows.append(r)
            q = r["round_ratios"]
            print(
                f"{algo} {r['matmul_dtype']}: {args.seeds} seeds in one process "
                f"{r['batched_steps_per_s']:.1f} env-steps/s in all, {args.seeds} lone runs "
                f"{r['lone_steps_per_s']:.1f}: {r['ratio']:.2f}x (median of {len(q)} "
                f"alternating rounds; min {min(q):.2f}, max {max(q):.2f})"
            )
            print(
                f"  per step: a lone run {r['lone_step_s'] * 1e3:.1f} ms, the batched "
                f"process {r['batched_step_s'] * 1e3:.1f} ms: {r['shared_s'] * 1e3:.1f} ms "
                f"shared + {r['per_seed_s'] * 1e3:.1f} ms per seed, so no number of seeds "
                f"in one process exceeds {r['ratio_ceiling']:.2f}x"
            )
    return seed_rows


def rows_dtype(rows: Sequence[dict[str, Any]], algo: str) -> str:
    """The precision of ``algo``'s first row (the one SB3 is paired with)."""
    return next((str(r["matmul_dtype"]) for r in rows if r["algo"] == algo), "float32")
