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

from idsrl.algo.config import Config, resolve
from idsrl.algo.learner import EnsembleLearner
from idsrl.core import precision
from idsrl.core.buffer import ReplayBuffer
from idsrl.core.nets import EnsembleMLP

#: Why the implicit implementation's numerics cannot be tested on this machine, if they can't.
NEEDS_ROUNDING_ONEDNN = (
    "needs a CPU whose oneDNN rounds float32 matmuls to bfloat16 (AMX or AVX512-BF16; "
    "idsrl.core.precision.implicit_bf16_rounds); on this CPU oneDNN's bfloat16 mode computes "
    "float32"
)
needs_rounding_onednn = pytest.mark.skipif(
    not precision.implicit_bf16_rounds(), reason=NEEDS_ROUNDING_ONEDNN
)
#: explicit runs everywhere; implicit only where it really rounds (elsewhere it is refused).
IMPLEMENTATIONS = ["explicit", pytest.param("implicit", marks=needs_rounding_onednn)]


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
    assert low.precision_mode() == f"bf16-{implementation}"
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


def test_implicit_bfloat16_runs_every_product_at_onednn_bf16_precision_and_restores_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """What the implicit path asks of oneDNN, on every machine: the probe is forced to pass
    where it does not (whether oneDNN then rounds is the rounding test's, which needs it)."""
    monkeypatch.setattr(precision, "implicit_bf16_rounds", lambda: True)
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
        assert opt.exp_avg and all(m.dtype == torch.float32 for m in opt.exp_avg)
        assert all(v.dtype == torch.float32 for v in opt.exp_avg_sq)
        assert all(s["exp_avg"].dtype == torch.float32 for s in opt.slot_state(0).values())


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


# --- the capability probe and auto -----------------------------------------------------------


def test_the_probe_tells_a_bfloat16_product_from_a_float32_one() -> None:
    a, b = precision.probe_operands()
    rounded = torch.bmm(a.bfloat16().float(), b.bfloat16().float())
    full = torch.bmm(a, b)
    assert precision.rounds_to_bfloat16(rounded, a, b)
    assert not precision.rounds_to_bfloat16(full, a, b)
    # Noise of the size of bfloat16 rounding, but not the rounded product, is not it either.
    noise = torch.randn(full.shape, generator=torch.Generator().manual_seed(1))
    assert not precision.rounds_to_bfloat16(full + noise * (rounded - full).abs().mean(), a, b)


def test_the_probe_answers_what_this_cpu_computes() -> None:
    """On every CPU: the probe passes exactly where oneDNN's bfloat16 mode changes a float32
    product (it fails on AVX2 and AVX512F-only CPUs, where that mode computes float32)."""
    a, b = precision.probe_operands()
    with precision.onednn_bf16():
        out = torch.bmm(a, b)
    assert precision.implicit_bf16_rounds() == (not torch.equal(out, torch.bmm(a, b)))


@pytest.mark.parametrize("rounds", [True, False])
def test_the_probe_follows_what_onednn_returns(monkeypatch: pytest.MonkeyPatch,
                                               rounds: bool) -> None:  # fmt: skip
    """Both answers on every machine: torch.bmm is replaced by one that does (or does not)
    round its inputs to bfloat16, as oneDNN does on AMX (or on AVX512F-only CPUs)."""
    real = torch.bmm

    def fake(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        mode = torch.backends.mkldnn.matmul.fp32_precision  # type: ignore[attr-defined]
        if rounds and mode == "bf16":
            return real(x.bfloat16().float(), y.bfloat16().float())
        return real(x, y)

    monkeypatch.setattr(torch, "bmm", fake)
    precision.implicit_bf16_rounds.cache_clear()
    try:
        assert precision.implicit_bf16_rounds() is rounds
    finally:
        monkeypatch.undo()
        precision.implicit_bf16_rounds.cache_clear()


def test_auto_resolves_per_device(monkeypatch: pytest.MonkeyPatch) -> None:
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    monkeypatch.setattr(precision, "implicit_bf16_rounds", lambda: True)
    assert precision.resolve_matmul_dtype("auto", cpu) == "bfloat16"
    assert precision.precision_mode("bfloat16", cpu) == "bf16-implicit"
    monkeypatch.setattr(precision, "implicit_bf16_rounds", lambda: False)
    assert precision.resolve_matmul_dtype("auto", cpu) == "float32"
    assert precision.precision_mode("bfloat16", cpu) == "bf16-explicit"
    assert precision.precision_mode("float32", cpu) == "float32"
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda device=None: (8, 0))
    assert precision.resolve_matmul_dtype("auto", cuda) == "bfloat16"
    assert precision.precision_mode("bfloat16", cuda) == "bf16-explicit"
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda device=None: (7, 5))
    assert precision.resolve_matmul_dtype("auto", cuda) == "float32"
    assert precision.resolve_matmul_dtype("auto", torch.device("mps")) == "float32"
    for name in ("float32", "bfloat16"):
        assert precision.resolve_matmul_dtype(name, cpu) == name
    with pytest.raises(ValueError, match="resolve 'auto' first"):
        precision.precision_mode("auto", cpu)


@pytest.mark.parametrize("rounds", [True, False])
def test_auto_implementation_follows_the_probe(monkeypatch: pytest.MonkeyPatch,
                                               rounds: bool) -> None:  # fmt: skip
    monkeypatch.setattr(precision, "implicit_bf16_rounds", lambda: rounds)
    _, low = _bf16_net("auto")
    assert low.precision_mode() == ("bf16-implicit" if rounds else "bf16-explicit")
    assert (low.shadow() is None) is rounds  # explicit keeps bfloat16 shadows
    with _Products() as products:
        low(_inputs(3, 4, 5))
    if rounds:
        assert all(d == torch.float32 and p == "bf16" for d, p in products.seen)
    else:
        assert [d for d, _ in products.seen] == [torch.bfloat16, torch.bfloat16, torch.float32]


def test_the_implicit_implementation_is_refused_where_it_would_compute_float32(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(precision, "implicit_bf16_rounds", lambda: False)
    with pytest.raises(ValueError, match="would compute float32"):
        _bf16_net("implicit")
    # float32 nets have no bfloat16 to implement: any implementation is accepted.
    EnsembleMLP(2, 3, 1, (4,), None, torch.float32, True, "implicit")


def test_the_explicit_notice_is_said_once(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(precision, "_announced", False)
    cpu = torch.device("cpu")
    with pytest.warns(precision.ExplicitBfloat16Notice, match="explicit bfloat16 casts"):
        precision.announce_precision("bf16-explicit", cpu)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        precision.announce_precision("bf16-explicit", cpu)  # said already
        precision.announce_precision("float32", cpu)
        precision.announce_precision("bf16-implicit", cpu)


def test_the_hardware_record_names_the_cpu_and_threads(monkeypatch: pytest.MonkeyPatch,
                                                        tmp_path: Path) -> None:  # fmt: skip
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text(
        "processor\t: 0\nmodel name\t: Some Xeon\nflags\t\t: fpu avx2 avx512f amx_bf16 amx_tile\n"
        "\nprocessor\t: 1\nmodel name\t: other\n"
    )
    real_path = Path
    monkeypatch.setattr(precision, "Path", lambda name: cpuinfo if name == "/proc/cpuinfo"
                        else real_path(name))  # fmt: skip
    torch.set_num_threads(1)
    record = precision.hardware_record(torch.device("cpu"))
    assert record["cpu"]["model"] == "Some Xeon"
    assert record["cpu"]["flags"] == ["avx2", "avx512f", "amx_bf16", "amx_tile"]
    assert record["cpu"]["implicit_bf16_rounds"] == precision.implicit_bf16_rounds()
    assert record["torch_threads"] == 1 and record["device"] == "cpu" and "cuda" not in record


def _tiny(out: Path, **changes: Any) -> Config:
    fields: dict[str, Any] = dict(
        algo="ids", env="Pendulum-v1", steps=40, learning_starts=20, eval_every=20,
        eval_episodes=1, num_members=2, hidden_sizes=(8, 8), batch_size=8, buffer_size=64,
        progress=False, tensorboard=False, checkpoint_every=20, out=out,
    )  # fmt: skip
    return Config(**{**fields, **changes})


@pytest.mark.parametrize("rounds", [True, False])
def test_config_json_records_what_ran_and_resume_keeps_it(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, rounds: bool
) -> None:
    """Both answers of the probe on every machine (forced): ``auto`` records bfloat16 run
    implicitly where oneDNN rounds, float32 elsewhere, with the machine it ran on."""
    from idsrl.agent import train
    from idsrl.core.provenance import code_record
    from idsrl.errors import ConfigError

    monkeypatch.setattr(precision, "implicit_bf16_rounds", lambda: rounds)
    result = train(_tiny(tmp_path / "auto", matmul_dtype="auto", threads=1))
    saved = json.loads((tmp_path / "auto" / "config.json").read_text())
    assert saved["config"]["matmul_dtype"] == ("bfloat16" if rounds else "float32")
    assert saved["precision_mode"] == ("bf16-implicit" if rounds else "float32")
    assert saved["precision_mode"] == result.agent.learner.critic.net.precision_mode()
    hardware = saved["hardware"]
    assert hardware["device"] == "cpu" and hardware["torch_threads"] == 1
    assert hardware["cpu"]["model"] and isinstance(hardware["cpu"]["flags"], list)
    assert saved["code"] == code_record()  # the commit of this checkout (None outside one)
    assert "earlier" not in saved
    # A float32 run resumed with the default "auto" stays float32, whatever this CPU has.
    run = tmp_path / "f32"
    train(_tiny(run, matmul_dtype="float32"))
    result = train(dataclasses.replace(_tiny(run, matmul_dtype="auto"), steps=60), resume=True)
    assert result.agent.config.matmul_dtype == "float32"
    # An explicit other precision on resume is refused (the run would not be the same).
    with pytest.raises(ConfigError, match="matmul_dtype"):
        train(dataclasses.replace(_tiny(run, matmul_dtype="bfloat16"), steps=80), resume=True)


def test_a_run_resumed_on_another_machine_keeps_the_earlier_record(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    from idsrl.agent import train

    run = tmp_path / "moved"
    monkeypatch.setattr(precision, "implicit_bf16_rounds", lambda: True)
    train(_tiny(run, matmul_dtype="bfloat16", steps=20, learning_starts=10, checkpoint_every=10))
    monkeypatch.setattr(precision, "implicit_bf16_rounds", lambda: False)
    monkeypatch.setattr(precision, "_announced", True)
    train(_tiny(run, matmul_dtype="bfloat16", learning_starts=10, checkpoint_every=10), resume=True)
    saved = json.loads((run / "config.json").read_text())
    assert saved["precision_mode"] == "bf16-explicit"
    assert [(e["precision_mode"], e["until_step"]) for e in saved["earlier"]] == [
        ("bf16-implicit", 20)
    ]


def test_bfloat16_on_a_cpu_without_bfloat16_units_runs_explicit_and_really_rounds(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """``idsrl train --matmul-dtype bfloat16`` where oneDNN would compute float32 (forced
    here, so on every machine): it says so once, records bf16-explicit, and its products
    differ from float32 by bfloat16 rounding, not by float32's."""
    from idsrl.agent import Agent
    from idsrl.cli import main

    monkeypatch.setattr(precision, "implicit_bf16_rounds", lambda: False)
    monkeypatch.setattr(precision, "_announced", False)
    out = tmp_path / "bf16"
    with pytest.warns(precision.ExplicitBfloat16Notice):
        main(["train", "--algo", "ids", "--env", "Pendulum-v1", "--steps", "40",
              "--learning-starts", "20", "--eval-every", "20", "--eval-episodes", "1",
              "--num-members", "2", "--hidden-sizes", "32", "32", "--batch-size", "8",
              "--buffer-size", "64", "--no-progress", "--no-tensorboard",
              "--matmul-dtype", "bfloat16", "--out", str(out)])  # fmt: skip
    saved = json.loads((out / "config.json").read_text())
    assert saved["config"]["matmul_dtype"] == "bfloat16"
    assert saved["precision_mode"] == "bf16-explicit"
    critic = Agent.load(out).learner.critic
    assert critic.net.precision_mode() == "bf16-explicit"
    full = EnsembleMLP(critic.net.members, 3 + 1, 1, (32, 32))
    full.load_state_dict(critic.net.state_dict())
    x = _inputs(critic.net.members, 64, 4)
    with torch.no_grad():
        q_low, q_full = critic.net(x), full(x)
    err = float((q_low - q_full).abs().max())
    scale = float(q_full.abs().max())
    # bfloat16 keeps 8 significant bits: its error here is ~1e-3 of the scale, float32's
    # reordering error ~1e-7.
    assert 1e-5 * scale < err < 3e-2 * scale
