"""The training loop, for any number of seeds: act, step, store, update, evaluate, record,
checkpoint.

:class:`Trainer` trains S >= 1 runs in lockstep around one seed-batched learner
(``EnsembleLearner(seeds=...)``). A lone run (``--seed k``) is S = 1 and writes in ``OUT/``;
``--seeds 0 1 2`` trains S runs, run ``k`` in ``OUT/seed<k>/``
(:func:`idsrl.training.rundir.run_configs`). Every run has its own env, evaluation env, replay
buffer, warm-up rng, episode, pink noise, metrics, non-finite guard and run directory, laid out
and checkpointed as a lone run's, so each seed's numbers are its lone run's
(tests/test_seeds.py); the network passes of acting, learning and evaluation are batched across
the seeds.

:meth:`Trainer.train` reads top-down. The other rooms hold the rest: the checkpointed state and
its restore (:mod:`idsrl.training.runstate`), metrics.csv, TensorBoard and the progress bar
(:mod:`idsrl.training.records`), the NaN/inf checks and the stop signals
(:mod:`idsrl.training.guards`), the greedy evaluation and the metrics row
(:mod:`idsrl.training.evaluation`), the device, threads and memory
(:mod:`idsrl.training.resources`). The loop owns no file format and no formula.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

import gymnasium as gym
import numpy as np
import torch

from idsrl.algo import acting
from idsrl.algo.config import Config, resolve
from idsrl.algo.learner import EnsembleLearner
from idsrl.core.buffer import ReplayBuffer, SeedReplay
from idsrl.core.noise import noise_tensor
from idsrl.core.precision import announce_precision, precision_mode, resolve_matmul_dtype
from idsrl.core.seeding import seed_globals
from idsrl.envs import ActionScaler, build_env, env_dims
from idsrl.errors import NonFiniteError
from idsrl.training.coverage import VisitGrid, buffer_coverage
from idsrl.training.evaluation import (
    HostStats,
    dense_reward,
    eval_start_seed,
    evaluate_policies,
    greedy_env_actions,
    metrics_row,
)
from idsrl.training.guards import NonFiniteGuard, StopSignals, finite_sums, interruption
from idsrl.training.records import Records
from idsrl.training.resources import check_memory, resolve_device, set_threads, warn_if_cpu_shared
from idsrl.training.rundir import Loaded, common_checkpoints, run_configs
from idsrl.training.runstate import EpisodeState, RunState
from idsrl.training.value_bound import value_bound

DRAIN_EVERY = 1000  # host sync of the learner's running sums, and the non-finite check

# Checkpoints written before the run state had its own module pickled the episode under
# this name; it must stay importable from here for them to load.
_EpisodeState = EpisodeState


class Trainer:
    """The env, replay buffer, run state and directory of every run, and the one learner."""

    def __init__(
        self, config: Config, *, resume: bool = False, loaded: list[Loaded] | None = None
    ) -> None:
        """``loaded``: on ``resume``, the checkpoint of every run already read
        (:func:`idsrl.training.rundir.check_run_dirs`), so that a resume reads each only once."""
        config = resolve(config)
        self.device = resolve_device(config.device)
        # config.json and the checkpoints record the precision actually used, never "auto".
        dtype = resolve_matmul_dtype(config.matmul_dtype, self.device)
        self.config = config = dataclasses.replace(config, matmul_dtype=dtype)  # type: ignore[arg-type]
        self.precision_mode = precision_mode(dtype, self.device)  # what config.json records
        announce_precision(self.precision_mode, self.device)
        set_threads(config)
        warn_if_cpu_shared(config, self.device)
        self.configs = run_configs(config)
        self.seeds = [c.seed for c in self.configs]
        self.dirs = [None if c.out is None else Path(c.out) for c in self.configs]
        self.envs = [build_env(c) for c in self.configs]
        self.eval_envs = [build_env(c) for c in self.configs]
        obs_dim, act_dim = env_dims(self.envs[0])
        assert isinstance(self.envs[0].action_space, gym.spaces.Box)
        self.scaler = ActionScaler(self.envs[0].action_space)
        check_memory(config, obs_dim, act_dim, self.device)
        seed_globals(self.seeds[0])
        self.learner = EnsembleLearner(config, obs_dim, act_dim, self.device, seeds=self.seeds)
        assert config.num_members is not None and config.bootstrap_prob is not None
        self.buffers = [
            ReplayBuffer(config.buffer_size, obs_dim, act_dim, config.num_members,
                         config.bootstrap_prob, self.device, seed=s)
            for s in self.seeds
        ]  # fmt: skip
        self.replay = SeedReplay(self.buffers)
        # The observation grid of visit_coverage (None for a space it does not fit).
        self.grid = VisitGrid.for_space(self.envs[0].observation_space, self.device)
        self.runs = [
            RunState(c, env, self.learner, buffer, index=i)
            for i, (c, env, buffer) in enumerate(
                zip(self.configs, self.envs, self.buffers, strict=True)
            )
        ]
        if resume:
            loaded = common_checkpoints(self.dirs) if loaded is None else loaded
            for run, run_dir, state in zip(self.runs, self.dirs, loaded, strict=True):
                run.restore(run_dir, state)
        self.guards = [NonFiniteGuard(run, d) for run, d in zip(self.runs, self.dirs, strict=True)]
        self._tick = time.perf_counter()  # when the training time not yet clocked began

    @property
    def step(self) -> int:
        """Env steps taken so far (by every run)."""
        return self.runs[0].step

    # --- the loop --------------------------------------------------------------------------

    def train(self) -> list[list[dict[str, float]]]:
        """Run until ``config.steps``; returns every run's metrics rows."""
        c = self.config
        with contextlib.ExitStack() as stack:
            records = [stack.enter_context(self._records(i)) for i in range(len(self.runs))]
            stop = stack.enter_context(StopSignals())
            self._tick = time.perf_counter()
            while self.step < c.steps:
                self.env_step()
                if self.step >= c.learning_starts:
                    self.update()
                if self.step % DRAIN_EVERY == 0:
                    self.drain()
                for r in records:
                    r.advance(self.step)
                last = self.step == c.steps
                checkpoint_due = c.checkpoint_every > 0 and self.step % c.checkpoint_every == 0
                if self.step % c.eval_every == 0 or last:
                    self._clock()
                    rows = self.evaluate(consume=self.step % c.eval_every == 0)
                    for run, r, row in zip(self.runs, records, rows, strict=True):
                        run.metrics.append(row)
                        r.write(self.step, row)
                    if checkpoint_due or last:
                        self.save_checkpoints()
                    self._tick = time.perf_counter()  # evaluations are not training time
                elif checkpoint_due:
                    self._clock()
                    self.save_checkpoints()
                if stop.signum is not None and self.step < c.steps:
                    self._stop(stop.signum)
        return [run.metrics for run in self.runs]

    def _records(self, i: int) -> Records:
        """Run ``i``'s metrics.csv, summary, TensorBoard and config.json; one progress bar
        for the process, on the first run's."""
        c, run = self.configs[i], self.runs[i]
        shown = dataclasses.replace(c, progress=self.config.progress and i == 0)
        return Records.open(shown, self.dirs[i], self.device, run.step, run.metrics)

    def act(self) -> list[np.ndarray]:
        """Every run's next behaviour action in ``[-1, 1]^A``: uniform during the warm-up,
        then the exploration rule's (one batched pass; with each run's pink noise under
        ``action_noise='pink'``)."""
        if self.step < self.config.learning_starts:
            return [run.rng.uniform(-1.0, 1.0, self.learner.act_dim) for run in self.runs]
        obs = torch.as_tensor(np.stack([run.obs for run in self.runs]), dtype=torch.float32,
                              device=self.device)  # fmt: skip
        noise = noise_tensor([run.action_noise for run in self.runs], self.device)
        chosen = acting.explore_actions(self.learner, obs, training=True, noise=noise)
        return list(chosen.cpu().numpy().astype(np.float64))

    def env_step(self) -> None:
        """Act, step every run's env (both checked for NaN/inf) and store each transition."""
        for i, (run, action) in enumerate(zip(self.runs, self.act(), strict=True)):
            self._guarded(i, self.guards[i].check_action, action)
            env_action = self.scaler.to_env(action)
            next_obs, reward, terminated, truncated, info = self.envs[i].step(env_action)
            self._guarded(i, self.guards[i].check_transition, action, reward, next_obs)
            self.buffers[i].add(run.obs, action, float(reward), next_obs, terminated, truncated)
            run.advance(env_action, float(reward), next_obs, bool(terminated or truncated),
                        dense_reward(info))  # fmt: skip

    def update(self) -> int:
        """One env step's learning for every run (SPEC §4); returns the critic updates, all
        runs together. Also counts, on the device, the updates whose running sums stayed
        finite (for the non-finite report's first bad step)."""
        done = self.learner.update(self.replay)
        finite = finite_sums(self.learner.stats)
        for i, guard in enumerate(self.guards):
            guard.count_update(finite[i])
        return done

    # --- statistics and evaluation ---------------------------------------------------------

    def drain(self) -> None:
        """Move the learner's device sums into every run's host sums, checking them for
        NaN/inf (one host sync)."""
        self._run_stats(consume=True)

    def _run_stats(self, consume: bool) -> list[HostStats]:
        """Every run's host sums plus its share of the learner's device sums; ``consume``
        moves them: the runs' host sums become these and the device sums start again."""
        updates = self.learner.stats.env_steps
        if updates == 0:
            return [run.stats for run in self.runs]
        out = []
        for i, run in enumerate(self.runs):
            averages = self.learner.peek_stats(i)
            self._guarded(i, self.guards[i].check_stats, averages)
            out.append(run.stats.plus(averages, updates))
        if consume:
            self.learner.drain_stats()
            for guard, run, sums in zip(self.guards, self.runs, out, strict=True):
                guard.drained()
                run.stats = sums
        return out

    def evaluate(self, consume: bool = True) -> list[dict[str, float]]:
        """Every run's metrics row: its greedy episodes (batched across the runs, each on its
        own evaluation env and start states) and its statistics. ``consume=False`` (an
        end-of-run row off the ``eval_every`` grid) leaves the running statistics as they
        are, so that a resumed run logs exactly what an uninterrupted one would."""
        c = self.config
        stats = self._run_stats(consume)
        first = [eval_start_seed(s) for s in self.seeds]
        policy = greedy_env_actions(self.learner, self.scaler)
        evaluations = evaluate_policies(policy, self.eval_envs, c.eval_episodes, first)
        rows = []
        for i, (run, evaluation) in enumerate(zip(self.runs, evaluations, strict=True)):
            self._guarded(i, self.guards[i].check_evaluation, evaluation)
            steps = run.step - (int(run.metrics[-1]["step"]) if run.metrics else 0)
            since = run.elapsed - (float(run.metrics[-1]["wall_time"]) if run.metrics else 0.0)
            rate = steps / since if since > 0 else 0.0  # this run's steps, resumes included
            buffer = self.buffers[i]
            stored = buffer.fields()
            coverage = buffer_coverage(self.grid, stored["obs"][: len(buffer)])
            bound = value_bound(stored["reward"][: len(buffer)], c.gamma)
            rows.append(metrics_row(run.step, evaluation, run.train_returns,
                                    run.train_dense_returns, run.elapsed, rate,
                                    stats[i], coverage, bound))  # fmt: skip
            if consume:
                run.stats = HostStats()
        return rows

    # --- checkpoints and stopping ----------------------------------------------------------

    def check_finite(self) -> None:
        """Raise :class:`NonFiniteError` (writing the run's ``nonfinite.json``) if a run's
        running statistics or network parameters hold a NaN or inf."""
        for i, guard in enumerate(self.guards):
            self._guarded(i, guard.check_finite)

    def save_checkpoints(self) -> list[Path]:
        """A checkpoint of every run at this step (none without run directories), after all
        of them passed the non-finite check: a bad run stops the process with every run's
        last good checkpoint kept, so the checkpoints on disk are always good ones."""
        if all(d is None for d in self.dirs):
            return []
        self.check_finite()
        return [run.save(d) for run, d in zip(self.runs, self.dirs, strict=True) if d is not None]

    def _guarded(self, i: int, check: Callable[..., Any], *args: Any) -> None:
        """Run a guard check of run ``i``; under ``--seeds`` its error names the seed."""
        try:
            check(*args)
        except NonFiniteError as exc:
            if self.config.seeds is None:
                raise
            raise NonFiniteError(f"seed {self.seeds[i]}: {exc}") from exc

    def _clock(self) -> None:
        """Add the training time since the last call (or the loop's start, or the last
        evaluation's end) to every run's ``elapsed``, so that a checkpoint taken between
        evaluations carries it and a resumed run's wall_time and rate count it."""
        now = time.perf_counter()
        for run in self.runs:
            run.elapsed += now - self._tick
        self._tick = now

    def _stop(self, signum: int) -> NoReturn:
        self._clock()
        if self.dirs[0] is not None and not all(run.at_checkpoint() for run in self.runs):
            self.save_checkpoints()
        # The directory --resume takes: the run's own, or the --seeds process's OUT.
        root = None if self.config.out is None else Path(self.config.out)
        raise interruption(signum, self.runs[0], root)

    def close(self) -> None:
        for env in (*self.envs, *self.eval_envs):
            env.close()
