"""Pink action noise (``action_noise='pink'``, the sac-pink preset; idsrl.core.noise): its
spectrum and variance, its seeding, how acting uses it, and that runs with it train, resume
exactly and keep each seed's numbers its lone run's."""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.envs.classic_control.pendulum import PendulumEnv

from idsrl import Config, train, train_seeds
from idsrl.agent import resume_config
from idsrl.algo import acting
from idsrl.algo.config import resolve
from idsrl.algo.learner import EnsembleLearner
from idsrl.core.noise import (
    DEFAULT_LENGTH,
    PinkActionNoise,
    episode_length,
    make_action_noise,
    noise_streams,
    noise_tensor,
    powerlaw_sequences,
)
from idsrl.core.seeding import numpy_generator
from idsrl.envs import make_env
from idsrl.training.checkpoint import list_checkpoints, read_checkpoint
from idsrl.training.trainer import Trainer

CPU = torch.device("cpu")
TIMING = {"wall_time", "env_steps_per_s"}
STEPS, STARTS = 400, 100


def spectrum_slope(x: np.ndarray) -> float:
    """The log-log slope of the periodogram of the columns of ``x`` ``[T, n]``, averaged
    over the columns, over the frequencies 1/T .. 1/2 (the DC term left out)."""
    power = (np.abs(np.fft.rfft(x, axis=0)) ** 2).mean(axis=1)
    freqs = np.fft.rfftfreq(x.shape[0])
    slope, _ = np.polyfit(np.log(freqs[1:]), np.log(power[1:]), 1)
    return float(slope)


def episodes(noise: PinkActionNoise, count: int) -> np.ndarray:
    """``count`` episodes' sequences of ``noise``, ``[length, count * act_dim]``."""
    out = []
    for _ in range(count):
        noise.new_episode()
        out.append(noise.sequence.copy())
    return np.concatenate(out, axis=1)


# --- the noise ---------------------------------------------------------------------------


def test_pink_noise_has_a_one_over_f_spectrum_and_white_noise_a_flat_one() -> None:
    pink = episodes(PinkActionNoise(0, act_dim=2, length=1000), 300)  # 600 sequences
    slope = spectrum_slope(pink)
    assert slope == pytest.approx(-1.0, abs=0.15), slope
    white = powerlaw_sequences(numpy_generator(0, "action_noise"), 1000, 600, exponent=0.0)
    assert spectrum_slope(white) == pytest.approx(0.0, abs=0.15)
    # The i.i.d. draws that white noise (the other presets) stands for: flat as well.
    assert spectrum_slope(np.random.default_rng(0).normal(size=(1000, 600))) == pytest.approx(
        0.0, abs=0.15
    )
    # Pink noise is correlated in time (white noise is not): neighbouring steps nearly agree.
    lag1 = np.mean([np.corrcoef(pink[:-1, j], pink[1:, j])[0, 1] for j in range(100)])
    assert lag1 > 0.5


def test_pink_noise_has_unit_variance_at_every_step() -> None:
    # Over many episodes (sequences), at each step of the episode: mean 0, variance 1.
    x = episodes(PinkActionNoise(1, act_dim=8, length=200), 500)  # [200, 4000]
    assert x.shape == (200, 4000)
    per_step = x.var(axis=1)
    assert per_step.mean() == pytest.approx(1.0, abs=0.05)
    assert np.all(np.abs(per_step - 1.0) < 0.15)
    assert np.abs(x.mean(axis=1)).max() < 0.1


def test_sequences_differ_per_episode_dimension_and_seed_and_repeat_per_seed() -> None:
    a, b = PinkActionNoise(0, 3, 200), PinkActionNoise(1, 3, 200)
    a.new_episode()
    b.new_episode()
    first = a.sequence.copy()
    assert not np.array_equal(first, b.sequence)  # per seed
    assert not np.allclose(first[:, 0], first[:, 1])  # per action dimension
    a.new_episode()
    assert not np.array_equal(first, a.sequence)  # per episode
    again = PinkActionNoise(0, 3, 200)
    again.new_episode()
    assert np.array_equal(again.sequence, first)  # a seed's noise is always the same
    # Drawn from the run's own "action_noise" stream.
    expected = powerlaw_sequences(numpy_generator(0, "action_noise"), 200, 3)
    assert np.array_equal(first, expected)


def test_the_sequences_are_colorednoises_rescaled_to_unit_variance() -> None:
    """The same draws as the paper's generator (colorednoise 2.2.0: the dev extra installs
    it, idsrl itself does not need it), times one constant per length and exponent:
    colorednoise's per-step variance is ~1.10 at 200 steps of pink noise, ours 1."""
    colorednoise = pytest.importorskip("colorednoise")
    for length, exponent in ((200, 1.0), (999, 1.0), (1000, 0.0), (64, 2.0)):
        ours = powerlaw_sequences(np.random.default_rng(7), length, 3, exponent)
        theirs = colorednoise.powerlaw_psd_gaussian(
            exponent, (3, length), random_state=np.random.default_rng(7)
        ).T
        ratio = ours / theirs
        assert np.allclose(ratio, ratio.flat[0], rtol=1e-9, atol=0), (length, exponent)
    many = colorednoise.powerlaw_psd_gaussian(1.0, (4000, 200), random_state=0)
    assert many.var(axis=0).mean() == pytest.approx(1.10, abs=0.03)  # why we rescale


def test_the_noise_walks_its_sequence_and_resumes_from_its_state() -> None:
    noise = PinkActionNoise(2, 2, 5)
    noise.new_episode()
    sequence = noise.sequence.copy()
    for t in range(3):
        assert np.array_equal(noise.current(), sequence[t])
        noise.advance()
    saved = noise.state_dict()
    copy = PinkActionNoise(2, 2, 5)
    copy.load_state_dict(saved)
    for _ in range(9):  # past the end of the sequence: a fresh one, the same in both
        assert np.array_equal(copy.current(), noise.current())
        noise.advance()
        copy.advance()
    assert not np.array_equal(noise.sequence, sequence)
    with pytest.raises(ValueError, match="another env or time limit"):
        PinkActionNoise(2, 2, 6).load_state_dict(saved)


def test_a_sequence_is_as_long_as_the_envs_episodes() -> None:
    assert episode_length(make_env("Pendulum-v1")) == 200
    assert episode_length(make_env("MountainCarContinuous-v0")) == 999
    assert episode_length(make_env("Pendulum-v1", env_kwargs={"max_episode_steps": 50})) == 50
    no_limit: gym.Env = PendulumEnv()  # built without gym.make: no time limit
    assert episode_length(no_limit) == DEFAULT_LENGTH == 1000


# --- acting ------------------------------------------------------------------------------


def test_the_given_noise_is_the_policy_samples_noise() -> None:
    config = resolve(Config(algo="sac-pink", env="Pendulum-v1", hidden_sizes=(16, 16)))
    learner = EnsembleLearner(config, 4, 2, CPU)
    obs = torch.linspace(-1, 1, 4)
    eps = torch.tensor([0.3, -1.7])
    with torch.no_grad():
        mean, log_std = learner.actor(learner.per_seed(obs.view(1, 1, 4), 1))
        expected = torch.tanh(mean + log_std.exp() * eps).view(2)
    assert torch.equal(acting.explore_action(learner, obs, noise=eps), expected)
    assert not torch.equal(acting.explore_action(learner, obs), expected)  # white: a draw
    with pytest.raises(ValueError, match="fits neither"):
        acting.explore_action(learner, obs, noise=torch.zeros(3))


@pytest.mark.parametrize(("algo", "k"), [("ids", 1), ("ids", 3), ("sunrise", 1)])
def test_every_candidate_samples_with_its_own_slice_of_the_given_noise(algo: str, k: int) -> None:
    """Under 'ids' and 'ucb' the given noise holds one action-sized slice per candidate
    (member-major): the executed action is one of the candidates tanh(mean_n + std_n * eps_j)
    built from those slices, and no generator draws."""
    config = resolve(Config(algo=algo, env="Pendulum-v1", hidden_sizes=(16, 16),
                            candidates_per_actor=k, action_noise="pink"))  # fmt: skip
    learner = EnsembleLearner(config, 4, 2, CPU)
    n = learner.n
    obs = torch.linspace(-1, 1, 4)
    eps = torch.as_tensor(np.random.default_rng(1).normal(size=n * k * 2), dtype=torch.float32)
    with torch.no_grad():
        mean, log_std = learner.actor(learner.per_seed(obs.view(1, 1, 4), n))  # [N, 1, 2]
        cands = torch.tanh(mean + log_std.exp() * eps.view(n, k, 2)).reshape(n * k, 2)
    before = learner.generator.get_state()
    action = acting.explore_action(learner, obs, noise=eps)
    assert torch.equal(learner.generator.get_state(), before)
    assert any(torch.equal(action, c) for c in cands)
    # Other noise, other candidates; a white-noise step draws from the generator.
    assert not torch.equal(acting.explore_action(learner, obs, noise=-eps), action)
    acting.explore_action(learner, obs)
    assert not torch.equal(learner.generator.get_state(), before)


def test_batched_acting_with_pink_noise_is_each_seeds_own() -> None:
    config = resolve(Config(algo="sac-pink", env="Pendulum-v1", hidden_sizes=(16, 16),
                            matmul_dtype="float32"))  # fmt: skip
    seeds = [0, 5]
    together = EnsembleLearner(config, 4, 2, CPU, seeds=seeds)
    alone = [EnsembleLearner(config, 4, 2, CPU, seeds=[s]) for s in seeds]
    noises: list[PinkActionNoise | None] = [PinkActionNoise(s, 2, 200) for s in seeds]
    for n in noises:
        assert n is not None
        n.new_episode()
    rng = np.random.default_rng(0)
    for _ in range(4):
        obs = torch.as_tensor(rng.normal(size=(2, 4)), dtype=torch.float32)
        eps = noise_tensor(noises, CPU)
        assert eps is not None and eps.shape == (2, 2)
        both = acting.explore_actions(together, obs, training=True, noise=eps)
        for i, single in enumerate(alone):
            assert torch.equal(both[i], acting.explore_action(single, obs[i], True, eps[i]))
        for n in noises:
            assert n is not None
            n.advance()
    for i, single in enumerate(alone):
        assert torch.equal(together.generators[i].get_state(), single.generator.get_state())
    assert noise_tensor([None, None], CPU) is None


# --- training ----------------------------------------------------------------------------


def tiny(algo: str, out: Path | None = None, **changes: object) -> Config:
    values: dict[str, object] = dict(
        algo=algo, env="Pendulum-v1", steps=STEPS, learning_starts=STARTS, eval_every=200,
        eval_episodes=1, hidden_sizes=(16, 16), batch_size=16, buffer_size=1000, out=out,
        progress=False, tensorboard=False, seed=3, threads=1, device="cpu",
        matmul_dtype="float32",
    )  # fmt: skip
    values.update(changes)
    return Config(**values)  # type: ignore[arg-type]


def comparable(rows: list[dict[str, float]]) -> list[dict[str, float | None]]:
    return [
        {k: None if math.isnan(v) else v for k, v in r.items() if k not in TIMING} for r in rows
    ]


def test_sac_pink_trains_and_acts_otherwise_than_sac() -> None:
    runs = {}
    for algo in ("sac", "sac-pink"):
        trainer = Trainer(tiny(algo))
        (rows,) = trainer.train()
        assert sum(r["actor_updates"] for r in rows) > 0
        assert all(math.isfinite(r["eval_return_mean"]) for r in rows)
        runs[algo] = trainer
    assert runs["sac"].runs[0].action_noise is None
    noise = runs["sac-pink"].runs[0].action_noise
    assert noise is not None and noise.length == 200
    assert noise.position == STEPS % 200 == 0  # two whole episodes, a third just begun
    sac, pink = (runs[a].buffers[0].act[:STEPS] for a in ("sac", "sac-pink"))
    # The warm-up's uniform actions are the same; the behaviour actions are not.
    assert torch.equal(sac[:STARTS], pink[:STARTS])
    assert (sac[STARTS:] != pink[STARTS:]).float().mean() > 0.9


def test_sac_pink_resumes_exactly(tmp_path: Path) -> None:
    whole = train(tiny("sac-pink", tmp_path / "whole"))
    # Stop mid-episode (Pendulum's episodes are 200 steps: step 50 of the second) after the
    # updates began, then resume.
    out = tmp_path / "parts"
    first = train(tiny("sac-pink", out, steps=250))
    state = read_checkpoint(list_checkpoints(out)[0])
    assert state["action_noise"]["position"] == 50
    resumed = train(resume_config(out, steps=STEPS), resume=True)
    rows = [r for r in comparable(resumed.metrics) if r["step"] != 250]
    assert [int(r["step"]) for r in first.metrics] == [200, 250]
    assert rows == comparable(whole.metrics)
    # A white-noise run's checkpoint holds no pink noise, as before.
    train(tiny("sac", tmp_path / "white", steps=STARTS + 10, eval_every=STARTS + 10))
    assert "action_noise" not in read_checkpoint(list_checkpoints(tmp_path / "white")[0])


def test_each_seed_of_sac_pink_is_its_lone_run(tmp_path: Path) -> None:
    both = train_seeds(tiny("sac-pink", tmp_path / "both", seeds=(0, 1)))
    lone = [train(tiny("sac-pink", tmp_path / f"lone{s}", seed=s)) for s in (0, 1)]
    for mine, alone in zip(both, lone, strict=True):
        assert comparable(mine.metrics) == comparable(alone.metrics)
    assert comparable(both[0].metrics) != comparable(both[1].metrics)


def test_a_run_has_one_noise_stream_per_candidate() -> None:
    env = make_env("Pendulum-v1")
    assert noise_streams("sample", 8, 4) == 1
    assert noise_streams("ucb", 5, 4) == 5
    assert noise_streams("ids", 8, 3) == 24
    with pytest.raises(ValueError, match="unknown exploration rule"):
        noise_streams("greedy", 8, 1)
    one = make_action_noise("pink", 2, env, 1)
    many = make_action_noise("pink", 2, env, 1, streams=8)
    assert one is not None and many is not None and many.act_dim == 8
    one.new_episode()
    many.new_episode()
    assert one.current().shape == (1,) and many.current().shape == (8,)
    assert make_action_noise("white", 2, env, 1, streams=8) is None


@pytest.mark.parametrize("algo", ["ids", "sunrise"])
def test_pink_candidates_train_resume_exactly_and_keep_each_seeds_numbers(
    algo: str, tmp_path: Path
) -> None:
    pink = tiny(algo, tmp_path / "whole", action_noise="pink")
    trainer = Trainer(pink)
    (rows,) = trainer.train()
    assert sum(r["actor_updates"] for r in rows) > 0
    noise = trainer.runs[0].action_noise
    members = trainer.learner.n
    assert noise is not None and noise.act_dim == members * pink.candidates_per_actor * 1
    white = Trainer(tiny(algo, tmp_path / "white"))
    white.train()
    assert white.runs[0].action_noise is None
    acts = (t.buffers[0].act[:STEPS] for t in (white, trainer))
    sac_like, coloured = acts
    assert torch.equal(sac_like[:STARTS], coloured[:STARTS])
    assert (sac_like[STARTS:] != coloured[STARTS:]).float().mean() > 0.9
    # Resume mid-episode.
    out = tmp_path / "parts"
    train(tiny(algo, out, steps=250, action_noise="pink"))
    resumed = train(resume_config(out, steps=STEPS), resume=True)
    assert [r for r in comparable(resumed.metrics) if r["step"] != 250] == comparable(rows)
    # Several seeds per process: each its lone run.
    both = train_seeds(tiny(algo, tmp_path / "both", seeds=(3, 4), action_noise="pink"))
    assert comparable(both[0].metrics) == comparable(rows)
    lone = train(tiny(algo, tmp_path / "lone4", seed=4, action_noise="pink"))
    assert comparable(both[1].metrics) == comparable(lone.metrics)
