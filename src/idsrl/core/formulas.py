"""Every formula of the SPEC as one plain function of tensors.

Equation numbers refer to the paper (Chen et al., ICASSP 2022) and section numbers to the
specification, ``docs/spec.md``, which numbers its equations as the paper does. Shapes use
``E`` for the ensemble axis (members or critics), ``K`` for candidate actions, ``N`` for
members and ``B`` for the batch.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

_LOG2 = math.log(2.0)


# --- acting: information-directed sampling (SPEC §2) -----------------------------------------


def ensemble_mean_var(q: Tensor, dim: int = 0) -> tuple[Tensor, Tensor]:
    """Eq. 3: the ensemble's mean ``mu`` and variance ``var`` (1/E, not 1/(E-1)) along ``dim``."""
    mu = q.mean(dim)
    var = (q - mu.unsqueeze(dim)).pow(2).mean(dim)
    return mu, var


def regret_surrogate(mu: Tensor, sigma: Tensor, lam: float, dim: int = -1) -> Tensor:
    """Eq. 4: ``Delta_i = max_j (mu_j + lam*sigma_j) - (mu_i - lam*sigma_i)``.

    The max runs over the candidate set along ``dim``; ``Delta >= 2*lam*sigma >= 0``.
    """
    optimistic = (mu + lam * sigma).amax(dim, keepdim=True)
    return optimistic - (mu - lam * sigma)


def information_gain(var: Tensor) -> Tensor:
    """Eq. 5: ``I = log(1 + var)``."""
    return torch.log1p(var)


def information_ratio(delta: Tensor, info: Tensor, eta: float) -> Tensor:
    """Eq. 6 (per candidate): ``Psi = Delta^2 - eta * I``; the agent executes the argmin."""
    return delta.pow(2) - eta * info


def ids_scores(q: Tensor, lam: float, eta: float) -> Tensor:
    """Eqs. 3-6 composed: ``q`` is ``[E, K]`` (critics x candidates), returns ``Psi`` ``[K]``."""
    mu, var = ensemble_mean_var(q, dim=0)
    delta = regret_surrogate(mu, var.sqrt(), lam, dim=-1)
    return information_ratio(delta, information_gain(var), eta)


def scale_free_ids_terms(
    mu: Tensor, var: Tensor, lam: float, scale: Tensor | float
) -> tuple[Tensor, Tensor]:
    """Eqs. 4-5 in units of a Q scale ``s > 0``: ``(Delta/s, log(1 + var/s^2))``.

    Both are eqs. 4-5 of the values ``Q/s``, so both are dimensionless when ``s`` is in Q
    units: multiplying every Q value and ``s`` by ``c > 0`` leaves them unchanged. ``s = 1``
    gives eqs. 4-5 exactly. ``mu`` and ``var`` are ``[K]`` (eq. 3 over the critics).
    """
    delta = regret_surrogate(mu, var.sqrt(), lam, dim=-1) / scale
    return delta, information_gain(var / scale**2)


def scale_free_ids_scores(q: Tensor, lam: float, eta: float, scale: Tensor | float) -> Tensor:
    """Eq. 6 in units of ``s`` (``--ids-scale sigma``): ``(Delta/s)^2 - eta log(1 + var/s^2)``.

    Eq. 6 of the values ``Q/s``; ``s`` is the running scale of the candidates' sigma
    (:func:`running_mean_update`), so lambda and eta mean the same at every return scale.
    ``q`` is ``[E, K]``; returns ``Psi`` ``[K]``, whose argmin the agent executes.
    """
    mu, var = ensemble_mean_var(q, dim=0)
    return information_ratio(*scale_free_ids_terms(mu, var, lam, scale), eta)


def running_mean_update(mean: Tensor, value: Tensor, count: int, horizon: int) -> Tensor:
    """The running scale of the eq. 6 variant: ``m_t = m_{t-1} + (x_t - m_{t-1}) / min(t, H)``.

    For ``t <= H`` this is the exact mean of ``x_1..x_t`` (so ``m_1 = x_1``, no start-up
    bias); after that an exponential moving average with rate ``1/H``, which follows a scale
    that drifts over ~``H`` steps. ``count`` is ``t >= 1``, the updates including this one.
    """
    return mean + (value - mean) / min(count, horizon)


def ucb_scores(q: Tensor, lam: float) -> Tensor:
    """SUNRISE's UCB score ``mean + lam * std`` over the critics; ``q`` is ``[E, K]``."""
    mu, var = ensemble_mean_var(q, dim=0)
    return mu + lam * var.sqrt()


# --- the squashed Gaussian policy ----------------------------------------------------------


def squashed_gaussian_log_prob(pre_tanh: Tensor, mean: Tensor, log_std: Tensor) -> Tensor:
    """``log pi(tanh(u))`` of a tanh-squashed diagonal Gaussian, summed over the last axis.

    ``log N(u; mean, std) - sum log(1 - tanh(u)^2)``, with the Jacobian term computed from the
    pre-tanh value ``u`` as ``2 (log 2 - u - softplus(-2u))``, which stays finite where
    ``tanh(u)`` rounds to +-1.
    """
    z = (pre_tanh - mean) * torch.exp(-log_std)
    gaussian = -0.5 * z.pow(2) - log_std - 0.5 * math.log(2 * math.pi)
    log_det = 2.0 * (_LOG2 - pre_tanh - softplus(-2.0 * pre_tanh))
    return (gaussian - log_det).sum(-1)


def softplus(x: Tensor) -> Tensor:
    """``log(1 + e^x)`` as ``max(x, 0) + log1p(e^-|x|)``, finite for every finite ``x``.

    Written out rather than ``torch.nn.functional.softplus``, whose CPU kernel rounds an
    element differently in its vectorised body and its scalar tail: its result then depends
    on the tensor's length, and one seed of a batched learner (``--seeds``) would not compute
    what it computes alone. These elementwise ops round the same at any length (tested).
    """
    return x.clamp(min=0.0) + torch.log1p(torch.exp(-x.abs()))


def entropy_estimate(pre_tanh: Tensor, mean: Tensor, log_std: Tensor) -> Tensor:
    """Monte-Carlo entropy of the squashed Gaussian: ``H(pi) = E[-log pi(a)]`` estimated as
    ``-log pi(tanh(u))`` of samples ``u ~ N(mean, std)`` (unbiased; one value per sample).

    The squashed Gaussian has no closed-form entropy; it is at most the Gaussian's,
    ``sum(log_std) + A/2 log(2 pi e)``, and falls below it as ``tanh`` saturates.
    """
    return -squashed_gaussian_log_prob(pre_tanh, mean, log_std)


# --- diagnostics of the acting rules (metrics.csv) ------------------------------------------


def action_spread(actions: Tensor) -> Tensor:
    """The members' disagreement on an action: the population std (1/N) across members,
    averaged over the action's dimensions. ``actions`` is ``[N, A]``; a 0-d tensor."""
    return ensemble_mean_var(actions, dim=0)[1].sqrt().mean()


def picks_a_maximum(values: Tensor, chosen: Tensor) -> Tensor:
    """1.0 if candidate ``chosen`` attains ``max(values)`` (a tie counts), else 0.0.

    ``values`` is ``[K]`` (e.g. ``mu - lam*sigma``, ``sigma`` or ``mu``), ``chosen`` a 0-d
    index; the mean over steps is the share of picks that equal that rule's pick.
    """
    return (values[chosen] == values.amax()).to(values.dtype)


# --- critic targets (SPEC §3) --------------------------------------------------------------


def randomized_ensemble_target(
    reward: Tensor,
    terminated: Tensor,
    gamma: float,
    next_q: Tensor,
    entropy: Tensor,
) -> Tensor:
    """SPEC §3: ``y_i = r + gamma (1 - terminated) min_{j in M} (Qbar_j(s',a'_i) - ent_j)``.

    ``next_q`` is ``[M, N, B]``: the subset's target critics at every member's next action;
    ``entropy`` broadcasts to it and holds ``alpha * log pi(a'_i|s')`` (of member ``j`` or ``i``,
    the ``entropy_term`` option). ``reward`` and ``terminated`` are ``[B]``. Returns ``[N, B]``.
    A truncated transition has ``terminated = 0``: the target bootstraps through time limits.
    SAC's clipped double-Q target is the case ``M`` = the member's own two critics.
    """
    soft_value = (next_q - entropy).amin(0)
    return reward + gamma * (1.0 - terminated) * soft_value


def optimistic_next_value(next_q: Tensor, sigma: Tensor, beta: float, cap: float = 0.0) -> Tensor:
    """The optimistic backup (issue 25; not in the paper): ``Qbar_j(s',a') + beta * sigma(s')``,
    the bonus ``beta * sigma(s')`` at most ``cap`` where ``cap > 0``.

    ``sigma`` is the ensemble's std at the next state (eq. 3's, 1/E: every target critic at
    one action of ``s'``), broadcast to ``next_q``; added before the min of the SPEC §3
    target, it adds ``gamma * min(beta * sigma(s'), cap)`` to every target (a disagreement
    bonus carried by the backup to the actions that lead to uncertain states). ``beta = 0``
    returns ``next_q`` itself.
    """
    if beta == 0:
        return next_q
    bonus = beta * sigma
    return next_q + (bonus.clamp(max=cap) if cap > 0 else bonus)


def target_variance(targets: Tensor) -> Tensor:
    """SPEC §4: ``v`` = mean over the batch of the variance (1/N) across members of ``y_i``.

    ``targets`` is ``[N, B]``; a single member gives ``v = 0``.
    """
    return ensemble_mean_var(targets, dim=0)[1].mean()


def stop_probability(v: Tensor, scale: float = 1.0) -> Tensor:
    """SPEC §4: the dynamic UTD stops its critic updates with ``p = sigmoid(-v/c) + 1/2``."""
    return torch.sigmoid(-v / scale) + 0.5


def sunrise_backup_weight(std: Tensor, temperature: float) -> Tensor:
    """SUNRISE's weighted Bellman backup (Lee et al. 2020): ``w = sigmoid(-std*T) + 1/2``."""
    return torch.sigmoid(-std * temperature) + 0.5


# --- losses (SPEC §3) ----------------------------------------------------------------------


def masked_mean(per_sample: Tensor, mask: Tensor, normalization: str) -> Tensor:
    """Bootstrap-masked average over the last (batch) axis, one value per leading entry.

    ``"mean"``: ``sum(m*l) / B`` (SPEC §3); ``"sunrise"``: ``sum(m*l) / (sum(m) + 1)``, the
    normalisation of SUNRISE's authors.
    """
    total = (per_sample * mask).sum(-1)
    if normalization == "mean":
        return total / per_sample.shape[-1]
    if normalization == "sunrise":
        return total / (mask.sum(-1) + 1.0)
    raise ValueError(f"unknown normalization {normalization!r}")


def critic_loss(
    q_pred: Tensor,
    targets: Tensor,
    mask: Tensor,
    normalization: str = "mean",
    weight: Tensor | None = None,
) -> Tensor:
    """SPEC §3: ``sum_i sum_c masked_mean(w * (Q_ic(s,a) - y_i)^2)``.

    ``q_pred`` is ``[N, C, B]`` (C critics per member), ``targets`` and ``mask`` are ``[N, B]``
    and ``weight`` (SUNRISE's backup weight) is ``[B]`` or None. Summing over members keeps
    their gradients independent while one optimizer steps them all.
    """
    err = (q_pred - targets.unsqueeze(1)).pow(2)
    if weight is not None:
        err = err * weight
    return masked_mean(err, mask.unsqueeze(1), normalization).sum()


def actor_loss(
    log_pi: Tensor, q: Tensor, alpha: Tensor, mask: Tensor, normalization: str = "mean"
) -> Tensor:
    """SPEC §3: ``sum_n masked_mean(alpha_n log pi_n(a~|s) - Q(s, a~))``, ``a~ ~ pi_n(s)``.

    ``log_pi``, ``q`` and ``mask`` are ``[N, B]``; ``alpha`` is ``[N]`` (held constant here).
    """
    return masked_mean(alpha.unsqueeze(-1) * log_pi - q, mask, normalization).sum()


def optimistic_actor_value(q_base: Tensor, q_all: Tensor, kappa: float, dim: int = 0) -> Tensor:
    """Optimistic actors (issue 25; not in the paper): ``Q + kappa * sigma``.

    ``q_base`` is the value each actor maximises (SPEC §3's ``actor_q``), ``q_all`` every
    critic's value at the same actions with the critics along ``dim``, and ``sigma`` their
    std as in eq. 3 (1/E). The variance is floored at 1e-12 before the square root, so
    that critics that agree exactly give a zero bonus with a finite gradient.
    """
    var = ensemble_mean_var(q_all, dim=dim)[1]
    return q_base + kappa * var.clamp_min(1e-12).sqrt()


def temperature_loss(
    log_alpha: Tensor,
    log_pi: Tensor,
    target_entropy: float,
    mask: Tensor,
    normalization: str = "mean",
) -> Tensor:
    """SAC's temperature loss per member: ``-log alpha_n (log pi_n + target_entropy)``, masked."""
    per_sample = -log_alpha.unsqueeze(-1) * (log_pi + target_entropy).detach()
    return masked_mean(per_sample, mask, normalization).sum()
