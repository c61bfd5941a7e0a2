"""The training loop: environment steps, learner updates, evaluation, logs and checkpoints."""

from __future__ import annotations

import copy
import csv
import io
import itertools
import json
import math
import os
import random
import shlex
import signal
import threading
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tqdm.auto import tqdm

from idsrl import acting
from idsrl.buffer import ReplayBuffer
from idsrl.checkpoint import load_latest, quarantine_newer, save_checkpoint
from idsrl.config import Config, resolve, to_json_dict
from idsrl.envs import env_record, make_env
from idsrl.errors import ConfigError, EnvError, NonFiniteError, TrainingInterrupted
from idsrl.io import atomic_write_bytes
from idsrl.learner import EnsembleLearner

METRIC_FIELDS = [
    "step", "eval_return_mean", "eval_return_std", "eval_dense_return_mean",
    "eval_dense_return_std", "eval_length_mean", "train_return_mean", "train_episodes",
    "wall_time", "env_steps_per_s", "utd", "target_var", "critic_loss", "actor_loss",
    "alpha_loss", "alpha", "q_mean", "q_std", "critic_updates", "actor_updates",
]  # fmt: skip
_DRAIN_EVERY = 1000  # host sync of the learner's running sums, and the non-finite check
NONFINITE_REPORT = "nonfinite.json"
_STAT_NAMES = ("critic_loss", "actor_loss", "alpha_loss", "target_var", "q_mean", "q_std")
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def resolve_device(name: str) -> torch.device:
    """``auto`` picks CUDA when available; anything else is passed to ``torch.device``."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError as exc:
        raise ConfigError(f"unknown device {name!r}: {exc}") from exc
    if device.type not in ("cpu", "cuda", "mps"):
        raise ConfigError(f"device {name!r} is not supported; use 'auto', 'cpu' or 'cuda[:N]'")
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device {name!r} asked for, but CUDA is not available here")
    if device.type == "cuda" and (device.index or 0) >= torch.cuda.device_count():
        raise ConfigError(
            f"device {name!r} asked for, but only {torch.cuda.device_count()} CUDA device(s) "
            "are visible"
        )
    return device


def _mlp_params(sizes: list[int]) -> int:
    return sum(a * b + b for a, b in itertools.pairwise(sizes))


def estimated_bytes(config: Config, obs_dim: int, act_dim: int) -> int:
    """A lower bound on the memory a run allocates up front: the replay storage, the
    networks with their gradients and Adam moments, and one minibatch's activations."""
    c = config
    assert c.num_members is not None and c.critics_per_member is not None
    n, critics, hidden = c.num_members, c.num_members * c.critics_per_member, c.hidden_sizes
    replay = c.buffer_size * (2 * obs_dim + act_dim + 3 + n)
    actor = n * _mlp_params([obs_dim, *hidden, 2 * act_dim])
    critic = critics * _mlp_params([obs_dim + act_dim, *hidden, 1])
    activations = c.batch_size * sum(hidden) * (n + 2 * critics)
    return 4 * (replay + 4 * actor + 5 * critic + activations)


class SharedCPUWarning(RuntimeWarning):
    """Other processes keep the CPU busy while torch would use several threads."""


def warn_if_cpu_shared(config: Config, device: torch.device) -> None:
    """Warn when other jobs already load the CPU and torch will use several threads.

    Several torch threads on cores that other processes also use wait at every parallel
    op's barrier for a descheduled thread: on the 2-core VM of docs/performance.md an IDS
    run beside one other run went ~10x slower than alone. The 1-minute load average is read
    before this run adds to it.
    """
    if device.type != "cpu" or config.threads > 0 or not hasattr(os, "getloadavg"):
        return
    threads, cores = torch.get_num_threads(), os.cpu_count() or 1
    load = os.getloadavg()[0]
    if threads > 1 and load > cores - 0.5:
        warnings.warn(
            f"the CPU is already busy (1-minute load {load:.1f} on {cores} cores) and torch "
            f"will use {threads} threads, which then wait on each other and can run many "
            f"times slower; pass --threads 1 (Config.threads) when sharing the machine "
            f"(docs/performance.md)",
            SharedCPUWarning,
            stacklevel=3,
        )


def _check_memory(config: Config, obs_dim: int, act_dim: int, device: torch.device) -> None:
    need = estimated_bytes(config, obs_dim, act_dim)
    try:
        if device.type == "cuda":
            total = int(torch.cuda.mem_get_info(device)[1])
        else:
            total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, RuntimeError, AttributeError):
        return  # unknown total: let the allocation decide
    if need > total:
        raise ConfigError(
            f"this config needs at least {need / 2**30:.1f} GiB on {device} (replay buffer of "
            f"{config.buffer_size} transitions, networks {config.hidden_sizes}, batch "
            f"{config.batch_size}), but the device has {total / 2**30:.1f} GiB; lower "
            "--buffer-size, --hidden-sizes or --batch-size"
        )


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

    def __init__(
        self,
        config: Config,
        *,
        resume: bool = False,
        resume_state: tuple[dict[str, Any], Path] | None = None,
    ) -> None:
        """``resume_state``: a checkpoint already read by :func:`load_latest` (and the file it
        came from), so that a resume reads it only once."""
        config = resolve(config)
        self.config = config
        self.device = resolve_device(config.device)
        if config.threads > 0:
            torch.set_num_threads(config.threads)
        warn_if_cpu_shared(config, self.device)
        self.run_dir = None if config.out is None else Path(config.out)
        self.env = build_env(config)
        self.eval_env = build_env(config)
        obs_dim, act_dim = env_dims(self.env)
        assert isinstance(self.env.action_space, gym.spaces.Box)
        self.scaler = ActionScaler(self.env.action_space)
        _check_memory(config, obs_dim, act_dim, self.device)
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
        # Learner updates since the last drain whose running sums were all finite (counted
        # on the device, no sync): the step of the first non-finite update follows from it.
        self._finite_updates = torch.zeros((), dtype=torch.int64, device=self.device)
        self._last_checkpoint: Path | None = None
        self._stop_signal: int | None = None
        self._episode = self._start_episode(reset_seed=config.seed)
        if resume:
            self._restore(resume_state)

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

    def update(self) -> int:
        """One env step's learning (SPEC §4); returns the critic updates it made. Also counts,
        on the device, the updates whose running sums stayed finite (for the non-finite
        report's first bad step)."""
        done = self.learner.update(self.buffer)
        s = self.learner.stats
        sums = torch.stack([getattr(s, name) for name in _STAT_NAMES])
        self._finite_updates += torch.isfinite(sums).all()
        return done

    def env_step(self) -> None:
        action = self.act()
        step = self.step + 1
        if not np.all(np.isfinite(action)):
            self.check_finite()  # a non-finite learner is the likelier cause: name it first
            self._fail("action", step, f"chosen by the {self.config.algo} policy: {action}",
                       transition={"obs": self.obs, "action": action})  # fmt: skip
        env_action = self.scaler.to_env(action)
        next_obs, reward, terminated, truncated, _ = self.env.step(env_action)
        for quantity, value in (("observation", next_obs), ("reward", reward)):
            if not np.all(np.isfinite(np.asarray(value, dtype=np.float64))):
                self._fail(
                    quantity, step, f"from {self.config.env}: {value}",
                    transition={"obs": self.obs, "action": action, "reward": reward,
                                "next_obs": next_obs},
                )  # fmt: skip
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
            if self.step:  # drop any rows a killed run wrote after its last checkpoint
                self._write_csv()
        writer = self._tensorboard()
        bar = tqdm(
            total=c.steps, initial=self.step, disable=not c.progress, unit="step",
            dynamic_ncols=True, desc=f"{c.algo} {c.env}",
        )  # fmt: skip
        previous = self._catch_stop_signals()
        try:
            tick = time.perf_counter()
            while self.step < c.steps:
                self.env_step()
                if self.step >= c.learning_starts:
                    self.update()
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
                if self._stop_signal is not None and self.step < c.steps:
                    self._stop(self._stop_signal)
        finally:
            self._restore_signals(previous)
            bar.close()
            if writer is not None:
                writer.close()
        return self.metrics

    # --- signals ---------------------------------------------------------------------------

    def _catch_stop_signals(self) -> dict[int, Any]:
        """SIGINT/SIGTERM set a flag; the loop finishes its step, checkpoints and stops. A
        second signal raises KeyboardInterrupt at once (the last checkpoint stays valid)."""
        self._stop_signal = None
        if threading.current_thread() is not threading.main_thread():
            return {}

        def handler(signum: int, frame: FrameType | None) -> None:
            if self._stop_signal is not None:
                raise KeyboardInterrupt
            self._stop_signal = signum

        previous: dict[int, Any] = {}
        for signum in _STOP_SIGNALS:
            previous[signum] = signal.signal(signum, handler)
        return previous

    @staticmethod
    def _restore_signals(previous: dict[int, Any]) -> None:
        for signum, old in previous.items():
            signal.signal(signum, old)

    def _stop(self, signum: int) -> None:
        name = signal.Signals(signum).name
        if self.run_dir is None:
            raise TrainingInterrupted(
                f"stopped by {name} at step {self.step}; nothing was saved (no run directory)",
                signum=signum, step=self.step,
            )  # fmt: skip
        if self._last_checkpoint is None or _step_of(self._last_checkpoint) != self.step:
            self.save_checkpoint()
        command = f"idsrl train --resume {shlex.quote(str(self.run_dir))}"
        raise TrainingInterrupted(
            f"stopped by {name} at step {self.step}/{self.config.steps}; checkpoint written to "
            f"{self._last_checkpoint}. Resume with: {command}",
            signum=signum, step=self.step, checkpoint=str(self._last_checkpoint),
        )  # fmt: skip

    # --- statistics ------------------------------------------------------------------------

    def _drain(self) -> None:
        """Move the learner's device sums into the host sums, checking them for NaN/inf."""
        self._host_stats, self._stat_weight = self._with_learner_stats(consume=True)

    def _with_learner_stats(self, consume: bool) -> tuple[dict[str, float], float]:
        host, weight = dict(self._host_stats), self._stat_weight
        updates = self.learner.stats.env_steps
        if updates == 0:
            return host, weight
        stats = self.learner.peek_stats()
        self._check_stats(stats)
        if consume:
            self.learner.drain_stats()
            self._finite_updates.zero_()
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
        for name, value in row.items():
            if not math.isfinite(value):
                self._fail(name, self.step, "in the greedy evaluation")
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

    # --- the non-finite guard ---------------------------------------------------------------

    def _check_stats(self, stats: dict[str, float]) -> None:
        bad = [name for name in _STAT_NAMES if not math.isfinite(stats.get(name, 0.0))]
        if not math.isfinite(stats.get("alpha", 0.0)):
            bad.append("alpha")
        if not bad:
            return
        updates = self.learner.stats.env_steps
        first = self.step - updates + 1 + int(self._finite_updates.item())
        self._fail(bad[0], first, f"in the learner's update (non-finite: {', '.join(bad)}; "
                   f"detected at step {self.step})", learner_stats=stats)  # fmt: skip

    def _parameters(self) -> dict[str, torch.Tensor]:
        learner = self.learner
        named: dict[str, torch.Tensor] = {"log_alpha": learner.log_alpha.detach()}
        for prefix, module in (("actor", learner.actor), ("critic", learner.critic),
                               ("target_critic", learner.target_critic)):  # fmt: skip
            for name, tensor in module.state_dict().items():
                named[f"{prefix}.{name}"] = tensor
        return named

    def check_finite(self) -> None:
        """Raise :class:`NonFiniteError` (writing ``nonfinite.json``) if the learner's running
        statistics or any network parameter hold a NaN or inf. Run before every checkpoint."""
        if self.learner.stats.env_steps:
            self._check_stats(self.learner.peek_stats())
        params = self._parameters()
        flags = torch.stack([torch.isfinite(t).all() for t in params.values()]).cpu().tolist()
        bad = [name for name, ok in zip(params, flags, strict=True) if not ok]
        if bad:
            self._fail(f"parameter {bad[0]}", self.step,
                       f"({len(bad)} tensor(s) hold NaN or inf: "
                       f"{', '.join(bad[:5])}{' ...' if len(bad) > 5 else ''})")  # fmt: skip

    def _fail(
        self,
        quantity: str,
        step: int,
        detail: str,
        *,
        transition: dict[str, Any] | None = None,
        learner_stats: dict[str, float] | None = None,
    ) -> None:
        """Stop the run: write the debugging report and raise :class:`NonFiniteError`."""
        report: dict[str, Any] = {
            "quantity": quantity,
            "step": step,
            "detected_at_step": self.step,
            "detail": detail,
            "env": self.config.env,
            "last_checkpoint": self._last_checkpoint and str(self._last_checkpoint),
        }
        if learner_stats is not None:
            report["learner_stats"] = learner_stats
            report["learner_updates_in_window"] = self.learner.stats.env_steps
        if transition is not None:
            report["transition"] = {k: _summary(v) for k, v in transition.items()}
        report.update(_safe(self._diagnostics))
        where = ""
        if self.run_dir is not None:
            path = self.run_dir / NONFINITE_REPORT
            try:
                atomic_write_bytes(path, json.dumps(_json_safe(report), indent=2).encode())
                where = f"; batch and parameter statistics in {path}"
            except OSError as exc:
                where = f"; could not write {path}: {exc}"
        kept = (
            f"the last good checkpoint, {self._last_checkpoint}, is untouched"
            if self._last_checkpoint is not None
            else "no checkpoint was written"
        )
        raise NonFiniteError(f"non-finite {quantity} at step {step} {detail}; the run was "
                             f"stopped and {kept}{where}")  # fmt: skip

    def _diagnostics(self) -> dict[str, Any]:
        """Statistics of the parameters, of the replay contents and of one probe minibatch
        (the batch that failed is not kept; a fresh uniform one from the same replay is)."""
        out: dict[str, Any] = {
            "parameters": {name: _summary(t) for name, t in self._parameters().items()}
        }
        size = self.buffer.size
        out["replay"] = {"size": size}
        if size:
            for name, tensor in self.buffer.fields().items():
                out["replay"][name] = _summary(tensor[:size])
        if size and self.step >= self.config.learning_starts:
            with torch.no_grad():
                batch = self.buffer.sample(min(self.config.batch_size, size))
                probe: dict[str, Any] = {
                    name: _summary(getattr(batch, name))
                    for name in ("obs", "act", "reward", "next_obs", "terminated")
                }
                n = self.learner.num_critics
                probe["q"] = _summary(
                    self.learner.critic(batch.obs, batch.act.unsqueeze(0).expand(n, -1, -1))
                )
                probe["target_y"] = _summary(self.learner.targets(batch)[0])
                out["probe_batch"] = probe
        return out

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

        # purge_step drops the events, at steps >= purge_step, that a killed run wrote after
        # its last checkpoint. The checkpoint's own step keeps its row when that row is kept.
        purge = None
        if self.step:
            kept = bool(self.metrics) and int(self.metrics[-1]["step"]) == self.step
            purge = self.step + 1 if kept else self.step
        return SummaryWriter(str(self.run_dir / "tb"), purge_step=purge)

    def _write_metrics(self, writer: Any, row: dict[str, float]) -> None:
        if writer is not None:
            for name, value in row.items():
                if name != "step":
                    writer.add_scalar(name, value, int(row["step"]))
            writer.flush()
        self._write_csv()

    def _write_csv(self) -> None:
        """Rewrite metrics.csv from the rows in memory (atomically, so never half a file)."""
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
        """Write a checkpoint of the whole run state (no-op without a run directory).

        Refuses (:class:`NonFiniteError`) to save a state holding a NaN or inf, so the
        checkpoints on disk are always good ones."""
        if self.run_dir is None:
            return None
        self.check_finite()
        self._last_checkpoint = save_checkpoint(self.run_dir, self.step, self.state_dict())
        return self._last_checkpoint

    def _restore(self, loaded: tuple[dict[str, Any], Path] | None = None) -> None:
        if self.run_dir is None:
            raise ConfigError("resuming needs the run directory (--out or --resume DIR)")
        state, path = load_latest(self.run_dir) if loaded is None else loaded
        quarantine_newer(self.run_dir, path)
        self._last_checkpoint = path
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
        self._finite_updates.fill_(self.learner.stats.env_steps)


def _step_of(path: Path) -> int:
    return int(path.stem.split("-")[-1])


def _summary(value: Any) -> Any:
    """min/max/mean over the finite entries of an array, and how many are NaN or inf."""
    t = torch.as_tensor(np.asarray(value.detach().cpu() if torch.is_tensor(value) else value,
                                   dtype=np.float64))  # fmt: skip
    finite = t[torch.isfinite(t)]
    return {
        "shape": list(t.shape),
        "nan": int(torch.isnan(t).sum()),
        "inf": int(torch.isinf(t).sum()),
        "min": float(finite.min()) if finite.numel() else None,
        "max": float(finite.max()) if finite.numel() else None,
        "mean": float(finite.mean()) if finite.numel() else None,
    }


def _safe(fn: Any) -> dict[str, Any]:
    # The report must never hide the error it reports.
    try:
        result: dict[str, Any] = fn()
        return result
    except Exception as exc:
        return {"diagnostics_error": repr(exc)}


def _json_safe(value: Any) -> Any:
    """Strict JSON: NaN and inf become the strings "nan", "inf", "-inf"."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
