"""One environment step's worth of learning (SPEC §4): G critic updates, fixed or dynamic,
then one actor and temperature update, for every seed.

Under the dynamic update-to-data ratio each seed's critic loop runs until its own coin says
stop (or the cap): after every critic update a seed still going draws ``u ~ U(0, 1)`` from
its own generator and stops when ``u`` falls below the stop probability of its target
variance; a seed that stopped sits out the others' remaining updates exactly.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol

import torch

from idsrl.algo.updates import actor_update, critic_update
from idsrl.core import formulas as fm
from idsrl.core.buffer import Batch

if TYPE_CHECKING:
    from idsrl.algo.learner import EnsembleLearner


class SeedSampler(Protocol):
    """Replay of S seeds: one minibatch per seed, stacked along a leading seed axis."""

    def sample(self, batch_size: int, active: Sequence[bool] | None = None) -> Batch:
        """A new minibatch for every seed where ``active`` (None: all), the previous one for
        the others (drawing nothing from their generators)."""
        ...


def learn_step(learner: EnsembleLearner, sampler: SeedSampler) -> int:
    """Critic updates (fixed G, or dynamic) then one actor update of every seed; returns the
    critic updates, summed over the seeds."""
    c = learner.config
    assert c.critic_updates is not None
    if c.utd == "fixed":
        for _ in range(c.critic_updates):
            batch = sampler.sample(c.batch_size)
            critic_update(learner, batch)
        done = c.critic_updates * learner.s
    else:
        batch, done = _dynamic_critic_updates(learner, sampler)
    actor_update(learner, batch)
    learner.stats.env_steps += 1
    return done


def _dynamic_critic_updates(learner: EnsembleLearner, sampler: SeedSampler) -> tuple[Batch, int]:
    """SPEC §4's loop for every seed at once; returns the last minibatch and the critic
    updates made."""
    c = learner.config
    active = [True] * learner.s
    counts = [0] * learner.s
    while True:
        batch = sampler.sample(c.batch_size, active)
        v = critic_update(learner, batch, active)
        counts = [k + int(on) for k, on in zip(counts, active, strict=True)]
        # A seed at the cap stops without a coin, as one run does.
        active = [on and k < c.max_critic_updates for on, k in zip(active, counts, strict=True)]
        if not any(active):
            break
        coins = torch.stack([
            torch.rand((), generator=g, device=learner.device) if on
            else torch.zeros((), device=learner.device)
            for g, on in zip(learner.generators, active, strict=True)
        ])  # fmt: skip
        go = coins >= fm.stop_probability(v, c.utd_variance_scale)
        # The one host sync per critic update: §4's loop length depends on it.
        active = [on and bool(x) for on, x in zip(active, go.tolist(), strict=True)]
        if not any(active):
            break
    return batch, sum(counts)
