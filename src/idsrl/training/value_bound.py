"""The largest value the stored rewards allow: a line that a runaway critic crosses.

``value_bound`` in metrics.csv is ``max r / (1 - gamma)`` over the rewards of the replay
buffer (the rewards the critics learn from: sparsified and with ``--action-cost`` where the
task has them): the discounted return of a policy that collected the largest reward seen at
every step forever. No value that the stored rewards support lies above it but for the
entropy bonus of the soft value (``-alpha log pi`` a step, discounted), which can lift
``q_mean`` above it while the temperature is high: on MountainCarContinuous-v0 before any
episode reaches the flag every reward is below 0 and ``q_mean`` is above 0. Once alpha has
fallen, a ``q_mean`` far above the bound is overestimation, whatever the returns say.

On issue 25's dense Hopper-v5, members apart's critics (one per member, each its own
target) ended far above it and today's ids's under it (docs/results/exploration/). A diagnostic,
not a formula of the SPEC.
"""

from __future__ import annotations

import math

from torch import Tensor


def value_bound(rewards: Tensor, gamma: float) -> float:
    """``max(rewards) / (1 - gamma)`` for the stored ``rewards`` ``[T]``; NaN for none.

    ``gamma`` must be in ``[0, 1)`` (the bound is infinite at 1).
    """
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"value_bound: gamma must be in [0, 1), got {gamma}")
    if rewards.ndim != 1:
        raise ValueError(f"value_bound: rewards must be 1-D [T], got {tuple(rewards.shape)}")
    if rewards.numel() == 0:
        return math.nan
    return float(rewards.max()) / (1.0 - gamma)
