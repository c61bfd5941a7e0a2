"""SlotAdam: Adam per slot of a leading axis, with slots left out of a step left exactly."""

from __future__ import annotations

import pytest
import torch

from idsrl.core.optim import SlotAdam


def _params(slots: int, seed: int = 0) -> list[torch.nn.Parameter]:
    g = torch.Generator().manual_seed(seed)
    return [torch.nn.Parameter(torch.randn(slots * 3, 4, 5, generator=g)),
            torch.nn.Parameter(torch.randn(slots * 3, 1, 5, generator=g))]  # fmt: skip


def _grads(params: list[torch.nn.Parameter], seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    for p in params:
        p.grad = torch.randn(p.shape, generator=g)


FUSED = (
    [True, False] if tuple(int(v) for v in torch.__version__.split(".")[:2]) >= (2, 4) else [False]
)


@pytest.mark.parametrize("fused", FUSED)
def test_all_slots_active_is_torch_adam(fused: bool) -> None:
    """Fused: each slot's step is torch's fused Adam kernel on its blocks, so the result is
    ``torch.optim.Adam(fused=True)``'s bit for bit; unfused, the same update to rounding."""
    mine, ref = _params(2), _params(2)
    opt = SlotAdam(mine, slots=2, lr=3e-3, fused=fused)
    torch_opt = torch.optim.Adam(ref, lr=3e-3, fused=fused, foreach=False if not fused else None)
    for k in range(6):
        _grads(mine, k)
        _grads(ref, k)
        opt.step()
        torch_opt.step()
    for a, b in zip(mine, ref, strict=True):
        if fused:
            assert torch.equal(a, b)
        else:
            torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)
    torch_state = torch_opt.state_dict()["state"]
    for slot in range(2):
        for i, saved in opt.slot_state(slot).items():
            rows = slice(slot * 3, slot * 3 + 3)
            assert float(saved["step"]) == 6.0
            torch.testing.assert_close(saved["exp_avg"], torch_state[i]["exp_avg"][rows])
            torch.testing.assert_close(saved["exp_avg_sq"], torch_state[i]["exp_avg_sq"][rows])


@pytest.mark.parametrize("fused", FUSED)
def test_a_slot_left_out_is_unchanged_bit_for_bit_and_resumes_its_own_count(fused: bool) -> None:
    params = _params(3)
    opt = SlotAdam(params, slots=3, lr=1e-2, fused=fused)
    _grads(params, 0)
    opt.step()
    before = [p.detach().clone() for p in params]
    moments = [m.clone() for m in opt.exp_avg] + [v.clone() for v in opt.exp_avg_sq]
    active = [True, False, True]
    for k in range(1, 4):
        _grads(params, k)
        opt.step(active)
    assert opt.steps.tolist() == [4.0, 1.0, 4.0]
    rows = slice(3, 6)
    for p, b in zip(params, before, strict=True):
        assert torch.equal(p.detach()[rows], b[rows])
        assert not torch.equal(p.detach()[:3], b[:3])
    for now, then in zip([*opt.exp_avg, *opt.exp_avg_sq], moments, strict=True):
        assert torch.equal(now[rows], then[rows]) and not torch.equal(now[:3], then[:3])
    # The slot that sat out takes its second step with t = 2: the same as a lone Adam that
    # saw only its two gradients.
    lone = [torch.nn.Parameter(p.detach()[rows].clone()) for p in _params(3)]
    lone_opt = torch.optim.Adam(lone, lr=1e-2, fused=fused, foreach=False if not fused else None)
    for k in (0, 9):
        full = _params(3)
        _grads(full, k)
        for p, f in zip(lone, full, strict=True):
            p.grad = f.grad[rows].clone()  # type: ignore[index]
        lone_opt.step()
    _grads(params, 9)
    opt.step([False, True, False])
    for p, q in zip(params, lone, strict=True):
        if fused:  # the lone Adam's numbers exactly
            assert torch.equal(p.detach()[rows], q.detach())
        else:
            torch.testing.assert_close(p.detach()[rows], q.detach(), rtol=1e-5, atol=1e-6)


def test_slot_state_round_trips_through_a_single_run_adam() -> None:
    params = _params(2)
    opt = SlotAdam(params, slots=2, lr=1e-3)
    for k in range(3):
        _grads(params, k)
        opt.step([True, k != 1])
    other = SlotAdam(_params(2, seed=5), slots=2, lr=1e-3)
    for slot in (1, 0):
        other.load_slot_state(slot, opt.slot_state(slot))
    assert other.steps.tolist() == [3.0, 2.0]
    for a, b in zip([*opt.exp_avg, *opt.exp_avg_sq], [*other.exp_avg, *other.exp_avg_sq],
                    strict=True):  # fmt: skip
        assert torch.equal(a, b)
    # A slot's state loads into torch.optim.Adam over that slot's blocks.
    single = [torch.nn.Parameter(p.detach()[3:].clone()) for p in params]
    adam = torch.optim.Adam(single, lr=1e-3)
    template = adam.state_dict()
    adam.load_state_dict({"state": opt.slot_state(1), "param_groups": template["param_groups"]})
    assert float(adam.state_dict()["state"][0]["step"]) == 2.0
    with pytest.raises(ValueError, match="does not split into 2 slots"):
        SlotAdam([torch.nn.Parameter(torch.zeros(3, 2))], slots=2, lr=1e-3)
