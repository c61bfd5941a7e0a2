"""The random streams of a run: one per role, each spawned from ``SeedSequence(seed)``.

A run of seed ``s`` draws from :data:`ROLES` independent streams. Stream ``r`` is seeded
from ``numpy.random.SeedSequence(s, spawn_key=(r,))``, the ``r``-th child of
``SeedSequence(s).spawn(len(ROLES))``: SeedSequence hashes the seed and the spawn key
together, so no two (seed, role) pairs share a stream, and seed ``s + 1``'s weights are not
seed ``s``'s noise (what the earlier ``seed, seed + 1, seed + 2, seed + 3`` scheme did; runs
made with idsrl before this scheme differ from runs of the same seed made after it, and
their config.json records the code that made them).

Roles and who draws from them:

- ``weights``: the initial actor and critic weights (a CPU ``torch.Generator``).
- ``noise``: acting noise, target subsets, target-action noise, dynamic-UTD coins
  (a ``torch.Generator`` on the learner's device).
- ``replay``: the replay buffer's minibatch indices (on the buffer's device).
- ``masks``: the bootstrap masks drawn for every stored transition (on the buffer's device).
- ``warmup``: the uniform warm-up actions (a NumPy ``Generator``).
- ``env``: the training env's first reset (the env's own NumPy generator, seeded by
  ``env.reset(seed=...)``; later resets continue it).
- ``global``: Python's ``random``, NumPy's and torch's global generators (nothing of idsrl
  draws from them; third-party code might).
- ``action_noise``: the pink noise sequences of the behaviour actions under
  ``action_noise='pink'`` (a NumPy ``Generator``; :mod:`idsrl.core.noise`). Appended last, so
  every earlier role keeps its stream.
- ``critic_prior``: the fixed random prior networks of the critics under
  ``critic_prior_scale > 0`` (a CPU ``torch.Generator``; :class:`idsrl.core.nets.EnsembleCritic`),
  drawn once when the learner is built. Appended after ``action_noise``; with the prior off
  nothing draws from it.

The greedy evaluations keep their own fixed start states (``idsrl.training.evaluation.
eval_start_seed``), so every evaluation of a run starts from the same states.

A torch CPU generator uses only the low 32 bits of its seed (mt19937), so a torch stream is
one of 2**32; :func:`torch_seed` gives 64 bits for CUDA's Philox, of which the CPU keeps 32.
"""

from __future__ import annotations

import random

import numpy as np
import torch

#: The roles that draw random numbers, in spawn-key order (never reorder: the order is part
#: of what a seed means).
ROLES = ("weights", "noise", "replay", "masks", "warmup", "env", "global", "action_noise",
         "critic_prior")  # fmt: skip


def seed_sequence(seed: int, role: str) -> np.random.SeedSequence:
    """The SeedSequence of ``role``'s stream in a run of ``seed``: the child of
    ``SeedSequence(seed)`` with spawn key ``(ROLES.index(role),)``."""
    if role not in ROLES:
        raise ValueError(f"unknown random stream role {role!r}; one of {', '.join(ROLES)}")
    return np.random.SeedSequence(seed, spawn_key=(ROLES.index(role),))


def torch_seed(seed: int, role: str) -> int:
    """A 64-bit integer seed for ``role``'s torch generator (``Generator.manual_seed``)."""
    return int(seed_sequence(seed, role).generate_state(1, np.uint64)[0])


def int_seed(seed: int, role: str) -> int:
    """A non-negative 63-bit integer seed for ``role`` where an API takes an int (an env's
    ``reset(seed=...)``, Python's ``random``)."""
    return torch_seed(seed, role) >> 1


def torch_generator(seed: int, role: str, device: torch.device | str = "cpu") -> torch.Generator:
    """A fresh ``torch.Generator`` on ``device`` holding ``role``'s stream."""
    generator = torch.Generator(device=device)
    generator.manual_seed(torch_seed(seed, role))
    return generator


def numpy_generator(seed: int, role: str) -> np.random.Generator:
    """A NumPy ``Generator`` (PCG64) on ``role``'s SeedSequence."""
    return np.random.default_rng(seed_sequence(seed, role))


def seed_globals(seed: int) -> None:
    """Seed Python's, NumPy's and torch's global generators from the ``global`` stream."""
    random.seed(int_seed(seed, "global"))
    np.random.seed(int(seed_sequence(seed, "global").generate_state(1, np.uint32)[0]))
    torch.manual_seed(torch_seed(seed, "global"))
