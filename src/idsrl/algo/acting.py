"""Acting: exploration rules (IDS, UCB, sampling) and the evaluation actions (SPEC §2, §5).

Functions of the learner's networks and an observation; they never change the networks (a
training step updates only the learner's acting diagnostics and its running scale s).
All actions are in the normalised space ``[-1, 1]^A``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from idsrl.algo.acting_stats import ActingStats
from idsrl.algo.learner import EnsembleLearner
from idsrl.core import formulas as fm


@dataclass
class _Proposals:
    """The members' policies at every seed's observation and the candidates sampled from
    them (S seeds, N members each, k samples per member)."""

    actions: Tensor  # [S, N * k (+ M uniform), A], member-major
    pre_tanh: Tensor  # [S * N, k, A]
    mean: Tensor  # [S * N, 1, A]
    log_std: Tensor  # [S * N, 1, A]

    def of_seed(self, i: int, n: int) -> tuple[Tensor, Tensor, Tensor]:
        """Seed ``i``'s ``(pre_tanh, mean, log_std)``, ``[N, k, A]``, ``[N, 1, A]`` twice."""
        rows = slice(i * n, (i + 1) * n)
        return self.pre_tanh[rows], self.mean[rows], self.log_std[rows]


def _candidates(
    learner: EnsembleLearner, obs: Tensor, k: int, given: Tensor | None = None
) -> _Proposals:
    """``k`` sampled actions from every actor of every seed at ``obs`` ``[S, 1, obs]``;
    each seed draws its noise from its own generator, or, with ``given`` (each seed's pink
    noise of this step) and no generator drawing: ``[S, A]``, every member of seed ``i``
    samples with ``given[i]``; ``[S, N*k*A]``, candidate ``j`` (member-major) of seed ``i``
    with ``given[i, j*A:(j+1)*A]``."""
    mean, log_std = learner.actor(learner.per_seed(obs, learner.n))  # [S*N, 1, A]
    if given is None:
        noise = torch.cat([
            torch.randn((learner.n, k, learner.act_dim), generator=g, device=learner.device)
            for g in learner.generators
        ])  # fmt: skip
    elif given.shape[1] == learner.act_dim:
        seeds, a = given.shape
        noise = given.view(seeds, 1, 1, a).expand(-1, learner.n, k, -1).reshape(-1, k, a)
    elif given.shape[1] == learner.n * k * learner.act_dim:
        noise = given.reshape(-1, k, learner.act_dim)
    else:
        raise ValueError(f"given noise of {given.shape[1]} values a seed fits neither one "
                         f"action ({learner.act_dim}) nor {learner.n * k} candidates")  # fmt: skip
    pre_tanh = mean + log_std.exp() * noise
    actions = torch.tanh(pre_tanh).reshape(obs.shape[0], -1, learner.act_dim)
    return _Proposals(actions, pre_tanh, mean, log_std)


def _uniform(learner: EnsembleLearner, m: int) -> Tensor:
    """``m`` actions uniform in ``[-1, 1]^A`` for every seed, each from its own generator:
    ``[S, m, A]`` (``--uniform-candidates``)."""
    draws = [torch.rand((m, learner.act_dim), generator=g, device=learner.device)
             for g in learner.generators]  # fmt: skip
    return torch.stack(draws) * 2.0 - 1.0


def _with_uniform(actions: Tensor, uniform: Tensor) -> Tensor:
    """The actors' candidates ``[S, K, A]`` and the uniform ones ``[S, M, A]``, in the
    actors' dtype: ``[S, K + M, A]``."""
    return torch.cat([actions, uniform.to(actions.dtype)], 1)


def _critic_values(learner: EnsembleLearner, obs: Tensor, actions: Tensor) -> Tensor:
    """Every online critic of a seed at that seed's actions ``[S, K, A]``: ``[S, E, K]``."""
    seeds, k, _ = actions.shape
    e = learner.num_critics
    acts = actions.unsqueeze(1).expand(-1, e, -1, -1).reshape(seeds * e, k, -1)
    q = learner.critic(learner.per_seed(obs.expand(-1, k, -1), e), acts)
    return q.view(seeds, e, k)


@torch.no_grad()
def explore_action(
    learner: EnsembleLearner, obs: Tensor, training: bool = False, noise: Tensor | None = None
) -> Tensor:
    """The behaviour action for one observation ``[obs_dim]`` under ``config.explore``.

    ``ids``: argmin of the information ratio over the K = k*N candidates (Algorithm 1; of
    Q/s under ``--ids-scale sigma``); ``ucb``: argmax of mean + lambda*std over one sample
    per actor (SUNRISE); ``sample``: a sample of a uniformly chosen member's policy (SAC,
    REDQ). ``training``: a step of the training loop, which updates the running scale s and
    adds the step's diagnostics to ``learner.acting_stats`` (on the device; no random
    numbers are drawn and the action is the same either way).

    ``noise``: the sampling noise of this step instead of i.i.d. ``N(0, 1)`` draws of the
    learner's generator: ``[A]`` under ``explore='sample'`` (the action is
    ``tanh(mean + std * noise)`` of the chosen member), ``[N*k*A]`` under ``'ids'`` (k = 1
    under ``'ucb'``), one slice per candidate, member-major (the training loop passes the
    run's pink noise under ``action_noise='pink'``, :mod:`idsrl.core.noise`; without it, e.g.
    ``Agent.act(explore=True)``, the samples are white noise whatever the config).
    """
    given = None if noise is None else noise.unsqueeze(0)
    return explore_actions(learner, obs.unsqueeze(0), training, given)[0]


@torch.no_grad()
def explore_actions(
    learner: EnsembleLearner, obs: Tensor, training: bool = False, noise: Tensor | None = None
) -> Tensor:
    """:func:`explore_action` for every seed of a (batched) learner at once: ``obs``
    ``[S, obs_dim]`` (seed ``i``'s observation in row ``i``) -> actions ``[S, A]``; ``noise``
    ``[S, A]`` or ``[S, N*k*A]``, each seed's sampling noise of this step, or None. The
    network passes are batched over the seeds; each seed's rule, random numbers, running
    scale and diagnostics are its own."""
    c = learner.config
    seeds = obs.shape[0]
    obs = obs.unsqueeze(1)  # [S, 1, obs]
    chosen: list[Tensor] = []
    if c.explore == "sample":
        members = [torch.randint(learner.n, (), generator=g, device=learner.device)
                   for g in learner.generators]  # fmt: skip
        props = _candidates(learner, obs, 1, noise)
        chosen = members
    elif c.explore == "ids":
        props = _candidates(learner, obs, c.candidates_per_actor, noise)
        if c.uniform_candidates:
            props.actions = _with_uniform(props.actions, _uniform(learner, c.uniform_candidates))
        q = _critic_values(learner, obs, props.actions)
        for i in range(seeds):
            mu, var = fm.ensemble_mean_var(q[i], dim=0)
            scale: Tensor | float = 1.0  # eq. 6 itself: x / 1.0 is exact
            if c.ids_scale == "sigma":
                sigma_now = var.sqrt().mean()
                running = learner.seed_scales[i]
                scale = running.update(sigma_now) if training else running.peek(sigma_now)
            delta, info = fm.scale_free_ids_terms(mu, var, c.ids_lambda, scale)
            chosen.append(fm.information_ratio(delta, info, c.ids_eta).argmin())
            if training:
                s = scale if isinstance(scale, Tensor) else None
                first_uniform = learner.n * c.candidates_per_actor if c.uniform_candidates else None
                source = _pick_source(chosen[i], c.candidates_per_actor, learner.n)
                _record_choice(learner.seed_acting[i], c.ids_eta, mu, var, chosen[i], source,
                               c.ids_lambda, (delta, info), s, first_uniform)  # fmt: skip
    elif c.explore == "ucb":
        props = _candidates(learner, obs, 1, noise)
        q = _critic_values(learner, obs, props.actions)
        for i in range(seeds):
            chosen.append(fm.ucb_scores(q[i], c.ucb_lambda).argmax())
            if training:
                mu, var = fm.ensemble_mean_var(q[i], dim=0)
                _record_choice(learner.seed_acting[i], c.ids_eta, mu, var, chosen[i],
                               chosen[i], c.ucb_lambda)  # fmt: skip
    else:
        raise ValueError(f"unknown exploration rule {c.explore!r}")
    actions = torch.stack([props.actions[i, chosen[i]] for i in range(seeds)])
    if training:
        for i in range(seeds):
            _record_policy(learner.seed_acting[i], learner.n, props.of_seed(i, learner.n),
                           actions[i])  # fmt: skip
    return actions


def _record_policy(
    stats: ActingStats, n: int, policy: tuple[Tensor, Tensor, Tensor], action: Tensor
) -> None:
    """The collapse diagnostics of one behaviour step (``acting_stats.POLICY_FIELDS``) of a
    seed: its members' ``(pre_tanh, mean, log_std)`` and the executed action."""
    pre_tanh, mean, log_std = policy
    values = [
        fm.entropy_estimate(pre_tanh, mean, log_std).mean(),
        log_std.exp().mean(),
        action.abs().mean(),
        stats.sign_repeats(action),
    ]
    if n > 1:
        values.append(fm.action_spread(torch.tanh(mean[:, 0])))
    stats.add_policy(torch.stack(values))


def _pick_source(chosen: Tensor, k: int, n: int) -> Tensor:
    """Where candidate ``chosen`` (member-major, ``k`` a member) came from: its member
    ``0..n-1``, or ``n`` for any of the uniform candidates that follow the actors' ones."""
    return torch.div(chosen, k, rounding_mode="floor").clamp_max(n)


def _record_choice(
    stats: ActingStats,
    eta: float,
    mu: Tensor,
    var: Tensor,
    chosen: Tensor,
    source: Tensor,
    lam: float,
    ids_terms: tuple[Tensor, Tensor] | None = None,
    scale: Tensor | None = None,
    first_uniform: int | None = None,
) -> None:
    """What one IDS or UCB step chose among its candidates (``acting_stats.CHOICE_FIELDS``):
    ``mu`` and ``var`` of eq. 3 ``[K]``, the pick and its source (:func:`_pick_source`: is it
    the previous step's, ``pick_repeat_share``), the rule's lambda; for IDS (weight
    ``eta``) its ``Delta`` and ``I`` of every candidate (in units of s under ``--ids-scale
    sigma``), that s, and whether the pick was a uniform candidate (those from index
    ``first_uniform`` on, under ``--uniform-candidates``)."""
    sigma = var.sqrt()
    values = [
        fm.picks_a_maximum(mu - lam * sigma, chosen),
        fm.picks_a_maximum(sigma, chosen),
        fm.picks_a_maximum(mu, chosen),
        sigma.mean(),
        mu.abs().mean(),
        stats.repeats(source).to(mu.dtype),
    ]
    if ids_terms is not None:
        d2, eta_info = ids_terms[0].pow(2), eta * ids_terms[1]
        values += [d2[chosen], d2.mean(), eta_info[chosen], eta_info.mean()]
    if scale is not None:
        values.append(scale)
    if first_uniform is not None:
        values.append((chosen >= first_uniform).to(mu.dtype))
    stats.add_choice(torch.stack(values))


@torch.no_grad()
def greedy_action(learner: EnsembleLearner, obs: Tensor) -> Tensor:
    """The evaluation action for one observation under ``config.eval_action``; no noise.

    ``greedy_q``: argmax of the ensemble's mean Q over the N deterministic actions
    ``tanh(mean_n)`` (the paper's evaluation); ``mean_action``: their mean (SUNRISE; SAC and
    REDQ, whose single actor makes it ``tanh(mean)``).
    """
    return greedy_actions(learner, obs.unsqueeze(0))[0]


@torch.no_grad()
def greedy_actions(learner: EnsembleLearner, obs: Tensor) -> Tensor:
    """:func:`greedy_action` for every seed at once: ``[S, obs_dim]`` -> ``[S, A]``."""
    seeds = obs.shape[0]
    obs = obs.unsqueeze(1)
    mean, _ = learner.actor(learner.per_seed(obs, learner.n))
    actions = torch.tanh(mean[:, 0]).view(seeds, learner.n, -1)  # [S, N, A]
    if learner.config.eval_action == "mean_action" or learner.n == 1:
        return torch.stack([actions[i].mean(0) for i in range(seeds)])
    q = _critic_values(learner, obs, actions)
    return torch.stack([actions[i, q[i].mean(0).argmax()] for i in range(seeds)])
