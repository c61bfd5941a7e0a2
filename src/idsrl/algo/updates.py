"""One critic update and one actor-and-temperature update of every member of every seed
(SPEC §3, §5), with their running statistics.

Each seed's losses are computed on its own slices and summed, so each seed's gradients are
its own; a seed that sits out a critic update (``active`` False: its dynamic-UTD coin said
stop) is left exactly as it was: no network runs for it, its optimizer does not step and its
target critics get no Polyak step.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from idsrl.algo.targets import bellman_targets, stack
from idsrl.core import formulas as fm
from idsrl.core.buffer import Batch
from idsrl.core.nets import polyak_update

if TYPE_CHECKING:
    from idsrl.algo.learner import EnsembleLearner


def critic_update(
    learner: EnsembleLearner, batch: Batch, active: Sequence[bool] | None = None
) -> Tensor:
    """One critic update of the seeds where ``active`` (None: all) on a seed-axis batch;
    returns each seed's target variance ``v`` ``[S]`` (zero for a seed that sat out)."""
    c = learner.config
    assert c.loss_normalization is not None
    rows = learner.active_rows(active)
    pos = None if rows is None else learner.blocks(rows, 1)
    if pos is not None:  # the stepping seeds' rows of the batch only
        batch = Batch(*(getattr(batch, f.name).index_select(0, pos)
                        for f in dataclasses.fields(Batch)))  # fmt: skip
    seeds = batch.reward.shape[0]
    y, weight = bellman_targets(learner, batch, rows)
    e = learner.num_critics
    obs = learner.per_seed(batch.obs, e)
    act = batch.act.unsqueeze(1).expand(-1, e, -1, -1)
    index = None if rows is None else learner.blocks(rows, e)
    q = learner.critic_fn(obs, act.reshape(-1, *act.shape[2:]), index)  # [S*E, B]
    q_seed = q.view(seeds, learner.n, learner.per, -1)
    losses = stack([
        fm.critic_loss(q_seed[i], y[i], batch.mask[i], c.loss_normalization,
                       None if weight is None else weight[i])
        for i in range(seeds)
    ])  # fmt: skip
    learner.critic_opt.zero_grad(set_to_none=True)
    (losses[0] if seeds == 1 else losses.sum()).backward()
    learner.critic_opt.step(active)
    learner.critic.net.refresh_shadow()
    _polyak(learner, active)
    v = stack([fm.target_variance(y[i]) for i in range(seeds)])
    with torch.no_grad():
        q_std = stack([fm.ensemble_mean_var(q_seed[i].reshape(e, -1), dim=0)[1].sqrt().mean()
                       for i in range(seeds)])  # fmt: skip
        q_mean = stack([q_seed[i].mean() for i in range(seeds)])
        values = (losses.detach(), v, q_mean, q_std)
    return learner.stats.add_critic_update(values, pos, active)


def _polyak(learner: EnsembleLearner, active: Sequence[bool] | None) -> None:
    """The target critics' Polyak step, of the stepping seeds' critics only."""
    tau = learner.config.tau
    online = learner.critic.net.flat_parameters()
    target = learner.target_critic.net.flat_parameters()
    if active is None or all(active):
        polyak_update(target, online, tau)
        return
    e = learner.num_critics
    for i in (i for i, on in enumerate(active) if on):  # each block as a lone run's
        block = slice(i * e, (i + 1) * e)
        polyak_update([t[block] for t in target], [o[block] for o in online], tau)


def all_critics_actor_value(learner: EnsembleLearner, obs: Tensor, a: Tensor) -> Tensor:
    """What each actor maximises, from every critic at every member's actions ``a``
    ``[S*N, B, A]``: the mean of the critics (``actor_q='mean'``) or the member's own
    critics' min (``'own'``), plus ``actor_optimism`` times their std; ``[S, N, B]``."""
    c = learner.config
    seeds, batch_size = obs.shape[0], obs.shape[1]
    n, per, e, a_dim = learner.n, learner.per, learner.num_critics, learner.act_dim
    all_a = a.reshape(seeds, 1, n * batch_size, a_dim)
    all_a = all_a.expand(-1, e, -1, -1).reshape(seeds * e, -1, a_dim)
    q_all = learner.critic_fn(learner.per_seed(obs.repeat(1, n, 1), e), all_a, frozen=True)
    q_all = q_all.view(seeds, e, n, batch_size)
    if c.actor_q == "mean":
        base = q_all.mean(1)
    else:  # member m's critics m*per..(m+1)*per-1 at member m's actions: the diagonal blocks
        own = torch.diagonal(q_all.view(seeds, n, per, n, batch_size), dim1=1, dim2=3)
        base = own.amin(1).permute(0, 2, 1)
    if c.actor_optimism == 0:
        return base
    return fm.optimistic_actor_value(base, q_all, c.actor_optimism, dim=1)


def actor_update(learner: EnsembleLearner, batch: Batch) -> None:
    """One actor update and one temperature update of all members of every seed, on a
    seed-axis batch."""
    c = learner.config
    assert c.loss_normalization is not None
    seeds, batch_size = batch.reward.shape
    n, per, e, a_dim = learner.n, learner.per, learner.num_critics, learner.act_dim
    a, _, log_pi, _, _ = learner.sample_actions(batch.obs)
    if c.actor_q == "own" and c.actor_optimism == 0:
        own_a = a.view(seeds, n, 1, batch_size, a_dim)
        own_a = own_a.expand(-1, -1, per, -1, -1).reshape(-1, batch_size, a_dim)
        obs = learner.per_seed(batch.obs, e)
        q = learner.critic_fn(obs, own_a, frozen=True).view(seeds, n, per, -1).amin(2)
    else:
        q = all_critics_actor_value(learner, batch.obs, a)
    alpha = learner.log_alpha.detach().exp().view(seeds, n)
    log_alpha = learner.log_alpha.view(seeds, n)
    log_pi = log_pi.view(seeds, n, batch_size)
    losses, a_losses = [], []
    for i in range(seeds):
        losses.append(fm.actor_loss(log_pi[i], q[i], alpha[i], batch.mask[i],
                                    c.loss_normalization))  # fmt: skip
        a_losses.append(fm.temperature_loss(log_alpha[i], log_pi[i].detach(),
                                            learner.target_entropy, batch.mask[i],
                                            c.loss_normalization))  # fmt: skip
    loss, a_loss = stack(losses), stack(a_losses)
    # One backward pass for both: the actor loss holds alpha constant and the temperature
    # loss log_pi, so each loss's gradient reaches only its own parameters.
    learner.actor_opt.zero_grad(set_to_none=True)
    learner.alpha_opt.zero_grad(set_to_none=True)
    (loss[0] + a_loss[0] if seeds == 1 else (loss + a_loss).sum()).backward()
    learner.actor_opt.step()
    learner.actor.net.refresh_shadow()
    learner.alpha_opt.step()
    learner.stats.add_actor_update(loss.detach(), a_loss.detach())
