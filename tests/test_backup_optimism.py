"""The optimistic backup (``Config.backup_optimism``, issue 25): every critic's target adds
``gamma * beta_b * sigma(s')``, sigma the std of every target critic at the next state."""

from __future__ import annotations

import math
from typing import get_args

import pytest
import torch

from idsrl import Config, train
from idsrl.algo.config import resolve
from idsrl.algo.fields import Algo
from idsrl.algo.learner import EnsembleLearner
from idsrl.core import formulas as fm
from idsrl.errors import ConfigError
from replay_batches import two_seed_batch

CPU = torch.device("cpu")
OBS, ACT = 3, 2


def test_optimistic_next_value_by_hand() -> None:
    # two target critics (M) of one member at three next states; sigma(s') = 0.5, 0, 2
    next_q = torch.tensor([[[1.0, 2.0, 3.0]], [[4.0, -1.0, 0.0]]])  # [M=2, N=1, B=3]
    sigma = torch.tensor([0.5, 0.0, 2.0])
    got = fm.optimistic_next_value(next_q, sigma, 3.0)
    torch.testing.assert_close(got, torch.tensor([[[2.5, 2.0, 9.0]], [[5.5, -1.0, 6.0]]]))
    # added before the min of SPEC §3: with no entropy, reward 1, gamma 0.5, not terminated,
    # y = 1 + 0.5 * (min(1, 4) + 1.5, min(2, -1) + 0, min(3, 0) + 6) = (2.25, 0.5, 4.0)
    y = fm.randomized_ensemble_target(torch.ones(3), torch.zeros(3), 0.5, got, torch.zeros(1))
    torch.testing.assert_close(y, torch.tensor([[2.25, 0.5, 4.0]]))
    assert fm.optimistic_next_value(next_q, sigma, 0.0) is next_q
    # Capped at 2: the bonuses 1.5, 0, 6 become 1.5, 0, 2.
    got = fm.optimistic_next_value(next_q, sigma, 3.0, cap=2.0)
    torch.testing.assert_close(got, torch.tensor([[[2.5, 2.0, 5.0]], [[5.5, -1.0, 2.0]]]))


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        (dict(backup_optimism=-0.5), r"backup_optimism \(beta_b\) must be >= 0, got -0.5"),
        (dict(backup_optimism=1.0, num_members=1, critics_per_member=1, target_subset=1),
         r"backup_optimism needs the std of >= 2 critics; N=1 with 1 critic\(s\) per member "
         r"has 1"),
        (dict(backup_optimism=1.0, backup_optimism_cap=-1.0),
         r"backup_optimism_cap must be >= 0, got -1.0"),
        (dict(backup_optimism_cap=1.0), r"set backup_optimism > 0 too"),
    ],
)  # fmt: skip
def test_bad_values_are_refused(changes: dict[str, object], message: str) -> None:
    assert Config().backup_optimism == 0.0
    with pytest.raises(ConfigError, match=message):
        resolve(Config(algo="ids", **changes))  # type: ignore[arg-type]


def _learner(beta: float, pool: str, cap: float = 0.0) -> EnsembleLearner:
    torch.manual_seed(0)
    config = resolve(Config(algo="ids", env="Pendulum-v1", hidden_sizes=(16, 16),
                            buffer_size=100, batch_size=8, learning_starts=0,
                            matmul_dtype="float32", num_members=3, critics_per_member=2,
                            target_subset=2, target_pool=pool,  # type: ignore[arg-type]
                            backup_optimism=beta, backup_optimism_cap=cap))  # fmt: skip
    return EnsembleLearner(config, OBS, ACT, CPU, seeds=[0, 1])


@pytest.mark.parametrize("pool", ["ensemble", "own"])
def test_the_targets_gain_gamma_beta_sigma(pool: str) -> None:
    batch, beta = two_seed_batch(OBS, ACT, terminal_every=7), 2.0
    y_plain = _learner(0.0, pool).targets(batch)[0]
    y_opt = _learner(beta, pool).targets(batch)[0]
    # sigma(s') by hand: a twin learner draws the same next actions first; each target critic
    # at the members' mean next action, one critic at a time, then the population std.
    twin = _learner(0.0, pool)
    with torch.no_grad():
        next_a = twin.sample_actions(batch.next_obs)[0].view(2, 3, 8, ACT)
        mean_a = next_a.mean(1)  # [S, B, A]
        e = twin.num_critics
        q = torch.stack([
            torch.stack([
                twin.target_fn(batch.next_obs[i : i + 1], mean_a[i : i + 1],
                               index=torch.tensor([i * e + k])).view(8)
                for k in range(e)
            ])
            for i in range(2)
        ])  # fmt: skip  # [S, E, B]
    sigma = q.std(1, unbiased=False)
    assert (sigma > 0).all()
    gain = twin.config.gamma * (1.0 - batch.terminated) * beta * sigma  # [S, B]
    assert (batch.terminated == 1).any() and (batch.terminated == 0).any()
    torch.testing.assert_close(y_opt - y_plain, gain.unsqueeze(1).expand(-1, 3, -1),
                               atol=1e-5, rtol=1e-5)  # fmt: skip
    # A cap at the median bonus: the bonuses above it become the cap, those below stay.
    cap = float((beta * sigma).median())
    y_cap = _learner(beta, pool, cap=cap).targets(batch)[0]
    capped = twin.config.gamma * (1.0 - batch.terminated) * (beta * sigma).clamp(max=cap)
    assert (beta * sigma > cap).any()
    torch.testing.assert_close(y_cap - y_plain, capped.unsqueeze(1).expand(-1, 3, -1),
                               atol=1e-5, rtol=1e-5)  # fmt: skip


@pytest.mark.parametrize("algo", get_args(Algo))
def test_every_algorithm_trains_with_it_and_values_higher(algo: str) -> None:
    def run(beta: float) -> dict[str, float]:
        config = Config(algo=algo, env="Pendulum-v1", steps=200,  # type: ignore[arg-type]
                        learning_starts=120, hidden_sizes=(16, 16), batch_size=16,
                        buffer_size=300, eval_every=200, eval_episodes=1, progress=False,
                        tensorboard=False, matmul_dtype="float32", seed=2,
                        backup_optimism=beta)  # fmt: skip
        (row,) = train(config).metrics
        return row

    plain, optimistic = run(0.0), run(5.0)
    assert optimistic["critic_updates"] >= 200 - 120 + 1
    assert all(math.isfinite(optimistic[k]) for k in ("critic_loss", "eval_return_mean"))
    assert optimistic["q_mean"] > plain["q_mean"]
