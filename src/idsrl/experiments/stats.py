"""Statistics of results across runs (seeds): the bootstrap interval of a difference of means."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def bootstrap_mean_difference(
    a: Sequence[float],
    b: Sequence[float],
    resamples: int = 10_000,
    level: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """``mean(b) - mean(a)`` and its percentile bootstrap interval at ``level``.

    Each resample draws ``len(a)`` values of ``a`` and ``len(b)`` values of ``b`` with
    replacement (the runs of each group are the units); the interval is the
    ``(1 - level) / 2`` and ``(1 + level) / 2`` quantiles of the resampled differences.
    With a handful of seeds per group the interval is wide and itself uncertain: it says
    whether the data rule a difference out, not that there is none.
    """
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.size == 0 or y.size == 0:
        raise ValueError("both groups need at least one value")
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level}")
    rng = np.random.default_rng(seed)
    xs = x[rng.integers(0, x.size, (resamples, x.size))].mean(1)
    ys = y[rng.integers(0, y.size, (resamples, y.size))].mean(1)
    low, high = np.quantile(ys - xs, [(1 - level) / 2, (1 + level) / 2])
    return float(y.mean() - x.mean()), float(low), float(high)
