"""The public API: ``train(config)``, ``Agent.load(run_dir)``, ``agent.act(obs)``."""

from __future__ import annotations

import contextlib
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from idsrl import acting
from idsrl.checkpoint import load_latest, read_checkpoint
from idsrl.config import Config, from_json_dict, resolve
from idsrl.envs import ActionScaler, build_env, env_dims
from idsrl.errors import ConfigError
from idsrl.evaluation import eval_start_seed, evaluate_policy
from idsrl.io import run_lock
from idsrl.learner import EnsembleLearner
from idsrl.resources import resolve_device
from idsrl.trainer import Trainer

# Fields a resumed run may change; any other difference would make it a different run.
RESUMABLE_CHANGES = frozenset(
    {
        "steps",
        "progress",
        "tensorboard",
        "device",
        "out",
        "checkpoint_every",
        "compile",
        "threads",
    }
)


class Agent:
    """A trained ensemble with its action scaling: acts greedily or explores."""

    def __init__(self, learner: EnsembleLearner, action_space: gym.spaces.Box) -> None:
        self.learner = learner
        self.config = learner.config
        self.action_space = action_space
        self._scaler = ActionScaler(action_space)

    @classmethod
    def load(cls, path: str | Path, device: str = "auto") -> Agent:
        """Load the newest checkpoint of a run directory, or a checkpoint file."""
        path = Path(path)
        state = read_checkpoint(path) if path.is_file() else load_latest(path)[0]
        config = dataclasses.replace(from_json_dict(state["config"]), device=device)
        env = build_env(config)
        try:
            obs_dim, act_dim = env_dims(env)
            assert isinstance(env.action_space, gym.spaces.Box)
            learner = EnsembleLearner(config, obs_dim, act_dim, resolve_device(device))
            learner.load_state_dict(state["learner"])
            return cls(learner, env.action_space)
        finally:
            env.close()

    def act(self, obs: np.ndarray, explore: bool = False) -> np.ndarray:
        """The env action for one observation: greedy by default, the behaviour rule if
        ``explore`` (IDS, UCB or sampling, as configured)."""
        tensor = torch.as_tensor(obs, dtype=torch.float32, device=self.learner.device)
        rule = acting.explore_action if explore else acting.greedy_action
        return self._scaler.to_env(rule(self.learner, tensor).cpu().numpy())

    def evaluate(self, episodes: int = 10, seed: int | None = None) -> dict[str, float]:
        """Greedy returns on a fresh env of the agent's task (sparse and dense); episode i
        resets with ``seed + i``, by default the run's own evaluation start states
        (:func:`idsrl.evaluation.eval_start_seed` of its seed)."""
        env = build_env(self.config)
        first = eval_start_seed(self.config.seed) if seed is None else seed
        try:
            return evaluate_policy(self.act, env, episodes, first)
        finally:
            env.close()


@dataclass
class TrainResult:
    """What :func:`train` returns: the agent and one metrics row per evaluation."""

    agent: Agent
    metrics: list[dict[str, float]]
    run_dir: Path | None


def train(config: Config, *, resume: bool = False, overwrite: bool = False) -> TrainResult:
    """Train (or, with ``resume``, continue) a run; see :class:`idsrl.config.Config`."""
    resolved = resolve(config)
    if resolved.seeds is not None:
        raise ConfigError("config.seeds trains several runs: call idsrl.train_seeds(config), "
                          "which returns one TrainResult per seed")  # fmt: skip
    run_dir = None if resolved.out is None else Path(resolved.out)
    with contextlib.ExitStack() as stack:
        # One process per run directory: locked now if it exists, else once it is created.
        locked = run_dir is not None and run_dir.is_dir()
        if locked:
            assert run_dir is not None
            stack.enter_context(run_lock(run_dir))
        loaded = None
        if run_dir is not None:
            loaded = _check_run_dir(run_dir, resolved, resume=resume, overwrite=overwrite)
        if loaded is not None and resolved.matmul_dtype == "auto":
            # A resumed run keeps the precision it was started with.
            saved_dtype = loaded[0]["config"].get("matmul_dtype", "float32")
            resolved = dataclasses.replace(resolved, matmul_dtype=saved_dtype)
        # Build everything (env, networks, replay) before touching the run directory, so that
        # a config that fails here leaves an existing run as it was (and creates no directory).
        trainer = Trainer(resolved, resume=resume, resume_state=loaded)
        try:
            if run_dir is not None and not locked:
                stack.enter_context(run_lock(run_dir))
            if run_dir is not None and overwrite and not resume:
                _clear_run(run_dir)
            metrics = trainer.train()
        finally:
            trainer.env.close()
            trainer.eval_env.close()
    assert isinstance(trainer.env.action_space, gym.spaces.Box)
    return TrainResult(Agent(trainer.learner, trainer.env.action_space), metrics, run_dir)


def _check_run_dir(
    run_dir: Path, config: Config, *, resume: bool, overwrite: bool
) -> tuple[dict[str, Any], Path] | None:
    """Refuse a run directory that cannot be used; on resume, return its latest checkpoint."""
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"the run directory {run_dir} exists and is not a directory")
    has_run = any((run_dir / name).exists() for name in RUN_FILES)
    if resume:
        _check_resumable(run_dir)
        loaded = load_latest(run_dir)
        saved = resolve(from_json_dict(loaded[0]["config"]))
        _check_same_run(saved, config)
        return loaded
    if has_run and not overwrite:
        raise ConfigError(
            f"{run_dir} already holds a run; pass --resume to continue it or --overwrite to "
            "replace it"
        )
    return None


def _check_resumable(run_dir: Path) -> None:
    if not (run_dir / "checkpoints").is_dir():
        has_run = any((run_dir / name).exists() for name in RUN_FILES)
        hint = (
            " (the run stopped before its first checkpoint; start it again with --overwrite)"
            if has_run
            else ""
        )
        raise ConfigError(f"nothing to resume in {run_dir}: it has no checkpoints/{hint}")


#: What a run writes in its directory (``--overwrite`` deletes exactly these).
RUN_FILES = ("checkpoints", "tb", "metrics.csv", "config.json", "nonfinite.json")


def _clear_run(run_dir: Path) -> None:
    import shutil

    for name in RUN_FILES:
        path = run_dir / name
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)


def _check_same_run(saved: Config, new: Config) -> None:
    a, b = dataclasses.asdict(saved), dataclasses.asdict(new)
    if b["matmul_dtype"] == "auto":  # auto on resume: keep the run's precision
        b["matmul_dtype"] = a["matmul_dtype"]
    changed = sorted(k for k in a if a[k] != b[k] and k not in RESUMABLE_CHANGES)
    if changed:
        details = ", ".join(f"{k}: {a[k]!r} -> {b[k]!r}" for k in changed)
        raise ConfigError(f"the resumed config differs from the saved run in {details}")


def resume_config(run_dir: str | Path, **changes: Any) -> Config:
    """The saved config of a run, with ``changes`` (e.g. ``steps=...``) applied."""
    _check_resumable(Path(run_dir))
    state = load_latest(Path(run_dir))[0]
    config = from_json_dict(state["config"])
    return dataclasses.replace(config, out=Path(run_dir), **changes)
