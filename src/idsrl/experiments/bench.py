"""``idsrl bench``: env-steps/s, analytic FLOPs per env step and the machine's matmul rate.

For every algorithm the benchmark builds a real :class:`~idsrl.training.trainer.Trainer`, fills its
replay buffer with ``fill`` uniform-random steps, runs ``warmup`` untimed training steps and
then times ``steps`` training steps of the trainer's own loop body (``env_step()`` then
``update()``: env stepping, acting, replay and every update). The work of one env step is
counted analytically from the network shapes and the realised update-to-data ratio
(:func:`idsrl.experiments.flops.env_step_flops`, which also states the FLOP convention), and
compared with the rate of a batched matmul at the ensemble's shapes measured in the same
process, one untimed bmm after every timed step (:class:`MatmulProbe`), so that both see the
same load on a shared machine. Stable-Baselines3 SAC, when installed, is timed beside idsrl SAC
(:mod:`idsrl.experiments.bench_sb3`); :mod:`idsrl.experiments.bench_run` runs them all and
prints the table. SPEC §7.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import torch

from idsrl.algo.config import Algo, Config, JsonDict, resolve
from idsrl.core.precision import onednn_bf16
from idsrl.errors import ConfigError
from idsrl.experiments.flops import (
    Shapes,
    acting_flops,
    actor_update_flops,
    critic_update_flops,
    env_step_flops,
)
from idsrl.training.resources import synchronize

# --- the machine's matmul rate --------------------------------------------------------------


class MatmulProbe:
    """Times ``torch.bmm`` ``[E, B, h] @ [E, h, h]``, the ensemble's hidden-layer matmul.

    :meth:`sample` times one call; :attr:`rate` is the median FLOP/s of the samples so far.
    The benchmark samples once after every timed training step, so that on a shared, noisy
    machine the rate and the training loop see the same load.
    """

    def __init__(
        self,
        members: int,
        rows: int,
        width: int,
        device: torch.device,
        dtype: torch.dtype = torch.float32,
        implicit: bool = False,
    ) -> None:
        """``dtype`` the tensors' precision; ``implicit``: float32 tensors multiplied at
        oneDNN's bfloat16 precision (how the learner runs bfloat16 on such CPUs)."""
        g = torch.Generator(device=device).manual_seed(0)
        self.x = torch.randn(members, rows, width, generator=g, device=device).to(dtype)
        self.w = torch.randn(members, width, width, generator=g, device=device).to(dtype)
        self.flops = 2.0 * members * rows * width * width
        self.device = device
        self.implicit = implicit
        self.times: list[float] = []
        for _ in range(2):  # first-call costs
            self.sample()
        self.times.clear()

    def sample(self) -> None:
        with onednn_bf16(self.implicit):
            synchronize(self.device)
            tick = time.perf_counter()
            torch.bmm(self.x, self.w)
            synchronize(self.device)
        self.times.append(time.perf_counter() - tick)

    @property
    def rate(self) -> float:
        return self.flops / statistics.median(self.times)


# --- the benchmark --------------------------------------------------------------------------


@dataclass
class BenchArgs:
    """Benchmark the training loop of every algorithm (SPEC §7): env-steps/s, FLOPs per
    step, the matmul rate in the same process, and each step split into its products at
    that rate ('matmul ms') and the rest ('other ms')."""

    algos: tuple[Algo, ...] = ("ids", "ids-fixed", "sac", "redq", "sunrise")
    """Algorithms to benchmark, in order (ids ids-fixed sac redq sunrise)."""
    env: str = "Hopper-v5"
    """Gymnasium environment id."""
    fill: int = 1_000
    """Uniform-random steps that fill the replay buffer before any update (learning_starts)."""
    warmup: int = 5
    """Untimed training steps after the fill (first-call costs, torch.compile)."""
    steps: int = 50
    """Timed training steps (env step, acting and updates) per algorithm."""
    seed: int = 0
    """Seed of the trainers."""
    device: str = "auto"
    """'auto', 'cpu' or 'cuda'."""
    hidden_sizes: tuple[int, ...] = (256, 256)
    """Hidden layer widths (SAC's 2x256)."""
    batch_size: int = 256
    """Minibatch size (SAC's 256)."""
    threads: int = 0
    """torch intra-op threads for the whole benchmark (0: leave torch's default)."""
    compile: bool = False
    """Benchmark with the learner's torch.compile path (Config.compile)."""
    matmul_dtype: tuple[Literal["auto", "float32", "bfloat16"], ...] = ("float32",)
    """Precision(s) of the matrix products (Config.matmul_dtype). With several (e.g.
    'float32 bfloat16') every algorithm runs one trainer per precision, in alternating
    blocks, and the ratio of each to the first is printed (median and range over the
    rounds). Each row's matmul rate is measured in its own precision."""
    rounds: int = 5
    """Alternating blocks of ``steps`` steps: the precisions of one algorithm, and idsrl SAC
    with Stable-Baselines3 SAC; an algorithm with neither runs one block."""
    sb3: bool = True
    """Also time Stable-Baselines3 SAC on the same task and settings when it is installed."""
    seeds: int = 1
    """With K > 1, also time one process of K seeds (idsrl train --seeds, one batched
    learner) against K lone runs of those seeds, in alternating rounds, per algorithm and
    precision: the ratio is the K lone runs' time for a block of steps each, one after
    another, over the batched process's time for the same env steps. It also prints the
    straight-line fit of a step's cost, shared + per_seed x seeds, and the ceiling it sets
    on that ratio (lone step / per_seed)."""
    overrides: JsonDict = field(default_factory=dict)
    """Further Config fields of every benchmarked run, as JSON; e.g. '{"utd_variance_scale":
    1e-6}' holds the dynamic UTD near its late-training regime (stop probability ~1/2, UTD
    ~2) instead of the UTD ~1 of a fresh run."""
    json: Path | None = None
    """Write the results as JSON to this file."""


def matmul_dtypes(args: BenchArgs) -> tuple[str, ...]:
    """``args.matmul_dtype`` as a tuple (the Python API may give one string)."""
    value: Any = args.matmul_dtype
    return (value,) if isinstance(value, str) else tuple(value)


def bench_config(args: BenchArgs, algo: Algo, **changes: Any) -> Config:
    """The training config the benchmark runs for ``algo`` (``changes``: further fields)."""
    total = args.fill + args.warmup + args.steps
    config = Config(
        algo=algo, env=args.env, seed=args.seed, device=args.device,
        hidden_sizes=args.hidden_sizes, batch_size=args.batch_size, learning_starts=args.fill,
        steps=total + 1, buffer_size=max(total, args.batch_size), progress=False,
        tensorboard=False, compile=args.compile, threads=args.threads,
        matmul_dtype=matmul_dtypes(args)[0],  # type: ignore[arg-type]
    )  # fmt: skip
    known = {f.name for f in dataclasses.fields(Config)}
    unknown = sorted(set(args.overrides) - known)
    if unknown:
        raise ConfigError(f"unknown config key(s) in --overrides: {', '.join(unknown)}")
    return resolve(dataclasses.replace(config, **{**args.overrides, **changes}))


class AlgoTimer:
    """A :class:`~idsrl.training.trainer.Trainer` for one algorithm, filled and warmed up, that
    times blocks of training steps (:meth:`run`) and sums them; :meth:`row` is the result."""

    def __init__(self, args: BenchArgs, algo: Algo, **changes: Any) -> None:
        from idsrl.envs import env_dims
        from idsrl.training.trainer import Trainer

        self.algo = algo
        self.trainer = trainer = Trainer(bench_config(args, algo, **changes))
        while trainer.step < trainer.config.learning_starts:
            trainer.env_step()
        for _ in range(args.warmup):
            trainer.env_step()
            trainer.update()
        obs_dim, act_dim = env_dims(trainer.envs[0])
        self.shapes = Shapes.of(trainer.config, obs_dim, act_dim)
        width = max(args.hidden_sizes)
        self.matmul_dtype = trainer.config.matmul_dtype  # resolved ("auto" never)
        self.precision_mode = mode = trainer.learner.critic.net.precision_mode()
        dtype = torch.bfloat16 if mode == "bf16-explicit" else torch.float32
        self.probe = MatmulProbe(self.shapes.critics, args.batch_size, width, trainer.device,
                                 dtype, implicit=mode == "bf16-implicit")  # fmt: skip
        self.steps = self.critic_updates = 0
        self.elapsed = self.env_time = self.update_time = 0.0
        self.block_rates: list[float] = []

    def run(self, steps: int) -> float:
        """Time ``steps`` more training steps; returns their env-steps/s."""
        trainer, device = self.trainer, self.trainer.device
        block = 0.0
        for _ in range(steps):
            synchronize(device)
            tick = time.perf_counter()
            trainer.env_step()
            tock = time.perf_counter()
            self.critic_updates += trainer.update()
            synchronize(device)
            done = time.perf_counter()
            self.env_time += tock - tick
            self.update_time += done - tock
            block += done - tick
            self.probe.sample()  # untimed: the matmul rate under the same load as this step
        self.elapsed += block
        self.steps += steps
        self.block_rates.append(steps / block)
        return steps / block

    def row(self) -> dict[str, Any]:
        shapes, steps = self.shapes, self.steps
        utd = self.critic_updates / steps
        flops = env_step_flops(shapes, utd)
        rate = self.probe.rate
        steps_per_s = steps / self.elapsed
        achieved = flops * steps_per_s
        matmul_s, other_s = step_split(1.0 / steps_per_s, flops, rate)
        return {
            "algo": self.algo,
            "matmul_dtype": self.matmul_dtype,
            "precision_mode": self.precision_mode,
            "steps_per_s": steps_per_s,
            "steps": steps,
            "block_steps_per_s": self.block_rates,
            "utd": utd,
            "flops_per_step": flops,
            "critic_update_flops": critic_update_flops(shapes),
            "actor_update_flops": actor_update_flops(shapes),
            "acting_flops": acting_flops(shapes),
            "achieved_gflops": achieved / 1e9,
            "matmul_gflops": rate / 1e9,
            "fraction_of_matmul": achieved / rate,
            "env_and_acting_s_per_step": self.env_time / steps,
            "update_s_per_step": self.update_time / steps,
            "matmul_s_per_step": matmul_s,
            "other_s_per_step": other_s,
        }


def step_split(step_s: float, flops: float, rate: float) -> tuple[float, float]:
    """``(matmul, other)`` seconds of one env step of ``step_s`` seconds: its counted matmul
    ``flops`` at the measured matmul ``rate`` (FLOP/s), and the rest of the wall time (env,
    acting, elementwise work, optimizer, Python). The split says how far faster matmuls can
    go: a step never takes less than ``other`` however fast the products run."""
    matmul = flops / rate
    return matmul, step_s - matmul


def matmul_free_ceiling(slow_step_s: float, fast_other_s: float) -> float:
    """The most ``slow_step_s / fast_step_s`` can be when the faster precision's step keeps
    its non-matmul time ``fast_other_s`` (:func:`step_split`) and its products cost nothing:
    ``slow_step_s / fast_other_s``."""
    if fast_other_s <= 0:
        return math.inf
    return slow_step_s / fast_other_s


def seed_cost_fit(lone_step_s: float, batched_step_s: float, seeds: int) -> tuple[float, float]:
    """``(shared, per_seed)`` seconds of a batched step of ``seeds`` seeds, from the straight
    line ``t(S) = shared + per_seed * S`` through a lone run's step (``S = 1``) and the batched
    one's (``S = seeds``). Batching can only save ``shared`` per added seed: with ``per_seed``
    unchanged, no number of seeds beats ``lone_step_s / per_seed`` times the lone runs."""
    if seeds < 2:
        raise ConfigError(f"a seed-cost fit needs at least 2 seeds, got {seeds}")
    per_seed = (batched_step_s - lone_step_s) / (seeds - 1)
    return lone_step_s - per_seed, per_seed


class Timer(Protocol):
    """What :func:`bench_rounds` alternates: blocks of training steps, then a result row."""

    def run(self, steps: int) -> float: ...

    def row(self) -> dict[str, Any]: ...


def bench_rounds(
    args: BenchArgs, algo: Algo, peer: Timer | None = None
) -> tuple[list[dict[str, Any]], dict[str, Any] | None]:
    """``algo`` in every precision of ``args.matmul_dtype`` (and ``peer``, e.g. SB3's SAC),
    in ``args.rounds`` alternating blocks of ``args.steps`` steps (one block when there is
    nothing to alternate with).

    Alternating in one process puts all of them under the same machine load, block by block;
    each ratio is the median of the per-round ratios (a shared machine's load moves by tens
    of percent within seconds, which single blocks would inherit). Returns the rows (the
    second and later precisions carry ``ratio_to_first`` and ``round_ratios``) and the peer's
    row, which carries ``idsrl_sac_ratio`` against the first precision.
    """
    timers = [AlgoTimer(args, algo, matmul_dtype=d) for d in matmul_dtypes(args)]
    rounds = args.rounds if len(timers) > 1 or peer is not None else 1
    rates: list[list[float]] = []
    peer_ratios: list[float] = []
    for _ in range(rounds):
        rates.append([t.run(args.steps) for t in timers])
        if peer is not None:
            peer_ratios.append(rates[-1][0] / peer.run(args.steps))
    rows = [t.row() for t in timers]
    for i, row in enumerate(rows[1:], start=1):
        ratios = [r[i] / r[0] for r in rates]
        row["round_ratios"] = ratios
        row["ratio_to_first"] = statistics.median(ratios)
    peer_row = None
    if peer is not None:
        peer_row = peer.row()
        peer_row["round_ratios"] = peer_ratios
        peer_row["idsrl_sac_ratio"] = statistics.median(peer_ratios)
    return rows, peer_row


class SeedsTimer:
    """A :class:`~idsrl.training.trainer.Trainer` of ``seeds`` seeds, filled and warmed up
    like :class:`AlgoTimer`; :meth:`run` returns the env steps of all seeds per second."""

    def __init__(self, args: BenchArgs, algo: Algo, seeds: int, **changes: Any) -> None:
        from idsrl.training.trainer import Trainer

        chosen = tuple(range(args.seed, args.seed + seeds))
        self.trainer = trainer = Trainer(bench_config(args, algo, seeds=chosen, **changes))
        while trainer.step < trainer.config.learning_starts:
            trainer.env_step()
        for _ in range(args.warmup):
            trainer.env_step()
            trainer.update()
        self.seeds = seeds
        self.elapsed = 0.0
        self.steps = 0

    def run(self, steps: int) -> float:
        device = self.trainer.device
        synchronize(device)
        tick = time.perf_counter()
        for _ in range(steps):
            self.trainer.env_step()
            self.trainer.update()
        synchronize(device)
        block = time.perf_counter() - tick
        self.elapsed += block
        self.steps += steps
        return self.seeds * steps / block


def bench_seeds(args: BenchArgs, algo: Algo, matmul_dtype: str) -> dict[str, Any]:
    """``args.seeds`` seeds in one process against as many lone runs, alternating blocks of
    ``args.steps`` steps (each lone run one block, one after another) for ``args.rounds``
    rounds; the ratio of their total env-steps/s, median and range over the rounds."""
    batched = SeedsTimer(args, algo, args.seeds, matmul_dtype=matmul_dtype)
    lone = [AlgoTimer(args, algo, matmul_dtype=matmul_dtype, seed=args.seed + i)
            for i in range(args.seeds)]  # fmt: skip
    ratios, batched_rates, lone_rates = [], [], []
    for _ in range(args.rounds):
        rate = batched.run(args.steps)
        lone_time = sum(args.steps / t.run(args.steps) for t in lone)
        lone_rate = args.seeds * args.steps / lone_time
        ratios.append(rate / lone_rate)
        batched_rates.append(rate)
        lone_rates.append(lone_rate)
    batched.trainer.close()
    lone_step = sum(t.elapsed for t in lone) / sum(t.steps for t in lone)
    batched_step = batched.elapsed / batched.steps
    shared, per_seed = seed_cost_fit(lone_step, batched_step, args.seeds)
    return {
        "algo": algo, "matmul_dtype": batched.trainer.config.matmul_dtype, "seeds": args.seeds,
        "batched_steps_per_s": statistics.median(batched_rates),
        "lone_steps_per_s": statistics.median(lone_rates),
        "ratio": statistics.median(ratios), "round_ratios": ratios,
        "lone_step_s": lone_step, "batched_step_s": batched_step, "shared_s": shared,
        "per_seed_s": per_seed,
        "ratio_ceiling": math.inf if per_seed <= 0 else lone_step / per_seed,
    }  # fmt: skip
