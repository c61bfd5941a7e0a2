"""State-visitation coverage: how much of a small observation box the training has visited.

``visit_coverage`` in metrics.csv is the share of the cells of a regular grid over the
observation space's bounds that hold at least one observation of the replay buffer (the
warm-up's and the behaviour policy's, every transition stored so far while the buffer has not
wrapped). It answers "does this arm go where the others do not?" beside
``action_sign_repeat`` (how persistent its actions are): on MountainCarContinuous-v0 the
grid is position x velocity, and an arm that rocks the car higher covers more of it before
it ever sees the flag.

A grid only means something in a few dimensions with finite bounds, so the column is NaN for
an observation space with more than :data:`MAX_DIMS` dimensions or an infinite bound
(MuJoCo locomotion, dm_control). It is a diagnostic, not a formula of the SPEC.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

BINS = 20
"""Cells per observation dimension (MountainCar: 20 x 20 = 400 cells)."""

MAX_DIMS = 4
"""Observation spaces of more dimensions get no grid (20^4 = 160,000 cells at most)."""


def visit_coverage(obs: Tensor, low: Tensor, high: Tensor, bins: int) -> float:
    """The share of the ``bins ** D`` cells of the box ``[low, high]`` (``D`` = ``obs.shape[1]``)
    that hold at least one row of ``obs`` ``[T, D]``; 0.0 for no rows.

    Dimension ``j`` is cut into ``bins`` equal intervals of ``[low_j, high_j]``, the last one
    closed; a value outside the box counts in the nearest edge cell.
    """
    if obs.ndim != 2 or low.shape != (obs.shape[1],) or high.shape != low.shape:
        raise ValueError(f"visit_coverage: obs [T, D] with low, high [D]; got {tuple(obs.shape)}, "
                         f"{tuple(low.shape)}, {tuple(high.shape)}")  # fmt: skip
    if bins < 1:
        raise ValueError(f"visit_coverage: bins must be >= 1, got {bins}")
    dims = obs.shape[1]
    if obs.shape[0] == 0:
        return 0.0
    scaled = (obs.double() - low.double()) / (high.double() - low.double()) * bins
    cells = scaled.floor().clamp(0, bins - 1).long()
    place = bins ** torch.arange(dims, device=obs.device, dtype=torch.long)
    index = (cells * place).sum(dim=1)
    return int(torch.unique(index).numel()) / bins**dims


@dataclass(frozen=True)
class VisitGrid:
    """The grid of an observation space: its bounds, on the buffer's device."""

    low: Tensor
    high: Tensor
    bins: int = BINS

    @classmethod
    def for_space(
        cls, space: gym.Space[Any], device: torch.device, bins: int = BINS
    ) -> VisitGrid | None:
        """The grid of a Box of at most :data:`MAX_DIMS` dimensions with finite bounds
        (``low < high`` in every dimension); None for any other space."""
        if not isinstance(space, gym.spaces.Box) or math.prod(space.shape) > MAX_DIMS:
            return None
        low = np.asarray(space.low, dtype=np.float64).reshape(-1)
        high = np.asarray(space.high, dtype=np.float64).reshape(-1)
        if not (np.isfinite(low).all() and np.isfinite(high).all() and (high > low).all()):
            return None
        low_t, high_t = (_on(a, device) for a in (low, high))
        return cls(low_t, high_t, bins)

    def coverage(self, obs: Tensor) -> float:
        """:func:`visit_coverage` of ``obs`` ``[T, D]`` on this grid."""
        return visit_coverage(obs, self.low, self.high, self.bins)


def _on(values: np.ndarray, device: torch.device) -> Tensor:
    return torch.as_tensor(values, dtype=torch.float64, device=device)


def buffer_coverage(grid: VisitGrid | None, obs: Tensor) -> float:
    """``visit_coverage`` of a run's stored observations ``[T, D]``; NaN without a grid."""
    return math.nan if grid is None else grid.coverage(obs)
