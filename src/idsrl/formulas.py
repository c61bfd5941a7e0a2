"""Every formula of the SPEC as one plain function of tensors.

Equation numbers refer to the paper (Chen et al., ICASSP 2022, ``shared/paper.md``); section
numbers to ``shared/SPEC.md``. Shapes use ``E`` for the ensemble axis (members or critics),
``K`` for candidate actions, ``N`` for members and ``B`` for the batch.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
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
    log_det = 2.0 * (_LOG2 - pre_tanh - F.softplus(-2.0 * pre_tanh))
    return (gaussian - log_det).sum(-1)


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
