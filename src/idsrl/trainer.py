"""The training loop: environment steps, learner updates, evaluation, logs and checkpoints."""

from __future__ import annotations

import copy
import csv
import io
import json
import math
import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tqdm.auto import tqdm

from idsrl import acting
from idsrl.buffer import ReplayBuffer
from idsrl.checkpoint import load_latest, save_checkpoint
from idsrl.config import Config, resolve, to_json_dict
from idsrl.envs import env_record, make_env
from idsrl.errors import ConfigError, EnvError, NonFiniteError
from idsrl.io import atomic_write_bytes
from idsrl.learner import EnsembleLearner

METRIC_FIELDS = [
    "step", "eval_return_mean", "eval_return_std", "eval_dense_return_mean",
    "eval_dense_return_std", "eval_length_mean", "train_return_mean", "train_episodes",
    "wall_time", "env_steps_per_s", "utd", "target_var", "critic_loss", "actor_loss",
    "alpha_loss", "alpha", "q_mean", "q_std", "critic_updates", "actor_updates",
]  # fmt: skip
_DRAIN_EVERY = 1000  # host sync of the learner's running sums, and the non-finite check


def resolve_device(name: str) -> torch.device:
    """``auto`` picks CUDA when available; anything else is passed to ``torch.device``."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError as exc:
        raise ConfigError(f"unknown device {name!r}: {exc}") from exc
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device {name!r} asked for, but CUDA is not available here")
    return device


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


def build_env(config: Config) -> gym.Env[Any, Any]:
    """The env of a resolved config (sparsified if the config says so)."""
    return make_env(
        config.env,
        env_kwargs=config.env_kwargs,
        sparsity=config.sparsity,
        sparse_threshold=config.sparse_threshold,
    )


def env_dims(env: gym.Env[Any, Any]) -> tuple[int, int]:
    """Flat observation and action sizes of a Box/Box env."""
    obs_space, act_space = env.observation_space, env.action_space
    if not isinstance(act_space, gym.spaces.Box) or not isinstance(obs_space, gym.spaces.Box):
        raise EnvError("idsrl needs Box observation and action spaces")
    return int(np.prod(obs_space.shape)), int(np.prod(act_space.shape))


def evaluate_policy(
    policy: Any, env: gym.Env[Any, Any], episodes: int, seed: int
) -> dict[str, float]:
    """Run ``episodes`` episodes of ``policy(obs) -> env action``; seeds ``seed, seed+1, ...``.

    Returns the mean and std of the env's return (sparse when sparsified), of the dense return
    (``info["dense_reward"]``) and the mean episode length.
    """
    returns, dense, lengths = [], [], []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        total = dense_total = 0.0
        length = 0
        while True:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            total += float(reward)
            dense_total += float(info.get("dense_reward", reward))
            length += 1
            if terminated or truncated:
                break
        returns.append(total)
        dense.append(dense_total)
        lengths.append(length)
    return {
        "eval_return_mean": float(np.mean(returns)),
        "eval_return_std": float(np.std(returns)),
        "eval_dense_return_mean": float(np.mean(dense)),
        "eval_dense_return_std": float(np.std(dense)),
        "eval_length_mean": float(np.mean(lengths)),
    }


@dataclass
class _EpisodeState:
    """What is needed to rebuild the current training episode after a resume."""

    reset_seed: int | None
    rng_state: dict[str, Any]
    actions: list[np.ndarray] = field(default_factory=list)
    ret: float = 0.0


class Trainer:
    """Owns the env, the learner, the replay buffer and the run directory of one run."""

    def __init__(self, config: Config, *, resume: bool = False) -> None:
        config = resolve(config)
        self.config = config
        self.device = resolve_device(config.device)
        if config.threads > 0:
            torch.set_num_threads(config.threads)
        self.run_dir = None if config.out is None else Path(config.out)
        self.env = build_env(config)
        self.eval_env = build_env(config)
        obs_dim, act_dim = env_dims(self.env)
        assert isinstance(self.env.action_space, gym.spaces.Box)
        self.scaler = ActionScaler(self.env.action_space)
        _seed_everything(config.seed)
        self.learner = EnsembleLearner(config, obs_dim, act_dim, self.device)
        assert config.num_members is not None and config.bootstrap_prob is not None
        self.buffer = ReplayBuffer(
            config.buffer_size, obs_dim, act_dim, config.num_members, config.bootstrap_prob,
            self.device, seed=config.seed + 2,
        )  # fmt: skip
        self.rng = np.random.default_rng(config.seed + 3)  # warm-up actions
        self.step = 0
        self.train_returns: list[float] = []
        self.metrics: list[dict[str, float]] = []
        self._host_stats: dict[str, float] = {}
        self._stat_weight = 0.0
        self._elapsed = 0.0  # training wall time, summed over resumes
        self._since_row_time = 0.0
        self._since_row_steps = 0
        self._episode = self._start_episode(reset_seed=config.seed)
        if resume:
            self._restore()

    # --- episodes --------------------------------------------------------------------------

    def _start_episode(self, reset_seed: int | None) -> _EpisodeState:
        state = _EpisodeState(
            reset_seed, copy.deepcopy(dict(self.env.unwrapped.np_random.bit_generator.state))
        )
        self.obs, _ = self.env.reset(seed=reset_seed)
        return state

    def _replay_episode(self, episode: _EpisodeState, expected_obs: np.ndarray) -> None:
        """Rebuild the env mid-episode by replaying its actions from the recorded reset."""
        self.env.unwrapped.np_random.bit_generator.state = copy.deepcopy(episode.rng_state)
        self.obs, _ = self.env.reset(seed=episode.reset_seed)
        for action in episode.actions:
            self.obs, *_ = self.env.step(action)
        self._episode = episode
        if not np.allclose(self.obs, expected_obs, rtol=0, atol=1e-6):
            raise EnvError(
                f"{self.config.env} did not replay deterministically, so this run cannot be "
                "resumed exactly mid-episode"
            )

    # --- the loop --------------------------------------------------------------------------

    def act(self) -> np.ndarray:
        """The next behaviour action in ``[-1, 1]^A``."""
        if self.step < self.config.learning_starts:
            return self.rng.uniform(-1.0, 1.0, self.learner.act_dim)
        obs = torch.as_tensor(self.obs, dtype=torch.float32, device=self.device)
        return acting.explore_action(self.learner, obs).cpu().numpy().astype(np.float64)

    def env_step(self) -> None:
        action = self.act()
        env_action = self.scaler.to_env(action)
        next_obs, reward, terminated, truncated, _ = self.env.step(env_action)
        if not np.all(np.isfinite(next_obs)):
            raise NonFiniteError(f"non-finite observation from {self.config.env} at step "
                                 f"{self.step + 1}: {next_obs}")  # fmt: skip
        self.buffer.add(self.obs, action, float(reward), next_obs, terminated, truncated)
        self._episode.actions.append(env_action)
        self._episode.ret += float(reward)
        self.obs = next_obs
        self.step += 1
        if terminated or truncated:
            self.train_returns.append(self._episode.ret)
            self._episode = self._start_episode(reset_seed=None)

    def train(self) -> list[dict[str, float]]:
        """Run until ``config.steps``; returns every metrics row of the run."""
        c = self.config
        if self.run_dir is not None:
            self._write_config()
        writer = self._tensorboard()
        bar = tqdm(
            total=c.steps, initial=self.step, disable=not c.progress, unit="step",
            dynamic_ncols=True, desc=f"{c.algo} {c.env}",
        )  # fmt: skip
        try:
            tick = time.perf_counter()
            while self.step < c.steps:
                self.env_step()
                if self.step >= c.learning_starts:
                    self.learner.update(self.buffer)
                if self.step % _DRAIN_EVERY == 0:
                    self._drain()
                bar.update(1)
                last = self.step == c.steps
                if self.step % c.eval_every == 0 or last:
                    now = time.perf_counter()
                    self._elapsed += now - tick
                    self._since_row_time += now - tick
                    row = self._evaluate_row(consume=self.step % c.eval_every == 0)
                    self.metrics.append(row)
                    self._write_metrics(writer, row)
                    bar.set_postfix(eval=f"{row['eval_return_mean']:.1f}", utd=f"{row['utd']:.2f}")
                    if (c.checkpoint_every and self.step % c.checkpoint_every == 0) or last:
                        self.save_checkpoint()
                    tick = time.perf_counter()
                elif c.checkpoint_every and self.step % c.checkpoint_every == 0:
                    self.save_checkpoint()
        finally:
            bar.close()
            if writer is not None:
                writer.close()
        return self.metrics

    # --- statistics ------------------------------------------------------------------------

    def _drain(self) -> None:
        """Move the learner's device sums into the host sums, checking them for NaN/inf."""
        self._host_stats, self._stat_weight = self._with_learner_stats(consume=True)

    def _with_learner_stats(self, consume: bool) -> tuple[dict[str, float], float]:
        host, weight = dict(self._host_stats), self._stat_weight
        updates = self.learner.stats.env_steps
        if updates == 0:
            return host, weight
        stats = self.learner.drain_stats() if consume else self.learner.peek_stats()
        for name, value in stats.items():
            if not math.isfinite(value):
                raise NonFiniteError(
                    f"non-finite {name} ({value}) in the {updates} updates before step "
                    f"{self.step}; the last checkpoint is left as it was"
                )
        for name, value in stats.items():
            if name in ("critic_updates", "actor_updates"):
                host[name] = host.get(name, 0.0) + value
            elif name != "utd":
                host[name] = host.get(name, 0.0) + updates * value
        return host, weight + updates

    def _evaluate_row(self, consume: bool = True) -> dict[str, float]:
        """Evaluate and build a metrics row. ``consume=False`` (an end-of-run row off the
        ``eval_every`` grid) leaves the running statistics as they are, so that a resumed run
        logs exactly what an uninterrupted one would."""
        host, w = self._with_learner_stats(consume)
        if consume:
            self._host_stats, self._stat_weight = host, w
        c = self.config
        scaler, learner, device = self.scaler, self.learner, self.device

        def policy(obs: np.ndarray) -> np.ndarray:
            tensor = torch.as_tensor(obs, dtype=torch.float32, device=device)
            return scaler.to_env(acting.greedy_action(learner, tensor).cpu().numpy())

        row: dict[str, float] = {"step": float(self.step)}
        row.update(evaluate_policy(policy, self.eval_env, c.eval_episodes, c.seed + 10_000))
        recent = self.train_returns[-10:]
        row["train_return_mean"] = float(np.mean(recent)) if recent else float("nan")
        row["train_episodes"] = float(len(self.train_returns))
        row["wall_time"] = self._elapsed
        steps = self.step - (int(self.metrics[-1]["step"]) if self.metrics else 0)
        row["env_steps_per_s"] = steps / self._since_row_time if self._since_row_time else 0.0
        for name in ("target_var", "critic_loss", "actor_loss", "alpha_loss", "alpha", "q_mean",
                     "q_std"):  # fmt: skip
            row[name] = host.get(name, 0.0) / w if w else float("nan")
        cu = host.get("critic_updates", 0.0)
        row["critic_updates"] = cu
        row["actor_updates"] = host.get("actor_updates", 0.0)
        # Critic updates per env step that updated (warm-up steps excluded).
        row["utd"] = cu / row["actor_updates"] if row["actor_updates"] else 0.0
        if consume:
            self._host_stats, self._stat_weight, self._since_row_time = {}, 0.0, 0.0
        return row

    # --- files -----------------------------------------------------------------------------

    def _write_config(self) -> None:
        assert self.run_dir is not None
        record = {
            "config": to_json_dict(self.config),
            "env": env_record(
                self.config.env, self.config.env_kwargs, self.config.sparse_threshold,
                self.config.sparsity,
            ),
            "versions": {"torch": torch.__version__, "numpy": np.__version__},
            "device": str(self.device),
        }  # fmt: skip
        atomic_write_bytes(self.run_dir / "config.json", json.dumps(record, indent=2).encode())

    def _tensorboard(self) -> Any:
        if self.run_dir is None or not self.config.tensorboard:
            return None
        from torch.utils.tensorboard import SummaryWriter

        # purge_step drops events a killed run wrote after its last checkpoint.
        return SummaryWriter(str(self.run_dir / "tb"), purge_step=self.step or None)

    def _write_metrics(self, writer: Any, row: dict[str, float]) -> None:
        if writer is not None:
            for name, value in row.items():
                if name != "step":
                    writer.add_scalar(name, value, int(row["step"]))
            writer.flush()
        if self.run_dir is None:
            return
        text = io.StringIO()
        out = csv.DictWriter(text, fieldnames=METRIC_FIELDS)
        out.writeheader()
        for r in self.metrics:
            out.writerow({k: (int(v) if k == "step" else v) for k, v in r.items()})
        atomic_write_bytes(self.run_dir / "metrics.csv", text.getvalue().encode())

    def state_dict(self) -> dict[str, Any]:
        return {
            "config": to_json_dict(self.config),
            "step": self.step,
            "learner": self.learner.state_dict(),
            "buffer": self.buffer.state_dict(),
            "rng": self.rng.bit_generator.state,
            "episode": self._episode,
            "obs": self.obs,
            "train_returns": self.train_returns,
            "metrics": self.metrics,
            "elapsed": self._elapsed,
            "host_stats": self._host_stats,
            "stat_weight": self._stat_weight,
        }

    def save_checkpoint(self) -> Path | None:
        """Write a checkpoint of the whole run state (no-op without a run directory)."""
        if self.run_dir is None:
            return None
        return save_checkpoint(self.run_dir, self.step, self.state_dict())

    def _restore(self) -> None:
        if self.run_dir is None:
            raise ConfigError("resuming needs the run directory (--out or --resume DIR)")
        state, _ = load_latest(self.run_dir)
        self.learner.load_state_dict(state["learner"])
        self.buffer.load_state_dict(state["buffer"])
        self.rng.bit_generator.state = state["rng"]
        self.step = int(state["step"])
        self.train_returns = list(state["train_returns"])
        # An end-of-run row off the eval grid is superseded by the continued run's rows.
        every = self.config.eval_every
        self.metrics = [m for m in state["metrics"] if int(m["step"]) % every == 0]
        self._elapsed = float(state["elapsed"])
        self._host_stats = dict(state["host_stats"])
        self._stat_weight = float(state["stat_weight"])
        self._replay_episode(state["episode"], state["obs"])


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
