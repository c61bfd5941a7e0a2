"""Ensembles of MLPs with a leading member axis: one batched matmul per layer for all members."""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


class EnsembleMLP(nn.Module):
    """``E`` independent ReLU MLPs whose layers are ``[E, in, out]`` tensors.

    ``forward(x)`` takes ``x`` of shape ``[E, B, in]`` (or ``[1, B, in]``, broadcast) and
    returns ``[E, B, out]``. ``index`` selects a subset of the members (the weights are
    gathered, so only the chosen members are computed); ``params`` substitutes parameter
    tensors (e.g. detached ones, so an actor loss does not train the critic).
    ``matmul_dtype`` is the precision of the hidden-to-hidden layers (``Config.matmul_dtype``):
    their inputs, weights and biases are cast to it and their outputs cast back to float32
    before the output layer. The first and the output layer stay float32.
    """

    def __init__(
        self,
        members: int,
        in_dim: int,
        out_dim: int,
        hidden: Sequence[int],
        generator: torch.Generator | None = None,
        matmul_dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__()
        self.members = members
        self.matmul_dtype = matmul_dtype
        sizes = [in_dim, *hidden, out_dim]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in itertools.pairwise(sizes):
            # nn.Linear's default init, drawn independently for every member.
            bound = 1.0 / math.sqrt(fan_in)
            w = (torch.rand(members, fan_in, fan_out, generator=generator) * 2 - 1) * bound
            b = (torch.rand(members, 1, fan_out, generator=generator) * 2 - 1) * bound
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))
        self._flat: tuple[Tensor, ...] | None = None
        self._frozen: tuple[Tensor, ...] | None = None

    def flat_parameters(self) -> tuple[Tensor, ...]:
        """All weights, then all biases (the order of :meth:`parameters`), cached.

        ``list(self.parameters())`` walks the module tree, ~10 us per call, several times per
        update; the cache is dropped whenever the module is moved or cast (``_apply``).
        """
        if self._flat is None:
            self._flat = tuple(self.parameters())
        return self._flat

    def frozen_parameters(self) -> tuple[Tensor, ...]:
        """Detached views of :meth:`flat_parameters` (same storage, so always current)."""
        if self._frozen is None:
            self._frozen = tuple(p.detach() for p in self.flat_parameters())
        return self._frozen

    def _apply(self, fn: Any, recurse: bool = True) -> Any:
        self._flat = self._frozen = None
        return super()._apply(fn, recurse)

    def forward(
        self,
        x: Tensor,
        index: Tensor | None = None,
        params: Sequence[Tensor] | None = None,
    ) -> Tensor:
        tensors = self.flat_parameters() if params is None else params
        layers = len(self.weights)
        weights, biases = tensors[:layers], tensors[layers:]
        members = self.members if index is None else index.shape[0]
        if x.shape[0] != members:
            x = x.expand(members, *x.shape[1:])
        low = self.matmul_dtype
        for layer, (w, b) in enumerate(zip(weights, biases, strict=True)):
            if index is not None:
                w, b = w[index], b[index]
            if low != w.dtype and 0 < layer < layers - 1:
                # Autograd casts the gradients back, so the float32 weights train as usual.
                x, w, b = x.to(low), w.to(low), b.to(low)
            elif x.dtype != w.dtype:
                x = x.to(w.dtype)
            # baddbmm (the bias enters the matmul's output pass), then the ReLU in place on
            # its fresh output: one buffer per layer (docs/performance.md). Autograd-safe:
            # baddbmm's backward needs its inputs, not its output, and ReLU's only its output.
            x = torch.baddbmm(b, x, w)
            if layer < layers - 1:
                x = x.relu_()
        return x


class EnsembleActor(nn.Module):
    """``N`` tanh-squashed Gaussian policies; outputs are in ``[-1, 1]^A``."""

    def __init__(
        self,
        members: int,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int],
        generator: torch.Generator | None = None,
        matmul_dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__()
        self.act_dim = act_dim
        self.net = EnsembleMLP(members, obs_dim, 2 * act_dim, hidden, generator, matmul_dtype)

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """``obs`` ``[B, obs]`` or ``[N, B, obs]`` -> ``(mean, log_std)``, each ``[N, B, A]``."""
        if obs.dim() == 2:
            obs = obs.unsqueeze(0)
        out = self.net(obs)
        mean, log_std = out.split(self.act_dim, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)


class EnsembleCritic(nn.Module):
    """``E`` Q-networks ``Q(s, a)``; ``E = N * critics_per_member``, member-major order."""

    def __init__(
        self,
        critics: int,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int],
        generator: torch.Generator | None = None,
        matmul_dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__()
        self.net = EnsembleMLP(critics, obs_dim + act_dim, 1, hidden, generator, matmul_dtype)

    def forward(
        self,
        obs: Tensor,
        act: Tensor,
        index: Tensor | None = None,
        params: Sequence[Tensor] | None = None,
    ) -> Tensor:
        """``obs`` ``[B, obs]`` or ``[E, B, obs]``; ``act`` ``[E, B, A]`` -> Q ``[E, B]``."""
        if obs.dim() == 2:
            obs = obs.unsqueeze(0)
        obs = obs.expand(act.shape[0], *obs.shape[1:])
        return self.net(torch.cat([obs, act], dim=-1), index, params).squeeze(-1)


@torch.no_grad()
def polyak_update(target: Sequence[Tensor], online: Sequence[Tensor], tau: float) -> None:
    """``target <- (1 - tau) target + tau online``, fused over all tensors."""
    torch._foreach_lerp_(list(target), list(online), tau)
