"""The ensemble learner and acting rules against per-member loops written out by hand."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from idsrl.algo import acting
from idsrl.algo.acting_stats import WEIGHT_OF
from idsrl.algo.config import ALGOS, Config, resolve
from idsrl.algo.learner import EnsembleLearner
from idsrl.core import formulas as fm
from idsrl.core.buffer import Batch, ReplayBuffer, bootstrap_masks

CPU = torch.device("cpu")
OBS, ACT, B = 3, 2, 5


def make_learner(algo: str = "ids", **changes: object) -> EnsembleLearner:
    config = Config(
        algo=algo,  # type: ignore[arg-type]
        env="Pendulum-v1",
        hidden_sizes=(8,),
        buffer_size=64,
        batch_size=B,
        learning_starts=0,
        steps=10,
    )
    config = resolve(dataclasses.replace(config, **changes))  # type: ignore[arg-type]
    learner = EnsembleLearner(config, OBS, ACT, CPU)
    with torch.no_grad():  # distinct temperatures, so the entropy options differ
        learner.log_alpha.copy_(torch.linspace(-1.0, 0.5, learner.n))
    return learner


def make_batch(seed: int = 0, terminated: list[float] | None = None) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        obs=torch.randn(B, OBS, generator=g),
        act=torch.rand(B, ACT, generator=g) * 2 - 1,
        reward=torch.randn(B, generator=g),
        next_obs=torch.randn(B, OBS, generator=g),
        terminated=torch.tensor(terminated or [0.0, 1.0, 0.0, 0.0, 1.0]),
        mask=torch.ones(1, B),
    )


def log_prob_by_hand(u: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> float:
    u, mean, log_std = u.double(), mean.double(), log_std.double()  # float64: tanh saturates
    normal = torch.distributions.Normal(mean, log_std.exp())
    return float((normal.log_prob(u) - torch.log(1 - torch.tanh(u) ** 2)).sum())


def q_of(critic: torch.nn.Module, j: int, obs: torch.Tensor, act: torch.Tensor) -> float:
    index = torch.tensor([j])
    return float(critic(obs.view(1, 1, -1), act.view(1, 1, -1), index=index))


@pytest.mark.parametrize("entropy_term", ["member", "own"])
def test_ids_target_equals_the_hand_formula(entropy_term: str) -> None:
    learner = make_learner("ids", num_members=4, entropy_term=entropy_term)
    batch = make_batch()
    state = learner.generator.get_state()
    y, weight = learner.targets(batch)
    assert weight is None and y.shape == (4, B)

    learner.generator.set_state(state)  # replay the same noise and subset by hand
    with torch.no_grad():
        mean, log_std = learner.actor(batch.next_obs)
        noise = torch.randn(mean.shape, generator=learner.generator)
        u = mean + log_std.exp() * noise
        subset = torch.randperm(4, generator=learner.generator)[:2].tolist()
        alpha = learner.log_alpha.exp()
        for i in range(4):
            for b in range(B):
                a = torch.tanh(u[i, b])
                soft = []
                for j in subset:
                    k = j if entropy_term == "member" else i
                    log_pi = log_prob_by_hand(u[i, b], mean[k, b], log_std[k, b])
                    qbar = q_of(learner.target_critic, j, batch.next_obs[b], a)
                    soft.append(qbar - float(alpha[k]) * log_pi)
                expected = float(batch.reward[b]) + 0.99 * (1 - float(batch.terminated[b])) * min(
                    soft
                )
                assert float(y[i, b]) == pytest.approx(expected, rel=1e-4, abs=1e-4)


@pytest.mark.parametrize(("algo", "per"), [("sac", 2), ("redq", 10), ("sunrise", 2)])
def test_own_pool_target_is_min_over_own_subset(algo: str, per: int) -> None:
    learner = make_learner(algo)
    n = learner.n
    batch = make_batch(1)
    state = learner.generator.get_state()
    y, weight = learner.targets(batch)
    learner.generator.set_state(state)
    with torch.no_grad():
        mean, log_std = learner.actor(batch.next_obs)
        noise = torch.randn(mean.shape, generator=learner.generator)
        u = mean + log_std.exp() * noise
        # A subset of all the member's critics is drawn only when it is a proper one; SAC's
        # twin-min (and SUNRISE's) is the min over both critics.
        s = torch.randperm(per, generator=learner.generator)[:2].tolist() if per > 2 else [0, 1]
        alpha = learner.log_alpha.exp()
        for i in range(n):
            for b in range(B):
                a = torch.tanh(u[i, b])
                log_pi = log_prob_by_hand(u[i, b], mean[i, b], log_std[i, b])
                values = [q_of(learner.target_critic, i * per + k, batch.next_obs[b], a) for k in s]
                expected = float(batch.reward[b]) + 0.99 * (1 - float(batch.terminated[b])) * (
                    min(values) - float(alpha[i]) * log_pi
                )
                assert float(y[i, b]) == pytest.approx(expected, rel=1e-4, abs=1e-4)
                if algo == "sunrise":
                    # weight from the population std over all 2N target values at s'_b
                    all_q = [
                        q_of(learner.target_critic, m * per + k, batch.next_obs[b],
                             torch.tanh(u[m, b]))
                        for m in range(n) for k in range(per)
                    ]  # fmt: skip
                    std = float(np.std(all_q))
                    assert weight is not None
                    w = float(torch.sigmoid(torch.tensor(-std * 20.0)) + 0.5)
                    assert float(weight[b]) == pytest.approx(w, rel=1e-4)
    if algo != "sunrise":
        assert weight is None


def test_termination_masks_bootstrap_and_truncation_does_not() -> None:
    learner = make_learner("ids")
    batch = make_batch(2, terminated=[1.0, 1.0, 1.0, 1.0, 1.0])
    y, _ = learner.targets(batch)
    assert torch.allclose(y, batch.reward.expand_as(y))
    # The buffer keeps truncation apart: a truncated-only transition samples terminated = 0.
    buf = ReplayBuffer(4, OBS, ACT, 1, 1.0, CPU, 0)
    buf.add(np.zeros(OBS), np.zeros(ACT), 1.0, np.ones(OBS), terminated=False, truncated=True)
    sampled = buf.sample(3)
    assert sampled.terminated.tolist() == [0.0, 0.0, 0.0]
    assert buf.truncated[0].item() == 1.0


def _filled_buffer(members: int) -> ReplayBuffer:
    buf = ReplayBuffer(64, OBS, ACT, members, 1.0, CPU, 0)
    rng = np.random.default_rng(0)
    for _ in range(32):
        buf.add(rng.normal(size=OBS), rng.uniform(-1, 1, ACT), 0.0, rng.normal(size=OBS),
                False, False)  # fmt: skip
    return buf


def _count_updates(
    monkeypatch: pytest.MonkeyPatch, learner: EnsembleLearner, v: float, steps: int
) -> list[int]:
    """The critic updates of ``steps`` env steps of the UTD room when every critic update's
    target variance is ``v`` (the updates themselves replaced)."""
    from idsrl.algo import utd

    monkeypatch.setattr(utd, "critic_update", lambda lr, batch, active=None: torch.tensor([v]))
    monkeypatch.setattr(utd, "actor_update", lambda lr, batch: None)
    buf = _filled_buffer(learner.n)
    return [learner.update(buf) for _ in range(steps)]


def test_dynamic_utd_with_zero_variance_is_one(monkeypatch: pytest.MonkeyPatch) -> None:
    counts = _count_updates(monkeypatch, make_learner("ids"), v=0.0, steps=200)
    assert counts == [1] * 200


def test_dynamic_utd_with_large_variance_approaches_two(monkeypatch: pytest.MonkeyPatch) -> None:
    counts = _count_updates(monkeypatch, make_learner("ids"), v=1e9, steps=3000)
    # p = 1/2: a geometric number of updates, mean sum_{k<20} 2^-k ~= 2 (sd of the mean 0.026)
    assert np.mean(counts) == pytest.approx(2.0, abs=0.12)
    assert max(counts) <= 20


def test_dynamic_utd_never_exceeds_the_cap(monkeypatch: pytest.MonkeyPatch) -> None:
    counts = _count_updates(monkeypatch, make_learner("ids", max_critic_updates=3), v=1e9,
                            steps=500)  # fmt: skip
    assert max(counts) == 3 and min(counts) == 1


def test_fixed_utd_runs_g_critic_updates() -> None:
    learner = make_learner("redq")
    buf = _filled_buffer(1)
    assert learner.update(buf) == 20
    assert learner.stats.critic_updates == 20 and learner.stats.actor_updates == 1
    ids_fixed = make_learner("ids-fixed")
    assert ids_fixed.update(_filled_buffer(8)) == 1


@pytest.mark.parametrize("algo", ALGOS)
def test_one_update_changes_every_member(algo: str) -> None:
    learner = make_learner(algo)
    before_actor = [p.detach().clone() for p in learner.actor.parameters()]
    before_critic = [p.detach().clone() for p in learner.critic.parameters()]
    learner.update(_filled_buffer(learner.n))
    for old, new in zip(before_actor, learner.actor.parameters(), strict=True):
        assert (old - new).flatten(1).abs().sum(1).gt(0).all()  # every member moved
    for old, new in zip(before_critic, learner.critic.parameters(), strict=True):
        assert (old - new).flatten(1).abs().sum(1).gt(0).all()
    stats = learner.drain_stats()
    # The acting diagnostics are NaN: no behaviour step was taken.
    assert all(np.isfinite(v) for k, v in stats.items() if k not in WEIGHT_OF)


def test_members_are_initialised_independently() -> None:
    learner = make_learner("ids")
    w = learner.critic.net.weights[0]
    assert not torch.allclose(w[0], w[1])
    assert torch.equal(
        learner.target_critic.net.weights[0], learner.critic.net.weights[0]
    )  # targets start as copies


def test_bootstrap_masks_sunrise_fix() -> None:
    g = torch.Generator().manual_seed(0)
    masks = bootstrap_masks(20_000, 5, 0.5, g, CPU)
    assert masks.sum(1).min().item() >= 1  # no all-zero row
    # P(m=1) = 0.5 + (1/32)/5 with the fix
    assert masks.mean().item() == pytest.approx(0.5 + 1 / 160, abs=0.01)
    assert bootstrap_masks(3, 4, 1.0, g, CPU).eq(1).all()


def test_ids_acting_executes_the_argmin_candidate() -> None:
    learner = make_learner("ids", candidates_per_actor=3, ids_eta=2.0)
    obs = torch.randn(OBS)
    state = learner.generator.get_state()
    chosen = acting.explore_action(learner, obs)
    learner.generator.set_state(state)
    with torch.no_grad():
        mean, log_std = learner.actor(obs.unsqueeze(0))
        noise = torch.randn((learner.n, 3, ACT), generator=learner.generator)
        cands = torch.tanh(mean + log_std.exp() * noise).reshape(-1, ACT)  # 24 candidates
        q = torch.tensor(
            [[q_of(learner.critic, e, obs, a) for a in cands] for e in range(learner.n)]
        )
        best = int(fm.ids_scores(q, 0.1, 2.0).argmin())
    assert torch.allclose(chosen, cands[best])


def test_ucb_acting_executes_the_argmax_over_2n_critics() -> None:
    learner = make_learner("sunrise")
    obs = torch.randn(OBS)
    state = learner.generator.get_state()
    chosen = acting.explore_action(learner, obs)
    learner.generator.set_state(state)
    with torch.no_grad():
        mean, log_std = learner.actor(obs.unsqueeze(0))
        noise = torch.randn((5, 1, ACT), generator=learner.generator)
        cands = torch.tanh(mean + log_std.exp() * noise).reshape(-1, ACT)
        q = torch.tensor([[q_of(learner.critic, e, obs, a) for a in cands] for e in range(10)])
        mu, sd = q.mean(0), q.std(0, unbiased=False)
        best = int((mu + sd).argmax())
    assert torch.allclose(chosen, cands[best])


def test_greedy_actions() -> None:
    ids = make_learner("ids")
    obs = torch.randn(OBS)
    with torch.no_grad():
        det = torch.tanh(ids.actor(obs.unsqueeze(0))[0][:, 0])
        q = torch.tensor([[q_of(ids.critic, e, obs, a) for a in det] for e in range(8)])
    assert torch.allclose(acting.greedy_action(ids, obs), det[q.mean(0).argmax()])
    sunrise = make_learner("sunrise")
    with torch.no_grad():
        det = torch.tanh(sunrise.actor(obs.unsqueeze(0))[0][:, 0])
    assert torch.allclose(acting.greedy_action(sunrise, obs), det.mean(0))


def test_replay_fields_round_trip_through_one_row() -> None:
    buf = ReplayBuffer(8, OBS, ACT, 3, 0.5, CPU, 0)
    obs, act, next_obs = np.arange(OBS) + 1.0, -np.arange(ACT) - 1.0, np.arange(OBS) + 10.0
    buf.add(obs, act, 7.0, next_obs, terminated=True, truncated=False)
    b = buf.sample(4)  # the only transition, four times
    assert b.obs.tolist() == [obs.tolist()] * 4 and b.act.tolist() == [act.tolist()] * 4
    assert b.next_obs.tolist() == [next_obs.tolist()] * 4
    assert b.reward.tolist() == [7.0] * 4 and b.terminated.tolist() == [1.0] * 4
    assert buf.truncated[0] == 0.0 and b.mask.shape == (3, 4)
    assert b.mask[:, 0].tolist() == buf.mask[0].tolist() and buf.mask[0].sum() >= 1


def test_replay_checkpoint_holds_only_the_filled_rows() -> None:
    import io

    buf = ReplayBuffer(100_000, OBS, ACT, 8, 1.0, CPU, 0)
    for _ in range(10):
        buf.add(np.zeros(OBS), np.zeros(ACT), 1.0, np.zeros(OBS), False, False)
    data = io.BytesIO()
    torch.save(buf.state_dict(), data)
    # 10 rows of (2*3 + 2 + 3 + 8) floats, plus pickling overhead; the preallocated storage
    # would be 100,000 rows (7.6 MB).
    assert len(data.getvalue()) < 20_000
