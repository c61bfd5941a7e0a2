"""The training loop: act, step the env, store, update, evaluate, record, checkpoint.

:class:`Trainer` builds one run's env, learner and replay buffer and runs
:meth:`Trainer.train`, which reads top-down. The other rooms hold the rest: the checkpointed
state and its restore (:mod:`idsrl.runstate`), metrics.csv, TensorBoard and the progress bar
(:mod:`idsrl.records`), the NaN/inf checks and the stop signals (:mod:`idsrl.guards`), the
greedy evaluation and the metrics row (:mod:`idsrl.evaluation`), the device, threads and
memory (:mod:`idsrl.resources`). The loop owns no file format and no formula.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any, NoReturn

import gymnasium as gym
import numpy as np
import torch

from idsrl import acting
from idsrl.buffer import ReplayBuffer
from idsrl.config import Config, resolve
from idsrl.envs import ActionScaler, build_env, env_dims
from idsrl.evaluation import (
    HostStats,
    dense_reward,
    eval_start_seed,
    evaluate_policy,
    greedy_policy,
    metrics_row,
)
from idsrl.guards import NonFiniteGuard, StopSignals, interruption
from idsrl.learner import EnsembleLearner
from idsrl.noise import noise_tensor
from idsrl.precision import announce_precision, precision_mode, resolve_matmul_dtype
from idsrl.records import Records
from idsrl.resources import (
    check_memory,
    resolve_device,
    set_threads,
    warn_if_cpu_shared,
)
from idsrl.runstate import EpisodeState, RunState
from idsrl.seeding import seed_globals

DRAIN_EVERY = 1000  # host sync of the learner's running sums, and the non-finite check

# Checkpoints written before the run state had its own module pickled the episode under
# this name; it must stay importable from here for them to load.
_EpisodeState = EpisodeState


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
        self.device = resolve_device(config.device)
        # config.json and the checkpoints record the precision actually used, never "auto".
        dtype = resolve_matmul_dtype(config.matmul_dtype, self.device)
        self.config = config = dataclasses.replace(config, matmul_dtype=dtype)  # type: ignore[arg-type]
        self.precision_mode = precision_mode(dtype, self.device)  # what config.json records
        announce_precision(self.precision_mode, self.device)
        set_threads(config)
        warn_if_cpu_shared(config, self.device)
        self.run_dir = None if config.out is None else Path(config.out)
        self.env = build_env(config)
        self.eval_env = build_env(config)
        obs_dim, act_dim = env_dims(self.env)
        assert isinstance(self.env.action_space, gym.spaces.Box)
        self.scaler = ActionScaler(self.env.action_space)
        check_memory(config, obs_dim, act_dim, self.device)
        seed_globals(config.seed)
        self.learner = EnsembleLearner(config, obs_dim, act_dim, self.device)
        assert config.num_members is not None and config.bootstrap_prob is not None
        self.buffer = ReplayBuffer(
            config.buffer_size, obs_dim, act_dim, config.num_members, config.bootstrap_prob,
            self.device, seed=config.seed,
        )  # fmt: skip
        self.run = RunState(config, self.env, self.learner, self.buffer)
        if resume:
            self.run.restore(self.run_dir, resume_state)
        self.guard = NonFiniteGuard(self.run, self.run_dir)
        self._row_time = 0.0  # training seconds since the last row (not checkpointed)

    @property
    def step(self) -> int:
        """Env steps taken so far."""
        return self.run.step

    @step.setter
    def step(self, value: int) -> None:
        self.run.step = value

    # --- the loop --------------------------------------------------------------------------

    def train(self) -> list[dict[str, float]]:
        """Run until ``config.steps``; returns every metrics row of the run."""
        c, run = self.config, self.run
        records = Records.open(c, self.run_dir, self.device, run.step, run.metrics)
        with records, StopSignals() as stop:
            tick = time.perf_counter()
            while run.step < c.steps:
                self.env_step()
                if run.step >= c.learning_starts:
                    self.update()
                if run.step % DRAIN_EVERY == 0:
                    self.drain()
                records.advance(run.step)
                last = run.step == c.steps
                checkpoint_due = c.checkpoint_every > 0 and run.step % c.checkpoint_every == 0
                if run.step % c.eval_every == 0 or last:
                    lap = time.perf_counter() - tick
                    run.elapsed += lap
                    self._row_time += lap
                    row = self.evaluate(consume=run.step % c.eval_every == 0)
                    run.metrics.append(row)
                    records.write(run.step, row)
                    if checkpoint_due or last:
                        self.save_checkpoint()
                    tick = time.perf_counter()
                elif checkpoint_due:
                    self.save_checkpoint()
                if stop.signum is not None and run.step < c.steps:
                    self._stop(stop.signum)
        return run.metrics

    def act(self) -> np.ndarray:
        """The next behaviour action in ``[-1, 1]^A``: uniform during the warm-up, then the
        exploration rule's (with the episode's pink noise under ``action_noise='pink'``)."""
        if self.run.step < self.config.learning_starts:
            return self.run.rng.uniform(-1.0, 1.0, self.learner.act_dim)
        obs = torch.as_tensor(self.run.obs, dtype=torch.float32, device=self.device)
        noise = noise_tensor([self.run.action_noise], self.device)
        action = acting.explore_action(self.learner, obs, training=True,
                                       noise=None if noise is None else noise[0])  # fmt: skip
        return action.cpu().numpy().astype(np.float64)

    def env_step(self) -> None:
        """Act, step the env (both checked for NaN/inf) and store the transition."""
        run = self.run
        action = self.act()
        self.guard.check_action(action)
        env_action = self.scaler.to_env(action)
        next_obs, reward, terminated, truncated, info = self.env.step(env_action)
        self.guard.check_transition(action, reward, next_obs)
        self.buffer.add(run.obs, action, float(reward), next_obs, terminated, truncated)
        run.advance(env_action, float(reward), next_obs, bool(terminated or truncated),
                    dense_reward(info))  # fmt: skip

    def update(self) -> int:
        """One env step's learning (SPEC §4); returns the critic updates it made. Also counts,
        on the device, the updates whose running sums stayed finite (for the non-finite
        report's first bad step)."""
        done = self.learner.update(self.buffer)
        self.guard.count_update()
        return done

    # --- statistics and evaluation ---------------------------------------------------------

    def drain(self) -> None:
        """Move the learner's device sums into the host sums, checking them for NaN/inf."""
        self.run.stats = self._learner_stats(consume=True)

    def _learner_stats(self, consume: bool) -> HostStats:
        """The host sums plus the learner's device sums (one host sync); ``consume`` resets
        the device sums."""
        updates = self.learner.stats.env_steps
        if updates == 0:
            return self.run.stats
        stats = self.learner.peek_stats()
        self.guard.check_stats(stats)
        if consume:
            self.learner.drain_stats()
            self.guard.drained()
        return self.run.stats.plus(stats, updates)

    def evaluate(self, consume: bool = True) -> dict[str, float]:
        """Evaluate and build a metrics row. ``consume=False`` (an end-of-run row off the
        ``eval_every`` grid) leaves the running statistics as they are, so that a resumed run
        logs exactly what an uninterrupted one would."""
        c, run = self.config, self.run
        stats = self._learner_stats(consume)
        policy = greedy_policy(self.learner, self.scaler)
        first = eval_start_seed(c.seed)
        evaluation = evaluate_policy(policy, self.eval_env, c.eval_episodes, first)
        self.guard.check_evaluation(evaluation)
        steps = run.step - (int(run.metrics[-1]["step"]) if run.metrics else 0)
        rate = steps / self._row_time if self._row_time else 0.0
        row = metrics_row(run.step, evaluation, run.train_returns, run.train_dense_returns,
                          run.elapsed, rate, stats)  # fmt: skip
        if consume:
            run.stats, self._row_time = HostStats(), 0.0
        return row

    # --- checkpoints and stopping ----------------------------------------------------------

    def check_finite(self) -> None:
        """Raise :class:`NonFiniteError` (writing ``nonfinite.json``) if the learner's running
        statistics or any network parameter hold a NaN or inf."""
        self.guard.check_finite()

    def save_checkpoint(self) -> Path | None:
        """Write a checkpoint of the whole run state (no-op without a run directory).

        Refuses (:class:`NonFiniteError`) to save a state holding a NaN or inf, so the
        checkpoints on disk are always good ones."""
        if self.run_dir is None:
            return None
        self.check_finite()
        return self.run.save(self.run_dir)

    def _stop(self, signum: int) -> NoReturn:
        if self.run_dir is not None and not self.run.at_checkpoint():
            self.save_checkpoint()
        raise interruption(signum, self.run, self.run_dir)
