"""Tests of the environment layer: make_env, the sparse reward and its calibration."""

from __future__ import annotations

import copy
import importlib.metadata
import importlib.util
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st

from idsrl import TrainResult, train
from idsrl.agent import resume_config
from idsrl.algo.config import Config
from idsrl.envs import (
    DENSE_REWARD_KEY,
    CalibrateArgs,
    SparseReward,
    build_env,
    calibrate,
    env_record,
    episode_confidence_interval,
    make_env,
    random_rollout,
    run_calibrate,
    shipped_success_threshold,
    shipped_table,
    shipped_threshold,
    sparse_quantile,
    sparsify_reward,
    zeroed_mask,
)
from idsrl.envs.calibrate import _t_quantile_975, parse_env_kwargs
from idsrl.envs.make import _import_dmc
from idsrl.envs.thresholds import load_table, write_entry
from idsrl.errors import ConfigError, EnvError

SHIPPED_ENVS = ("Hopper-v5", "Walker2d-v5", "Ant-v5", "HalfCheetah-v5", "Humanoid-v5")
HAS_DMC = all(importlib.util.find_spec(m) is not None for m in ("shimmy", "dm_control"))
IN_CI = os.environ.get("CI", "").lower() in {"1", "true", "yes"}
DMC_CARTPOLE = "dm_control/cartpole-swingup_sparse-v0"


@pytest.fixture
def dmc() -> None:
    """Skip without the dmc extra, except in CI, whose scripts/setup.sh installs it."""
    if HAS_DMC:
        return
    if IN_CI:
        pytest.fail("CI installs the dmc extra (scripts/setup.sh) but shimmy/dm_control is missing")
    pytest.skip("the dmc extra is not installed (pip install -e '.[dmc]'; scripts/setup.sh does)")


class ScriptedEnv(gym.Env[np.ndarray, np.ndarray]):
    """A tiny env whose rewards follow a script; spaces are configurable for error tests."""

    def __init__(
        self,
        rewards: tuple[float, ...] = (0.5, 1.0, 1.5, -2.0),
        action_space: spaces.Space[Any] | None = None,
        observation_space: spaces.Space[Any] | None = None,
    ) -> None:
        self.rewards = rewards
        self.action_space = action_space or spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = observation_space or spaces.Box(-np.inf, np.inf, (3,), np.float64)
        self.t = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        super().reset(seed=seed)
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        reward = self.rewards[self.t % len(self.rewards)]
        self.t += 1
        return self.observation_space.sample(), reward, self.t >= len(self.rewards), False, {}


def _register(name: str, **kwargs: Any) -> str:
    env_id = f"IdsrlTest{name}-v0"
    if env_id not in gym.registry:
        gym.register(env_id, entry_point=lambda **kw: ScriptedEnv(**{**kwargs, **kw}))
    return env_id


# --- the sparse-reward formula and wrapper --------------------------------------------------


@pytest.mark.parametrize(
    ("reward", "threshold", "expected"),
    [
        (0.5, 1.0, 0.0),  # below tau -> 0
        (1.0, 1.0, 1.0),  # at tau -> kept
        (1.5, 1.0, 1.5),  # above tau -> kept
        (-2.0, 1.0, 0.0),
        (-1.0, -0.5, 0.0),  # negative tau: below -> 0
        (-0.5, -0.5, -0.5),  # at a negative tau -> kept, negative
        (0.3, -0.5, 0.3),
    ],
)
def test_sparsify_reward_by_hand(reward: float, threshold: float, expected: float) -> None:
    out = sparsify_reward(reward, threshold)
    assert isinstance(out, float)
    assert out == expected


def test_sparse_wrapper_formula_and_dense_info() -> None:
    env = SparseReward(ScriptedEnv(rewards=(0.5, 1.0, 1.5, -2.0)), threshold=1.0)
    assert env.threshold == 1.0
    env.reset(seed=0)
    got = [env.step(env.action_space.sample()) for _ in range(4)]
    assert [r for _, r, *_ in got] == [0.0, 1.0, 1.5, 0.0]
    assert [info[DENSE_REWARD_KEY] for *_, info in got] == [0.5, 1.0, 1.5, -2.0]


def test_sparse_wrapper_rejects_non_finite_threshold() -> None:
    with pytest.raises(ConfigError):
        SparseReward(ScriptedEnv(), threshold=math.nan)
    with pytest.raises(ConfigError):
        make_env("Hopper-v5", sparse_threshold=math.inf)


@pytest.mark.parametrize("sparse", [False, True])
def test_make_env_always_reports_dense_reward(sparse: bool) -> None:
    tau = 1.2
    env = make_env("Hopper-v5", sparse_threshold=tau if sparse else None)
    assert isinstance(env, SparseReward) == sparse
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(30):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        dense = info[DENSE_REWARD_KEY]
        assert isinstance(dense, float)
        assert float(reward) == (sparsify_reward(dense, tau) if sparse else dense)
        if terminated or truncated:
            env.reset()
    env.close()


# --- make_env errors and observation handling ----------------------------------------------


def test_unknown_id_suggests_close_match() -> None:
    with pytest.raises(EnvError, match="Hopper-v5"):
        make_env("Hoper-v5")


def test_unknown_id_without_close_match_explains() -> None:
    with pytest.raises(EnvError, match="pprint_registry"):
        make_env("qqqqqqqqqqqqqqq-v9")


def test_discrete_env_is_a_clear_error() -> None:
    with pytest.raises(EnvError, match="continuous Box actions"):
        make_env("CartPole-v1")


def test_unbounded_action_space_is_an_error() -> None:
    env_id = _register("Unbounded", action_space=spaces.Box(-np.inf, np.inf, (2,), np.float32))
    with pytest.raises(EnvError, match="unbounded or non-finite action bounds"):
        make_env(env_id)


def test_non_box_observation_is_an_error() -> None:
    env_id = _register("DiscreteObs", observation_space=spaces.Discrete(4))
    with pytest.raises(EnvError, match="observation space"):
        make_env(env_id)


def test_dict_of_box_observations_is_flattened_to_float32() -> None:
    obs_space = spaces.Dict(
        {"a": spaces.Box(-1.0, 1.0, (2,), np.float64), "b": spaces.Box(0.0, 1.0, (3,))}
    )
    env = make_env(_register("DictObs", observation_space=obs_space))
    assert env.observation_space.shape == (5,)
    assert env.observation_space.dtype == np.float32
    obs, _ = env.reset(seed=0)
    assert obs.shape == (5,) and obs.dtype == np.float32


def test_both_sparsity_and_threshold_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="not both"):
        make_env("Hopper-v5", sparsity=0.9, sparse_threshold=1.0)


@pytest.mark.parametrize("sparsity", [0.0, 1.0, -0.1, 1.5, math.nan, math.inf])
def test_sparsity_out_of_range(sparsity: float) -> None:
    with pytest.raises(ConfigError, match="sparsity"):
        make_env("Hopper-v5", sparsity=sparsity)


def test_sparsity_without_shipped_entry() -> None:
    for env_id, sparsity in [("Hopper-v5", 0.5), ("Pendulum-v1", 0.9)]:
        with pytest.raises(EnvError) as info:
            make_env(env_id, sparsity=sparsity)
        message = str(info.value)
        assert "idsrl calibrate" in message and "--sparse-threshold" in message
        assert "Hopper-v5 @ sparsity 0.9" in message  # lists what is shipped


def test_shipped_threshold_needs_the_calibrated_env_kwargs() -> None:
    assert shipped_threshold("Hopper-v5", 0.9, {"ctrl_cost_weight": 0.5}) is None
    with pytest.raises(EnvError, match="default kwargs"):
        make_env("Hopper-v5", sparsity=0.9, env_kwargs={"ctrl_cost_weight": 0.5})


def test_bad_env_kwargs_is_an_env_error() -> None:
    with pytest.raises(EnvError, match="env_kwargs"):
        make_env("Hopper-v5", env_kwargs={"no_such_kwarg": 1})


def test_shipped_sparsity_builds_the_sparse_env() -> None:
    env = make_env("Hopper-v5", sparsity=0.9)
    assert isinstance(env, SparseReward)
    assert env.threshold == shipped_threshold("Hopper-v5", 0.9)
    env.close()


def test_observations_are_float32() -> None:
    env = make_env("Hopper-v5", env_kwargs={"reset_noise_scale": 0.01})
    space = env.observation_space
    assert isinstance(space, spaces.Box) and space.dtype == np.float32
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs in space
    obs, *_ = env.step(env.action_space.sample())
    assert obs.dtype == np.float32
    env.close()
    # a float32 env gets no extra wrapper; a float64 one gets the cast
    scripted = make_env(_register("F32", observation_space=spaces.Box(-1.0, 1.0, (3,), np.float32)))
    assert "Float32Observation" not in str(scripted)
    assert "Float32Observation" in str(make_env(_register("F64")))


def test_dm_control_without_shimmy_says_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "shimmy", None)  # as if not installed: import fails
    with pytest.raises(EnvError, match=r"shimmy\[dm-control\].*dmc"):
        _import_dmc()
    if DMC_CARTPOLE not in gym.registry:  # shimmy not imported yet: make_env says the same
        with pytest.raises(EnvError, match=r"shimmy\[dm-control\]"):
            make_env(DMC_CARTPOLE)


def test_dm_control_cartpole_swingup_sparse_builds_and_steps(dmc: None) -> None:
    env = build_env(Config(env=DMC_CARTPOLE))
    obs_space, act_space = env.observation_space, env.action_space
    # position (cart x, cos, sin of the pole angle) then velocity (cart, pole), flattened
    assert isinstance(obs_space, spaces.Box) and obs_space.shape == (5,)
    assert obs_space.dtype == np.float32
    assert isinstance(act_space, spaces.Box) and act_space.shape == (1,)
    assert np.all(act_space.low == -1.0) and np.all(act_space.high == 1.0)
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (5,) and obs in obs_space
    assert obs[1] == pytest.approx(-1.0, abs=0.01)  # swing-up: the pole starts hanging down
    act_space.seed(0)
    for t in range(1, 1001):
        action = act_space.sample() if t <= 5 else np.zeros(1)
        obs, reward, terminated, truncated, info = env.step(action)
        assert obs.dtype == np.float32 and obs.shape == (5,) and np.all(np.isfinite(obs))
        assert float(reward) in (0.0, 1.0)  # the sparse reward: 1 upright and centred, else 0
        assert info[DENSE_REWARD_KEY] == float(reward)  # not sparsified by idsrl
        assert not terminated and truncated == (t == 1000)  # 1000-step episodes
    env.close()


def test_dm_control_np_random_is_a_gymnasium_generator(dmc: None) -> None:
    """shimmy's np_random is dm_control's RandomState; make_env's is Gymnasium's Generator,
    and restoring its state before a seedless reset replays the episode's start (what a
    resumed run relies on, idsrl.training.runstate)."""
    env = make_env(DMC_CARTPOLE)
    base = env.unwrapped
    assert isinstance(base.np_random, np.random.Generator)
    first, _ = env.reset(seed=3)
    assert np.array_equal(env.reset(seed=3)[0], first)
    assert not np.array_equal(env.reset(seed=4)[0], first)
    state = copy.deepcopy(base.np_random.bit_generator.state)
    nxt, _ = env.reset()
    assert not np.array_equal(nxt, first)
    base.np_random.bit_generator.state = state
    assert np.array_equal(env.reset()[0], nxt)
    env.close()


def test_dm_control_run_trains_and_resumes_exactly(dmc: None, tmp_path: Path) -> None:
    """A tiny SAC run on the DMC task, with an action cost; stopped mid-episode (episodes are
    1000 steps) and resumed, it continues as the uninterrupted run."""

    def tiny(out: Path, steps: int) -> Config:
        return Config(
            algo="sac", env=DMC_CARTPOLE, steps=steps, learning_starts=100, eval_every=200,
            eval_episodes=1, hidden_sizes=(16,), batch_size=16, buffer_size=1_000, out=out,
            progress=False, tensorboard=False, seed=2, action_cost=0.1,
        )  # fmt: skip

    def rows(result: TrainResult) -> list[dict[str, float | None]]:
        # wall-clock columns differ between any two runs; NaN (no value) is mapped to None
        timing = {"wall_time", "env_steps_per_s"}
        return [
            {k: None if math.isnan(v) else v for k, v in r.items() if k not in timing}
            for r in result.metrics
        ]

    full = train(tiny(tmp_path / "full", 200))
    (row,) = full.metrics
    assert row["step"] == 200 and math.isfinite(row["eval_return_mean"])
    assert 0.0 <= row["eval_dense_return_mean"] <= 1000.0  # the sparse reward, cost-free
    assert row["eval_return_mean"] < row["eval_dense_return_mean"]  # it paid the cost
    record = json.loads((tmp_path / "full" / "config.json").read_text())["env"]
    assert record["success_threshold"] == 100.0 and record["action_cost"] == 0.1
    train(tiny(tmp_path / "resumed", 150))
    resumed = train(resume_config(tmp_path / "resumed", steps=200), resume=True)
    assert [r for r in rows(resumed) if r["step"] == 200] == rows(full)


def _swing_up_and_balance(obs: np.ndarray) -> np.ndarray:
    """A crude hand-written controller: energy pumping while the pole is low, then a linear
    balancer near upright (gains from a small grid search)."""
    x, cos, sin, x_dot, omega = (float(v) for v in obs)
    if cos > 0.85:
        u = 10.0 * sin + 5.0 * omega + 0.5 * x + 2.0 * x_dot
    else:
        energy = 0.5 * omega**2 + 10.0 * (cos - 1.0)  # 0: upright at rest
        u = 0.5 * energy * omega * cos - 0.5 * x
    return np.clip([u], -1.0, 1.0)


def test_cartpole_swingup_sparse_success_threshold_splits_random_from_balancing(
    dmc: None,
) -> None:
    """The shipped threshold (idsrl.envs.tasks) lies between what the random policy and a
    policy that swings up and balances score."""
    threshold = shipped_success_threshold(DMC_CARTPOLE)
    assert threshold == 100.0
    env = make_env(DMC_CARTPOLE)
    env.action_space.seed(0)

    def episode(policy: Any, seed: int) -> float:
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy(obs))
            total, done = total + float(reward), terminated or truncated
        return total

    assert episode(lambda _: env.action_space.sample(), seed=0) < threshold
    balanced = [episode(_swing_up_and_balance, seed) for seed in (0, 1)]
    assert all(threshold * 5 < r <= 1000 for r in balanced)  # about 680
    env.close()


def test_env_record_of_a_dm_control_id(dmc: None) -> None:
    record = env_record(DMC_CARTPOLE, None, None, None)
    assert record["versions"]["shimmy"] == _installed("shimmy")
    assert record["versions"]["dm_control"] == _installed("dm-control")
    assert record["versions"]["dm_control"] is not None
    assert record["success_threshold"] == 100.0


def test_mujoco_gymnasium_task_still_steps() -> None:
    """Hopper-v5 builds and steps beside dm_control (both need the same mujoco)."""
    env = build_env(Config(env="Hopper-v5"))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (11,) and obs.dtype == np.float32
    env.action_space.seed(0)
    for _ in range(10):
        obs, reward, *_ = env.step(env.action_space.sample())
        assert np.all(np.isfinite(obs)) and math.isfinite(float(reward))
    env.close()


# --- env_record -------------------------------------------------------------------------------


def _installed(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def test_env_record_content() -> None:
    versions = {"gymnasium": _installed("gymnasium"), "mujoco": _installed("mujoco")}
    assert versions["gymnasium"] is not None

    dense = env_record("Hopper-v5", None, None, None)
    assert dense["env_id"] == "Hopper-v5" and dense["env_kwargs"] == {}
    assert dense["sparse_threshold"] is None and dense["sparsity"] is None
    assert dense["threshold_source"] is None and dense["versions"] == versions
    assert dense["action_cost"] == 0.0 and dense["success_threshold"] is None

    explicit = env_record("Walker2d-v5", {"frame_skip": 2}, 0.25, None)
    assert explicit["env_kwargs"] == {"frame_skip": 2}
    assert explicit["sparse_threshold"] == 0.25 and explicit["threshold_source"] == "explicit"

    shipped = env_record("Ant-v5", {}, None, 0.9)
    assert shipped["sparse_threshold"] == shipped_threshold("Ant-v5", 0.9)
    assert shipped["threshold_source"] == "shipped" and shipped["sparsity"] == 0.9
    assert shipped["calibration"] == {"steps": 100_000, "seed": 0}
    json.dumps(shipped)  # goes into a JSON config

    with pytest.raises(ConfigError):
        env_record("Ant-v5", {}, 1.0, 0.9)


# --- calibration ------------------------------------------------------------------------------


def test_sparse_quantile_without_ties_is_the_order_statistic() -> None:
    rewards = np.random.default_rng(0).normal(size=1001)
    tau = sparse_quantile(rewards, 0.9)
    assert tau == np.sort(rewards)[round(0.9 * 1001)]
    assert np.count_nonzero(rewards < tau) == round(0.9 * 1001)


def test_sparse_quantile_with_ties_and_zeros() -> None:
    # 80 steps of reward 1 then 20 distinct larger ones: zeroing exactly 90 is possible
    rewards = np.concatenate([np.ones(80), 1.0 + np.arange(1, 21)])
    tau = sparse_quantile(rewards, 0.9)
    assert np.mean(zeroed_mask(rewards, tau)) == pytest.approx(0.9)
    # 95 tied rewards: either all zeroed (0.95) or none (0.0); 0.95 is nearer 0.9
    tied = np.concatenate([np.full(95, 2.0), [3.0, 4.0, 5.0, 6.0, 7.0]])
    assert sparse_quantile(tied, 0.9) == 3.0
    # already-zero rewards count as zero even when kept (tau <= 0)
    zeros = np.concatenate([np.zeros(90), -np.arange(1, 11)])
    tau = sparse_quantile(zeros, 0.9)
    assert np.mean(zeroed_mask(zeros, tau)) == pytest.approx(0.9)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.integers(-5, 5).map(float), min_size=1, max_size=60),
    st.floats(0.01, 0.99),
)
def test_sparse_quantile_is_the_best_observed_threshold(
    rewards: list[float], sparsity: float
) -> None:
    r = np.asarray(rewards)
    tau = sparse_quantile(r, sparsity)
    best = min(abs(np.mean(zeroed_mask(r, u)) - sparsity) for u in np.unique(r))
    assert abs(np.mean(zeroed_mask(r, tau)) - sparsity) == pytest.approx(best)


def test_episode_confidence_interval() -> None:
    # identical episodes: no between-episode variation, a zero-width interval
    zeroed = np.tile([1, 1, 0, 1], 10)
    episode = np.repeat(np.arange(10), 4)
    assert episode_confidence_interval(zeroed, episode) == (0.75, 0.75, 0.75)
    # one episode: the interval is vacuous
    assert episode_confidence_interval([1, 0, 1], [0, 0, 0]) == pytest.approx((2 / 3, 0, 1))
    # equal-length episodes: the ratio estimator's CI is the t interval of episode means
    rng = np.random.default_rng(1)
    z = rng.random((50, 8)) < rng.random((50, 1))
    p, lo, hi = episode_confidence_interval(z.ravel(), np.repeat(np.arange(50), 8))
    means = z.mean(axis=1)
    half = 2.009575 * means.std(ddof=1) / math.sqrt(50)
    assert p == pytest.approx(means.mean())
    assert (lo, hi) == pytest.approx((p - half, p + half), abs=2e-4)
    assert _t_quantile_975(10) == pytest.approx(2.228139, abs=1e-3)


def test_calibration_is_deterministic_and_matches_a_manual_rollout() -> None:
    result = calibrate("Pendulum-v1", sparsity=0.8, steps=600, seed=3)
    again = calibrate("Pendulum-v1", sparsity=0.8, steps=600, seed=3)
    assert result.threshold == again.threshold and result.zero_fraction == again.zero_fraction
    rewards, episode = random_rollout("Pendulum-v1", steps=600, seed=3)
    assert result.episodes == 3 and episode[-1] == 2  # Pendulum's 200-step time limit
    assert np.count_nonzero(rewards < result.threshold) == round(0.8 * 600)
    assert result.zero_fraction == pytest.approx(0.8)
    assert result.ci_low <= 0.8 <= result.ci_high


def test_hopper_recalibration_lands_near_the_shipped_threshold() -> None:
    """Recalibrate Hopper-v5 on 20k steps (the shipped one used 100k).

    Tolerance: the shipped tau must zero a fraction of the 20k recalibration steps within
    that recalibration's own 95% CI around 0.9 (half-width about 0.02; episodes, not steps,
    are the independent units). That is the sampling error of a 20k-step calibration, and
    it is in the unit that matters (the zero fraction), whatever the reward scale. With
    seed 0 the 20k run is the prefix of the shipped run, so the check is deterministic.
    """
    shipped = shipped_threshold("Hopper-v5", 0.9)
    assert shipped is not None
    rewards, episode = random_rollout("Hopper-v5", steps=20_000, seed=0)
    tau = sparse_quantile(rewards, 0.9)
    p, lo, hi = episode_confidence_interval(zeroed_mask(rewards, tau), episode)
    assert p == pytest.approx(0.9, abs=1e-4) and hi - lo < 0.06
    achieved, _, _ = episode_confidence_interval(zeroed_mask(rewards, shipped), episode)
    assert lo <= achieved <= hi
    # and in reward units: within the 20k run's spread of quantiles over that CI
    assert np.quantile(rewards, lo) <= shipped <= np.quantile(rewards, hi)


def test_shipped_table_has_the_five_envs_near_sparsity_0_9() -> None:
    table = shipped_table()
    for env_id in SHIPPED_ENVS:
        entry = table[env_id]["0.9"]
        assert entry["steps"] == 100_000 and entry["seed"] == 0 and entry["env_kwargs"] == {}
        assert abs(entry["zero_fraction"] - 0.9) < 0.005
        assert entry["ci_low"] < 0.9 < entry["ci_high"]
        assert entry["ci_high"] - entry["ci_low"] < 0.1
        assert math.isfinite(entry["threshold"])
        assert shipped_threshold(env_id, 0.9) == entry["threshold"]
    table["Hopper-v5"]["0.9"]["threshold"] = 123.0  # a copy: the shipped table is unchanged
    assert shipped_threshold("Hopper-v5", 0.9) != 123.0


def test_run_calibrate_prints_and_writes_a_table(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    table = tmp_path / "table.json"
    args = CalibrateArgs(
        env="Pendulum-v1", sparsity=0.75, steps=400, seed=1, write=True, table=table
    )
    args.progress = False
    result = run_calibrate(args)
    out = capsys.readouterr().out
    assert repr(result.threshold) in out and "zero fraction" in out and "95% CI" in out
    entry = load_table(table)["thresholds"]["Pendulum-v1"]["0.75"]
    assert entry["threshold"] == result.threshold and entry["steps"] == 400
    write_entry(table, "Pendulum-v1", 0.5, entry)  # a second sparsity beside the first
    assert set(load_table(table)["thresholds"]["Pendulum-v1"]) == {"0.75", "0.5"}


def test_parse_env_kwargs() -> None:
    assert parse_env_kwargs('{"frame_skip": 2}') == {"frame_skip": 2}
    assert parse_env_kwargs("") == {} and parse_env_kwargs({"a": 1}) == {"a": 1}
    with pytest.raises(ConfigError):
        parse_env_kwargs("[1, 2]")
    with pytest.raises(ConfigError):
        parse_env_kwargs("{not json")
    with pytest.raises(ConfigError):
        calibrate("Pendulum-v1", steps=10)
