"""The action cost (``Config.action_cost``): train on ``r - c * ||a||_2`` each step.

A cost on the action's size turns a sparse task into a hard-exploration one: doing nothing
is a local optimum that undirected exploration rarely leaves (the setting of MaxInfoRL,
Sukhija et al. 2025). ``make_env`` applies :class:`ActionCost` outermost, after the sparse
transform, so the agent trains on ``sparsify(r) - c * ||a||_2`` while ``info["dense_reward"]``
keeps the env's own reward, before sparsification and before the cost: the logged dense
return (``eval_dense_return_mean``, ``train_dense_return_mean``) is the cost-free one.
"""

from __future__ import annotations

import math
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from idsrl.envs.sparse import DENSE_REWARD_KEY
from idsrl.errors import ConfigError

ACTION_COST_KEY = "action_cost"
"""The ``info`` key under which :class:`ActionCost` reports the step's cost ``c * ||a||_2``."""


def check_action_cost(cost: float) -> float:
    """Return ``cost`` as a float, or raise ``ConfigError`` unless it is finite and >= 0."""
    if isinstance(cost, bool):
        raise ConfigError(f"action cost must be a number, got {cost!r}")
    try:
        c = float(cost)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"action cost must be a number, got {cost!r}") from exc
    if not (math.isfinite(c) and c >= 0.0):
        raise ConfigError(f"action cost must be finite and >= 0, got {cost!r}")
    return c


def action_cost(action: Any, cost: float) -> float:
    """``cost * ||action||_2``: the L2 norm of the whole (flattened) action, in the env's
    own action units (what ``env.step`` receives, not the agent's [-1, 1] scale)."""
    return float(cost) * float(np.linalg.norm(np.asarray(action, dtype=np.float64).ravel()))


class ActionCost(gym.Wrapper[Any, Any, Any, Any]):
    """Subtract ``cost * ||a||_2`` from each step's reward.

    ``info["dense_reward"]`` is left as the wrapped env set it (``make_env``'s envs always
    set it: the env's own reward); where it is missing it is set to the reward before the
    cost. ``info["action_cost"]`` holds the step's cost.
    """

    def __init__(self, env: gym.Env[Any, Any], cost: float) -> None:
        super().__init__(env)
        self._cost = check_action_cost(cost)

    @property
    def cost(self) -> float:
        """``c``: the reward loses ``c`` per unit of the action's L2 norm."""
        return self._cost

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info.setdefault(DENSE_REWARD_KEY, float(reward))
        penalty = action_cost(action, self._cost)
        info[ACTION_COST_KEY] = penalty
        return obs, float(reward) - penalty, terminated, truncated, info
