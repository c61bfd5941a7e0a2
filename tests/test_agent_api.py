"""The agent API: ``Agent.act`` on one observation and on a batch, ``Agent.save`` policy
files and ``Agent.load`` of policy files, checkpoints and run directories (issue 24)."""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from idsrl import Agent, Config, train
from idsrl.algo.config import resolve
from idsrl.algo.learner import EnsembleLearner
from idsrl.errors import CheckpointError
from idsrl.training.checkpoint import (
    POLICY_FORMAT_VERSION,
    POLICY_MAGIC,
    list_checkpoints,
    read_policy,
    save_policy,
)

OBS_DIM, ACT_DIM = 3, 1  # Pendulum-v1
# Batch rows vs single observations, in env units (Pendulum's torque is in [-2, 2]): the
# batched products round differently from single ones (seen: up to 4e-7), see below.
ATOL = 1e-5
# ids: greedy_q evaluation (argmax over the members' actions), IDS exploration with the
# running Q scale; sunrise: mean_action evaluation, UCB exploration; sac: one member.
ALGOS: dict[str, dict[str, Any]] = {
    "ids": dict(num_members=2, ids_scale="sigma"),
    "sunrise": dict(num_members=2),
    "sac": dict(),
}


def tiny(algo: str, out: Path, **changes: Any) -> Config:
    values: dict[str, Any] = dict(
        algo=algo, env="Pendulum-v1", steps=300, learning_starts=100, eval_every=150,
        eval_episodes=1, hidden_sizes=(8, 8), batch_size=16, buffer_size=2_000, out=out,
        progress=False, tensorboard=False, seed=5, threads=1, device="cpu",
    )  # fmt: skip
    values.update(changes)
    return Config(**values)


_TRAINED: dict[str, tuple[Agent, Path]] = {}


def _trained(algo: str, factory: pytest.TempPathFactory) -> tuple[Agent, Path]:
    """A tiny trained agent of ``algo`` and its run directory, trained once per session."""
    if algo not in _TRAINED:
        out = factory.mktemp(f"run-{algo}")
        _TRAINED[algo] = (train(tiny(algo, out, **ALGOS[algo])).agent, out)
    return _TRAINED[algo]


@pytest.fixture(params=list(ALGOS))
def trained(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Agent, Path]:
    """Each algorithm's tiny trained agent and its run directory."""
    return _trained(request.param, tmp_path_factory)


@pytest.fixture
def ids_agent(tmp_path_factory: pytest.TempPathFactory) -> tuple[Agent, Path]:
    return _trained("ids", tmp_path_factory)


def observations(batch: int, seed: int = 0) -> np.ndarray:
    """Pendulum-like observations (cos, sin, angular velocity), ``[batch, 3]`` float32."""
    rng = np.random.default_rng(seed)
    theta = rng.uniform(-np.pi, np.pi, batch)
    speed = rng.uniform(-8, 8, batch)
    return np.stack([np.cos(theta), np.sin(theta), speed], axis=1).astype(np.float32)


def generator_state(agent: Agent) -> torch.Tensor:
    return agent.learner.generator.get_state()


# --- act: one observation and batches ----------------------------------------------------


def test_batch_greedy_rows_equal_single_observations(trained: tuple[Agent, Path]) -> None:
    """Each row of a greedy batch is the single-observation answer for that row, to float
    tolerance (not bit for bit: see the full-width test below)."""
    agent, _ = trained
    obs = observations(37)
    batch = agent.act(obs)
    assert batch.shape == (37, ACT_DIM) and batch.dtype == np.float64
    single = np.stack([agent.act(row) for row in obs])
    np.testing.assert_allclose(batch, single, rtol=0, atol=ATOL)
    low, high = agent.action_space.low, agent.action_space.high
    assert np.all(batch >= low) and np.all(batch <= high)
    # A torch tensor, a float64 array and a nested list in: the same actions out.
    assert np.array_equal(agent.act(torch.from_numpy(obs)), batch)
    assert np.array_equal(agent.act(obs.astype(np.float64)), batch)
    assert np.array_equal(agent.act(obs.tolist()), batch)
    # A batch of one is a batch: [1, act_dim], the single observation's answer (compared
    # with that, not with row 0 of the wider batch: kernels differ by batch size per CPU).
    one = agent.act(obs[:1])
    assert one.shape == (1, ACT_DIM)
    assert np.array_equal(one, single[:1])


@pytest.mark.parametrize("algo", ["ids", "sunrise"])
def test_batch_greedy_rows_at_full_width(algo: Any) -> None:
    """At the presets' width (256, 256) and ensemble sizes (8 and 5 members), a batch and a
    single observation are not bit-identical on CPU: an ensemble layer is one bmm, and
    oneDNN/MKL choose kernels (and summation orders) by the batch size, so rows differ in
    the last bits (the tiny test nets happen to agree exactly). The rows agree to float
    tolerance, and greedy_q picks the same member in every row here (only a near-tie of two
    members' mean Q, within rounding, could pick the other)."""
    config = resolve(Config(algo=algo, env="Pendulum-v1", device="cpu"))
    learner = EnsembleLearner(config, OBS_DIM, ACT_DIM, torch.device("cpu"))
    agent = Agent(learner, gym.spaces.Box(-2.0, 2.0, (ACT_DIM,), np.float32))
    obs = observations(64, seed=6)
    batch = agent.act(obs)
    single = np.stack([agent.act(row) for row in obs])
    np.testing.assert_allclose(batch, single, rtol=0, atol=ATOL)


def test_batch_greedy_uses_the_members_rule(ids_agent: tuple[Agent, Path]) -> None:
    """greedy_q: the batch picks, per row, the member whose action has the best mean Q (an
    independent computation, not the single-observation code path)."""
    agent, _ = ids_agent
    learner = agent.learner
    obs = torch.from_numpy(observations(64, seed=1))
    with torch.no_grad():
        mean, _ = learner.actor(obs)  # [N, B, A]
        member_actions = torch.tanh(mean)
        q = torch.stack([learner.critic(obs, member_actions[m].expand(learner.num_critics,
                                                                      -1, -1)).mean(0)
                         for m in range(learner.n)])  # fmt: skip
        picks = q.argmax(0)
        best = member_actions[picks, torch.arange(64)]
    assert set(picks.tolist()) == {0, 1}, "the batch should exercise both members"
    expected = agent._scaler.to_env(best.numpy())
    assert np.allclose(agent.act(obs), expected, rtol=0, atol=1e-6)


def test_batch_explore_is_the_single_calls_in_order(trained: tuple[Agent, Path]) -> None:
    """Exploring on a batch acts row by row: the same actions and the same random draws
    as one single-observation call per row."""
    agent, _ = trained
    obs = observations(6, seed=2)
    start = generator_state(agent)
    batch = agent.act(obs, explore=True)
    after_batch = generator_state(agent)
    agent.learner.generator.set_state(start)
    single = np.stack([agent.act(row, explore=True) for row in obs])
    assert batch.shape == (6, ACT_DIM)
    assert np.array_equal(batch, single)
    assert torch.equal(generator_state(agent), after_batch)
    low, high = agent.action_space.low, agent.action_space.high
    assert np.all(batch >= low) and np.all(batch <= high)


def test_single_observation_and_empty_batch(ids_agent: tuple[Agent, Path]) -> None:
    agent, _ = ids_agent
    obs = observations(1)[0]
    assert agent.act(obs).shape == (ACT_DIM,)
    assert agent.act(obs, explore=True).shape == (ACT_DIM,)
    assert agent.act(torch.from_numpy(obs)).shape == (ACT_DIM,)
    for explore in (False, True):
        empty = agent.act(np.zeros((0, OBS_DIM)), explore=explore)
        assert empty.shape == (0, ACT_DIM)


@pytest.mark.parametrize(
    "shape", [(4, OBS_DIM + 1), (OBS_DIM + 1,), (2, 4, OBS_DIM), (1, 1, OBS_DIM), ()]
)
@pytest.mark.parametrize("explore", [False, True])
def test_wrong_shapes_are_a_clear_value_error(
    ids_agent: tuple[Agent, Path], shape: tuple[int, ...], explore: bool
) -> None:
    agent, _ = ids_agent
    with pytest.raises(ValueError) as info:
        agent.act(np.zeros(shape, dtype=np.float32), explore=explore)
    message = str(info.value)
    assert "\n" not in message
    assert "expects an observation of shape (3,) or a batch of shape (B, 3)" in message
    assert f"got shape {shape}" in message


# --- save and load ------------------------------------------------------------------------


def test_policy_file_round_trip(trained: tuple[Agent, Path], tmp_path: Path) -> None:
    """A policy file is a small fraction of a checkpoint, and the agent loaded from it acts
    and evaluates exactly as the one that saved it (greedy, and exploring from the saved
    generator state)."""
    agent, run_dir = trained
    path = agent.save(tmp_path / "policy.pt")
    assert path == tmp_path / "policy.pt"
    assert path.read_bytes().startswith(POLICY_MAGIC)
    checkpoint = list_checkpoints(run_dir)[0]
    policy_size, checkpoint_size = path.stat().st_size, checkpoint.stat().st_size
    print(f"\npolicy file {policy_size} B, checkpoint {checkpoint_size} B "
          f"({agent.config.algo})")  # fmt: skip
    # The checkpoint adds the target critics, Adam's two moments of every network and the
    # replay (about 5x the policy file, at this size as at full size); at this size the zip
    # framing of torch.save, the config and the generator state are most of the policy file.
    assert policy_size * 4 < checkpoint_size
    networks = [*agent.learner.actor.parameters(), *agent.learner.critic.parameters()]
    assert policy_size < sum(t.numel() * t.element_size() for t in networks) + 16_384
    saved = read_policy(path)
    assert saved["format_version"] == POLICY_FORMAT_VERSION
    assert "buffer" not in saved and not any("opt" in key for key in saved)

    loaded = Agent.load(path, device="cpu")
    assert loaded.config == agent.config
    obs = observations(11, seed=3)
    assert np.array_equal(loaded.act(obs), agent.act(obs))
    for row in obs[:3]:
        assert np.array_equal(loaded.act(row), agent.act(row))
    # The loaded generator is where the saved agent's was (no draws since the save).
    assert torch.equal(generator_state(loaded), generator_state(agent))
    assert np.array_equal(loaded.act(obs, explore=True), agent.act(obs, explore=True))
    assert loaded.evaluate(episodes=2) == agent.evaluate(episodes=2)


def test_policy_from_another_device_type_keeps_a_fresh_generator(
    ids_agent: tuple[Agent, Path], tmp_path: Path
) -> None:
    """A policy saved on a GPU loads on a CPU (tensors are saved on the CPU); the saved
    generator state (another layout) is not restored: the fresh one of the seed is used."""
    agent, _ = ids_agent
    saved = read_policy(agent.save(tmp_path / "policy.pt"))
    saved["generator_device"] = "cuda"
    saved["generator"] = torch.zeros(16, dtype=torch.uint8)  # a CUDA generator's layout
    del saved["format_version"]
    save_policy(tmp_path / "gpu.pt", saved)
    loaded = Agent.load(tmp_path / "gpu.pt", device="cpu")
    fresh = EnsembleLearner(agent.config, OBS_DIM, ACT_DIM, torch.device("cpu")).generator
    assert torch.equal(generator_state(loaded), fresh.get_state())
    obs = observations(4, seed=5)
    assert np.array_equal(loaded.act(obs), agent.act(obs))


def test_load_reads_run_directories_and_checkpoint_files(ids_agent: tuple[Agent, Path]) -> None:
    agent, run_dir = ids_agent
    obs = observations(5, seed=4)
    from_dir = Agent.load(run_dir, device="cpu")
    from_file = Agent.load(list_checkpoints(run_dir)[0], device="cpu")
    assert np.array_equal(from_dir.act(obs), agent.act(obs))
    assert np.array_equal(from_file.act(obs), agent.act(obs))


def test_save_overwrites_atomically(ids_agent: tuple[Agent, Path], tmp_path: Path,
                                    monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    agent, _ = ids_agent
    path = agent.save(tmp_path / "policy.pt")
    before = path.read_bytes()
    agent.save(path)  # overwriting is fine
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.pt"]

    def crash(fd: int) -> None:
        raise OSError("disk on fire")

    monkeypatch.setattr(os, "fsync", crash)
    with pytest.raises(OSError, match="disk on fire"):
        agent.save(path)
    monkeypatch.undo()
    # The old file is intact and no temporary file is left behind.
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.pt"]
    with pytest.raises(ValueError, match="is a directory"):
        agent.save(tmp_path)


def _one_line_error(path: Path) -> str:
    with pytest.raises(CheckpointError) as info:
        Agent.load(path, device="cpu")
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    return message


def test_load_refuses_other_files(ids_agent: tuple[Agent, Path], tmp_path: Path) -> None:
    agent, run_dir = ids_agent
    cases = {
        "empty.pt": (b"", "it is empty"),
        "text.pt": (b"hello world, not a policy", "it starts with b'hello wo'"),
    }
    plain = io.BytesIO()
    torch.save({"actor": agent.learner.actor.state_dict()}, plain)
    cases["plain.pt"] = (plain.getvalue(), "a zip archive")
    for name, (data, found) in cases.items():
        path = tmp_path / name
        path.write_bytes(data)
        message = _one_line_error(path)
        assert "neither an idsrl policy file nor a checkpoint" in message and found in message
    # read_policy on a checkpoint says what it is.
    with pytest.raises(
        CheckpointError, match=r"not an idsrl policy file \(it is an idsrl checkpoint\)"
    ):
        read_policy(list_checkpoints(run_dir)[0])


def test_load_refuses_unknown_versions_and_damage(
    ids_agent: tuple[Agent, Path], tmp_path: Path
) -> None:
    agent, _ = ids_agent
    good = agent.save(tmp_path / "policy.pt").read_bytes()
    head = len(POLICY_MAGIC)
    newer = tmp_path / "newer.pt"
    newer.write_bytes(good[:head] + (7).to_bytes(4, "little") + good[head + 4 :])
    message = _one_line_error(newer)
    assert "idsrl policy file of format version 7" in message
    assert f"reads version {POLICY_FORMAT_VERSION}" in message
    flipped = bytearray(good)
    flipped[-10] ^= 0xFF
    (tmp_path / "flipped.pt").write_bytes(bytes(flipped))
    assert "checksum mismatch" in _one_line_error(tmp_path / "flipped.pt")
    (tmp_path / "cut.pt").write_bytes(good[: len(good) // 2])
    assert "checksum mismatch" in _one_line_error(tmp_path / "cut.pt")
    (tmp_path / "stub.pt").write_bytes(good[: head + 6])
    assert "truncated idsrl policy file" in _one_line_error(tmp_path / "stub.pt")
