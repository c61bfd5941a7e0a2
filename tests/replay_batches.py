"""A seed-axis replay batch of random transitions, for tests of the learner's updates."""

from __future__ import annotations

import numpy as np
import torch

from idsrl.core.buffer import Batch, ReplayBuffer, SeedReplay


def two_seed_batch(obs_dim: int, act_dim: int, terminal_every: int = 0) -> Batch:
    """8 transitions of each of seeds 0 and 1 (a buffer of 20 random ones each, 3 members'
    masks); with ``terminal_every`` k > 0, every k-th transition is terminal."""
    cpu = torch.device("cpu")
    buffers = []
    for seed in (0, 1):
        buffer = ReplayBuffer(100, obs_dim, act_dim, 3, 1.0, cpu, seed=seed)
        rng = np.random.default_rng(seed)
        for i in range(20):
            terminal = terminal_every > 0 and i % terminal_every == 0
            buffer.add(rng.normal(size=obs_dim), rng.uniform(-1, 1, act_dim),
                       float(rng.normal()), rng.normal(size=obs_dim), terminal,
                       False)  # fmt: skip
        buffers.append(buffer)
    return SeedReplay(buffers).sample(8)
