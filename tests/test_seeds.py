"""Several seeds in one learner: each seed computes exactly what it would alone, a seed whose
dynamic UTD stopped sits out exactly, and the seeds' random streams are their own."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from idsrl.algo import acting
from idsrl.algo.config import ALGOS, Config, resolve
from idsrl.algo.learner import EnsembleLearner
from idsrl.core.buffer import ReplayBuffer, SeedReplay

CPU = torch.device("cpu")
OBS, ACT = 4, 2


def _config(algo: str, **changes: object) -> Config:
    """float32 unless ``changes`` say otherwise: the bit-for-bit claims are float32's (see
    the bfloat16 test at the end)."""
    config = Config(algo=algo, env="Pendulum-v1", hidden_sizes=(16, 16), buffer_size=200,  # type: ignore[arg-type]
                    batch_size=8, learning_starts=0, steps=10, matmul_dtype="float32")  # fmt: skip
    config = resolve(dataclasses.replace(config, **changes))  # type: ignore[arg-type]
    if config.num_members and config.num_members > 3:
        config = dataclasses.replace(config, num_members=3)
    return config


def _buffer(config: Config, seed: int) -> ReplayBuffer:
    """A buffer of 100 random transitions that depend on ``seed`` only."""
    assert config.num_members is not None and config.bootstrap_prob is not None
    buffer = ReplayBuffer(200, OBS, ACT, config.num_members, config.bootstrap_prob, CPU,
                          seed=seed + 2)  # fmt: skip
    rng = np.random.default_rng(seed)
    for _ in range(100):
        buffer.add(rng.normal(size=OBS), rng.uniform(-1, 1, ACT), float(rng.normal()),
                   rng.normal(size=OBS), bool(rng.random() < 0.1), False)  # fmt: skip
    return buffer


def _learn(config: Config, seeds: list[int], updates: int) -> tuple[EnsembleLearner, list[int]]:
    learner = EnsembleLearner(config, OBS, ACT, CPU, seeds=seeds)
    replay = SeedReplay([_buffer(config, s) for s in seeds])
    done = []
    for _ in range(updates):
        counts_before = list(learner.stats.seed_critic_updates or [])
        learner.update(replay)
        done.append(sum(learner.stats.seed_critic_updates or []) - sum(counts_before))
    return learner, done


def _seed_slice(learner: EnsembleLearner, which: int) -> dict[str, torch.Tensor]:
    """Every tensor that belongs to seed ``which``: parameters, targets, temperatures and the
    optimizers' moments and step counts."""
    n, e = learner.n, learner.num_critics
    out: dict[str, torch.Tensor] = {}
    for name, module, block in (("actor", learner.actor, n), ("critic", learner.critic, e),
                                ("target", learner.target_critic, e)):  # fmt: skip
        for key, value in module.state_dict().items():
            out[f"{name}.{key}"] = value[which * block : (which + 1) * block]
    out["log_alpha"] = learner.log_alpha.detach()[which * n : (which + 1) * n]
    for name, opt in (("actor_opt", learner.actor_opt), ("critic_opt", learner.critic_opt),
                      ("alpha_opt", learner.alpha_opt)):  # fmt: skip
        for i, state in opt.slot_state(which).items():
            for key, value in state.items():
                out[f"{name}.{i}.{key}"] = value
    out["generator"] = learner.generators[which].get_state()
    return out


@pytest.mark.parametrize("algo", ALGOS)
def test_a_seed_learns_the_same_with_or_without_another_seed(algo: str) -> None:
    torch.set_num_threads(1)
    config = _config(algo)
    alone, _ = _learn(config, [0], 6)
    together, _ = _learn(config, [0, 5], 6)
    other_alone, _ = _learn(config, [5], 6)
    for which, single in ((0, alone), (1, other_alone)):
        mine, theirs = _seed_slice(together, which), _seed_slice(single, 0)
        assert mine.keys() == theirs.keys()
        for key in mine:
            assert torch.equal(mine[key], theirs[key]), f"seed {which}: {key} differs"
    assert not torch.equal(_seed_slice(together, 0)["log_alpha"],
                           _seed_slice(together, 1)["log_alpha"])  # fmt: skip
    # The running sums of each seed are its own too.
    for which, single in ((0, alone), (1, other_alone)):
        for field in ("critic_loss", "target_var", "q_mean", "q_std", "actor_loss"):
            assert torch.equal(getattr(together.stats, field)[which],
                               getattr(single.stats, field)[0]), field  # fmt: skip
        assert together.stats.seed_critic_updates is not None
        assert single.stats.seed_critic_updates is not None
        assert together.stats.seed_critic_updates[which] == single.stats.seed_critic_updates[0]


def test_dynamic_utd_seeds_stop_on_their_own_coins() -> None:
    """A tiny variance scale makes the stop probability ~1/2: the seeds' loops differ in
    length, so a seed that stopped sat out updates of the other, and each seed's count of
    critic updates is its lone run's."""
    config = _config("ids", utd_variance_scale=1e-9, max_critic_updates=6)
    together, per_step = _learn(config, [0, 1], 8)
    lone = [_learn(config, [s], 8)[0].stats.seed_critic_updates for s in (0, 1)]
    counts = together.stats.seed_critic_updates
    assert counts is not None and lone[0] is not None and lone[1] is not None
    assert counts == [lone[0][0], lone[1][0]]
    assert counts[0] != counts[1] and max(per_step) > 2


@pytest.mark.parametrize(
    "changes",
    [
        {},  # ids: the ensemble pool, a subset of it, the members' own entropy terms
        {"entropy_term": "own"},
        {"target_subset": 3},  # the whole pool of 3 members: no subset drawn, no gather
        # each member's own critics, a subset of 2 of 3 (REDQ-like)
        {"target_pool": "own", "critics_per_member": 3, "target_subset": 2},
        # SUNRISE-like: each member's own pair, the weighted backup
        {
            "target_pool": "own",
            "critics_per_member": 2,
            "target_subset": 2,
            "backup_temperature": 20.0,
            "loss_normalization": "sunrise",
        },
    ],
)
def test_a_seed_that_sat_out_and_the_seeds_that_went_on_are_their_lone_runs(
    changes: dict[str, object],
) -> None:
    """With a stop probability near 1/2 the seeds' dynamic-UTD loops differ in length: the
    updates where some seeds sit out run the others' networks only (a gathered subset of the
    ensemble). Every seed still ends bit for bit where its lone run does."""
    torch.set_num_threads(1)
    config = _config("ids", utd_variance_scale=1e-9, max_critic_updates=6, **changes)
    together, _ = _learn(config, [0, 1, 2], 8)
    counts = together.stats.seed_critic_updates
    assert counts is not None and len(set(counts)) > 1  # some updates ran a subset
    for which, seed in enumerate((0, 1, 2)):
        alone, _ = _learn(config, [seed], 8)
        mine, theirs = _seed_slice(together, which), _seed_slice(alone, 0)
        for key in mine:
            assert torch.equal(mine[key], theirs[key]), f"seed {seed}: {key} differs"
        for field in ("critic_loss", "target_var", "q_mean", "q_std"):
            assert torch.equal(getattr(together.stats, field)[which],
                               getattr(alone.stats, field)[0]), field  # fmt: skip


@pytest.mark.parametrize("algo", ALGOS)
def test_a_seed_in_the_batched_learner_is_its_lone_run(algo: str) -> None:
    """The learner of seed 3 alone, fed a plain replay buffer, and seed 3 of a learner of
    seeds 3 and 8 (SlotAdam: the same fused kernel per seed) make the same updates, bit for
    bit (tests/test_optim.py: SlotAdam's slot is torch.optim.Adam's update)."""
    torch.set_num_threads(1)
    config = _config(algo, seed=3)
    batched, _ = _learn(config, [3, 8], 6)
    plain = EnsembleLearner(config, OBS, ACT, CPU)
    buffer = _buffer(config, 3)
    for _ in range(6):
        plain.update(buffer)
    mine = batched.state_dict(0)
    theirs = plain.state_dict()
    for part in ("actor", "critic", "target_critic"):
        for key, value in theirs[part].items():
            assert torch.equal(mine[part][key], value), f"{part}.{key}"
    assert torch.equal(mine["log_alpha"], theirs["log_alpha"])
    for name in ("actor_opt", "critic_opt", "alpha_opt"):
        for i, state in theirs[name]["state"].items():
            for key, value in state.items():
                assert torch.equal(mine[name]["state"][i][key], value), f"{name}.{i}.{key}"
    assert batched.peek_stats(0) == pytest.approx(plain.peek_stats(), nan_ok=True, rel=0, abs=0)


def test_seeds_must_be_distinct() -> None:
    with pytest.raises(ValueError, match="distinct"):
        EnsembleLearner(_config("sac"), OBS, ACT, CPU, seeds=[1, 1])


@pytest.mark.parametrize("algo", ["ids", "sac"])
def test_a_seed_saves_as_a_single_run_and_resumes_exactly(algo: str) -> None:
    torch.set_num_threads(1)
    config = _config(algo)
    seeds = [0, 5]
    learner = EnsembleLearner(config, OBS, ACT, CPU, seeds=seeds)
    replay = SeedReplay([_buffer(config, s) for s in seeds])
    for _ in range(3):
        learner.update(replay)
    saved = [learner.state_dict(i) for i in range(2)]
    # A seed's state is a single run's: a plain learner of that seed loads it.
    plain = EnsembleLearner(dataclasses.replace(config, seed=5), OBS, ACT, CPU)
    plain.load_state_dict(saved[1])
    for key, value in plain.critic.state_dict().items():
        assert torch.equal(value, learner.critic.state_dict()[key][plain.num_critics :])
    assert plain.peek_stats()["critic_updates"] == learner.peek_stats(1)["critic_updates"]
    # A fresh batched learner given both states continues exactly as the original.
    resumed = EnsembleLearner(config, OBS, ACT, CPU, seeds=seeds)
    for i in (1, 0):
        resumed.load_state_dict(saved[i], i)
    for _ in range(3):
        learner.update(replay)
    # The same first three updates again, to bring a replay to where it was at the save.
    fresh = EnsembleLearner(config, OBS, ACT, CPU, seeds=seeds)
    fresh_replay = SeedReplay([_buffer(config, s) for s in seeds])
    for _ in range(3):
        fresh.update(fresh_replay)
    for i in (0, 1):
        resumed_slice = _seed_slice(resumed, i)
        fresh_slice = _seed_slice(fresh, i)
        for key in fresh_slice:
            assert torch.equal(resumed_slice[key], fresh_slice[key]), key
    for _ in range(3):
        resumed.update(fresh_replay)
    for i in (0, 1):
        a, b = _seed_slice(resumed, i), _seed_slice(learner, i)
        for key in a:
            assert torch.equal(a[key], b[key]), key
        assert resumed.peek_stats(i) == learner.peek_stats(i)


@pytest.mark.parametrize("algo", ALGOS)
def test_batched_acting_is_each_seeds_own(algo: str) -> None:
    """Acting for two seeds in one pass gives each seed the action, the diagnostics and the
    generator state it has alone (its own random numbers, its own critics)."""
    torch.set_num_threads(1)
    config = _config(algo, ids_scale="sigma") if algo == "ids" else _config(algo)
    seeds = [0, 5]
    together = EnsembleLearner(config, OBS, ACT, CPU, seeds=seeds)
    alone = [EnsembleLearner(config, OBS, ACT, CPU, seeds=[s]) for s in seeds]
    rng = np.random.default_rng(0)
    for _ in range(4):
        obs = torch.as_tensor(rng.normal(size=(2, OBS)), dtype=torch.float32)
        both = acting.explore_actions(together, obs, training=True)
        for i, single in enumerate(alone):
            assert torch.equal(both[i], acting.explore_action(single, obs[i], training=True))
        greedy = acting.greedy_actions(together, obs)
        for i, single in enumerate(alone):
            assert torch.equal(greedy[i], acting.greedy_action(single, obs[i]))
    for i, single in enumerate(alone):
        assert torch.equal(together.generators[i].get_state(), single.generator.get_state())
        assert together.peek_stats(i) == pytest.approx(single.peek_stats(0), nan_ok=True)
        mine, theirs = together.peek_stats(i), single.peek_stats(0)
        for key in ("policy_entropy", "action_abs", "pick_mean_share", "cand_sigma"):
            if key in mine:
                assert mine[key] == theirs[key] or (math.isnan(mine[key]) and
                                                    math.isnan(theirs[key])), key  # fmt: skip
    assert not torch.equal(both[0], both[1])


def test_in_bfloat16_a_seed_matches_its_lone_run_to_bfloat16_rounding() -> None:
    """oneDNN's bfloat16 matmuls block small products differently for different batch
    counts (measured: a K = 6 first layer rounds differently at 3 and at 6 members; the
    256-wide products of the SAC widths do not), so in bfloat16 a seed's numbers with other
    seeds match its lone run's only to bfloat16 rounding, not bit for bit."""
    torch.set_num_threads(1)
    config = _config("ids", matmul_dtype="bfloat16")
    alone, _ = _learn(config, [0], 3)
    together, _ = _learn(config, [0, 5], 3)
    mine, theirs = _seed_slice(together, 0), _seed_slice(alone, 0)
    # bfloat16 really ran: the same updates in float32 end elsewhere.
    full = _seed_slice(_learn(_config("ids"), [0], 3)[0], 0)
    assert together.critic.net.precision_mode().startswith("bf16-")
    assert not torch.equal(full["critic.net.weights.0"], theirs["critic.net.weights.0"])
    for key in mine:
        if key.startswith(("actor.", "critic.", "target.", "log_alpha")):
            scale = float(theirs[key].abs().max()) + 1e-6
            assert float((mine[key] - theirs[key]).abs().max()) <= 1e-2 * scale, key
