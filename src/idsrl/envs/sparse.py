"""The sparse-reward transform (SPEC §6) and the reward wrappers that ``make_env`` applies."""

from __future__ import annotations

import math
from typing import Any, SupportsFloat

import gymnasium as gym

from idsrl.errors import ConfigError

DENSE_REWARD_KEY = "dense_reward"
"""The ``info`` key under which every env built by ``make_env`` reports the original reward."""


def sparsify_reward(reward: float, threshold: float) -> float:
    """The sparse reward of SPEC §6: ``r' = r if r >= threshold else 0.0``.

    A reward at or above the threshold ``tau`` is kept unchanged (ties are kept); a reward
    strictly below it becomes zero. The threshold is calibrated per environment (see
    :func:`idsrl.envs.calibrate`) so that a fraction ``sparsity`` of the uniform random
    policy's steps get zero reward. A NaN reward compares false and so becomes 0.0; idsrl's
    learner checks observations and losses for non-finite values separately.

    Args:
        reward: The environment's original (dense) per-step reward.
        threshold: ``tau``; any finite float (it may be negative).

    Returns:
        The sparse reward as a Python float.
    """
    r = float(reward)
    return r if r >= threshold else 0.0


def check_threshold(threshold: float) -> float:
    """Return ``threshold`` as a float, or raise ``ConfigError`` when it is not finite."""
    try:
        tau = float(threshold)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"sparse threshold must be a number, got {threshold!r}") from exc
    if not math.isfinite(tau):
        raise ConfigError(f"sparse threshold must be finite, got {tau!r}")
    return tau


class SparseReward(gym.Wrapper[Any, Any, Any, Any]):
    """Replace each reward ``r`` by :func:`sparsify_reward` ``(r, threshold)``.

    The original reward is reported in ``info["dense_reward"]`` (as a float) so that the
    dense return can be logged beside the sparse return the agent optimises.
    """

    def __init__(self, env: gym.Env[Any, Any], threshold: float) -> None:
        super().__init__(env)
        self._threshold = check_threshold(threshold)

    @property
    def threshold(self) -> float:
        """``tau``: rewards strictly below it become zero."""
        return self._threshold

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        dense = float(reward)
        info = dict(info)
        info[DENSE_REWARD_KEY] = dense
        return obs, sparsify_reward(dense, self._threshold), terminated, truncated, info


class DenseRewardInfo(gym.Wrapper[Any, Any, Any, Any]):
    """Leave the reward unchanged but copy it into ``info["dense_reward"]``.

    ``make_env`` applies it to dense (not sparsified) envs so that the key always exists.
    """

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info[DENSE_REWARD_KEY] = float(reward)
        return obs, reward, terminated, truncated, info
