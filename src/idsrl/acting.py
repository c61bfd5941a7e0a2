"""Acting: exploration rules (IDS, UCB, sampling) and the evaluation actions (SPEC §2, §5).

Functions of the learner's networks and an observation; they never change the networks.
All actions are in the normalised space ``[-1, 1]^A``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from idsrl import formulas as fm
from idsrl.learner import EnsembleLearner


def _candidates(learner: EnsembleLearner, obs: Tensor, k: int) -> Tensor:
    """``k`` sampled actions from every actor: ``[N * k, A]`` (member-major)."""
    mean, log_std = learner.actor(obs)  # [N, 1, A]
    noise = torch.randn(
        (learner.n, k, learner.act_dim), generator=learner.generator, device=learner.device
    )
    return torch.tanh(mean + log_std.exp() * noise).reshape(-1, learner.act_dim)


def _critic_values(learner: EnsembleLearner, obs: Tensor, actions: Tensor) -> Tensor:
    """Every online critic at every action: ``[E, K]``."""
    k = actions.shape[0]
    acts = actions.unsqueeze(0).expand(learner.num_critics, -1, -1)
    return learner.critic(obs.expand(k, -1), acts)


@torch.no_grad()
def explore_action(learner: EnsembleLearner, obs: Tensor) -> Tensor:
    """The behaviour action for one observation ``[obs_dim]`` under ``config.explore``.

    ``ids``: argmin of the information ratio over the K = k*N candidates (Algorithm 1);
    ``ucb``: argmax of mean + lambda*std over one sample per actor (SUNRISE);
    ``sample``: a sample of a uniformly chosen member's policy (SAC, REDQ).
    """
    c = learner.config
    obs = obs.unsqueeze(0)
    if c.explore == "sample":
        member = torch.randint(learner.n, (), generator=learner.generator, device=learner.device)
        return _candidates(learner, obs, 1)[member]
    if c.explore == "ids":
        cands = _candidates(learner, obs, c.candidates_per_actor)
        scores = fm.ids_scores(_critic_values(learner, obs, cands), c.ids_lambda, c.ids_eta)
        return cands[scores.argmin()]
    if c.explore == "ucb":
        cands = _candidates(learner, obs, 1)
        scores = fm.ucb_scores(_critic_values(learner, obs, cands), c.ucb_lambda)
        return cands[scores.argmax()]
    raise ValueError(f"unknown exploration rule {c.explore!r}")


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
