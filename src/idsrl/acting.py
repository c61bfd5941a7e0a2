"""Acting: exploration rules (IDS, UCB, sampling) and the evaluation actions (SPEC §2, §5).

Functions of the learner's networks and an observation; they never change the networks (a
training step updates only the learner's acting diagnostics and its running scale s).
All actions are in the normalised space ``[-1, 1]^A``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from idsrl import formulas as fm
from idsrl.learner import EnsembleLearner


@dataclass
class _Proposals:
    """The members' policies at one observation and the candidates sampled from them."""

    actions: Tensor  # [N * k, A], member-major
    pre_tanh: Tensor  # [N, k, A]
    mean: Tensor  # [N, 1, A]
    log_std: Tensor  # [N, 1, A]


def _candidates(learner: EnsembleLearner, obs: Tensor, k: int) -> _Proposals:
    """``k`` sampled actions from every actor: ``[N * k, A]`` (member-major)."""
    mean, log_std = learner.actor(obs)  # [N, 1, A]
    noise = torch.randn(
        (learner.n, k, learner.act_dim), generator=learner.generator, device=learner.device
    )
    pre_tanh = mean + log_std.exp() * noise
    return _Proposals(torch.tanh(pre_tanh).reshape(-1, learner.act_dim), pre_tanh, mean, log_std)


def _critic_values(learner: EnsembleLearner, obs: Tensor, actions: Tensor) -> Tensor:
    """Every online critic at every action: ``[E, K]``."""
    k = actions.shape[0]
    acts = actions.unsqueeze(0).expand(learner.num_critics, -1, -1)
    return learner.critic(obs.expand(k, -1), acts)


@torch.no_grad()
def explore_action(learner: EnsembleLearner, obs: Tensor, training: bool = False) -> Tensor:
    """The behaviour action for one observation ``[obs_dim]`` under ``config.explore``.

    ``ids``: argmin of the information ratio over the K = k*N candidates (Algorithm 1; of
    Q/s under ``--ids-scale sigma``); ``ucb``: argmax of mean + lambda*std over one sample
    per actor (SUNRISE); ``sample``: a sample of a uniformly chosen member's policy (SAC,
    REDQ). ``training``: a step of the training loop, which updates the running scale s and
    adds the step's diagnostics to ``learner.acting_stats`` (on the device; no random
    numbers are drawn and the action is the same either way).
    """
    c = learner.config
    obs = obs.unsqueeze(0)
    if c.explore == "sample":
        member = torch.randint(learner.n, (), generator=learner.generator, device=learner.device)
        props = _candidates(learner, obs, 1)
        action = props.actions[member]
    elif c.explore == "ids":
        props = _candidates(learner, obs, c.candidates_per_actor)
        mu, var = fm.ensemble_mean_var(_critic_values(learner, obs, props.actions), dim=0)
        scale: Tensor | float = 1.0  # eq. 6 itself: x / 1.0 is exact
        if c.ids_scale == "sigma":
            sigma_now = var.sqrt().mean()
            running = learner.running_scale
            scale = running.update(sigma_now) if training else running.peek(sigma_now)
        delta, info = fm.scale_free_ids_terms(mu, var, c.ids_lambda, scale)
        chosen = fm.information_ratio(delta, info, c.ids_eta).argmin()
        action = props.actions[chosen]
        if training:
            s = scale if isinstance(scale, Tensor) else None
            _record_choice(learner, mu, var, chosen, c.ids_lambda, (delta, info), s)
    elif c.explore == "ucb":
        props = _candidates(learner, obs, 1)
        q = _critic_values(learner, obs, props.actions)
        chosen = fm.ucb_scores(q, c.ucb_lambda).argmax()
        action = props.actions[chosen]
        if training:
            _record_choice(learner, *fm.ensemble_mean_var(q, dim=0), chosen, c.ucb_lambda)
    else:
        raise ValueError(f"unknown exploration rule {c.explore!r}")
    if training:
        _record_policy(learner, props, action)
    return action


def _record_policy(learner: EnsembleLearner, props: _Proposals, action: Tensor) -> None:
    """The collapse diagnostics of one behaviour step (``acting_stats.POLICY_FIELDS``)."""
    values = [
        fm.entropy_estimate(props.pre_tanh, props.mean, props.log_std).mean(),
        props.log_std.exp().mean(),
        action.abs().mean(),
    ]
    if learner.n > 1:
        values.append(fm.action_spread(torch.tanh(props.mean[:, 0])))
    learner.acting_stats.add_policy(torch.stack(values))


def _record_choice(
    learner: EnsembleLearner,
    mu: Tensor,
    var: Tensor,
    chosen: Tensor,
    lam: float,
    ids_terms: tuple[Tensor, Tensor] | None = None,
    scale: Tensor | None = None,
) -> None:
    """What one IDS or UCB step chose among its candidates (``acting_stats.CHOICE_FIELDS``):
    ``mu`` and ``var`` of eq. 3 ``[K]``, the pick, the rule's lambda; for IDS its ``Delta``
    and ``I`` of every candidate (in units of s under ``--ids-scale sigma``) and that s."""
    sigma = var.sqrt()
    values = [
        fm.picks_a_maximum(mu - lam * sigma, chosen),
        fm.picks_a_maximum(sigma, chosen),
        fm.picks_a_maximum(mu, chosen),
        sigma.mean(),
        mu.abs().mean(),
    ]
    if ids_terms is not None:
        d2, eta_info = ids_terms[0].pow(2), learner.config.ids_eta * ids_terms[1]
        values += [d2[chosen], d2.mean(), eta_info[chosen], eta_info.mean()]
    if scale is not None:
        values.append(scale)
    learner.acting_stats.add_choice(torch.stack(values))


@torch.no_grad()
def greedy_action(learner: EnsembleLearner, obs: Tensor) -> Tensor:
    """The evaluation action for one observation under ``config.eval_action``; no noise.

    ``greedy_q``: argmax of the ensemble's mean Q over the N deterministic actions
    ``tanh(mean_n)`` (the paper's evaluation); ``mean_action``: their mean (SUNRISE; SAC and
    REDQ, whose single actor makes it ``tanh(mean)``).
    """
    mean, _ = learner.actor(obs.unsqueeze(0))
    actions = torch.tanh(mean[:, 0])  # [N, A]
    if learner.config.eval_action == "mean_action" or learner.n == 1:
        return actions.mean(0)
    q = _critic_values(learner, obs.unsqueeze(0), actions)
    return actions[q.mean(0).argmax()]
