"""A test-only Gymnasium env: Pendulum-v1 with a fault injected at a given step.

Registered as ``IdsrlTest/Fault-v0`` when imported; ``idsrl_faults:IdsrlTest/Fault-v0`` makes
idsrl import it (also in a subprocess whose PYTHONPATH holds ``tests/``). ``fault``:

- ``"nan_obs"`` / ``"nan_reward"``: the observation / reward of step ``at`` is NaN;
- ``"huge_reward"``: rewards from step ``at`` on are finite but huge (1e30), so the critic
  loss overflows to inf (and the parameters to NaN);
- ``"signal"``: at step ``at`` the process sends itself ``signum``, once per ``ARMED`` entry
  (so that a resumed run, replaying the episode, is not interrupted again);
- ``"none"``: plain Pendulum-v1.

``at`` counts the env's steps since it was built (all episodes). Only the training env is
faulty: an instance reset with one of idsrl's evaluation start seeds (``10_000 + 1_000 *
seed + i``, for the run seeds < 1_000 the tests use) never is; with ``only_seed`` only the env
of that run seed (one seed of ``--seeds``: its first reset is that seed's ``env`` stream,
``idsrl.core.seeding.int_seed(seed, "env")``) is.
"""

from __future__ import annotations

import os
import signal
from typing import Any

import gymnasium as gym
import numpy as np

from idsrl.core.seeding import int_seed

ENV_ID = "IdsrlTest/Fault-v0"
QUALIFIED_ID = f"idsrl_faults:{ENV_ID}"
ARMED: list[int] = []  # signal numbers still to send (the "signal" fault pops one)


class FaultWrapper(gym.Wrapper[Any, Any, Any, Any]):
    def __init__(
        self, env: gym.Env[Any, Any], fault: str, at: int, signum: int, only_seed: int | None
    ) -> None:
        super().__init__(env)
        self.fault, self.at, self.signum, self.only_seed = fault, at, signum, only_seed
        self.count = 0
        self.evaluation = False
        self.spared: bool | None = None  # decided by the first reset

    def reset(self, *, seed: int | None = None, options: Any = None) -> Any:
        if seed is not None and 10_000 <= seed < 10_000 + 1_000 * 1_000:
            self.evaluation = True
        if self.spared is None:
            own = None if self.only_seed is None else int_seed(self.only_seed, "env")
            self.spared = own is not None and seed != own
        return self.env.reset(seed=seed, options=options)

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.evaluation or self.spared:
            return obs, reward, terminated, truncated, info
        self.count += 1
        hit = self.count == self.at
        if self.fault == "nan_obs" and hit:
            obs = np.full_like(obs, np.nan)
        elif self.fault == "nan_reward" and hit:
            reward = float("nan")
        elif self.fault == "huge_reward" and self.count >= self.at:
            reward = 1e30
        elif self.fault == "signal" and hit and ARMED:
            os.kill(os.getpid(), ARMED.pop())
        return obs, reward, terminated, truncated, info


def make(
    fault: str = "none",
    at: int = 0,
    signum: int = int(signal.SIGINT),
    only_seed: int | None = None,
) -> gym.Env[Any, Any]:
    return FaultWrapper(gym.make("Pendulum-v1"), fault, at, signum, only_seed)


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point=make, disable_env_checker=True)
