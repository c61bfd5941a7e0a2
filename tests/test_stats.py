"""The bootstrap interval of a difference of means."""

from __future__ import annotations

import pytest

from idsrl.experiments.stats import bootstrap_mean_difference


def test_a_clear_shift_is_outside_zero_and_the_point_is_the_difference() -> None:
    diff, low, high = bootstrap_mean_difference([1.0, 1.1, 0.9], [3.0, 3.1, 2.9])
    assert diff == pytest.approx(2.0)
    assert 0 < low <= diff <= high
    # Resampled means of 3 values each lie between the extremes: 2.9 - 1.1 .. 3.1 - 0.9.
    assert low >= 1.8 - 1e-9 and high <= 2.2 + 1e-9


def test_overlapping_groups_include_zero() -> None:
    _, low, high = bootstrap_mean_difference([1.0, 5.0, 3.0], [2.0, 4.0, 3.5])
    assert low < 0 < high


def test_one_value_per_group_gives_a_point_and_bad_input_is_refused() -> None:
    assert bootstrap_mean_difference([2.0], [5.0]) == pytest.approx((3.0, 3.0, 3.0))
    with pytest.raises(ValueError, match="at least one"):
        bootstrap_mean_difference([], [1.0])
    with pytest.raises(ValueError, match="level"):
        bootstrap_mean_difference([1.0], [1.0], level=1.5)
