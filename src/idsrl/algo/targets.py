"""The critics' Bellman targets (SPEC §3): the randomized ensemble target, each member's own
target, SUNRISE's weighted backup, and the optimistic backup (issue 25).

:func:`bellman_targets` reads the learner's networks and draws from its generators; it
changes nothing else. A seed-axis batch (``reward`` ``[S, B]``) gives ``y`` ``[S, N, B]``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from idsrl.core import formulas as fm
from idsrl.core.buffer import Batch

if TYPE_CHECKING:
    from idsrl.algo.learner import EnsembleLearner


@torch.no_grad()
def bellman_targets(
    learner: EnsembleLearner, batch: Batch, rows: Sequence[int] | None = None
) -> tuple[Tensor, Tensor | None]:
    """SPEC §3 targets ``y`` ``[S, N, B]`` of a seed-axis batch, and SUNRISE's backup weight
    ``[S, B]`` (or None). ``rows``: the positions of the seeds the batch holds when not all
    of them (only their networks run, only their generators draw)."""
    c = learner.config
    n, e = learner.n, learner.num_critics
    seeds, batch_size = batch.reward.shape
    next_a, pre_tanh, log_pi, mean, log_std = learner.sample_actions(batch.next_obs, rows)
    alpha = learner.log_alpha.detach().exp()
    first_critic = learner.seed_first_critic  # [S, 1]: each seed's first critic
    if rows is not None:
        alpha = alpha[learner.blocks(rows, n)]
        first_critic = learner.blocks(rows, e).view(-1, e)[:, :1]
    own_entropy = (alpha.unsqueeze(-1) * log_pi).view(seeds, 1, n, batch_size)
    if c.target_pool == "ensemble":
        subset = learner.target_subset(e, rows)  # [S, M] critic ids, shared by a seed's members
        next_q = _pool_q(learner, batch, next_a, subset, first_critic, rows)
        entropy = own_entropy
        if c.entropy_term == "member":
            m = next_q.shape[1]
            j = learner.critic_member.expand(seeds, -1) if subset is None else (
                learner.critic_member[subset])  # fmt: skip
            # [S*M] actor members, as positions in this call's sampled actions.
            jg = (j + learner.seed_first_member[:seeds]).flatten()
            log_pi_j = fm.squashed_gaussian_log_prob(
                pre_tanh.view(seeds, 1, n, batch_size, -1),
                mean[jg].view(seeds, m, 1, batch_size, -1),
                log_std[jg].view(seeds, m, 1, batch_size, -1),
            )  # [S, M, N, B]: log pi_j(a'_i | s')
            entropy = alpha[jg].view(seeds, m, 1, 1) * log_pi_j
    else:
        next_q = _own_q(learner, batch, next_a, first_critic, rows)
        entropy = own_entropy
    weight = _backup_weight(learner, next_q)
    if c.backup_optimism > 0:
        sigma = next_state_sigma(learner, batch, next_a, rows).view(seeds, 1, 1, batch_size)
        next_q = fm.optimistic_next_value(next_q, sigma, c.backup_optimism, c.backup_optimism_cap)
    y = fm.randomized_ensemble_target(
        batch.reward.unsqueeze(1), batch.terminated.unsqueeze(1), c.gamma,
        next_q.transpose(0, 1), entropy.transpose(0, 1),
    )  # fmt: skip
    return y, weight


def next_state_sigma(
    learner: EnsembleLearner, batch: Batch, next_a: Tensor, rows: Sequence[int] | None
) -> Tensor:
    """``sigma(s')`` of the optimistic backup (``backup_optimism``): the std (eq. 3, 1/E) of
    every target critic of a seed at ``s'`` and the mean of its members' next actions,
    ``[S, B]``."""
    n, e = learner.n, learner.num_critics
    seeds, batch_size = batch.reward.shape
    mean_a = next_a.reshape(seeds, n, batch_size, -1).mean(1)  # [S, B, A]
    acts = mean_a.unsqueeze(1).expand(-1, e, -1, -1).reshape(seeds * e, batch_size, -1)
    index = None if rows is None else learner.blocks(rows, e)
    q = learner.target_fn(learner.per_seed(batch.next_obs, e), acts, index=index)
    return fm.ensemble_mean_var(q.view(seeds, e, batch_size), dim=1)[1].sqrt()


def _pool_q(
    learner: EnsembleLearner,
    batch: Batch,
    next_a: Tensor,
    subset: Tensor | None,
    first_critic: Tensor,
    rows: Sequence[int] | None,
) -> Tensor:
    """The target critics of a seed's pool (``subset``, or all E) at every member's next
    action: ``[S, M, N, B]``."""
    n, e, a_dim = learner.n, learner.num_critics, learner.act_dim
    seeds, batch_size = batch.reward.shape
    m = e if subset is None else subset.shape[1]
    flat_a = next_a.reshape(seeds, 1, n * batch_size, a_dim).expand(-1, m, -1, -1)
    flat_a = flat_a.reshape(seeds * m, n * batch_size, a_dim)
    flat_obs = learner.per_seed(batch.next_obs.repeat(1, n, 1), m)
    if subset is None:
        index = None if rows is None else learner.blocks(rows, e)
    else:
        index = (subset + first_critic).flatten()
    next_q: Tensor = learner.target_fn(flat_obs, flat_a, index=index)
    return next_q.view(seeds, m, n, batch_size)


def _own_q(
    learner: EnsembleLearner,
    batch: Batch,
    next_a: Tensor,
    first_critic: Tensor,
    rows: Sequence[int] | None,
) -> Tensor:
    """Each member's own target critics (a subset of them, or all) at its own next action:
    ``[S, M, N, B]``."""
    n, e, a_dim = learner.n, learner.num_critics, learner.act_dim
    seeds, batch_size = batch.reward.shape
    s = learner.target_subset(learner.per, rows)  # [S, M] positions within a member's critics
    m = learner.per if s is None else s.shape[1]
    index = None if rows is None else learner.blocks(rows, e)
    if s is not None:
        index = learner.member_first_critic + s.unsqueeze(1) + first_critic.unsqueeze(1)
        index = index.flatten()  # [S*N*M]
    own_a = next_a.view(seeds, n, 1, batch_size, a_dim).expand(-1, -1, m, -1, -1)
    own_a = own_a.reshape(seeds * n * m, batch_size, a_dim)
    next_obs = learner.per_seed(batch.next_obs, n * m)
    next_q: Tensor = learner.target_fn(next_obs, own_a, index=index)
    return next_q.view(seeds, n, m, batch_size).transpose(1, 2)


def _backup_weight(learner: EnsembleLearner, next_q: Tensor) -> Tensor | None:
    """SUNRISE's weight of each transition's backup, ``[S, B]``, under ``backup_temperature
    > 0``; None otherwise."""
    temperature = learner.config.backup_temperature
    assert temperature is not None
    if temperature <= 0:
        return None
    seeds, batch_size = next_q.shape[0], next_q.shape[-1]
    # Per seed, so that each seed's sigmoid runs on a tensor of its lone run's size: torch's
    # CPU kernels compute the last partial chunk of a tensor (under 2 SIMD vectors) with
    # scalar code that rounds transcendentals differently from the vector code, and where
    # that chunk falls depends on the tensor's size.
    return stack([
        fm.sunrise_backup_weight(
            fm.ensemble_mean_var(next_q[i].reshape(-1, batch_size), dim=0)[1].sqrt(), temperature
        )
        for i in range(seeds)
    ])  # fmt: skip


def stack(values: list[Tensor]) -> Tensor:
    """``torch.stack(values)``; one value as a view (no copy kernel on the one-seed path)."""
    return values[0].unsqueeze(0) if len(values) == 1 else torch.stack(values)
