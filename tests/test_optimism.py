"""Optimistic actors (``Config.actor_optimism``, issue 25): each member's actor maximises
``Q + kappa * sigma``, sigma the std of every online critic at the actor's action."""

from __future__ import annotations

import math

import pytest
import torch

from idsrl import Config, train
from idsrl.algo.config import resolve
from idsrl.algo.learner import EnsembleLearner
from idsrl.algo.updates import all_critics_actor_value
from idsrl.core import formulas as fm
from idsrl.core.buffer import Batch
from idsrl.errors import ConfigError
from replay_batches import two_seed_batch

CPU = torch.device("cpu")
OBS, ACT = 3, 2


def test_optimistic_actor_value_by_hand() -> None:
    # two critics (dim 0) at three actions: values (0, 2), (1, 1), (-1, 3)
    q_all = torch.tensor([[0.0, 1.0, -1.0], [2.0, 1.0, 3.0]])
    base = torch.tensor([5.0, 6.0, 7.0])
    # stds (1/E): 1, 0 (floored at sqrt(1e-12) = 1e-6), 2
    got = fm.optimistic_actor_value(base, q_all, 0.5, dim=0)
    torch.testing.assert_close(got, torch.tensor([5.5, 6.0 + 0.5e-6, 8.0]))
    assert torch.equal(fm.optimistic_actor_value(base, q_all, 0.0), base)


def test_agreeing_critics_give_a_finite_gradient() -> None:
    q_all = torch.ones(4, 3, requires_grad=True)
    fm.optimistic_actor_value(torch.zeros(3), q_all, 2.0).sum().backward()
    assert q_all.grad is not None and torch.isfinite(q_all.grad).all()


def test_a_negative_kappa_is_refused() -> None:
    assert Config().actor_optimism == 0.0
    with pytest.raises(ConfigError, match=r"actor_optimism \(kappa\) must be >= 0"):
        resolve(Config(algo="ids", actor_optimism=-1.0))


def _learner_and_batch(**changes: object) -> tuple[EnsembleLearner, Batch, torch.Tensor]:
    torch.manual_seed(0)
    values: dict[str, object] = dict(algo="ids", env="Pendulum-v1", hidden_sizes=(16, 16),
                                     buffer_size=100, batch_size=8, learning_starts=0,
                                     matmul_dtype="float32", num_members=3,
                                     critics_per_member=2, target_subset=2)  # fmt: skip
    values.update(changes)
    config = resolve(Config(**values))  # type: ignore[arg-type]
    learner = EnsembleLearner(config, OBS, ACT, CPU, seeds=[0, 1])
    batch = two_seed_batch(OBS, ACT)
    with torch.no_grad():
        a = learner.sample_actions(batch.obs)[0]
    return learner, batch, a


def _each_critic_at_member(learner: EnsembleLearner, obs: torch.Tensor, a: torch.Tensor,
                           m: int) -> torch.Tensor:  # fmt: skip
    """Every critic of every seed at member m's actions, one member at a time: [S, E, B]."""
    s, n, e = learner.s, learner.n, learner.num_critics
    mine = a.view(s, n, -1, learner.act_dim)[:, m]  # [S, B, A]
    acts = mine.unsqueeze(1).expand(-1, e, -1, -1).reshape(s * e, -1, learner.act_dim)
    with torch.no_grad():
        return learner.critic_fn(learner.per_seed(obs, e), acts, frozen=True).view(s, e, -1)


@pytest.mark.parametrize("actor_q", ["own", "mean"])
@pytest.mark.parametrize("kappa", [0.0, 2.0])
def test_the_actor_value_of_every_member(actor_q: str, kappa: float) -> None:
    learner, batch, a = _learner_and_batch(actor_q=actor_q, actor_optimism=kappa)
    with torch.no_grad():
        got = all_critics_actor_value(learner, batch.obs, a)
    assert got.shape == (2, 3, 8)
    per = learner.per
    for m in range(learner.n):
        q = _each_critic_at_member(learner, batch.obs, a, m)
        base = q[:, m * per : (m + 1) * per].amin(1) if actor_q == "own" else q.mean(1)
        std = q.var(1, unbiased=False).sqrt()
        torch.testing.assert_close(got[:, m], base + kappa * std, atol=1e-5, rtol=1e-5)


def _tiny(kappa: float) -> Config:
    return Config(algo="ids", env="Pendulum-v1", steps=250, learning_starts=100,
                  num_members=2, hidden_sizes=(16, 16), batch_size=16, buffer_size=400,
                  eval_every=250, eval_episodes=1, progress=False, tensorboard=False,
                  out=None, matmul_dtype="float32", seed=1,
                  actor_optimism=kappa)  # fmt: skip


def test_the_option_trains_and_changes_the_actors() -> None:
    plain, optimistic = train(_tiny(0.0)), train(_tiny(5.0))
    (row,) = optimistic.metrics
    assert row["actor_updates"] == 250 - 100 + 1
    assert all(math.isfinite(row[k]) for k in ("actor_loss", "critic_loss", "eval_return_mean"))
    assert row["actor_loss"] != plain.metrics[0]["actor_loss"]
