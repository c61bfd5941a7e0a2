"""visit_coverage (idsrl.training.coverage) against cells counted by hand."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from idsrl.training.coverage import BINS, VisitGrid, buffer_coverage, visit_coverage

CPU = torch.device("cpu")


def test_cells_counted_by_hand() -> None:
    # The box [0, 1] x [0, 2] cut 2 x 2: cells (0,0) (1,0) (0,1) (1,1).
    low, high = torch.tensor([0.0, 0.0]), torch.tensor([1.0, 2.0])
    obs = torch.tensor([[0.1, 0.1],  # cell (0, 0)
                        [0.4, 0.9],  # (0, 0) again
                        [0.6, 0.2],  # (1, 0)
                        [1.0, 2.0]])  # the closed top corner: (1, 1)  # fmt: skip
    assert visit_coverage(obs, low, high, bins=2) == 3 / 4
    # 4 x 4 cells: (0,0), (1,1), (2,0), (3,3) are four distinct cells of 16.
    assert visit_coverage(obs, low, high, bins=4) == 4 / 16
    assert visit_coverage(obs[:0], low, high, bins=2) == 0.0


def test_values_outside_the_box_count_in_the_edge_cells() -> None:
    low, high = torch.tensor([-1.0]), torch.tensor([1.0])
    obs = torch.tensor([[-5.0], [-0.9], [7.0]])  # cells 0, 0, 4 of 5
    assert visit_coverage(obs, low, high, bins=5) == 2 / 5


def test_every_cell_visited_is_full_coverage() -> None:
    grid = VisitGrid(torch.tensor([0.0, 0.0]), torch.tensor([3.0, 3.0]), bins=3)
    centres = torch.tensor([[i + 0.5, j + 0.5] for i in range(3) for j in range(3)])
    assert grid.coverage(centres) == 1.0
    assert grid.coverage(centres[:3]) == 3 / 9


def test_bad_shapes_and_bins_are_one_line_errors() -> None:
    low, high = torch.zeros(2), torch.ones(2)
    with pytest.raises(ValueError, match="obs \\[T, D\\]"):
        visit_coverage(torch.zeros(4, 3), low, high, bins=2)
    with pytest.raises(ValueError, match="bins must be >= 1"):
        visit_coverage(torch.zeros(4, 2), low, high, bins=0)


def test_grids_of_spaces() -> None:
    car = gym.make("MountainCarContinuous-v0").observation_space
    grid = VisitGrid.for_space(car, CPU)
    assert grid is not None and grid.bins == BINS
    assert torch.allclose(grid.low, torch.tensor([-1.2, -0.07], dtype=torch.float64))
    unbounded = gym.spaces.Box(-np.inf, np.inf, (2,))
    wide = gym.spaces.Box(-1.0, 1.0, (5,))
    flat = gym.spaces.Box(np.zeros(2, np.float32), np.array([1.0, 0.0], np.float32))
    assert VisitGrid.for_space(unbounded, CPU) is None
    assert VisitGrid.for_space(wide, CPU) is None
    assert VisitGrid.for_space(flat, CPU) is None
    assert VisitGrid.for_space(gym.spaces.Discrete(3), CPU) is None
    assert math.isnan(buffer_coverage(None, torch.zeros(3, 2)))
