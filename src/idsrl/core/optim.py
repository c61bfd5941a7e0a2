"""Adam over parameters that hold several independent runs along their leading axis.

A process that trains S seeds at once (``idsrl train --seeds``) keeps every network of all of
them in one tensor per layer, ``[S * M, ...]`` (M members per seed), so that each layer is one
batched matmul. Each seed still has its own optimizer: :class:`SlotAdam` keeps Adam's moments
per element, as usual, and a step count per seed (slot), and :meth:`SlotAdam.step` takes the
seeds that step. A seed left out is left exactly as it was: parameters, both moments and its
step count, bit for bit (its dynamic UTD stopped while another seed's goes on).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor


def _fused_available(device: torch.device) -> bool:
    """Whether torch has its fused Adam kernel for ``device`` (CUDA; CPU since torch 2.4)."""
    if device.type == "cuda":
        return True
    return tuple(int(v) for v in torch.__version__.split(".")[:2]) >= (2, 4)


class SlotAdam:
    """Adam (Kingma & Ba; ``torch.optim.Adam``'s update without weight decay or amsgrad)
    whose parameters have ``slots`` independent blocks along dimension 0.

    For every slot ``s`` that steps: ``t_s += 1``, ``m <- beta1 m + (1 - beta1) g``,
    ``v <- beta2 v + (1 - beta2) g^2`` and ``p <- p - lr / (1 - beta1^t_s) * m /
    (sqrt(v) / sqrt(1 - beta2^t_s) + eps)``; the other slots keep ``p``, ``m``, ``v`` and ``t_s``.
    """

    def __init__(
        self,
        params: Sequence[Tensor],
        slots: int,
        lr: float,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        fused: bool | None = None,
    ) -> None:
        if slots < 1:
            raise ValueError(f"slots must be >= 1, got {slots}")
        self.params = list(params)
        for p in self.params:
            if p.dim() == 0 or p.shape[0] % slots:
                raise ValueError(
                    f"a parameter of shape {tuple(p.shape)} does not split into {slots} slots "
                    "along its first dimension"
                )
        self.slots = slots
        self._blocks = [p.shape[0] // slots for p in self.params]  # rows of one slot
        self.lr, self.betas, self.eps = lr, betas, eps
        device = self.params[0].device if self.params else torch.device("cpu")
        self.fused = fused if fused is not None else _fused_available(device)
        self.steps = torch.zeros(slots, device=device)  # t_s, float for the powers below
        # t_s again as one 0-d tensor per slot: the fused kernel reads its steps from these.
        self.slot_steps = [torch.zeros((), device=device) for _ in range(slots)]
        self.exp_avg = [torch.zeros_like(p) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in self.params]

    def zero_grad(self, set_to_none: bool = True) -> None:
        for p in self.params:
            if set_to_none:
                p.grad = None
            elif p.grad is not None:
                p.grad.zero_()

    @torch.no_grad()
    def step(self, active: Sequence[bool] | None = None) -> None:
        """One Adam step of the slots where ``active`` (None: all of them).

        With torch's fused Adam kernel (CUDA; CPU since torch 2.4) each stepping slot is one
        call of that kernel on its blocks (views), the very update ``torch.optim.Adam(fused=
        True)`` makes: one slot's numbers are a lone run's, bit for bit. Elsewhere the update
        is written out with per-slot weights (zero for a slot that sits out)."""
        if not self.fused:
            self._step_unfused(active)
            return
        beta1, beta2 = self.betas
        for slot in range(self.slots):
            if active is not None and not active[slot]:
                continue
            rows = [(p, p.grad, m, v, slice(slot * b, (slot + 1) * b))
                    for p, m, v, b in zip(self.params, self.exp_avg, self.exp_avg_sq,
                                          self._blocks, strict=True)
                    if p.grad is not None]  # fmt: skip
            if not rows:
                continue
            step = self.slot_steps[slot]
            step += 1.0
            torch._fused_adam_(
                [p[r] for p, _, _, _, r in rows],
                [g[r] for _, g, _, _, r in rows],
                [m[r] for _, _, m, _, r in rows],
                [v[r] for _, _, _, v, r in rows],
                [],
                [step] * len(rows),
                amsgrad=False, lr=self.lr, beta1=beta1, beta2=beta2, weight_decay=0.0,
                eps=self.eps, maximize=False, grad_scale=None, found_inf=None,
            )  # fmt: skip
            self.steps[slot] = step

    def _step_unfused(self, active: Sequence[bool] | None) -> None:
        beta1, beta2 = self.betas
        device = self.steps.device
        on_mask = torch.ones(self.slots, dtype=torch.bool, device=device)
        if active is not None:
            on_mask = torch.tensor(list(active), dtype=torch.bool, device=device)
        on = on_mask.to(self.steps.dtype)
        self.steps += on
        for slot in range(self.slots):
            self.slot_steps[slot].copy_(self.steps[slot])
        t = self.steps.clamp(min=1.0)  # a slot that never stepped: any t, multiplied by 0
        # Per slot: the moments' weights (0 for a slot that does not step, which keeps m and
        # v exactly: m + 0 * (g - m) = m, v * 1 + 0 * g^2 = v), the step size (0 likewise:
        # p - 0 * u = p) and the bias correction of the second moment.
        w1 = on * (1.0 - beta1)
        keep2 = torch.where(on_mask, beta2, 1.0)
        w2 = on * (1.0 - beta2)
        step_size = torch.where(on_mask, self.lr / (1.0 - beta1**t), 0.0)
        bias2_sqrt = (1.0 - beta2**t).sqrt()
        for p, m, v in zip(self.params, self.exp_avg, self.exp_avg_sq, strict=True):
            if p.grad is None:
                continue
            g = p.grad.reshape(self.slots, -1)
            ps, ms, vs = p.view(self.slots, -1), m.view(self.slots, -1), v.view(self.slots, -1)
            ms.lerp_(g, w1.unsqueeze(1))
            vs.mul_(keep2.unsqueeze(1)).addcmul_(g * w2.unsqueeze(1), g)
            denom = (vs.sqrt() / bias2_sqrt.unsqueeze(1)).add_(self.eps)
            ps.sub_(ms / denom * step_size.unsqueeze(1))

    # --- persistence ----------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        return {
            "steps": self.steps.clone(),
            "exp_avg": [m.clone() for m in self.exp_avg],
            "exp_avg_sq": [v.clone() for v in self.exp_avg_sq],
            "lr": self.lr,
            "betas": self.betas,
            "eps": self.eps,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        device = self.steps.device
        self.steps.copy_(state["steps"].to(device))
        for slot in range(self.slots):
            self.slot_steps[slot].copy_(self.steps[slot])
        for mine, saved in zip(self.exp_avg, state["exp_avg"], strict=True):
            mine.copy_(saved.to(device))
        for mine, saved in zip(self.exp_avg_sq, state["exp_avg_sq"], strict=True):
            mine.copy_(saved.to(device))

    def slot_state(self, slot: int) -> dict[int, dict[str, Tensor]]:
        """Slot ``slot``'s part as the ``"state"`` of a ``torch.optim.Adam`` state dict over
        the slot's blocks of the parameters, in order (a single run's optimizer)."""
        state: dict[int, dict[str, Tensor]] = {}
        for i, (m, v) in enumerate(zip(self.exp_avg, self.exp_avg_sq, strict=True)):
            block = m.shape[0] // self.slots
            rows = slice(slot * block, (slot + 1) * block)
            state[i] = {
                "step": self.steps[slot].detach().cpu().clone(),
                "exp_avg": m[rows].detach().clone(),
                "exp_avg_sq": v[rows].detach().clone(),
            }
        return state

    def load_slot_state(self, slot: int, state: dict[int, dict[str, Tensor]]) -> None:
        """Load the ``"state"`` of a single run's ``torch.optim.Adam`` state dict (over one
        slot's blocks, in parameter order) into slot ``slot``; parameters it never stepped
        get zero moments."""
        steps = {int(s["step"]) for s in state.values()}
        if len(steps) > 1:
            raise ValueError(f"the parameters of one run have different step counts: {steps}")
        with torch.no_grad():
            self.steps[slot] = float(steps.pop()) if steps else 0.0
            self.slot_steps[slot].copy_(self.steps[slot])
            for i, (m, v) in enumerate(zip(self.exp_avg, self.exp_avg_sq, strict=True)):
                block = m.shape[0] // self.slots
                rows = slice(slot * block, (slot + 1) * block)
                saved = state.get(i)
                m[rows] = 0.0 if saved is None else saved["exp_avg"].to(m.device)
                v[rows] = 0.0 if saved is None else saved["exp_avg_sq"].to(v.device)
