"""Randomized prior functions for the critics (``Config.critic_prior_scale``; Osband,
Aslanides and Cassirer 2018): ``Q_k = f_k + beta * p_k`` with ``p_k`` fixed and random."""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from idsrl import Agent, Config, train
from idsrl.agent import resume_config
from idsrl.algo.config import resolve
from idsrl.algo.learner import EnsembleLearner
from idsrl.cli import main
from idsrl.core.buffer import ReplayBuffer, SeedReplay
from idsrl.core.nets import EnsembleCritic, EnsembleMLP
from idsrl.errors import ConfigError
from idsrl.training.checkpoint import list_checkpoints, read_checkpoint

CPU = torch.device("cpu")
OBS, ACT = 4, 2
BETA = 3.0
TIMING = {"wall_time", "env_steps_per_s"}


def _config(algo: str = "ids", **changes: object) -> Config:
    """A small float32 config with the prior on (the bit-for-bit claims are float32's)."""
    values: dict[str, object] = dict(
        algo=algo, env="Pendulum-v1", hidden_sizes=(16, 16), buffer_size=200, batch_size=8,
        learning_starts=0, steps=10, matmul_dtype="float32", num_members=3,
        critic_prior_scale=BETA,
    )  # fmt: skip
    values.update(changes)
    return resolve(Config(**values))  # type: ignore[arg-type]


def _buffer(config: Config, seed: int) -> ReplayBuffer:
    """100 random transitions that depend on ``seed`` only (observations near the origin)."""
    assert config.num_members is not None and config.bootstrap_prob is not None
    buffer = ReplayBuffer(200, OBS, ACT, config.num_members, config.bootstrap_prob, CPU,
                          seed=seed + 2)  # fmt: skip
    rng = np.random.default_rng(seed)
    for _ in range(100):
        buffer.add(rng.normal(size=OBS), rng.uniform(-1, 1, ACT), float(rng.normal()),
                   rng.normal(size=OBS), bool(rng.random() < 0.1), False)  # fmt: skip
    return buffer


def _prior_tensors(critic: EnsembleCritic) -> list[torch.Tensor]:
    assert critic.prior is not None
    return [t.detach().clone() for t in critic.prior.parameters()]


def _mlp(net: EnsembleMLP, x: torch.Tensor) -> torch.Tensor:
    """A hand-built forward of ``net``'s members (float32, plain torch ops): ``[E, B]``."""
    n = net.layers
    tensors = [t.detach() for t in net.parameters()]
    h = x.expand(net.members, *x.shape[1:])
    for layer, (w, b) in enumerate(zip(tensors[:n], tensors[n:], strict=True)):
        h = torch.bmm(h, w) + b
        if layer < n - 1:
            h = torch.relu(h)
    return h.squeeze(-1)


def test_the_option_is_validated_and_off_by_default() -> None:
    assert Config().critic_prior_scale == 0.0
    with pytest.raises(ConfigError, match="critic_prior_scale must be >= 0"):
        _config(critic_prior_scale=-1.0)
    learner = EnsembleLearner(_config(critic_prior_scale=0.0), OBS, ACT, CPU)
    assert learner.critic.prior is None and learner.target_critic.prior is None
    assert not any("prior" in key for key in learner.state_dict()["critic"])


def test_the_prior_is_fixed_and_the_trained_part_is_unchanged_at_init() -> None:
    learner = EnsembleLearner(_config(), OBS, ACT, CPU)
    critic, target = learner.critic, learner.target_critic
    assert critic.prior is not None and target.prior is not None
    prior = _prior_tensors(critic)
    # No gradient, not among the optimizer's parameters; the target's prior is the online's.
    assert all(not p.requires_grad for p in critic.prior.parameters())
    trained = {id(p) for p in learner.critic_opt.params}
    assert not trained & {id(p) for p in critic.prior.parameters()}
    assert trained == {id(p) for p in critic.net.parameters()}
    assert all(torch.equal(a, b) for a, b in zip(prior, _prior_tensors(target), strict=True))
    # The prior has the trained MLP's shapes, its own draws (not the weights stream's), and
    # the trained part starts from the weights a run without the prior starts from.
    assert [p.shape for p in prior] == [p.shape for p in critic.net.parameters()]
    assert not torch.equal(prior[0], critic.net.weights[0].detach())
    plain = EnsembleLearner(_config(critic_prior_scale=0.0), OBS, ACT, CPU)
    for key, value in plain.critic.state_dict().items():
        assert torch.equal(value, critic.state_dict()[key]), key
    for key, value in plain.actor.state_dict().items():
        assert torch.equal(value, learner.actor.state_dict()[key]), key
    # Updates move the trained weights and leave the priors alone, online and target.
    before = [t.detach().clone() for t in critic.net.parameters()]
    before_target = [t.detach().clone() for t in target.net.parameters()]
    buffer = _buffer(learner.config, 0)
    for _ in range(5):
        learner.update(buffer)
    for now in (_prior_tensors(critic), _prior_tensors(target)):
        assert all(torch.equal(a, b) for a, b in zip(prior, now, strict=True))
    assert all(p.grad is None for p in critic.prior.parameters())
    assert not torch.equal(before[0], critic.net.weights[0].detach())
    assert not torch.equal(before_target[0], target.net.weights[0].detach())
    # Another seed draws other priors.
    other = EnsembleLearner(_config(seed=1), OBS, ACT, CPU)
    assert not torch.equal(_prior_tensors(other.critic)[0], prior[0])


@pytest.mark.parametrize("beta", [BETA, 0.5])
def test_q_is_the_trained_part_plus_beta_times_the_prior_exactly(beta: float) -> None:
    g = torch.Generator().manual_seed(0)
    critic = EnsembleCritic(4, OBS, ACT, (16, 16), g, prior_scale=beta,
                            prior_generator=torch.Generator().manual_seed(1))  # fmt: skip
    assert critic.prior is not None
    obs = torch.randn(5, OBS, generator=g)
    act = torch.rand(4, 5, ACT, generator=g) * 2 - 1
    x = torch.cat([obs.unsqueeze(0).expand(4, -1, -1), act], dim=-1)
    f, p = _mlp(critic.net, x), _mlp(critic.prior, x)
    q = critic(obs, act)
    assert torch.equal(q, f + beta * p)
    assert not torch.equal(q, f)
    # A subset of the critics takes those critics' priors.
    index = torch.tensor([2, 0])
    assert torch.equal(critic(obs, act[index], index=index), (f + beta * p)[index])
    # The actor's path (frozen weights): the same values; the action gradient includes the
    # prior's slope, no weight receives a gradient.
    act_grad = act.clone().requires_grad_(True)
    critic(obs, act_grad, frozen=True).sum().backward()
    assert all(t.grad is None for t in critic.parameters())
    assert act_grad.grad is not None
    act_f = act.clone().requires_grad_(True)
    critic.net(torch.cat([obs.unsqueeze(0).expand(4, -1, -1), act_f], -1), None, True).sum(
    ).backward()  # fmt: skip
    assert act_f.grad is not None and not torch.allclose(act_grad.grad, act_f.grad)
    # The plain-autograd path (what torch.compile traces) computes the same function.
    reference = EnsembleCritic(4, OBS, ACT, (16, 16), reference=True, prior_scale=beta,
                               prior_generator=torch.Generator())  # fmt: skip
    # (The eager critic's state dict also lists its net as ``_forward``: not the reference's.)
    state = {k: v for k, v in critic.state_dict().items() if not k.startswith("_forward.")}
    reference.load_state_dict(state)
    torch.testing.assert_close(reference(obs, act), q)


def test_the_prior_runs_in_float32_under_bfloat16() -> None:
    g = torch.Generator().manual_seed(0)
    critic = EnsembleCritic(2, OBS, ACT, (16, 16), g, torch.bfloat16, prior_scale=BETA,
                            prior_generator=torch.Generator().manual_seed(1))  # fmt: skip
    assert critic.prior is not None
    assert critic.prior.precision_mode() == "float32"
    assert critic.net.precision_mode() != "float32"
    obs, act = torch.randn(3, OBS, generator=g), torch.rand(2, 3, ACT, generator=g)
    x = torch.cat([obs.unsqueeze(0).expand(2, -1, -1), act], dim=-1)
    with torch.no_grad():
        f = critic.net(x).squeeze(-1)
        assert torch.equal(critic(obs, act), f + BETA * _mlp(critic.prior, x))


def test_members_disagree_away_from_the_data_even_with_identical_trained_parts() -> None:
    learner = EnsembleLearner(_config(num_members=2), OBS, ACT, CPU)
    buffer = _buffer(learner.config, 0)
    for _ in range(5):
        learner.update(buffer)
    with torch.no_grad():  # member 1's trained part made member 0's
        for t in learner.critic.net.parameters():
            t[1] = t[0]
    far = torch.full((1, OBS), 50.0)  # far from the data (standard normal observations)
    act = torch.zeros(2, 1, ACT)
    with torch.no_grad():
        q = learner.critic(far, act)
        f = learner.critic.net(torch.cat([far.expand(2, -1).unsqueeze(1), act], -1))
        f = f.squeeze(-1)
    assert torch.equal(f[0], f[1])  # the trained parts agree exactly
    assert abs(float(q[0, 0] - q[1, 0])) > 1.0  # the priors keep the members apart


# --- training runs -------------------------------------------------------------------------


def _tiny(out: Path | None, **changes: object) -> Config:
    values: dict[str, object] = dict(
        algo="ids", env="Pendulum-v1", steps=300, learning_starts=100, num_members=2,
        hidden_sizes=(16, 16), batch_size=16, buffer_size=500, eval_every=150,
        eval_episodes=1, progress=False, tensorboard=False, critic_prior_scale=BETA, out=out,
        matmul_dtype="float32", seed=3,
    )  # fmt: skip
    values.update(changes)
    return Config(**values)  # type: ignore[arg-type]


def _comparable(rows: list[dict[str, float]]) -> list[dict[str, float | None]]:
    return [
        {k: None if math.isnan(v) else v for k, v in r.items() if k not in TIMING} for r in rows
    ]


@pytest.fixture(scope="module")
def full_run(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("prior") / "run"
    return out, train(_tiny(out))


def test_the_option_trains(full_run) -> None:
    out, result = full_run
    rows = result.metrics
    assert [int(r["step"]) for r in rows] == [150, 300]
    assert sum(r["actor_updates"] for r in rows) == 300 - 100 + 1
    assert sum(r["critic_updates"] for r in rows) >= 300 - 100 + 1
    for row in rows:
        for key in ("critic_loss", "actor_loss", "alpha_loss", "q_mean", "eval_return_mean"):
            assert math.isfinite(row[key]), (key, row[key])
    # The checkpoint holds the priors (so a resume and Agent.load need not regenerate them).
    state = read_checkpoint(list_checkpoints(out)[0])["learner"]
    for part in ("critic", "target_critic"):
        assert "prior.weights.0" in state[part]
        assert torch.equal(state[part]["prior.weights.0"], state["critic"]["prior.weights.0"])
    # A policy file / run directory loads with its priors: the same greedy and IDS actions.
    loaded = Agent.load(out, device="cpu")
    assert loaded.learner.critic.prior is not None
    rng = np.random.default_rng(0)
    for _ in range(3):
        obs = rng.normal(size=3).astype(np.float32)
        assert np.array_equal(loaded.act(obs), result.agent.act(obs))


def test_a_resumed_run_with_the_prior_continues_exactly(full_run, tmp_path: Path) -> None:
    _, result = full_run
    out = tmp_path / "resumed"
    train(_tiny(out, steps=250))
    resumed = train(resume_config(out, steps=300, eval_every=150), resume=True)
    rows = [r for r in _comparable(resumed.metrics) if r["step"] != 250]
    assert rows == _comparable(result.metrics)


def _seed_slice(learner: EnsembleLearner, which: int) -> dict[str, torch.Tensor]:
    n, e = learner.n, learner.num_critics
    out: dict[str, torch.Tensor] = {}
    for name, module, block in (("actor", learner.actor, n), ("critic", learner.critic, e),
                                ("target", learner.target_critic, e)):  # fmt: skip
        for key, value in module.state_dict().items():
            out[f"{name}.{key}"] = value[which * block : (which + 1) * block]
    out["log_alpha"] = learner.log_alpha.detach()[which * n : (which + 1) * n]
    for name in ("actor_opt", "critic_opt", "alpha_opt"):
        for i, state in getattr(learner, name).slot_state(which).items():
            for key, value in state.items():
                out[f"{name}.{i}.{key}"] = value
    out["generator"] = learner.generators[which].get_state()
    return out


@pytest.mark.parametrize("algo", ["ids", "sunrise"])
def test_each_seed_of_a_batched_learner_is_its_lone_run_with_the_prior(algo: str) -> None:
    torch.set_num_threads(1)
    config = _config(algo, utd_variance_scale=1e-9, max_critic_updates=6)
    seeds = [0, 1]

    def learn(which: list[int]) -> EnsembleLearner:
        learner = EnsembleLearner(config, OBS, ACT, CPU, seeds=which)
        replay = SeedReplay([_buffer(config, s) for s in which])
        for _ in range(6):
            learner.update(replay)
        return learner

    together = learn(seeds)
    for which, seed in enumerate(seeds):
        mine, theirs = _seed_slice(together, which), _seed_slice(learn([seed]), 0)
        assert mine.keys() == theirs.keys() and "critic.prior.weights.0" in mine
        for key in mine:
            assert torch.equal(mine[key], theirs[key]), f"seed {seed}: {key} differs"
        # ... and the learner of that seed alone, fed a plain replay, makes the same updates.
        plain = EnsembleLearner(dataclasses.replace(config, seed=seed), OBS, ACT, CPU)
        buffer = _buffer(config, seed)
        for _ in range(6):
            plain.update(buffer)
        saved, lone = together.state_dict(which), plain.state_dict()
        for part in ("actor", "critic", "target_critic"):
            for key, value in lone[part].items():
                assert torch.equal(saved[part][key], value), f"seed {seed}: {part}.{key}"
    assert not torch.equal(_seed_slice(together, 0)["critic.prior.weights.0"],
                           _seed_slice(together, 1)["critic.prior.weights.0"])  # fmt: skip


FLAGS = [
    "--algo", "ids", "--env", "Pendulum-v1", "--steps", "120", "--learning-starts", "40",
    "--eval-every", "60", "--eval-episodes", "1", "--hidden-sizes", "16", "16",
    "--batch-size", "16", "--buffer-size", "400", "--num-members", "2",
    "--max-critic-updates", "4", "--threads", "1", "--no-progress", "--no-tensorboard",
    "--matmul-dtype", "float32", "--critic-prior-scale", str(BETA),
]  # fmt: skip


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path / "metrics.csv") as handle:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(handle)]


def test_train_seeds_with_the_prior_gives_each_seed_its_lone_run(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    assert main(["train", *FLAGS, "--seeds", "0", "1", "--out", str(tmp_path / "both")]) == 0
    for seed in (0, 1):
        lone = tmp_path / f"lone{seed}"
        assert main(["train", *FLAGS, "--seed", str(seed), "--out", str(lone)]) == 0
        run = tmp_path / "both" / f"seed{seed}"
        assert _rows(run) == _rows(lone)
        mine = read_checkpoint(list_checkpoints(run)[0])["learner"]
        theirs = read_checkpoint(list_checkpoints(lone)[0])["learner"]
        assert "prior.weights.0" in theirs["critic"]
        for part in ("actor", "critic", "target_critic"):
            for key, value in theirs[part].items():
                assert torch.equal(mine[part][key], value), f"seed {seed}: {part}.{key}"
        for name in ("actor_opt", "critic_opt", "alpha_opt"):
            for i, state in theirs[name]["state"].items():
                for key, value in state.items():
                    assert torch.equal(mine[name]["state"][i][key], value), (seed, name, key)
