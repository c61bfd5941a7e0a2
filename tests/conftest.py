"""Test-wide settings."""

from __future__ import annotations

import torch

# The suite's networks are tiny: one intra-op thread is faster than two, and on a machine
# shared with other jobs two threads wait on each other (docs/performance.md).
torch.set_num_threads(1)
