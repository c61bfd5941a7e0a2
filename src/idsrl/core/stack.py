"""The autograd function of a whole ReLU stack of an ensemble MLP: the forward pass and a
hand-written backward (see :mod:`idsrl.core.nets` for why), each product at the precision the
caller chose (float32, oneDNN's implicit bfloat16, or explicit bfloat16 tensors)."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

from idsrl.core import precision

_threshold_backward_ = torch.ops.aten.threshold_backward.grad_input


def _input_grad(g: Tensor, w: Tensor, dtype: torch.dtype) -> Tensor:
    """``g @ w^T`` in ``dtype``: the gradient of a layer ``x @ w`` with respect to ``x``.

    For a 1-wide layer (``w`` ``[E, in, 1]``) it is the broadcast product ``g * w^T``, one
    elementwise pass that also casts, instead of an outer-product bmm with ``K = 1``.
    """
    if w.shape[-1] == 1:
        out = torch.empty((*g.shape[:-1], w.shape[1]), dtype=dtype, device=g.device)
        return torch.mul(g, w.transpose(1, 2), out=out)
    grad = torch.bmm(g.to(w.dtype), w.transpose(1, 2))
    return grad if grad.dtype == dtype else grad.to(dtype)


class StackFunction(torch.autograd.Function):
    """``relu(...relu(x @ W_0 + b_0)...) @ W_last + b_last`` for ``[E, B, in]`` inputs.

    ``implicit``: run the products at oneDNN's bfloat16 precision. Arguments after it: the
    master weights, the master biases (float32, they receive the gradients), then the
    weights and biases the products use (``layers`` each; the master tensors themselves,
    detached, or their bfloat16 shadows for all but the last layer).
    """

    @staticmethod
    def forward(ctx: Any, x: Tensor, layers: int, implicit: bool, *tensors: Tensor) -> Tensor:
        compute_w = tensors[2 * layers : 3 * layers]
        compute_b = tensors[3 * layers :]
        inputs: list[Tensor] = []  # what every layer multiplied, in its own precision
        masks: list[Tensor] = []  # every ReLU's output, in the precision it ran in
        h = x
        for layer, (w, b) in enumerate(zip(compute_w, compute_b, strict=True)):
            if h.dtype != w.dtype:
                h = h.to(w.dtype)
            inputs.append(h)
            # float32 tensors: bmm then the bias in place, measured 4% faster per ids step
            # than baddbmm (its broadcast copy of the bias into the fresh output costs a
            # pass). bfloat16 tensors: baddbmm, which adds the bias before the one rounding.
            with precision.onednn_bf16(implicit):
                full = w.dtype == torch.float32
                h = torch.bmm(h, w).add_(b) if full else torch.baddbmm(b, h, w)
            if layer < layers - 1:
                h = h.relu_()
                masks.append(h)
        ctx.layers = layers
        ctx.implicit = implicit
        ctx.x_dtype = x.dtype
        ctx.param_dtype = tensors[0].dtype
        ctx.save_for_backward(*inputs, *masks, *compute_w)
        return h

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad_out: Tensor) -> tuple[Tensor | None, ...]:
        with precision.onednn_bf16(ctx.implicit):
            return StackFunction._backward(ctx, grad_out)

    @staticmethod
    def _backward(ctx: Any, grad_out: Tensor) -> tuple[Tensor | None, ...]:
        layers: int = ctx.layers
        saved = ctx.saved_tensors
        inputs, masks = saved[:layers], saved[layers : 2 * layers - 1]
        compute_w = saved[2 * layers - 1 :]
        needs = ctx.needs_input_grad
        grad_w: list[Tensor | None] = [None] * layers
        grad_b: list[Tensor | None] = [None] * layers
        grad_x: Tensor | None = None
        g = grad_out
        for layer in reversed(range(layers)):
            a, w = inputs[layer], compute_w[layer]
            if g.dtype != w.dtype:
                g = g.to(w.dtype)
            if needs[3 + layer]:
                gw = torch.bmm(a.transpose(1, 2), g)
                grad_w[layer] = gw.to(ctx.param_dtype)
            if needs[3 + layers + layer]:
                grad_b[layer] = g.sum(1, keepdim=True).to(ctx.param_dtype)
            if layer == 0:
                if needs[0]:
                    grad_x = _input_grad(g, w, ctx.x_dtype)
                break
            # The gradient at the previous ReLU's output, in that ReLU's precision, then its
            # backward in place (the buffer is this function's own).
            mask = masks[layer - 1]
            g = _input_grad(g, w, mask.dtype)
            _threshold_backward_(g, mask, 0, grad_input=g)
        return (grad_x, None, None, *grad_w, *grad_b, *([None] * (2 * layers)))
