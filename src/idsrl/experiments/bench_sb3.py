"""The Stable-Baselines3 peer of ``idsrl bench``: SB3's SAC on the same task and settings.

Optional (SB3 is not a dependency): :func:`sb3_available` says whether it is installed.
:func:`paired_sac_sb3` alternates blocks of idsrl SAC and SB3 SAC in one process so that
both see the same machine load.
"""

from __future__ import annotations

import time
from typing import Any

from idsrl.envs import build_env
from idsrl.experiments.bench import BenchArgs, bench_config, bench_rounds
from idsrl.training.resources import resolve_device, synchronize


class SB3Timer:
    """Stable-Baselines3 SAC on the same task and settings, timed in blocks like
    :class:`~idsrl.experiments.bench.AlgoTimer`.

    Same widths, batch, buffer, learning rate, gamma, tau, one gradient step per env step;
    the fill runs SB3's own uniform-random warm-up, then ``warmup`` untimed training steps.
    """

    def __init__(self, args: BenchArgs) -> None:
        from stable_baselines3 import SAC

        config = bench_config(args, "sac")
        self.device = resolve_device(args.device)
        self.model = SAC(
            "MlpPolicy", build_env(config), learning_rate=config.actor_lr,
            buffer_size=config.buffer_size, learning_starts=args.fill,
            batch_size=args.batch_size, tau=config.tau, gamma=config.gamma, train_freq=1,
            gradient_steps=1, policy_kwargs={"net_arch": list(args.hidden_sizes)},
            seed=args.seed, device=self.device, verbose=0,
        )  # fmt: skip
        self.model.learn(total_timesteps=args.fill + args.warmup)
        self.steps = 0
        self.elapsed = 0.0
        self.block_rates: list[float] = []

    def run(self, steps: int) -> float:
        synchronize(self.device)
        start = time.perf_counter()
        self.model.learn(total_timesteps=steps, reset_num_timesteps=False)
        synchronize(self.device)
        block = time.perf_counter() - start
        self.elapsed += block
        self.steps += steps
        self.block_rates.append(steps / block)
        return steps / block

    def row(self) -> dict[str, Any]:
        return {
            "algo": "sb3-sac",
            "steps_per_s": self.steps / self.elapsed,
            "steps": self.steps,
            "block_steps_per_s": self.block_rates,
        }


def sb3_available() -> bool:
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        return False
    return True


def bench_sb3(args: BenchArgs) -> dict[str, Any] | None:
    """Stable-Baselines3 SAC timed over ``args.steps`` steps, or None when not installed."""
    if not sb3_available():
        return None
    timer = SB3Timer(args)
    timer.run(args.steps)
    return timer.row()


def paired_sac_sb3(args: BenchArgs) -> tuple[dict[str, Any], dict[str, Any]]:
    """idsrl SAC and SB3 SAC in ``args.rounds`` alternating blocks of ``args.steps`` steps
    (:func:`idsrl.experiments.bench.bench_rounds`); returns idsrl's first-precision row and
    SB3's."""
    rows, peer = bench_rounds(args, "sac", SB3Timer(args))
    assert peer is not None
    return rows[0], peer
