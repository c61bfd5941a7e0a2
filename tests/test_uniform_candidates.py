"""Uniform candidates (``Config.uniform_candidates``, issue 25): M actions uniform in the
action box join the actors' K candidates of the IDS rule."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator

import pytest
import torch

from idsrl import Config, train
from idsrl.algo import acting
from idsrl.algo.config import resolve
from idsrl.algo.learner import EnsembleLearner
from idsrl.errors import ConfigError

CPU = torch.device("cpu")
OBS, ACT = 3, 2
# Two critics (rows) x three candidates (two actors', then one uniform), lambda 1, eta 10
# (the hand computation of tests/test_acting_stats.py): Q1 picks 1 (an actor's candidate,
# the highest sigma), Q3 picks 2 (the uniform one, the highest lower bound).
Q1 = [[1.0, 5.0, 2.0], [3.0, 1.0, 2.0]]
Q3 = [[3.0, 15.0, 6.0], [9.0, 3.0, 6.0]]


def make_learner(**changes: object) -> EnsembleLearner:
    config = Config(algo="ids", env="Pendulum-v1", hidden_sizes=(8,), buffer_size=64,
                    batch_size=4, learning_starts=0, steps=10, num_members=2,
                    ids_lambda=1.0, ids_eta=10.0, uniform_candidates=1)  # fmt: skip
    return EnsembleLearner(resolve(dataclasses.replace(config, **changes)), OBS, ACT, CPU)  # type: ignore[arg-type]


@pytest.fixture
def critic_values(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[list[list[float]]]]:
    """The Q matrices acting sees, one per call, in order of the calls."""
    queue: list[list[list[float]]] = []
    monkeypatch.setattr(acting, "_critic_values", lambda *a: torch.tensor(queue.pop(0))[None])
    yield queue
    assert not queue, "not every Q matrix was used"


@pytest.fixture
def seen(monkeypatch: pytest.MonkeyPatch) -> list[torch.Tensor]:
    """The candidates of every call of ``_critic_values`` (after ``critic_values``'s patch)."""
    calls: list[torch.Tensor] = []
    patched = acting._critic_values

    def record(learner: EnsembleLearner, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        calls.append(actions.clone())
        return patched(learner, obs, actions)

    monkeypatch.setattr(acting, "_critic_values", record)
    return calls


def test_the_uniform_candidate_joins_the_actors_and_can_be_picked(
    critic_values: list[list[list[float]]], seen: list[torch.Tensor]
) -> None:
    learner = make_learner()
    obs = torch.zeros(OBS)
    critic_values += [Q1, Q3]
    executed, expected = [], []
    for _ in range(2):
        state = learner.generator.get_state()
        executed.append(acting.explore_action(learner, obs, training=True))
        # The same draws again: the actors' samples first, then the uniform action.
        learner.generator.set_state(state)
        actors = acting._candidates(learner, obs.view(1, 1, -1), 1).actions[0]
        uniform = acting._uniform(learner, 1)[0]
        expected.append(torch.cat([actors, uniform]))
    for got, want in zip(seen, expected, strict=True):
        assert got.shape == (1, 3, ACT)
        torch.testing.assert_close(got[0], want, rtol=0, atol=0)
    uniform = torch.stack([e[2] for e in expected])
    assert bool((uniform.abs() <= 1).all()) and not torch.equal(uniform[0], uniform[1])
    torch.testing.assert_close(executed[0], expected[0][1], rtol=0, atol=0)  # Q1: actor 1
    torch.testing.assert_close(executed[1], expected[1][2], rtol=0, atol=0)  # Q3: uniform
    got = learner.peek_stats()
    assert got["pick_uniform_share"] == 1 / 2 and math.isnan(got["ids_scale"])
    assert got["pick_lcb_share"] == 1 / 2 and got["pick_sigma_share"] == 1 / 2
    assert got["cand_sigma"] == pytest.approx((1 + 3) / 2)


def test_with_the_sigma_scale_both_optional_columns_apply(
    critic_values: list[list[list[float]]],
) -> None:
    learner = make_learner(ids_scale="sigma")
    critic_values.append(Q1)
    acting.explore_action(learner, torch.zeros(OBS), training=True)
    got = learner.peek_stats()
    assert got["ids_scale"] == 1.0 and got["pick_uniform_share"] == 0.0


def test_the_uniform_draws_cover_the_box() -> None:
    learner = make_learner(uniform_candidates=4000)
    draws = acting._uniform(learner, 4000)
    assert draws.shape == (1, 4000, ACT)
    assert float(draws.min()) >= -1 and float(draws.max()) <= 1
    # Uniform on [-1, 1]: mean 0, variance 1/3 (4000 draws: ~0.01 and ~0.005 of spread).
    assert abs(float(draws.mean())) < 0.05
    assert float(draws.var()) == pytest.approx(1 / 3, abs=0.02)


def test_bad_values_are_refused() -> None:
    with pytest.raises(ConfigError, match=r"uniform_candidates \(M\) must be >= 0"):
        make_learner(uniform_candidates=-1)
    with pytest.raises(ConfigError, match="explore='sample' has none"):
        resolve(Config(algo="sac", uniform_candidates=2))


def test_the_option_trains_and_reports_its_picks() -> None:
    config = Config(algo="ids", env="Pendulum-v1", steps=250, learning_starts=100,
                    num_members=2, hidden_sizes=(16, 16), batch_size=16, buffer_size=400,
                    eval_every=250, eval_episodes=1, progress=False, tensorboard=False,
                    out=None, matmul_dtype="float32", seed=1,
                    uniform_candidates=4)  # fmt: skip
    (row,) = train(config).metrics
    assert row["actor_updates"] == 250 - 100 + 1 and row["choice_steps"] == 150
    assert 0.0 <= row["pick_uniform_share"] <= 1.0
    assert all(math.isfinite(row[k]) for k in ("critic_loss", "actor_loss", "eval_return_mean"))
