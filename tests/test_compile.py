"""The torch.compile path (Config.compile) computes what the eager learner computes."""

from __future__ import annotations

import torch

from idsrl.algo.config import Config, resolve
from idsrl.algo.learner import EnsembleLearner
from idsrl.core.buffer import Batch


def test_compiled_updates_match_eager() -> None:
    def learner(compile: bool) -> EnsembleLearner:
        # float32: the compiled path traces the plain-autograd forward, whose bfloat16 is
        # the explicit kind, while the eager learner on an AMX CPU runs the implicit kind.
        config = Config(algo="ids", num_members=2, hidden_sizes=(16,), batch_size=8,
                        learning_starts=0, steps=10, buffer_size=16, compile=compile,
                        matmul_dtype="float32")  # fmt: skip
        config = resolve(config)
        return EnsembleLearner(config, 3, 2, torch.device("cpu"))

    eager, compiled = learner(False), learner(True)
    g = torch.Generator().manual_seed(0)
    for _ in range(2):
        batch = Batch(torch.randn(8, 3, generator=g), torch.rand(8, 2, generator=g) * 2 - 1,
                      torch.randn(8, generator=g), torch.randn(8, 3, generator=g),
                      torch.zeros(8), torch.ones(2, 8))  # fmt: skip
        for lrn in (eager, compiled):
            lrn.update_critic(batch)
            lrn.update_actor(batch)
    for module in ("actor", "critic", "target_critic"):
        for a, b in zip(getattr(eager, module).parameters(),
                        getattr(compiled, module).parameters(), strict=True):  # fmt: skip
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(eager.log_alpha, compiled.log_alpha, rtol=1e-4, atol=1e-5)
    e, c = eager.peek_stats(), compiled.peek_stats()
    for name in ("critic_loss", "actor_loss", "target_var", "q_mean"):
        assert abs(e[name] - c[name]) <= 1e-4 * (1 + abs(e[name])), name


def _bf16_pair() -> tuple[EnsembleLearner, EnsembleLearner]:
    def learner(dtype: str) -> EnsembleLearner:
        config = Config(algo="ids", num_members=2, hidden_sizes=(32, 32), batch_size=16,
                        learning_starts=0, steps=10, buffer_size=16, matmul_dtype=dtype)  # type: ignore[arg-type]  # fmt: skip
        return EnsembleLearner(resolve(config), 3, 2, torch.device("cpu"))

    return learner("float32"), learner("bfloat16")


def test_bfloat16_matches_float32_to_bfloat16_rounding() -> None:
    full, low = _bf16_pair()  # same seed: identical float32 weights
    # Implicit where the probe says oneDNN rounds, explicit casts elsewhere: bfloat16 both.
    assert low.critic.net.precision_mode() in ("bf16-implicit", "bf16-explicit")
    for a, b in zip(full.critic.parameters(), low.critic.parameters(), strict=True):
        assert torch.equal(a, b)
    g = torch.Generator().manual_seed(0)
    obs, act = torch.randn(16, 3, generator=g), torch.rand(2, 16, 2, generator=g) * 2 - 1
    q_full, q_low = full.critic(obs, act), low.critic(obs, act)
    assert not torch.equal(q_full, q_low)  # bfloat16 really ran
    torch.testing.assert_close(q_low, q_full, rtol=2e-2, atol=2e-2)
    # The gradients of a loss agree in direction (bfloat16 keeps ~3 significant digits).
    for lrn in (full, low):
        lrn.critic.zero_grad()
        lrn.critic(obs, act).pow(2).mean().backward()
    for a, b in zip(full.critic.parameters(), low.critic.parameters(), strict=True):
        assert a.grad is not None and b.grad is not None and b.grad.dtype == torch.float32
        cos = torch.nn.functional.cosine_similarity(a.grad.flatten(), b.grad.flatten(), dim=0)
        assert cos > 0.99
