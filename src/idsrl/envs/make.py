"""``make_env``: build a Gymnasium env that idsrl can train on, optionally sparsified;
``build_env`` for a config, ``env_dims`` and ``ActionScaler`` for the agent's side of it."""

from __future__ import annotations

import difflib
import importlib
import importlib.metadata
import warnings
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from idsrl.envs.cost import ActionCost, check_action_cost
from idsrl.envs.sparse import DenseRewardInfo, SparseReward, check_threshold
from idsrl.envs.tasks import resolve_success_threshold
from idsrl.envs.thresholds import check_sparsity, describe_shipped, shipped_entry
from idsrl.errors import ConfigError, EnvError

if TYPE_CHECKING:
    from idsrl.algo.config import Config

DMC_NAMESPACE = "dm_control"
"""Gymnasium namespace of the DeepMind Control Suite envs that ``shimmy`` registers."""

DMC_EXTRA_HINT = "pip install 'shimmy[dm-control]' (idsrl's dmc extra: pip install -e '.[dmc]')"


class Float32Observation(gym.ObservationWrapper[Any, Any, Any]):
    """Cast Box observations to float32 (values and the observation space's bounds)."""

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        super().__init__(env)
        space = env.observation_space
        assert isinstance(space, spaces.Box)
        with np.errstate(over="ignore"):
            low = space.low.astype(np.float32)
            high = space.high.astype(np.float32)
        self.observation_space = spaces.Box(low=low, high=high, dtype=np.float32)

    def observation(self, observation: Any) -> np.ndarray:
        with np.errstate(over="ignore"):
            return np.asarray(observation, dtype=np.float32)


def _import_dmc() -> None:
    """Import ``shimmy`` so that it registers the ``dm_control/...`` ids."""
    try:
        with warnings.catch_warnings():
            # dm_control probes GLFW at import; on a headless machine that only warns.
            warnings.filterwarnings("ignore", message=".*DISPLAY.*")
            importlib.import_module("shimmy")
    except ImportError as exc:
        raise EnvError(
            f"DeepMind Control Suite ids ({DMC_NAMESPACE}/...) need the shimmy adapter, "
            f"which is not installed: {DMC_EXTRA_HINT} (it leaves gymnasium and mujoco as "
            f"they are); import error: {exc}"
        ) from exc


def _ensure_registered(env_id: str) -> str:
    """Return the registry id for ``env_id``, importing plugins, or raise ``EnvError``."""
    name = env_id
    if ":" in env_id:  # Gymnasium's "module:EnvId" form: import the module that registers it
        module, name = env_id.split(":", 1)
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise EnvError(f"cannot import module {module!r} named in env id {env_id!r}") from exc
    if name not in gym.registry and name.startswith(DMC_NAMESPACE + "/"):
        _import_dmc()
    if name not in gym.registry:
        close = difflib.get_close_matches(name, list(gym.registry.keys()), n=5, cutoff=0.6)
        hint = (
            f"did you mean: {', '.join(close)}?"
            if close
            else "run `python -c 'import gymnasium; gymnasium.pprint_registry()'` to list ids"
        )
        raise EnvError(f"unknown Gymnasium env id {name!r}; {hint}")
    return name


def _check_action_space(env_id: str, space: spaces.Space[Any]) -> None:
    if not isinstance(space, spaces.Box):
        raise EnvError(
            f"{env_id} has a {type(space).__name__} action space ({space}); idsrl needs "
            f"continuous Box actions (its actors are tanh-squashed Gaussians)"
        )
    low, high = space.low, space.high
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise EnvError(
            f"{env_id} has unbounded or non-finite action bounds (low={low}, high={high}); "
            f"idsrl rescales tanh outputs into [low, high] and needs finite bounds"
        )
    if not np.all(low < high):
        raise EnvError(f"{env_id} has an empty action interval (low={low}, high={high})")


def _box_observations(env_id: str, env: gym.Env[Any, Any]) -> gym.Env[Any, Any]:
    """Return ``env`` with a float32 Box observation space, or raise ``EnvError``."""
    space = env.observation_space
    if isinstance(space, spaces.Dict) and all(
        isinstance(sub, spaces.Box) for sub in space.spaces.values()
    ):
        # e.g. the dm_control envs: a dict of named Box arrays, flattened in key order
        env = gym.wrappers.FlattenObservation(env)
        space = env.observation_space
    if not isinstance(space, spaces.Box):
        raise EnvError(
            f"{env_id} has a {type(space).__name__} observation space ({space}); idsrl needs "
            f"a Box (a flat array) or a Dict of Boxes, which it flattens"
        )
    if space.dtype != np.float32:
        env = Float32Observation(env)
    return env


def resolve_threshold(
    env_id: str,
    *,
    sparsity: float | None = None,
    sparse_threshold: float | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
) -> float | None:
    """The sparse-reward threshold tau for this configuration, or ``None`` for a dense env.

    ``sparse_threshold`` wins when given (it is checked to be finite); otherwise ``sparsity``
    is looked up in the shipped table. Giving both is a ``ConfigError``; a sparsity with no
    shipped entry is an ``EnvError`` that says how to calibrate one.
    """
    if sparsity is not None and sparse_threshold is not None:
        raise ConfigError(
            "give either sparsity (to use the shipped calibrated threshold) or "
            f"sparse_threshold (an explicit tau), not both (got sparsity={sparsity}, "
            f"sparse_threshold={sparse_threshold})"
        )
    if sparse_threshold is not None:
        return check_threshold(sparse_threshold)
    if sparsity is None:
        return None
    s = check_sparsity(sparsity)
    entry = shipped_entry(env_id, s, env_kwargs)
    if entry is None:
        kwargs_note = (
            f" with env_kwargs={dict(env_kwargs)} (shipped entries use the default kwargs)"
            if env_kwargs
            else ""
        )
        raise EnvError(
            f"no shipped sparse threshold for {env_id} at sparsity {s}{kwargs_note}. "
            f"Shipped: {describe_shipped()}. Calibrate one with "
            f"`idsrl calibrate --env {env_id} --sparsity {s}` and pass the printed tau as "
            f"--sparse-threshold"
        )
    return float(entry["threshold"])


def _gym_make(
    env_id: str,
    kwargs: dict[str, Any],
    render_mode: str | None,
    given: dict[str, Any] | None,
) -> gym.Env[Any, Any]:
    """``gymnasium.make(env_id, **kwargs)`` (the id registered first; dm_control envs seeded
    as Gymnasium's), its errors as one-line :class:`EnvError` s; ``given``: the caller's
    env_kwargs, for the message."""
    name = _ensure_registered(env_id)
    if render_mode is not None:  # some envs' constructors take no render_mode at all
        kwargs["render_mode"] = render_mode
    try:
        env: gym.Env[Any, Any] = gym.make(env_id, **kwargs)
    except gym.error.DependencyNotInstalled as exc:
        raise EnvError(f"{env_id} needs a dependency that is not installed: {exc}") from exc
    except TypeError as exc:
        raise EnvError(f"cannot build {env_id} with env_kwargs={given or {}}: {exc}") from exc
    if name.startswith(DMC_NAMESPACE + "/"):
        from idsrl.envs.dmc import use_gymnasium_seeding  # imports shimmy: only here

        use_gymnasium_seeding(env)
    return env


def make_env(
    env_id: str,
    *,
    env_kwargs: dict[str, Any] | None = None,
    sparsity: float | None = None,
    sparse_threshold: float | None = None,
    action_cost: float = 0.0,
    render_mode: str | None = None,
) -> gym.Env[Any, Any]:
    """Build the Gymnasium env ``env_id`` for idsrl, optionally with a sparse reward and an
    action cost.

    Any registered id with a bounded Box action space works (``dm_control/<domain>-<task>-v0``
    too, when ``shimmy[dm-control]`` is installed; their ``unwrapped.np_random`` is made a
    Gymnasium Generator, :mod:`idsrl.envs.dmc`). Observations come out as float32 arrays
    (a Dict of Boxes is flattened). Rewards are not scaled. ``info["dense_reward"]`` always
    holds the env's original reward at every step (before sparsification and the action
    cost).

    Args:
        env_id: A Gymnasium id such as ``"Hopper-v5"`` (or ``"module:Id"``).
        env_kwargs: Keyword arguments passed to ``gymnasium.make``.
        sparsity: Use the shipped threshold calibrated for this sparsity (in (0, 1)).
        sparse_threshold: Use this tau explicitly (``r' = r if r >= tau else 0``).
        action_cost: ``c >= 0``; when positive the reward (sparsified first, if sparse)
            loses ``c * ||a||_2`` per step, ``a`` the action in the env's own units
            (:class:`idsrl.envs.cost.ActionCost`).
        render_mode: Passed to ``gymnasium.make``.

    Raises:
        EnvError: unknown id (with close matches), non-Box or unbounded actions, non-Box
            observations, bad kwargs, a missing dependency, or no shipped threshold.
        ConfigError: both ``sparsity`` and ``sparse_threshold``, or a value out of range.
    """
    cost = check_action_cost(action_cost)
    kwargs = dict(env_kwargs or {})
    if "render_mode" in kwargs:
        raise ConfigError("pass render_mode as its own argument, not inside env_kwargs")
    tau = resolve_threshold(
        env_id, sparsity=sparsity, sparse_threshold=sparse_threshold, env_kwargs=kwargs
    )
    env = _gym_make(env_id, kwargs, render_mode, env_kwargs)
    try:
        _check_action_space(env_id, env.action_space)
        env = _box_observations(env_id, env)
    except EnvError:
        env.close()
        raise
    env = SparseReward(env, tau) if tau is not None else DenseRewardInfo(env)
    if cost > 0.0:
        env = ActionCost(env, cost)
    return env


def build_env(config: Config) -> gym.Env[Any, Any]:
    """The env of a resolved config (sparsified and with an action cost if it says so)."""
    return make_env(
        config.env,
        env_kwargs=config.env_kwargs,
        sparsity=config.sparsity,
        sparse_threshold=config.sparse_threshold,
        action_cost=config.action_cost,
    )


def env_dims(env: gym.Env[Any, Any]) -> tuple[int, int]:
    """Flat observation and action sizes of a Box/Box env."""
    obs_space, act_space = env.observation_space, env.action_space
    if not isinstance(act_space, gym.spaces.Box) or not isinstance(obs_space, gym.spaces.Box):
        raise EnvError("idsrl needs Box observation and action spaces")
    return int(np.prod(obs_space.shape)), int(np.prod(act_space.shape))


class ActionScaler:
    """Maps the agent's ``[-1, 1]^A`` actions to the env's Box bounds and back."""

    def __init__(self, space: gym.spaces.Box) -> None:
        self.low = space.low.astype(np.float64)
        self.high = space.high.astype(np.float64)

    def to_env(self, action: np.ndarray) -> np.ndarray:
        scaled = self.low + (np.asarray(action, dtype=np.float64) + 1.0) * 0.5 * (
            self.high - self.low
        )
        return np.clip(scaled, self.low, self.high)


def package_version(distribution: str) -> str | None:
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return None


def env_record(
    env_id: str,
    env_kwargs: Mapping[str, Any] | None,
    sparse_threshold: float | None,
    sparsity: float | None,
    *,
    action_cost: float = 0.0,
    success_threshold: float | None = None,
) -> dict[str, Any]:
    """What a run's saved config records about its environment.

    Returns a JSON-serialisable dict with the exact ``env_id``, ``env_kwargs``, the
    ``sparse_threshold`` actually used (resolved from the shipped table when only
    ``sparsity`` is given; ``None`` for a dense env), ``sparsity``, ``threshold_source``
    (``"explicit"``, ``"shipped"`` or ``None``), the shipped entry's calibration ``steps`` and
    ``seed`` when it came from the table, the ``action_cost``, the ``success_threshold``
    actually used (``success_threshold`` when given, else the tasks table's for ``env_id``,
    :mod:`idsrl.envs.tasks`; ``None`` when neither has one) with its
    ``success_threshold_source`` (``"explicit"``, ``"shipped"`` or ``None``), and the
    installed ``gymnasium`` and ``mujoco`` versions (``None`` when not installed; ``shimmy``
    and ``dm_control`` too for ``dm_control/`` ids).
    """
    kwargs = dict(env_kwargs or {})
    cost = check_action_cost(action_cost)
    solved = resolve_success_threshold(env_id, success_threshold)
    solved_source = (
        None if solved is None else ("explicit" if success_threshold is not None else "shipped")
    )
    tau = resolve_threshold(
        env_id, sparsity=sparsity, sparse_threshold=sparse_threshold, env_kwargs=kwargs
    )
    source = None if tau is None else ("explicit" if sparse_threshold is not None else "shipped")
    record: dict[str, Any] = {
        "env_id": env_id,
        "env_kwargs": kwargs,
        "sparse_threshold": tau,
        "sparsity": None if sparsity is None else float(sparsity),
        "threshold_source": source,
        "calibration": None,
        "action_cost": cost,
        "success_threshold": solved,
        "success_threshold_source": solved_source,
        "versions": {
            "gymnasium": package_version("gymnasium"),
            "mujoco": package_version("mujoco"),
        },
    }
    if source == "shipped" and sparsity is not None:
        entry = shipped_entry(env_id, sparsity, kwargs)
        assert entry is not None
        record["calibration"] = {"steps": entry["steps"], "seed": entry["seed"]}
    if env_id.split(":")[-1].startswith(DMC_NAMESPACE + "/"):
        record["versions"]["shimmy"] = package_version("shimmy")
        record["versions"]["dm_control"] = package_version("dm-control")
    return record
