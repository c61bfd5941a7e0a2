"""value_bound (idsrl.training.value_bound) by hand."""

from __future__ import annotations

import math

import pytest
import torch

from idsrl.training.value_bound import value_bound


def test_value_bound_by_hand() -> None:
    rewards = torch.tensor([0.5, -2.0, 3.0, 1.0])
    assert value_bound(rewards, 0.99) == pytest.approx(3.0 / 0.01)  # 300
    assert value_bound(rewards, 0.0) == 3.0  # no future: the best single reward
    # All rewards negative (Pendulum, pure costs): the bound is negative too.
    assert value_bound(torch.tensor([-4.0, -0.5]), 0.9) == pytest.approx(-5.0)
    assert math.isnan(value_bound(torch.zeros(0), 0.99))


def test_value_bound_errors() -> None:
    with pytest.raises(ValueError, match=r"gamma must be in \[0, 1\), got 1.0"):
        value_bound(torch.ones(3), 1.0)
    with pytest.raises(ValueError, match=r"rewards must be 1-D \[T\], got \(3, 1\)"):
        value_bound(torch.ones(3, 1), 0.99)
