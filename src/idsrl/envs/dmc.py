"""DeepMind Control Suite envs (``dm_control/<domain>-<task>-v0``) with Gymnasium's seeding.

Farama's ``shimmy`` registers the ``dm_control/`` ids and adapts dm_control's ``dm_env`` API
to Gymnasium's (a Dict observation of named arrays, which ``make_env`` flattens; Box actions;
truncation at the task's time limit, 1000 steps for the suite). One part of it departs from
Gymnasium's API: its ``np_random`` is dm_control's legacy ``numpy.random.RandomState``, not a
``numpy.random.Generator``, so code that saves and restores
``env.unwrapped.np_random.bit_generator.state`` (idsrl does, to resume a run exactly
mid-episode) fails on it. :class:`GymnasiumSeededDmControl` restores the contract.

This module imports shimmy: ``make_env`` imports it only for ``dm_control/`` ids.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from shimmy.dm_control_compatibility import DmControlCompatibilityV0


class GymnasiumSeededDmControl(DmControlCompatibilityV0):
    """shimmy's dm_control adapter whose ``np_random`` is a Gymnasium ``Generator``.

    ``reset(seed=s)`` seeds the Generator as any Gymnasium env does, and every reset then
    draws a fresh dm_control ``RandomState`` from it, from which dm_control draws the
    episode's initial state. An episode's start is thus a function of the Generator's state:
    restoring ``np_random.bit_generator.state`` and resetting without a seed replays it.
    Everything else (stepping, rendering, ``close``) is shimmy's.
    """

    _np_random: np.random.Generator | None  # gymnasium.Env's, None until first seeded

    @property
    def np_random(self) -> np.random.Generator:
        """The Gymnasium Generator (created unseeded on first use, as in ``gymnasium.Env``)."""
        if self._np_random is None:
            self._np_random, self._np_random_seed = seeding.np_random()
        return self._np_random

    @np_random.setter
    def np_random(self, value: np.random.Generator) -> None:
        self._np_random = value
        self._np_random_seed = -1

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        gym.Env.reset(self, seed=seed)  # seeds the Generator when a seed is given
        task_random = np.random.RandomState(int(self.np_random.integers(2**32)))
        DmControlCompatibilityV0.np_random.fset(self, task_random)  # where dm_control reads it
        obs, info = super().reset(seed=None, options=options)  # shimmy's, without reseeding
        return obs, info


def use_gymnasium_seeding(env: gym.Env[Any, Any]) -> None:
    """Give ``env``'s shimmy dm_control env (its ``unwrapped``) Gymnasium's seeding, in
    place, keeping the wrappers and spec that ``gymnasium.make`` gave it; other envs are
    left alone."""
    base = env.unwrapped
    if type(base) is DmControlCompatibilityV0:
        # The subclass adds no state (the Generator lives in gymnasium.Env's _np_random),
        # so the object can change class without being rebuilt.
        base.__class__ = GymnasiumSeededDmControl
