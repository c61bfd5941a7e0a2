"""Ensembles of MLPs with a leading member axis: one batched matmul per layer for all members.

The forward and backward passes of a whole ReLU stack are one autograd function
(:class:`idsrl.core.stack.StackFunction`) with a hand-written backward, so that the precision of
every matrix product, the buffers and the skinny products are chosen here rather than by
autograd:

- ``matmul_dtype`` float32: every layer in float32. ReLU's backward runs in place on the
  gradient buffer this function owns, and a 1-wide output layer's input gradient is an
  elementwise product, not a ``K = 1`` outer-product ``bmm`` (slow in MKL).
- ``matmul_dtype`` bfloat16 has two implementations, chosen by one capability probe
  (:func:`idsrl.core.precision.implicit_bf16_rounds`: does oneDNN on this CPU really round a
  float32 product to bfloat16?):

  - on a CPU where the probe passes (AMX or AVX512-BF16 in practice), *implicit*
    (``bf16-implicit``): every tensor stays float32 and every product of this function runs
    under oneDNN's bfloat16 precision for float32 matmuls
    (``torch.backends.mkldnn.matmul.fp32_precision = "bf16"``, set only inside this
    function's forward and backward): the inputs of each product are rounded to bfloat16,
    products and accumulation are float32, the result is float32. oneDNN rounds while it
    packs the operands, so no cast is a separate pass over memory. Measured faster than the
    explicit path on an AMX CPU (docs/performance.md).
  - elsewhere (CUDA, and CPUs where oneDNN would silently compute float32, such as AVX2 or
    AVX512F-only x86), *explicit* (``bf16-explicit``): every layer but the output layer
    multiplies bfloat16 tensors, with bfloat16 activations (ReLU and its backward
    included); the output layer and its accumulation stay float32. The bfloat16 weights are
    *shadows*, cast once per optimizer step (:meth:`EnsembleMLP.refresh_shadow`, which the
    learner calls after every ``step()``), not on every forward. On a CPU without bfloat16
    units these products run in software, far slower than float32.

  Either way the master weights, their gradients, the optimizer state, losses and targets
  are float32.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from idsrl.core import precision
from idsrl.core.stack import StackFunction

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


def _refresh_after_load(module: nn.Module, incompatible_keys: Any) -> None:
    """``load_state_dict`` post-hook: the loaded masters need fresh bfloat16 shadows."""
    assert isinstance(module, EnsembleMLP)
    module.refresh_shadow()


class EnsembleMLP(nn.Module):
    """``E`` independent ReLU MLPs whose layers are ``[E, in, out]`` tensors.

    ``forward(x)`` takes ``x`` of shape ``[E, B, in]`` (or ``[1, B, in]``, broadcast) and
    returns ``[E, B, out]``. ``index`` selects a subset of the members (the weights are
    gathered, so only the chosen members are computed); ``frozen`` computes with the same
    weights but gives them no gradient (an actor loss through the critic).

    ``matmul_dtype`` (``Config.matmul_dtype``) is the precision of the products, and
    ``implementation`` how bfloat16 is done (see the module docstring): ``"auto"`` (implicit
    where the probe passes, explicit elsewhere), ``"implicit"`` (refused where the probe
    fails: it would compute float32) or ``"explicit"``.
    In the explicit implementation with ``shadow`` (the default) the module keeps bfloat16
    copies of the weights and biases of every layer but the last, refreshed by
    :meth:`refresh_shadow`; without it (the target critics, changed by Polyak steps and used
    through member subsets) they are cast from the masters on every forward.
    """

    def __init__(
        self,
        members: int,
        in_dim: int,
        out_dim: int,
        hidden: Sequence[int],
        generator: torch.Generator | None = None,
        matmul_dtype: torch.dtype = torch.float32,
        shadow: bool = True,
        implementation: str = "auto",
    ) -> None:
        super().__init__()
        self.members = members
        self.matmul_dtype = matmul_dtype
        self.layers = len(hidden) + 1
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
        self._keep_shadow = shadow
        self._shadow: tuple[Tensor, ...] | None = None
        self._implicit = False
        self.register_load_state_dict_post_hook(_refresh_after_load)
        self.set_implementation(implementation)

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

    def precision_mode(self) -> str:
        """``"float32"``, ``"bf16-implicit"`` or ``"bf16-explicit"`` on the current device
        (:data:`idsrl.core.precision.PRECISION_MODES`); ``auto`` decides by
        :func:`idsrl.core.precision.precision_mode`, the one capability probe."""
        if self.matmul_dtype == torch.float32:
            return "float32"
        if self.implementation != "auto":
            return f"bf16-{self.implementation}"
        return precision.precision_mode("bfloat16", self.weights[0].device)

    def _low_layer(self, layer: int) -> bool:
        """Whether ``layer``'s products take bfloat16 tensors (explicit bfloat16 only)."""
        return (
            not self._implicit and self.matmul_dtype != torch.float32 and (layer < self.layers - 1)
        )

    def _cast(self, tensors: Sequence[Tensor]) -> tuple[Tensor, ...]:
        """The weights, then the biases, the products use (explicit bfloat16: all layers
        but the last cast; otherwise the tensors themselves)."""
        if self.matmul_dtype == torch.float32 or self._implicit:
            return tuple(tensors)
        n = self.layers
        return tuple(
            t.to(self.matmul_dtype) if self._low_layer(i % n) else t for i, t in enumerate(tensors)
        )

    def set_implementation(self, implementation: str) -> None:
        """Choose how bfloat16 runs (``"auto"``, ``"implicit"``, ``"explicit"``) and set up
        the shadows the choice needs; also re-run after the module moves (``_apply``)."""
        if implementation not in ("auto", "implicit", "explicit"):
            raise ValueError(f"unknown bfloat16 implementation {implementation!r}")
        on_cpu = self.weights[0].device.type == "cpu"
        if (implementation == "implicit" and self.matmul_dtype != torch.float32
                and not (on_cpu and precision.implicit_bf16_rounds())):  # fmt: skip
            raise ValueError(
                "the implicit bfloat16 implementation needs a CPU whose oneDNN rounds float32 "
                "matmuls to bfloat16 (idsrl.core.precision.implicit_bf16_rounds is False here: it "
                "would compute float32); use 'explicit' or 'auto'"
            )
        self.implementation = implementation
        mode = self.precision_mode()
        self._implicit = mode == "bf16-implicit"
        keep = self._keep_shadow and mode == "bf16-explicit"
        with torch.no_grad():
            self._shadow = self._cast(self.frozen_parameters()) if keep else None

    @torch.no_grad()
    def refresh_shadow(self) -> None:
        """Copy the master weights into their bfloat16 shadows (after every optimizer step).

        A no-op without shadows (float32, the implicit implementation, the target critics).
        Called by the learner after each ``step()`` of this module's optimizer and after
        loading a state dict.
        """
        if self._shadow is None:
            return
        n = self.layers
        pairs = [(s, m) for i, (s, m) in enumerate(zip(self._shadow, self.frozen_parameters(),
                                                          strict=True))
                 if self._low_layer(i % n)]  # fmt: skip
        torch._foreach_copy_([s for s, _ in pairs], [m for _, m in pairs])

    def shadow(self) -> tuple[Tensor, ...] | None:
        """The tensors the products use when no subset is taken (None without shadows)."""
        return self._shadow

    def _apply(self, fn: Any, recurse: bool = True) -> Any:
        self._flat = self._frozen = self._shadow = None
        out = super()._apply(fn, recurse)
        self.set_implementation(self.implementation)  # the device may have changed
        return out

    def forward(self, x: Tensor, index: Tensor | None = None, frozen: bool = False) -> Tensor:
        masters = self.frozen_parameters() if frozen else self.flat_parameters()
        members = self.members if index is None else index.shape[0]
        if x.shape[0] != members:
            x = x.expand(members, *x.shape[1:])
        if index is None:
            compute = self._shadow
            if compute is None:
                compute = self._cast(self.frozen_parameters())
        else:
            masters = tuple(t[index] for t in masters)
            compute = self._cast([t.detach() for t in masters])
        out = StackFunction.apply(x, self.layers, self._implicit, *masters, *compute)
        return out

    def reference_forward(
        self, x: Tensor, index: Tensor | None = None, frozen: bool = False
    ) -> Tensor:
        """The same function as :meth:`forward` through plain autograd ops, casting on every
        call (the explicit bfloat16 numerics, whatever the device): the path ``torch.compile``
        traces (``Config.compile``) and the tests' oracle."""
        tensors = self.frozen_parameters() if frozen else self.flat_parameters()
        members = self.members if index is None else index.shape[0]
        if x.shape[0] != members:
            x = x.expand(members, *x.shape[1:])
        n = self.layers
        for layer, (w, b) in enumerate(zip(tensors[:n], tensors[n:], strict=True)):
            if index is not None:
                w, b = w[index], b[index]
            if self.matmul_dtype != torch.float32 and layer < n - 1:
                w, b = w.to(self.matmul_dtype), b.to(self.matmul_dtype)
            x = torch.baddbmm(b, x.to(w.dtype), w)
            if layer < n - 1:
                x = torch.relu(x)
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
        reference: bool = False,
    ) -> None:
        super().__init__()
        self.act_dim = act_dim
        self.net = EnsembleMLP(members, obs_dim, 2 * act_dim, hidden, generator, matmul_dtype)
        self._forward = self.net.reference_forward if reference else self.net

    def forward(self, obs: Tensor, index: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """``obs`` ``[B, obs]`` or ``[N, B, obs]`` -> ``(mean, log_std)``, each ``[N, B, A]``;
        with ``index`` the policies of those members only (``N = len(index)``)."""
        if obs.dim() == 2:
            obs = obs.unsqueeze(0)
        out = self._forward(obs, index)
        mean, log_std = out.split(self.act_dim, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)


class EnsembleCritic(nn.Module):
    """``E`` Q-networks ``Q(s, a)``; ``E = N * critics_per_member``, member-major order.

    ``prior_scale`` beta > 0 (``Config.critic_prior_scale``): randomized prior functions
    (Osband, Aslanides and Cassirer, NeurIPS 2018). Critic ``k`` computes ``Q_k = f_k + beta *
    p_k``, where ``f_k`` is the trained MLP (:attr:`net`) and ``p_k`` (:attr:`prior`) an MLP of
    the same shapes, randomly initialised from ``prior_generator`` (its own weights for every
    critic) and never trained: its tensors take no gradient, are not in :attr:`net`'s
    parameters (what the optimizer and Polyak see) and are saved in the state dict. The
    gradient of ``Q_k`` with respect to the *action* does go through ``p_k`` (an actor
    maximises the whole ``Q_k``). The prior always runs in float32 (it is small), whatever
    ``matmul_dtype``. ``beta = 0`` (the default) builds no prior and draws nothing.
    """

    def __init__(
        self,
        critics: int,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int],
        generator: torch.Generator | None = None,
        matmul_dtype: torch.dtype = torch.float32,
        shadow: bool = True,
        reference: bool = False,
        prior_scale: float = 0.0,
        prior_generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        if prior_scale < 0:
            raise ValueError(f"prior_scale must be >= 0, got {prior_scale}")
        self.net = EnsembleMLP(
            critics, obs_dim + act_dim, 1, hidden, generator, matmul_dtype, shadow
        )
        self._forward = self.net.reference_forward if reference else self.net
        self.prior_scale = float(prior_scale)
        self.prior: EnsembleMLP | None = None
        if prior_scale > 0:
            self.prior = EnsembleMLP(critics, obs_dim + act_dim, 1, hidden, prior_generator,
                                     torch.float32, shadow=False)  # fmt: skip
            self.prior.requires_grad_(False)
        # Not a module attribute (as ``_forward`` is), so the state dict holds the prior once.
        self._prior_reference = reference

    def forward(
        self, obs: Tensor, act: Tensor, index: Tensor | None = None, frozen: bool = False
    ) -> Tensor:
        """``obs`` ``[B, obs]`` or ``[E, B, obs]``; ``act`` ``[E, B, A]`` -> Q ``[E, B]``
        (``index``: those critics only, and their priors)."""
        if obs.dim() == 2:
            obs = obs.unsqueeze(0)
        obs = obs.expand(act.shape[0], *obs.shape[1:])
        x = torch.cat([obs, act], dim=-1)
        q = self._forward(x, index, frozen).squeeze(-1)
        if self.prior is not None:
            prior = self.prior.reference_forward if self._prior_reference else self.prior
            p = prior(x, index, True).squeeze(-1)
            q = q + self.prior_scale * p
        return q


@torch.no_grad()
def polyak_update(target: Sequence[Tensor], online: Sequence[Tensor], tau: float) -> None:
    """``target <- (1 - tau) target + tau online``, fused over all tensors."""
    torch._foreach_lerp_(list(target), list(online), tau)
