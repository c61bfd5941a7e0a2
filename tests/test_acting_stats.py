"""The acting diagnostics (what IDS and UCB chose, policy collapse) and --ids-scale sigma,
against values computed by hand."""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Iterator

import numpy as np
import pytest
import torch

from idsrl.algo import acting
from idsrl.algo.acting_stats import CHOICE_FIELDS, COLUMNS, POLICY_FIELDS, ActingStats
from idsrl.algo.config import Config, resolve
from idsrl.algo.learner import EnsembleLearner
from idsrl.training.evaluation import HostStats

CPU = torch.device("cpu")
OBS, ACT = 3, 2

# Two critics (rows) x three candidates (columns), lambda = 1, eta = 10 (eq. 3-6 by hand):
# Q1: mu = [2, 3, 2], sigma = [1, 2, 0]; lower bound mu - sigma = [1, 1, 2];
#     Delta = 5 - lower = [4, 4, 3], Delta^2 = [16, 16, 9], I = [log 2, log 5, 0],
#     Psi = [9.07, -0.09, 9]: IDS picks 1 (the highest sigma and mean, not the lower bound).
Q1 = [[1.0, 5.0, 2.0], [3.0, 1.0, 2.0]]
# Q2: mu = [3, 1, 1], sigma = [0, 1, 0]; lower = [3, 0, 1]; Delta = 3 - lower = [0, 3, 2],
#     Delta^2 = [0, 9, 4], I = [0, log 2, 0], Psi = [0, 2.07, 4]: picks 0 (lower bound, mean).
Q2 = [[3.0, 0.0, 1.0], [3.0, 2.0, 1.0]]
# Q3 = 3 * Q1: mu = [6, 9, 6], sigma = [3, 6, 0]; lower = [3, 3, 6]; Delta = 15 - lower =
#     [12, 12, 9], Delta^2 = [144, 144, 81], I = [log 10, log 37, 0],
#     Psi = [120.97, 107.89, 81]: picks 2 (the lower bound only). The scale drift of eq. 6.
Q3 = [[3.0, 15.0, 6.0], [9.0, 3.0, 6.0]]


def make_learner(algo: str, **changes: object) -> EnsembleLearner:
    config = Config(algo=algo, env="Pendulum-v1", hidden_sizes=(8,), buffer_size=64,  # type: ignore[arg-type]
                    batch_size=4, learning_starts=0, steps=10)  # fmt: skip
    config = resolve(dataclasses.replace(config, **changes))  # type: ignore[arg-type]
    learner = EnsembleLearner(config, OBS, ACT, CPU)
    with torch.no_grad():
        learner.log_alpha.copy_(torch.linspace(-1.0, 0.5, learner.n))
    return learner


@pytest.fixture
def critic_values(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[list[list[float]]]]:
    """The Q matrices acting sees, one per call, in order (of the one seed)."""
    queue: list[list[list[float]]] = []
    monkeypatch.setattr(acting, "_critic_values", lambda *a: torch.tensor(queue.pop(0))[None])
    yield queue
    assert not queue, "not every Q matrix was used"


def act(learner: EnsembleLearner, steps: int) -> list[int]:
    """Explore ``steps`` training steps; the indices of the candidates executed."""
    obs = torch.zeros(OBS)
    chosen = []
    for _ in range(steps):
        state = learner.generator.get_state()
        action = acting.explore_action(learner, obs, training=True)
        learner.generator.set_state(state)
        cands = acting._candidates(learner, obs.view(1, 1, -1), 1).actions[0]
        chosen.append(int(torch.nonzero((cands == action).all(1))[0]))
    return chosen


def test_ids_shares_and_terms_by_hand(critic_values: list[list[list[float]]]) -> None:
    learner = make_learner("ids", num_members=3, ids_lambda=1.0, ids_eta=10.0)
    critic_values += [Q1, Q2, Q3, Q3]
    assert act(learner, 4) == [1, 0, 2, 2]
    got = learner.peek_stats()
    assert got["choice_steps"] == 4 and got["policy_steps"] == 4
    assert got["pick_lcb_share"] == 3 / 4  # Q2, Q3, Q3
    assert got["pick_sigma_share"] == 1 / 4  # Q1
    assert got["pick_mean_share"] == 2 / 4  # Q1, Q2
    assert got["pick_repeat_share"] == 1 / 4  # member 2 twice; the first pick repeats none
    assert got["cand_sigma"] == pytest.approx((1 + 1 / 3 + 3 + 3) / 4)
    assert got["cand_abs_mu"] == pytest.approx((7 / 3 + 5 / 3 + 7 + 7) / 4)
    assert got["ids_delta2"] == pytest.approx((16 + 0 + 81 + 81) / 4)
    assert got["ids_delta2_all"] == pytest.approx((41 / 3 + 13 / 3 + 123 + 123) / 4)
    assert got["ids_info"] == pytest.approx(10 * math.log(5) / 4, rel=1e-6)
    info_all = (math.log(2) + math.log(5)) / 3 + math.log(2) / 3 + 2 * math.log(370) / 3
    assert got["ids_info_all"] == pytest.approx(10 * info_all / 4, rel=1e-6)
    assert math.isnan(got["ids_scale"])  # --ids-scale none


def test_ucb_shares_by_hand(critic_values: list[list[list[float]]]) -> None:
    # mean + 1*std: Q1 [3, 5, 2] -> 1; Q2 [3, 2, 1] -> 0; Q3 = 3*Q1 -> 1 (UCB is scale-free).
    learner = make_learner("sunrise", num_members=3)
    critic_values += [Q1, Q2, Q3]
    assert act(learner, 3) == [1, 0, 1]
    got = learner.peek_stats()
    assert got["choice_steps"] == 3
    assert got["pick_lcb_share"] == 1 / 3  # Q2 (lower bound mu - 1*sigma)
    assert got["pick_sigma_share"] == 2 / 3  # Q1, Q3
    assert got["pick_mean_share"] == 1.0
    assert got["pick_repeat_share"] == 0.0  # members 1, 0, 1
    assert got["cand_sigma"] == pytest.approx((1 + 1 / 3 + 3) / 3)
    assert got["cand_abs_mu"] == pytest.approx((7 / 3 + 5 / 3 + 7) / 3)
    for name in ("ids_delta2", "ids_delta2_all", "ids_info", "ids_info_all", "ids_scale"):
        assert math.isnan(got[name]), name


def test_sigma_scale_keeps_the_pick_as_q_grows(critic_values: list[list[list[float]]]) -> None:
    # s1 = mean sigma of Q1 = 1 (eq. 6 itself: picks 1); s2 = (1 + 3) / 2 = 2 for Q3 = 3*Q1:
    # Delta/s = [6, 6, 4.5], I = log(1 + var/4) = [log 3.25, log 10, 0],
    # Psi = [23.21, 12.97, 20.25]: still 1, where eq. 6 picks 2 (the test above).
    learner = make_learner("ids", num_members=3, ids_lambda=1.0, ids_eta=10.0,
                           ids_scale="sigma")  # fmt: skip
    critic_values += [Q1, Q3]
    assert act(learner, 2) == [1, 1]
    assert learner.running_scale.count == 2 and float(learner.running_scale.mean) == 2.0
    got = learner.peek_stats()
    assert got["ids_scale"] == 1.5  # the window's mean s
    assert got["ids_delta2"] == pytest.approx((16 + 36) / 2)
    assert got["ids_info"] == pytest.approx(10 * (math.log(5) + math.log(10)) / 2, rel=1e-6)
    # Outside training, acting reads s and changes nothing.
    critic_values.append(Q3)
    acting.explore_action(learner, torch.zeros(OBS))
    assert learner.running_scale.count == 2 and learner.acting_stats.choice_steps == 2


def test_the_floor_bounds_the_scale(critic_values: list[list[list[float]]]) -> None:
    learner = make_learner("ids", num_members=3, ids_scale="sigma", ids_scale_floor=0.5)
    critic_values.append([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]])  # sigma = 0
    act(learner, 1)
    assert learner.peek_stats()["ids_scale"] == 0.5


@pytest.mark.parametrize("algo", ["ids", "sac", "sunrise"])
def test_policy_diagnostics_and_temperatures(algo: str) -> None:
    learner = make_learner(algo)
    obs = torch.randn(OBS, generator=torch.Generator().manual_seed(0))
    state = learner.generator.get_state()
    action = acting.explore_action(learner, obs, training=True)
    after = learner.generator.get_state()
    learner.generator.set_state(state)
    # The diagnostics draw no random numbers and change no action.
    assert torch.equal(acting.explore_action(learner, obs), action)
    assert torch.equal(learner.generator.get_state(), after)
    learner.generator.set_state(state)
    if algo == "sac":
        torch.randint(1, (), generator=learner.generator)  # the member draw comes first
    k = learner.config.candidates_per_actor
    with torch.no_grad():
        mean, log_std = learner.actor(obs.view(1, -1))
        noise = torch.randn((learner.n, k, ACT), generator=learner.generator)
    u = (mean + log_std.exp() * noise).double()
    normal = torch.distributions.Normal(mean.double(), log_std.exp().double())
    log_pi = (normal.log_prob(u) - torch.log(1 - torch.tanh(u) ** 2)).sum(-1)
    got = learner.peek_stats()
    assert got["policy_steps"] == 1
    assert got["policy_entropy"] == pytest.approx(float(-log_pi.mean()), rel=1e-5)
    assert got["policy_std"] == pytest.approx(float(log_std.exp().mean()), rel=1e-6)
    assert got["action_abs"] == pytest.approx(float(action.abs().mean()), rel=1e-6)
    det = torch.tanh(mean[:, 0]).numpy()
    if learner.n > 1:
        assert got["member_spread"] == pytest.approx(float(np.std(det, 0).mean()), rel=1e-5)
    else:
        assert math.isnan(got["member_spread"])
    alphas = np.exp(np.linspace(-1.0, 0.5, learner.n))
    assert got["alpha_min"] == pytest.approx(alphas.min(), rel=1e-6)
    assert got["alpha_max"] == pytest.approx(alphas.max(), rel=1e-6)
    assert got["alpha"] == pytest.approx(alphas.mean(), rel=1e-6)
    if algo == "sac":
        assert got["choice_steps"] == 0
        assert all(math.isnan(got[name]) for name in CHOICE_FIELDS)


def test_diagnostics_are_checkpointed_and_drained(critic_values: list[list[list[float]]]) -> None:
    learner = make_learner("ids", num_members=3, ids_scale="sigma")
    critic_values += [Q1, Q2]
    act(learner, 2)
    before = learner.peek_stats()
    other = make_learner("ids", num_members=3, ids_scale="sigma")
    other.load_state_dict(learner.state_dict())
    assert other.peek_stats() == pytest.approx(before, nan_ok=True)
    assert other.running_scale.count == 2 and float(other.running_scale.mean) == float(
        learner.running_scale.mean
    )
    learner.drain_stats()
    drained = learner.peek_stats()
    assert drained["policy_steps"] == 0 and drained["choice_steps"] == 0
    assert all(math.isnan(drained[name]) for name in (*POLICY_FIELDS, *CHOICE_FIELDS))
    assert learner.running_scale.count == 2  # the scale is state, not a statistic
    # A checkpoint from before the diagnostics loads with empty sums.
    state = learner.state_dict()
    del state["acting_stats"], state["running_scale"]
    old = make_learner("ids", num_members=3)
    old.load_state_dict(state)
    assert old.acting_stats.policy_steps == 0 and old.running_scale.count == 0


def test_pick_repeat_share_outlives_the_window_and_the_checkpoint(
    critic_values: list[list[list[float]]],
) -> None:
    learner = make_learner("ids", num_members=3, ids_lambda=1.0, ids_eta=10.0)
    critic_values += [Q1, Q1, Q1]
    assert act(learner, 2) == [1, 1]
    assert learner.peek_stats()["pick_repeat_share"] == 1 / 2
    learner.drain_stats()
    # The new window's first step is compared with the last step of the one before.
    assert act(learner, 1) == [1]
    assert learner.peek_stats()["pick_repeat_share"] == 1.0
    other = make_learner("ids", num_members=3, ids_lambda=1.0, ids_eta=10.0)
    other.load_state_dict(learner.state_dict())
    other.drain_stats()
    critic_values += [Q2, Q1]
    assert act(other, 1) == [0]
    assert other.peek_stats()["pick_repeat_share"] == 0.0  # member 0 after member 1
    assert act(learner, 1) == [1]
    assert learner.peek_stats()["pick_repeat_share"] == 1.0


def test_action_sign_repeat_by_hand() -> None:
    stats = ActingStats(resolve(Config(algo="sac", env="Pendulum-v1")), CPU)
    steps = [[0.5, -0.2], [0.1, 0.3], [-0.4, 0.9], [-0.1, 0.2]]
    got = [float(stats.sign_repeats(torch.tensor(a))) for a in steps]
    # First step: nothing before it; then signs (+,-)->(+,+): 1 of 2; (+,+)->(-,+): 1 of 2;
    # (-,+)->(-,+): both.
    assert got == [0.0, 0.5, 0.5, 1.0]
    # A new window keeps the last action; a checkpoint does too.
    fresh = stats.next_window(resolve(Config(algo="sac", env="Pendulum-v1")))
    assert float(fresh.sign_repeats(torch.tensor([-1.0, 1.0]))) == 1.0
    other = ActingStats(resolve(Config(algo="sac", env="Pendulum-v1")), CPU)
    other.load_state_dict(fresh.state_dict())
    assert float(other.sign_repeats(torch.tensor([1.0, 1.0]))) == 0.5


@pytest.mark.parametrize("algo", ["ids", "sac", "sunrise"])
def test_action_sign_repeat_of_the_executed_actions(algo: str) -> None:
    learner = make_learner(algo)
    gen = torch.Generator().manual_seed(1)
    actions = [acting.explore_action(learner, torch.randn(OBS, generator=gen), training=True)
               for _ in range(3)]  # fmt: skip
    same = [float((torch.sign(b) == torch.sign(a)).float().mean())
            for a, b in itertools.pairwise(actions)]  # fmt: skip
    assert learner.peek_stats()["action_sign_repeat"] == pytest.approx(sum(same) / 3)


def test_the_pick_source_is_the_member_or_the_uniform_candidates() -> None:
    # N = 3 members, k = 2 candidates each (indices 0-5, member-major), uniform from 6 on.
    sources = [int(acting._pick_source(torch.tensor(i), 2, 3)) for i in range(10)]
    assert sources == [0, 0, 1, 1, 2, 2, 3, 3, 3, 3]


def test_host_stats_weight_each_column_by_its_own_steps() -> None:
    # Window 1: 10 updates, 9 policy steps (the first update follows a uniform action);
    # window 2: 5 updates and 5 steps. Shares average over the steps, not the updates.
    a = {"alpha": 1.0, "policy_steps": 9.0, "choice_steps": 9.0, "pick_lcb_share": 1 / 3}
    b = {"alpha": 0.5, "policy_steps": 5.0, "choice_steps": 5.0, "pick_lcb_share": 0.8}
    row = HostStats().plus(a, 10).plus(b, 5).row()
    assert row["pick_lcb_share"] == pytest.approx((3 + 4) / 14)
    assert row["alpha"] == pytest.approx((10 + 2.5) / 15)
    assert row["choice_steps"] == 14
    assert math.isnan(row["policy_entropy"])  # never given: NaN
    # Windows without policy steps (the warm-up) leave the columns NaN.
    empty = {"policy_steps": 0.0, "choice_steps": 0.0, "pick_lcb_share": math.nan}
    row = HostStats().plus(empty, 1).row()
    assert row["choice_steps"] == 0 and math.isnan(row["pick_lcb_share"])
    assert set(COLUMNS) <= set(row)
