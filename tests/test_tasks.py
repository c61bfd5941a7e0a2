"""Tests of the tasks table of success thresholds and of the action cost (issue 25)."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from idsrl import Config, train
from idsrl.algo.config import resolve
from idsrl.envs import (
    ACTION_COST_KEY,
    DENSE_REWARD_KEY,
    SUCCESS_THRESHOLDS,
    ActionCost,
    SparseReward,
    action_cost,
    build_env,
    env_record,
    make_env,
    register_success_threshold,
    shipped_success_threshold,
    success_threshold,
)
from idsrl.errors import ConfigError
from idsrl.training.records import write_config

DMC_CARTPOLE = "dm_control/cartpole-swingup_sparse-v0"


class ScriptedEnv(gym.Env[np.ndarray, np.ndarray]):
    """Rewards follow a script; actions in [-5, 5]^2 (so the env's units are not [-1, 1])."""

    def __init__(self, rewards: tuple[float, ...] = (0.5, 2.0, -1.0)) -> None:
        self.rewards = rewards
        self.action_space = spaces.Box(-5.0, 5.0, (2,), np.float32)
        self.observation_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.t = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(3, np.float32), {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        reward = self.rewards[self.t % len(self.rewards)]
        self.t += 1
        return np.zeros(3, np.float32), reward, self.t >= len(self.rewards), False, {}


SCRIPTED_ID = "IdsrlTasksScripted-v0"
if SCRIPTED_ID not in gym.registry:
    gym.register(SCRIPTED_ID, entry_point=ScriptedEnv)


@pytest.fixture
def table() -> Iterator[dict[str, float]]:
    """The live table, restored after the test (registrations are process-wide)."""
    saved = dict(SUCCESS_THRESHOLDS)
    yield SUCCESS_THRESHOLDS
    SUCCESS_THRESHOLDS.clear()
    SUCCESS_THRESHOLDS.update(saved)


# --- the tasks table of success thresholds --------------------------------------------------


def test_shipped_success_thresholds() -> None:
    assert shipped_success_threshold("MountainCarContinuous-v0") == 90.0
    # Gymnasium's own "solved" return for MountainCarContinuous
    assert gym.spec("MountainCarContinuous-v0").reward_threshold == 90.0
    assert shipped_success_threshold(DMC_CARTPOLE) == 100.0
    assert shipped_success_threshold("Hopper-v5") is None


def test_success_threshold_of_a_config() -> None:
    assert success_threshold(Config(env="MountainCarContinuous-v0")) == 90.0
    assert success_threshold(Config(env=DMC_CARTPOLE)) == 100.0
    assert success_threshold(Config(env="Hopper-v5")) is None
    # the config's own value wins, for a task in the table and for one outside it
    assert success_threshold(Config(env="MountainCarContinuous-v0", success_threshold=50)) == 50
    assert success_threshold(Config(env="Hopper-v5", success_threshold=3000.0)) == 3000.0
    assert success_threshold(Config(env="Hopper-v5", success_threshold=-1.5)) == -1.5
    with pytest.raises(ConfigError, match="finite"):
        success_threshold(Config(env="Hopper-v5", success_threshold=math.inf))


def test_register_success_threshold(table: dict[str, float]) -> None:
    assert register_success_threshold("Pendulum-v1", -200) is None
    assert table["Pendulum-v1"] == -200.0 and isinstance(table["Pendulum-v1"], float)
    assert success_threshold(Config(env="Pendulum-v1")) == -200.0
    assert success_threshold(Config(env="Pendulum-v1", success_threshold=-150.0)) == -150.0
    # replacing returns the old value
    assert register_success_threshold("Pendulum-v1", -180.0) == -200.0
    assert shipped_success_threshold("Pendulum-v1") == -180.0
    for bad in (math.nan, math.inf, "high", None, True):
        with pytest.raises(ConfigError):
            register_success_threshold("Pendulum-v1", bad)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="env_id"):
        register_success_threshold("", 1.0)
    assert shipped_success_threshold("Pendulum-v1") == -180.0  # failed calls change nothing


def test_registration_restored_by_fixture() -> None:
    assert "Pendulum-v1" not in SUCCESS_THRESHOLDS


def test_plugin_module_registers_its_threshold(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, table: dict[str, float]
) -> None:
    """A ``module:EnvId`` id imports its module, which may register the env's threshold."""
    (tmp_path / "idsrl_test_plugin_task.py").write_text(
        "from idsrl.envs import register_success_threshold\n"
        "register_success_threshold('IdsrlPluginTask-v0', 7.5)\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "idsrl_test_plugin_task", raising=False)
    assert success_threshold(Config(env="idsrl_test_plugin_task:IdsrlPluginTask-v0")) == 7.5
    # a module that cannot be imported: no entry (make_env reports the import error)
    assert shipped_success_threshold("idsrl_no_such_module_xyz:Other-v0") is None


def test_env_record_records_the_resolved_success_threshold(table: dict[str, float]) -> None:
    shipped = env_record("MountainCarContinuous-v0", None, None, None)
    assert shipped["success_threshold"] == 90.0
    assert shipped["success_threshold_source"] == "shipped"
    assert shipped["action_cost"] == 0.0
    explicit = env_record("MountainCarContinuous-v0", None, None, None, success_threshold=80)
    assert explicit["success_threshold"] == 80.0
    assert explicit["success_threshold_source"] == "explicit"
    none = env_record("Hopper-v5", None, None, None, action_cost=0.25)
    assert none["success_threshold"] is None and none["success_threshold_source"] is None
    assert none["action_cost"] == 0.25
    register_success_threshold("Hopper-v5", 3000.0)
    assert env_record("Hopper-v5", None, None, None)["success_threshold"] == 3000.0
    json.dumps(explicit)
    with pytest.raises(ConfigError):
        env_record("Hopper-v5", None, None, None, action_cost=-1.0)


@pytest.mark.parametrize(
    ("env", "given", "expected", "source"),
    [
        ("MountainCarContinuous-v0", None, 90.0, "shipped"),
        ("MountainCarContinuous-v0", 45.0, 45.0, "explicit"),
        ("Pendulum-v1", None, None, None),
        ("Pendulum-v1", -300.0, -300.0, "explicit"),
    ],
)
def test_config_json_records_the_success_threshold(
    tmp_path: Path, env: str, given: float | None, expected: float | None, source: str | None
) -> None:
    config = resolve(
        Config(env=env, success_threshold=given, action_cost=0.5, matmul_dtype="float32")
    )
    write_config(tmp_path, config, torch.device("cpu"))
    record = json.loads((tmp_path / "config.json").read_text())
    assert record["env"]["success_threshold"] == expected
    assert record["env"]["success_threshold_source"] == source
    assert record["env"]["action_cost"] == 0.5
    assert record["config"]["success_threshold"] == given
    assert record["config"]["action_cost"] == 0.5


# --- the action cost --------------------------------------------------------------------------


def test_action_cost_by_hand() -> None:
    assert action_cost(np.array([3.0, 4.0]), 0.1) == pytest.approx(0.5)  # 0.1 * ||(3, 4)||
    assert action_cost([[1.0, -1.0], [1.0, -1.0]], 1.0) == pytest.approx(2.0)  # flattened
    assert action_cost(np.zeros(2), 10.0) == 0.0

    env = ActionCost(ScriptedEnv(rewards=(0.5, 2.0, -1.0)), cost=0.1)
    assert env.cost == 0.1
    env.reset(seed=0)
    actions = [np.array([3.0, 4.0]), np.array([0.0, 0.0]), np.array([-5.0, 0.0])]
    got = [env.step(a) for a in actions]
    assert [r for _, r, *_ in got] == pytest.approx([0.5 - 0.5, 2.0, -1.0 - 0.5])
    assert [info[DENSE_REWARD_KEY] for *_, info in got] == [0.5, 2.0, -1.0]
    assert [info[ACTION_COST_KEY] for *_, info in got] == pytest.approx([0.5, 0.0, 0.5])
    assert all(isinstance(r, float) for _, r, *_ in got)


@pytest.mark.parametrize("bad", [-0.1, math.nan, math.inf, "x"])
def test_action_cost_must_be_finite_and_non_negative(bad: Any) -> None:
    with pytest.raises(ConfigError, match="action cost"):
        ActionCost(ScriptedEnv(), bad)
    with pytest.raises(ConfigError, match="action cost"):
        make_env(SCRIPTED_ID, action_cost=bad)
    with pytest.raises(ConfigError, match="action_cost"):
        resolve(Config(env=SCRIPTED_ID, action_cost=-0.1))


def test_make_env_applies_the_cost_after_sparsification() -> None:
    """Sparse and cost: the agent gets sparsify(r) - c*||a||; dense_reward stays r."""
    env = make_env(SCRIPTED_ID, sparse_threshold=1.0, action_cost=0.2)
    assert isinstance(env, ActionCost) and isinstance(env.env, SparseReward)
    env.reset(seed=0)
    a = np.array([3.0, -4.0])  # ||a|| = 5, cost 1.0
    got = [env.step(a) for _ in range(3)]
    assert [r for _, r, *_ in got] == pytest.approx([0.0 - 1.0, 2.0 - 1.0, 0.0 - 1.0])
    assert [info[DENSE_REWARD_KEY] for *_, info in got] == [0.5, 2.0, -1.0]


def test_no_cost_leaves_the_env_as_before() -> None:
    dense = make_env(SCRIPTED_ID)
    sparse = make_env(SCRIPTED_ID, sparse_threshold=1.0, action_cost=0.0)
    assert "ActionCost" not in str(dense) and "ActionCost" not in str(sparse)
    assert isinstance(sparse, SparseReward)
    sparse.reset(seed=0)
    _, reward, *_ = sparse.step(np.array([5.0, 5.0]))
    assert reward == 0.0  # sparsified 0.5, no cost


def test_build_env_uses_the_config_action_cost() -> None:
    env = build_env(Config(env="Pendulum-v1", action_cost=0.3))
    assert isinstance(env, ActionCost) and env.cost == 0.3
    env.reset(seed=0)
    action = np.array([1.5], dtype=np.float32)  # Pendulum's torque, in [-2, 2]
    _, reward, _, _, info = env.step(action)
    assert float(reward) == pytest.approx(info[DENSE_REWARD_KEY] - 0.3 * 1.5)
    env.close()
    assert "ActionCost" not in str(build_env(Config(env="Pendulum-v1")))


STARTS = 450


def _tiny(action_cost: float, out: Path) -> Config:
    # Before learning_starts there is no gradient update, so runs with and without the cost
    # act identically (same seed, same random warm-up actions, same untrained greedy policy).
    return Config(
        algo="sac", env="Pendulum-v1", steps=600, learning_starts=STARTS, eval_every=200,
        eval_episodes=1, hidden_sizes=(16,), batch_size=16, buffer_size=1_000, out=out,
        progress=False, tensorboard=False, seed=5, action_cost=action_cost,
    )  # fmt: skip


def test_a_runs_dense_return_is_the_cost_free_return(tmp_path: Path) -> None:
    free = train(_tiny(0.0, tmp_path / "free")).metrics
    costly = train(_tiny(0.5, tmp_path / "cost")).metrics
    assert [r["step"] for r in costly] == [200, 400, 600]
    before = [(f, c) for f, c in zip(free, costly, strict=True) if c["step"] < STARTS]
    assert len(before) == 2
    for f, c in before:
        # logged beside the trained return: the env's own, cost-free return
        assert c["eval_dense_return_mean"] == f["eval_return_mean"]
        assert c["train_dense_return_mean"] == f["train_return_mean"]
        assert f["eval_dense_return_mean"] == f["eval_return_mean"]  # no cost: the same
        # the trained (and evaluated) return pays the cost: Pendulum's actions are not all 0
        assert c["eval_return_mean"] < c["eval_dense_return_mean"]
        assert c["train_return_mean"] < c["train_dense_return_mean"]
    # after updates the runs differ, but the cost run still logs its cost-free return beside
    assert costly[-1]["eval_return_mean"] < costly[-1]["eval_dense_return_mean"]
    record = json.loads((tmp_path / "cost" / "config.json").read_text())
    assert record["env"]["action_cost"] == 0.5
