"""The public API: ``train(config)``, ``train_seeds(config)``, ``Agent.load(path)``,
``agent.act(obs)``, ``agent.evaluate()``, ``agent.save(path)``."""

from __future__ import annotations

import contextlib
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from idsrl.algo import acting
from idsrl.algo.config import Config, from_json_dict, resolve, to_json_dict
from idsrl.algo.learner import EnsembleLearner
from idsrl.core.io import run_lock
from idsrl.envs import ActionScaler, build_env, env_dims
from idsrl.errors import CheckpointError, ConfigError
from idsrl.training.checkpoint import (
    describe_head,
    file_kind,
    load_latest,
    read_checkpoint,
    read_policy,
    save_policy,
)
from idsrl.training.evaluation import eval_start_seed, evaluate_policy
from idsrl.training.resources import resolve_device
from idsrl.training.rundir import check_run_dirs, clear_run, resume_config, run_configs
from idsrl.training.trainer import Trainer

__all__ = ["Agent", "TrainResult", "resume_config", "train", "train_seeds"]


class Agent:
    """A trained ensemble with its action scaling: acts greedily or explores."""

    def __init__(self, learner: EnsembleLearner, action_space: gym.spaces.Box) -> None:
        self.learner = learner
        self.config = learner.config
        self.action_space = action_space
        self._scaler = ActionScaler(action_space)

    @classmethod
    def load(cls, path: str | Path, device: str = "auto") -> Agent:
        """Load an agent from a policy file (:meth:`save`), a run directory (its newest
        readable checkpoint) or one checkpoint file, on ``device``.

        The kind of a file is told by its header; a file that is neither an idsrl policy
        file nor a checkpoint, or a policy file of an unknown format version, is a
        :class:`~idsrl.errors.CheckpointError` saying what was found. The task's env is
        built (from the saved config) for its action bounds, so its package must be
        installed. A policy file restores what acting needs (the networks, the running Q
        scale of ``--ids-scale sigma`` and, on the same device type, the noise generator);
        it cannot resume training.
        """
        path = Path(path)
        kind = file_kind(path) if path.is_file() else "run"
        if kind == "other":
            raise CheckpointError(f"{path} is neither an idsrl policy file nor a checkpoint "
                                  f"({describe_head(path)})")  # fmt: skip
        policy: dict[str, Any] | None = None
        if kind == "policy":
            policy = read_policy(path)
            saved = policy["config"]
        else:
            checkpoint = read_checkpoint(path) if kind == "checkpoint" else load_latest(path)[0]
            saved = checkpoint["config"]
        config = _config_of(saved, device, path)
        env = build_env(config)
        try:
            obs_dim, act_dim = env_dims(env)
            assert isinstance(env.action_space, gym.spaces.Box)
            learner = EnsembleLearner(config, obs_dim, act_dim, resolve_device(device))
            if policy is not None:
                _load_policy_state(learner, policy, path)
            else:
                learner.load_state_dict(checkpoint["learner"])
            return cls(learner, env.action_space)
        finally:
            env.close()

    def save(self, path: str | Path) -> Path:
        """Write a policy-only file for :meth:`load`: the actor and critic ensembles (all
        that :meth:`act` and :meth:`evaluate` use), the running Q scale of ``--ids-scale
        sigma``, the noise generator's state and the config; no replay buffer, no optimizer
        state and no target critics, so it is a small fraction of a checkpoint and cannot
        resume training. The write is atomic (a crash leaves the old file or the new one);
        the file records its format version (``checkpoint.POLICY_FORMAT_VERSION``) and a
        checksum. Returns the path written.
        """
        path = Path(path)
        if path.is_dir():
            raise ValueError(f"Agent.save needs a file path, and {path} is a directory")
        learner = self.learner
        state = {
            "kind": POLICY_KIND,
            "config": to_json_dict(self.config),
            "obs_dim": learner.obs_dim,
            "act_dim": learner.act_dim,
            "actor": _cpu(learner.actor.state_dict()),
            "critic": _cpu(learner.critic.state_dict()),
            "running_scale": _cpu(learner.running_scale.state_dict()),
            "generator": learner.generator.get_state(),
            "generator_device": learner.device.type,
        }
        save_policy(path, state)
        return path

    def act(self, obs: np.ndarray | torch.Tensor, explore: bool = False) -> np.ndarray:
        """Env actions for one observation ``[obs_dim]`` (-> ``[act_dim]``) or for a batch
        ``[B, obs_dim]`` (-> ``[B, act_dim]``), as a float64 numpy array within the env's
        action bounds. ``obs``: a numpy array, a torch tensor (any device) or a nested list.

        Greedy by default (``config.eval_action``: the member action of the best ensemble
        mean Q, or the members' mean action); with ``explore``, the behaviour rule (IDS, UCB
        or sampling, as configured), which draws from the agent's noise generator.

        A greedy batch takes one actor pass and one critic pass for all rows (e.g. 1000
        observations: ~0.25 s on one CPU thread for the ids preset, against ~0.66 s one by
        one). Each row equals the answer for that observation alone to float rounding, not
        bit for bit: the batched matrix products may round differently (last bits, ~1e-7);
        only a near-tie of two members' mean Q could then pick the other member. A batch
        that explores runs row by row, in order, exactly as that many single calls (same
        actions, same draws), so it costs B single calls (~0.7 ms per row for the ids
        preset on one CPU thread). Any other shape is a one-line ``ValueError``.
        """
        tensor = torch.as_tensor(obs, dtype=torch.float32, device=self.learner.device)
        obs_dim = self.learner.obs_dim
        if tensor.dim() == 1 and tensor.shape[0] == obs_dim:
            rule = acting.explore_action if explore else acting.greedy_action
            return self._scaler.to_env(rule(self.learner, tensor).cpu().numpy())
        if tensor.dim() != 2 or tensor.shape[1] != obs_dim:
            raise ValueError(
                f"Agent.act expects an observation of shape ({obs_dim},) or a batch of shape "
                f"(B, {obs_dim}), got shape {tuple(tensor.shape)}"
            )
        if tensor.shape[0] == 0:
            return np.zeros((0, self.learner.act_dim))
        if explore:
            actions = torch.stack([acting.explore_action(self.learner, row) for row in tensor])
        else:
            actions = _greedy_batch(self.learner, tensor)
        return self._scaler.to_env(actions.cpu().numpy())

    def evaluate(self, episodes: int = 10, seed: int | None = None) -> dict[str, float]:
        """Greedy returns on a fresh env of the agent's task (sparse and dense); episode i
        resets with ``seed + i``, by default the run's own evaluation start states
        (:func:`idsrl.training.evaluation.eval_start_seed` of its seed)."""
        env = build_env(self.config)
        first = eval_start_seed(self.config.seed) if seed is None else seed
        try:
            return evaluate_policy(self.act, env, episodes, first)
        finally:
            env.close()


#: The ``"kind"`` entry of a policy file's payload.
POLICY_KIND = "idsrl-policy"


def _config_of(values: Any, device: str, path: Path) -> Config:
    """The saved config of a checkpoint or policy file, to run on ``device``."""
    if not isinstance(values, dict):
        raise CheckpointError(f"{path} holds no config")
    return dataclasses.replace(from_json_dict(values), device=device)


def _cpu(state: dict[str, Any]) -> dict[str, Any]:
    """A state dict with its tensors on the CPU (a policy file loads on any device)."""
    return {k: v.detach().cpu() if isinstance(v, torch.Tensor) else v for k, v in state.items()}


def _load_policy_state(learner: EnsembleLearner, state: dict[str, Any], path: Path) -> None:
    """Put a policy file's networks (and acting state) into a fresh learner."""
    if state.get("kind") != POLICY_KIND:
        raise CheckpointError(f"{path}: its payload is not an idsrl policy "
                              f"(kind {state.get('kind')!r})")  # fmt: skip
    dims = (state.get("obs_dim"), state.get("act_dim"))
    if dims != (learner.obs_dim, learner.act_dim):
        raise CheckpointError(
            f"{path} was saved for observations/actions of size {dims[0]}/{dims[1]}, but "
            f"{learner.config.env} now has {learner.obs_dim}/{learner.act_dim}"
        )
    try:
        learner.actor.load_state_dict(state["actor"])
        learner.critic.load_state_dict(state["critic"])
    except (KeyError, RuntimeError) as exc:
        first = str(exc).strip().splitlines()[0]
        raise CheckpointError(f"{path}: its networks do not fit its config: {first}") from exc
    learner.target_critic.load_state_dict(learner.critic.state_dict())
    learner.running_scale.load_state_dict(state["running_scale"])
    if state.get("generator_device") == learner.device.type:
        # Another device type's generator state has another layout: keep the fresh one.
        learner.generator.set_state(state["generator"])


@torch.no_grad()
def _greedy_batch(learner: EnsembleLearner, obs: Tensor) -> Tensor:
    """:func:`idsrl.algo.acting.greedy_action` for a batch of observations ``[B, obs]`` of a
    one-seed learner, in one actor pass and one critic pass: ``[B, A]``."""
    assert learner.s == 1, "an Agent holds one seed's learner"
    batch, n = obs.shape[0], learner.n
    mean, _ = learner.actor(obs.unsqueeze(0))  # [N, B, A]
    actions = torch.tanh(mean)
    if learner.config.eval_action == "mean_action" or n == 1:
        return actions.mean(0)
    # Every member's action at every observation, observation-major: [1, B * N, .].
    per_obs = actions.transpose(0, 1)  # [B, N, A]
    e, a = learner.num_critics, learner.act_dim
    flat = per_obs.reshape(1, batch * n, a).expand(e, -1, -1)
    q = learner.critic(obs.repeat_interleave(n, dim=0).unsqueeze(0), flat)  # [E, B * N]
    best = q.view(e, batch, n).mean(0).argmax(-1)  # [B]
    return per_obs[torch.arange(batch, device=obs.device), best]


@dataclass
class TrainResult:
    """What :func:`train` returns: the agent and one metrics row per evaluation."""

    agent: Agent
    metrics: list[dict[str, float]]
    run_dir: Path | None


def train(config: Config, *, resume: bool = False, overwrite: bool = False) -> TrainResult:
    """Train (or, with ``resume``, continue) a run; see :class:`idsrl.algo.config.Config`."""
    if config.seeds is not None:
        raise ConfigError("config.seeds trains several runs: call idsrl.train_seeds(config), "
                          "which returns one TrainResult per seed")  # fmt: skip
    return _train(config, resume=resume, overwrite=overwrite)[0]


def train_seeds(
    config: Config, *, resume: bool = False, overwrite: bool = False
) -> list[TrainResult]:
    """Train (or resume) the runs of ``config.seeds`` in one process, run ``k`` in
    ``OUT/seed<k>``; returns one :class:`TrainResult` per seed, each its lone run's."""
    if config.seeds is None:
        raise ConfigError("train_seeds needs config.seeds; call idsrl.train(config) for one run")
    return _train(config, resume=resume, overwrite=overwrite)


def _train(config: Config, *, resume: bool, overwrite: bool) -> list[TrainResult]:
    """The runs of ``config`` (one, or one per seed of ``config.seeds``) in one process."""
    resolved = resolve(config)
    configs = run_configs(resolved)
    dirs = [None if c.out is None else Path(c.out) for c in configs]
    with contextlib.ExitStack() as stack:
        # One process per run directory: those that exist are locked now, the others once
        # everything is built, so that a config that fails to build creates no directory.
        locked = [d is not None and d.is_dir() for d in dirs]
        for d, lock in zip(dirs, locked, strict=True):
            if d is not None and lock:
                stack.enter_context(run_lock(d))
        loaded = None
        if all(d is not None for d in dirs):
            loaded = check_run_dirs(dirs, configs, resume=resume, overwrite=overwrite)
        if loaded is not None and resolved.matmul_dtype == "auto":
            # A resumed run keeps the precision it was started with.
            saved_dtype = loaded[0][0]["config"].get("matmul_dtype", "float32")
            resolved = dataclasses.replace(resolved, matmul_dtype=saved_dtype)
        # Build everything (envs, networks, replay) before touching the run directories, so
        # that a config that fails here leaves an existing run as it was.
        trainer = Trainer(resolved, resume=resume, loaded=loaded)
        try:
            for d, lock in zip(dirs, locked, strict=True):
                if d is not None and not lock:
                    d.mkdir(parents=True, exist_ok=True)
                    stack.enter_context(run_lock(d))
            if overwrite and not resume:
                for d in dirs:
                    if d is not None:
                        clear_run(d)
            metrics = trainer.train()
        finally:
            trainer.close()
    space = trainer.envs[0].action_space
    assert isinstance(space, gym.spaces.Box)
    return [
        TrainResult(Agent(trainer.learner.lone(i, c), space), rows, d)
        for i, (c, rows, d) in enumerate(zip(trainer.configs, metrics, dirs, strict=True))
    ]
