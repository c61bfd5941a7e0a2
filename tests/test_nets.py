"""The ensemble MLP's fused forward/backward, its bfloat16 implementations, and ``auto``."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from idsrl import resources
from idsrl.buffer import ReplayBuffer
from idsrl.config import Config, resolve
from idsrl.learner import EnsembleLearner
from idsrl.nets import EnsembleMLP, onednn_bf16_available

IMPLEMENTATIONS = ["explicit"] + (["implicit"] if onednn_bf16_available() else [])


def _inputs(members: int, rows: int, width: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(members, rows, width, generator=g)


def _grads(
    net: EnsembleMLP, forward: Callable[..., torch.Tensor], x: torch.Tensor, **kw: Any
) -> tuple[torch.Tensor, list[torch.Tensor | None], torch.Tensor | None]:
    """Output, parameter gradients and input gradient of a fixed random loss."""
    net.zero_grad(set_to_none=True)
    x = x.detach().requires_grad_(True)
    out = forward(x, **kw)
    weight = torch.linspace(-1, 1, out.numel()).view_as(out)
    (out * weight).sum().backward()
    return out.detach(), [p.grad for p in net.parameters()], x.grad


@pytest.mark.parametrize("out_dim", [1, 3])
def test_fused_stack_passes_gradcheck_in_float64(out_dim: int) -> None:
    net = EnsembleMLP(2, 3, out_dim, (4, 5), torch.Generator().manual_seed(0)).double()
    x = _inputs(2, 6, 3).double().requires_grad_(True)
    params = tuple(net.parameters())

    def fn(x: torch.Tensor, *p: torch.Tensor) -> torch.Tensor:
        return net(x)

    assert torch.autograd.gradcheck(fn, (x, *params))


@pytest.mark.parametrize("out_dim", [1, 6])
@pytest.mark.parametrize("hidden", [(16,), (16, 16), (16, 8, 16)])
def test_float32_fused_stack_equals_plain_autograd(out_dim: int, hidden: tuple[int, ...]) -> None:
    net = EnsembleMLP(3, 5, out_dim, hidden, torch.Generator().manual_seed(1))
    x = _inputs(3, 7, 5)
    out, grads, gx = _grads(net, net, x)
    ref, ref_grads, ref_gx = _grads(net, net.reference_forward, x)
    torch.testing.assert_close(out, ref, rtol=1e-6, atol=1e-6)
    assert gx is not None and ref_gx is not None
    torch.testing.assert_close(gx, ref_gx, rtol=1e-5, atol=1e-6)
    for a, b in zip(grads, ref_grads, strict=True):
        assert a is not None and b is not None
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_frozen_gives_no_parameter_gradients_and_index_computes_the_subset() -> None:
    net = EnsembleMLP(4, 5, 1, (8, 8), torch.Generator().manual_seed(2))
    x = _inputs(4, 3, 5)
    out, grads, gx = _grads(net, net, x, frozen=True)
    assert all(g is None for g in grads) and gx is not None
    index = torch.tensor([3, 1])
    with torch.no_grad():
        sub = net(x[index], index=index)
    torch.testing.assert_close(sub, out[index])


def _bf16_net(implementation: str, out_dim: int = 1) -> tuple[EnsembleMLP, EnsembleMLP]:
    full = EnsembleMLP(3, 5, out_dim, (32, 32), torch.Generator().manual_seed(3))
    low = EnsembleMLP(3, 5, out_dim, (32, 32), None, torch.bfloat16, True, implementation)
    low.load_state_dict(full.state_dict())
    return full, low


@pytest.mark.parametrize("implementation", IMPLEMENTATIONS)
@pytest.mark.parametrize("out_dim", [1, 6])
def test_bfloat16_matches_float32_to_bfloat16_rounding(implementation: str, out_dim: int) -> None:
    full, low = _bf16_net(implementation, out_dim)
    assert low.precision_mode() == implementation
    x = _inputs(3, 16, 5)
    out, grads, gx = _grads(full, full, x)
    out_low, grads_low, gx_low = _grads(low, low, x)
    assert out_low.dtype == torch.float32 and not torch.equal(out, out_low)  # bf16 really ran
    torch.testing.assert_close(out_low, out, rtol=2e-2, atol=2e-2)
    pairs = [*zip(grads, grads_low, strict=True), (gx, gx_low)]
    for a, b in pairs:
        assert a is not None and b is not None and b.dtype == torch.float32
        cos = torch.nn.functional.cosine_similarity(a.flatten(), b.flatten(), dim=0)
        # bfloat16 keeps ~3 significant digits; through three layers, ReLU flips included,
        # the gradients of this 32-wide net differ by 0.1-6% (measured), a wrong one by ~100%.
        assert cos > 0.995
        assert (a - b).norm() <= 0.1 * a.norm()


def test_explicit_bfloat16_equals_its_plain_autograd_version() -> None:
    _, low = _bf16_net("explicit")
    x = _inputs(3, 16, 5)
    out, grads, gx = _grads(low, low, x)
    ref, ref_grads, ref_gx = _grads(low, low.reference_forward, x)
    # The same bfloat16 products; only where the gradients are rounded to bfloat16 differs.
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-5)
    for a, b in [*zip(grads, ref_grads, strict=True), (gx, ref_gx)]:
        assert a is not None and b is not None
        torch.testing.assert_close(a, b, rtol=2e-2, atol=2e-3)


class _Products(TorchDispatchMode):
    """Records every matrix product: the dtype of its inputs and oneDNN's fp32 precision."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: list[tuple[torch.dtype, str]] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):  # type: ignore[no-untyped-def]
        if func.__name__.startswith(("bmm", "baddbmm")):
            precision = torch.backends.mkldnn.matmul.fp32_precision  # type: ignore[attr-defined]
            self.seen.append((args[1].dtype, precision))
        return func(*args, **(kwargs or {}))


def test_explicit_bfloat16_runs_all_but_the_output_layer_on_bfloat16_tensors() -> None:
    _, low = _bf16_net("explicit")
    with _Products() as products:
        low(_inputs(3, 4, 5))
    assert [d for d, _ in products.seen] == [torch.bfloat16, torch.bfloat16, torch.float32]


@pytest.mark.skipif(not onednn_bf16_available(), reason="needs a CPU with oneDNN bfloat16")
def test_implicit_bfloat16_runs_every_product_at_onednn_bf16_precision_and_restores_it() -> None:
    _, low = _bf16_net("implicit")
    before = torch.backends.mkldnn.matmul.fp32_precision  # type: ignore[attr-defined]
    with _Products() as products:
        _grads(low, low, _inputs(3, 4, 5))
    # 3 forward products, then the backward's weight and input gradients.
    assert len(products.seen) >= 3
    assert all(d == torch.float32 and p == "bf16" for d, p in products.seen)
    assert torch.backends.mkldnn.matmul.fp32_precision == before  # type: ignore[attr-defined]
    assert low.shadow() is None  # no bfloat16 copies to keep


def _learner(implementation: str, algo: str = "ids") -> tuple[EnsembleLearner, ReplayBuffer]:
    config = resolve(Config(algo=algo, num_members=3, hidden_sizes=(16, 16), batch_size=8,  # type: ignore[arg-type]
                            learning_starts=0, steps=10, buffer_size=64, seed=4,
                            matmul_dtype="bfloat16"))  # fmt: skip
    learner = EnsembleLearner(config, 3, 2, torch.device("cpu"))
    for module in (learner.actor.net, learner.critic.net, learner.target_critic.net):
        module.set_implementation(implementation)
    assert config.num_members is not None and config.bootstrap_prob is not None
    buf = ReplayBuffer(64, 3, 2, config.num_members, config.bootstrap_prob, learner.device, 0)
    g = torch.Generator().manual_seed(5)
    for _ in range(32):
        buf.add(torch.randn(3, generator=g).numpy(), (torch.rand(2, generator=g) * 2 - 1).numpy(),
                float(torch.randn((), generator=g)), torch.randn(3, generator=g).numpy(),
                False, False)  # fmt: skip
    return learner, buf


def _shadow_is_the_cast_of_the_masters(net: EnsembleMLP) -> bool:
    shadow = net.shadow()
    assert shadow is not None
    n = net.layers
    for i, (s, m) in enumerate(zip(shadow, net.flat_parameters(), strict=True)):
        expected = m.detach() if i % n == n - 1 else m.detach().to(torch.bfloat16)
        if s.dtype != expected.dtype or not torch.equal(s, expected):
            return False
    return True


@pytest.mark.parametrize("implementation", IMPLEMENTATIONS)
def test_bfloat16_keeps_float32_masters_and_optimizer_state(implementation: str) -> None:
    learner, buf = _learner(implementation)
    for _ in range(3):
        learner.update(buf)
    for module in (learner.actor, learner.critic, learner.target_critic):
        assert all(p.dtype == torch.float32 for p in module.parameters())
    for opt in (learner.actor_opt, learner.critic_opt, learner.alpha_opt):
        for state in opt.state.values():
            assert state["exp_avg"].dtype == state["exp_avg_sq"].dtype == torch.float32


def test_explicit_shadows_equal_the_cast_of_the_masters_after_every_step() -> None:
    learner, buf = _learner("explicit")
    nets = (learner.actor.net, learner.critic.net)
    assert all(_shadow_is_the_cast_of_the_masters(net) for net in nets)
    assert learner.target_critic.net.shadow() is None  # cast on the fly (Polyak, subsets)
    for _ in range(4):
        learner.update(buf)
        assert all(_shadow_is_the_cast_of_the_masters(net) for net in nets)
    # Loading a state dict refreshes them too.
    other, _ = _learner("explicit")
    other.load_state_dict(learner.state_dict())
    assert all(_shadow_is_the_cast_of_the_masters(net) for net in (other.actor.net,
                                                                    other.critic.net))  # fmt: skip
    for a, b in zip(other.critic.net.shadow() or (), learner.critic.net.shadow() or (),
                    strict=True):  # fmt: skip
        assert torch.equal(a, b)


class _Casts(TorchDispatchMode):
    """Shapes of every cast to bfloat16."""

    def __init__(self) -> None:
        super().__init__()
        self.shapes: list[tuple[int, ...]] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):  # type: ignore[no-untyped-def]
        out = func(*args, **(kwargs or {}))
        if func.__name__.startswith("_to_copy") and out.dtype == torch.bfloat16:
            self.shapes.append(tuple(out.shape))
        return out


def test_explicit_casts_no_online_weight_per_forward() -> None:
    learner, buf = _learner("explicit")  # N = 3 critics, target subset of 2
    learner.update(buf)
    with _Casts() as casts:
        learner.update(buf)
    online = {(3, 16, 16), (3, 5, 16), (3, 3, 16)}  # critic and actor weights of all members
    assert not online & set(casts.shapes), casts.shapes
    assert (2, 16, 16) in casts.shapes  # the target subset's weights, cast on the fly


# --- auto ---------------------------------------------------------------------------------


def test_auto_resolves_per_device(monkeypatch: pytest.MonkeyPatch) -> None:
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    monkeypatch.setattr(resources, "cpu_has_bf16_units", lambda: True)
    assert resources.resolve_matmul_dtype("auto", cpu) == "bfloat16"
    monkeypatch.setattr(resources, "cpu_has_bf16_units", lambda: False)
    assert resources.resolve_matmul_dtype("auto", cpu) == "float32"
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda device=None: (8, 0))
    assert resources.resolve_matmul_dtype("auto", cuda) == "bfloat16"
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda device=None: (7, 5))
    assert resources.resolve_matmul_dtype("auto", cuda) == "float32"
    assert resources.resolve_matmul_dtype("auto", torch.device("mps")) == "float32"
    for name in ("float32", "bfloat16"):
        assert resources.resolve_matmul_dtype(name, cpu) == name


@pytest.mark.parametrize(
    ("amx", "avx512", "expected"), [(True, False, True), (False, True, True), (False, False, False)]
)
def test_cpu_bf16_probe_reads_torchs_probes(
    monkeypatch: pytest.MonkeyPatch, amx: bool, avx512: bool, expected: bool
) -> None:
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512, raising=False)
    resources.cpu_has_bf16_units.cache_clear()
    try:
        assert resources.cpu_has_bf16_units() is expected
    finally:
        resources.cpu_has_bf16_units.cache_clear()


def test_cpu_bf16_probe_falls_back_to_cpuinfo(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.delattr(torch.cpu, "_is_amx_tile_supported", raising=False)
    monkeypatch.delattr(torch.cpu, "_is_avx512_bf16_supported", raising=False)
    cpuinfo = tmp_path / "cpuinfo"
    real_path = Path

    def fake_path(name: str) -> Path:
        return cpuinfo if name == "/proc/cpuinfo" else real_path(name)

    monkeypatch.setattr(resources, "Path", fake_path)
    for flags, expected in [("fpu avx512f amx_bf16 amx_tile", True), ("fpu avx2", False)]:
        cpuinfo.write_text(f"flags\t\t: {flags}\n")
        resources.cpu_has_bf16_units.cache_clear()
        try:
            assert resources.cpu_has_bf16_units() is expected
        finally:
            resources.cpu_has_bf16_units.cache_clear()


def _tiny(out: Path, **changes: Any) -> Config:
    return Config(algo="ids", env="Pendulum-v1", steps=40, learning_starts=20, eval_every=20,
                  eval_episodes=1, num_members=2, hidden_sizes=(8, 8), batch_size=8,
                  buffer_size=64, progress=False, tensorboard=False, checkpoint_every=20,
                  out=out, **changes)  # fmt: skip


def test_config_json_records_the_dtype_used_and_resume_keeps_it(tmp_path: Path) -> None:
    from idsrl.agent import train

    expected = resources.resolve_matmul_dtype("auto", torch.device("cpu"))
    train(_tiny(tmp_path / "auto", matmul_dtype="auto"))
    saved = json.loads((tmp_path / "auto" / "config.json").read_text())
    assert saved["config"]["matmul_dtype"] == expected
    # A float32 run resumed with the default "auto" stays float32, whatever this CPU has.
    run = tmp_path / "f32"
    train(_tiny(run, matmul_dtype="float32"))
    result = train(dataclasses.replace(_tiny(run, matmul_dtype="auto"), steps=60), resume=True)
    assert result.agent.config.matmul_dtype == "float32"
    # An explicit other precision on resume is refused (the run would not be the same).
    from idsrl.errors import ConfigError

    with pytest.raises(ConfigError, match="matmul_dtype"):
        train(dataclasses.replace(_tiny(run, matmul_dtype="bfloat16"), steps=80), resume=True)
