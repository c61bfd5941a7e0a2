"""Several seeds in one process: ``idsrl train --seeds 0 1 2 3``.

:class:`SeedsTrainer` runs the loop of :class:`idsrl.trainer.Trainer` for S seeds in
lockstep around one batched learner (``EnsembleLearner(seeds=...)``): every seed has its own
env, evaluation env, replay buffer, warm-up rng, episode state, pink action noise (under
``action_noise='pink'``), metrics, non-finite guard and run directory ``OUT/seed<k>/``, laid
out and checkpointed exactly as a lone run's (its checkpoint holds
:meth:`EnsembleLearner.seed_state_dict`), so ``evaluate``, ``plot``, ``sweep`` and a lone
resume read it as one. Acting and the greedy evaluation are batched
across the seeds; each seed's numbers are its own (tests/test_seeds.py).
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from pathlib import Path
from typing import Any, NoReturn, cast

import gymnasium as gym
import numpy as np
import torch

from idsrl import acting
from idsrl.buffer import Batch, ReplayBuffer, SeedReplay
from idsrl.checkpoint import checkpoint_path, list_checkpoints, load_latest, read_checkpoint
from idsrl.config import Config, from_json_dict, resolve
from idsrl.envs import ActionScaler, build_env, env_dims
from idsrl.errors import CheckpointError, ConfigError, NonFiniteError
from idsrl.evaluation import HostStats, dense_reward, eval_start_seed, metrics_row
from idsrl.guards import NonFiniteGuard, StopSignals, interruption
from idsrl.io import run_lock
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
from idsrl.runstate import RunState
from idsrl.seeding import seed_globals
from idsrl.trainer import DRAIN_EVERY


def seed_configs(config: Config) -> list[Config]:
    """The lone-run config of every seed of ``config.seeds``: its own ``seed``, ``out`` =
    ``OUT/seed<k>`` and no ``seeds`` (what its config.json records)."""
    assert config.seeds is not None
    root = None if config.out is None else Path(config.out)
    return [
        dataclasses.replace(
            config, seed=s, seeds=None, out=None if root is None else root / f"seed{s}"
        )
        for s in config.seeds
    ]


class _SeedStats:
    """Seed ``i``'s running sums of a batched learner, as a lone learner's ``stats``."""

    def __init__(self, learner: EnsembleLearner, i: int) -> None:
        self._learner, self._i = learner, i

    def __getattr__(self, name: str) -> Any:
        stats = self._learner.stats
        if name == "critic_updates":
            assert stats.seed_critic_updates is not None
            return stats.seed_critic_updates[self._i]
        value = getattr(stats, name)
        return value[self._i] if isinstance(value, torch.Tensor) else value


class _SeedModule:
    """Seed ``i``'s members of a batched network: their ``state_dict()`` rows; calling it
    (the non-finite report's probe) runs a lone learner rebuilt from the seed's state."""

    def __init__(self, view: SeedView, module: torch.nn.Module, block: int, name: str) -> None:
        self._view, self._module, self._block, self._name = view, module, block, name

    def state_dict(self) -> dict[str, torch.Tensor]:
        i, b = self._view.index, self._block
        return {k: v[i * b : (i + 1) * b] for k, v in self._module.state_dict().items()}

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return getattr(self._view.single(), self._name)(*args, **kwargs)


class SeedView:
    """Seed ``index`` of a batched learner, as the lone learner that :class:`RunState` and
    :class:`NonFiniteGuard` hold: its state dict is a lone run's, its statistics its own."""

    def __init__(self, learner: EnsembleLearner, index: int, config: Config) -> None:
        self.learner, self.index, self.config = learner, index, config
        self.device, self.num_critics, self.n = learner.device, learner.num_critics, learner.n
        self.stats = _SeedStats(learner, index)
        self.actor = _SeedModule(self, learner.actor, learner.n, "actor")
        self.critic = _SeedModule(self, learner.critic, learner.num_critics, "critic")
        self.target_critic = _SeedModule(self, learner.target_critic, learner.num_critics,
                                         "target_critic")  # fmt: skip

    @property
    def log_alpha(self) -> torch.Tensor:
        n = self.learner.n
        return self.learner.log_alpha[self.index * n : (self.index + 1) * n]

    def state_dict(self) -> dict[str, Any]:
        return self.learner.seed_state_dict(self.index)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.learner.load_seed_state_dict(self.index, state)

    def peek_stats(self) -> dict[str, float]:
        return self.learner.peek_stats(self.index)

    def single(self) -> EnsembleLearner:
        """A lone learner holding this seed's current state (for diagnostics only)."""
        lone = EnsembleLearner(self.config, self.learner.obs_dim, self.learner.act_dim,
                               self.device)  # fmt: skip
        lone.load_state_dict(self.state_dict())
        return lone

    def targets(self, batch: Batch) -> Any:
        return self.single().targets(batch)


class SeedsTrainer:
    """The env, replay, run state and directory of every seed, and the one learner."""

    def __init__(self, config: Config, *, resume: bool = False) -> None:
        config = resolve(config)
        if config.seeds is None:
            raise ConfigError("SeedsTrainer needs config.seeds")
        self.device = resolve_device(config.device)
        dtype = resolve_matmul_dtype(config.matmul_dtype, self.device)
        self.config = config = dataclasses.replace(config, matmul_dtype=dtype)  # type: ignore[arg-type]
        self.precision_mode = precision_mode(dtype, self.device)  # what config.json records
        announce_precision(self.precision_mode, self.device)
        set_threads(config)
        warn_if_cpu_shared(config, self.device)
        self.configs = seed_configs(config)
        self.seeds = list(config.seeds)  # type: ignore[arg-type]
        self.envs = [build_env(c) for c in self.configs]
        self.eval_envs = [build_env(c) for c in self.configs]
        obs_dim, act_dim = env_dims(self.envs[0])
        assert isinstance(self.envs[0].action_space, gym.spaces.Box)
        self.scaler = ActionScaler(self.envs[0].action_space)
        check_memory(config, obs_dim, act_dim, self.device)
        seed_globals(self.seeds[0])
        self.learner = EnsembleLearner(config, obs_dim, act_dim, self.device, seeds=self.seeds)
        assert config.num_members is not None and config.bootstrap_prob is not None
        buffers = [
            ReplayBuffer(
                config.buffer_size,
                obs_dim,
                act_dim,
                config.num_members,
                config.bootstrap_prob,
                self.device,
                seed=s,
            )
            for s in self.seeds
        ]
        self.replay = SeedReplay(buffers)
        self.runs = [
            RunState(c, env, cast(EnsembleLearner, SeedView(self.learner, i, c)), buffer)
            for i, (c, env, buffer) in enumerate(zip(self.configs, self.envs, buffers, strict=True))
        ]
        self.dirs = [None if c.out is None else Path(c.out) for c in self.configs]
        if resume:
            loaded = _common_checkpoints(self.dirs)
            for run, run_dir, state in zip(self.runs, self.dirs, loaded, strict=True):
                run.restore(run_dir, state)
        self.guards = [NonFiniteGuard(run, d) for run, d in zip(self.runs, self.dirs, strict=True)]
        self._row_time = 0.0

    @property
    def step(self) -> int:
        return self.runs[0].step

    # --- the loop --------------------------------------------------------------------------

    def train(self) -> list[list[dict[str, float]]]:
        """Run every seed until ``config.steps``; returns each seed's metrics rows."""
        c = self.config
        with contextlib.ExitStack() as stack:
            records = []
            for i, (run, cfg, run_dir) in enumerate(zip(self.runs, self.configs, self.dirs,
                                                        strict=True)):  # fmt: skip
                # One progress bar for the process, on the first seed's records.
                shown = dataclasses.replace(cfg, progress=c.progress and i == 0)
                records.append(stack.enter_context(
                    Records.open(shown, run_dir, self.device, run.step, run.metrics)))  # fmt: skip
            stop = stack.enter_context(StopSignals())
            tick = time.perf_counter()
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
                    lap = time.perf_counter() - tick
                    for run in self.runs:
                        run.elapsed += lap
                    self._row_time += lap
                    rows = self.evaluate(consume=self.step % c.eval_every == 0)
                    for run, r, row in zip(self.runs, records, rows, strict=True):
                        run.metrics.append(row)
                        r.write(self.step, row)
                    if checkpoint_due or last:
                        self.save_checkpoints()
                    tick = time.perf_counter()
                elif checkpoint_due:
                    self.save_checkpoints()
                if stop.signum is not None and self.step < c.steps:
                    self._stop(stop.signum)
        return [run.metrics for run in self.runs]

    def env_step(self) -> None:
        """Act for every seed (one batched pass), step each env, store each transition."""
        if self.step < self.config.learning_starts:
            actions = [run.rng.uniform(-1.0, 1.0, self.learner.act_dim) for run in self.runs]
        else:
            obs = torch.as_tensor(np.stack([run.obs for run in self.runs]),
                                  dtype=torch.float32, device=self.device)  # fmt: skip
            noise = noise_tensor([run.action_noise for run in self.runs], self.device)  # pink
            chosen = acting.explore_actions(self.learner, obs, training=True, noise=noise)
            actions = list(chosen.cpu().numpy().astype(np.float64))
        for i, (run, action) in enumerate(zip(self.runs, actions, strict=True)):
            env = self.envs[i]
            self._guarded(i, self.guards[i].check_action, action)
            env_action = self.scaler.to_env(action)
            next_obs, reward, terminated, truncated, info = env.step(env_action)
            self._guarded(i, self.guards[i].check_transition, action, reward, next_obs)
            self.replay.buffers[i].add(run.obs, action, float(reward), next_obs, terminated,
                                       truncated)  # fmt: skip
            run.advance(env_action, float(reward), next_obs, bool(terminated or truncated),
                        dense_reward(info))  # fmt: skip

    def update(self) -> int:
        """One env step's learning for every seed; returns the critic updates (all seeds)."""
        done = self.learner.update(self.replay)
        for guard in self.guards:
            guard.count_update()
        return done

    # --- statistics and evaluation ---------------------------------------------------------

    def drain(self) -> None:
        stats = [self._learner_stats(i, consume=False) for i in range(len(self.runs))]
        if self.learner.stats.env_steps:
            self.learner.drain_stats()
            for guard in self.guards:
                guard.drained()
        for run, s in zip(self.runs, stats, strict=True):
            run.stats = s

    def _learner_stats(self, i: int, consume: bool) -> HostStats:
        run = self.runs[i]
        updates = self.learner.stats.env_steps
        if updates == 0:
            return run.stats
        stats = self.learner.peek_stats(i)
        self._guarded(i, self.guards[i].check_stats, stats)
        return run.stats.plus(stats, updates)

    def evaluate(self, consume: bool = True) -> list[dict[str, float]]:
        """Every seed's metrics row: its greedy episodes (batched across the seeds, on its
        own evaluation env and start states) and its statistics."""
        c = self.config
        stats = [self._learner_stats(i, consume) for i in range(len(self.runs))]
        if consume and self.learner.stats.env_steps:
            self.learner.drain_stats()
            for guard in self.guards:
                guard.drained()
        first = [eval_start_seed(s) for s in self.seeds]
        evaluations = evaluate_seeds(self.learner, self.eval_envs, self.scaler,
                                     c.eval_episodes, first)  # fmt: skip
        rows = []
        for i, (run, evaluation) in enumerate(zip(self.runs, evaluations, strict=True)):
            self._guarded(i, self.guards[i].check_evaluation, evaluation)
            steps = run.step - (int(run.metrics[-1]["step"]) if run.metrics else 0)
            rate = steps / self._row_time if self._row_time else 0.0  # this seed's steps
            rows.append(metrics_row(run.step, evaluation, run.train_returns,
                                    run.train_dense_returns, run.elapsed, rate,
                                    stats[i]))  # fmt: skip
            if consume:
                run.stats = HostStats()
        if consume:
            self._row_time = 0.0
        return rows

    # --- checkpoints and stopping ----------------------------------------------------------

    def save_checkpoints(self) -> None:
        """A checkpoint of every seed at this step, after all of them passed the non-finite
        check (a bad seed stops the process with every seed's last good checkpoint kept)."""
        for i, guard in enumerate(self.guards):
            self._guarded(i, guard.check_finite)
        for run, run_dir in zip(self.runs, self.dirs, strict=True):
            if run_dir is not None:
                run.save(run_dir)

    def _guarded(self, i: int, check: Any, *args: Any) -> None:
        """Run a guard check of seed ``i``; its error names the seed."""
        try:
            check(*args)
        except NonFiniteError as exc:
            raise NonFiniteError(f"seed {self.seeds[i]}: {exc}") from exc

    def _stop(self, signum: int) -> NoReturn:
        if self.dirs[0] is not None and not all(run.at_checkpoint() for run in self.runs):
            self.save_checkpoints()
        raise interruption(signum, self.runs[0], self.dirs[0] and self.dirs[0].parent)

    def close(self) -> None:
        for env in (*self.envs, *self.eval_envs):
            env.close()


def evaluate_seeds(
    learner: EnsembleLearner,
    envs: list[gym.Env[Any, Any]],
    scaler: ActionScaler,
    episodes: int,
    first_seeds: list[int],
) -> list[dict[str, float]]:
    """:func:`idsrl.evaluation.evaluate_policy` of every seed's greedy policy at once: seed
    ``i`` runs ``episodes`` episodes on ``envs[i]`` from reset seeds ``first_seeds[i] + e``;
    each step is one batched pass over the seeds still in an episode."""
    s = len(envs)
    results: list[dict[str, list[float]]] = [
        {"returns": [], "dense": [], "lengths": []} for _ in range(s)
    ]
    for episode in range(episodes):
        obs = [env.reset(seed=first + episode)[0] for env, first in zip(envs, first_seeds,
                                                                       strict=True)]  # fmt: skip
        totals, dense, lengths = [0.0] * s, [0.0] * s, [0] * s
        running = [True] * s
        while any(running):
            batch = torch.as_tensor(np.stack(obs), dtype=torch.float32, device=learner.device)
            actions = acting.greedy_actions(learner, batch).cpu().numpy()
            for i in range(s):
                if not running[i]:
                    continue
                obs[i], reward, terminated, truncated, info = envs[i].step(
                    scaler.to_env(actions[i]))  # fmt: skip
                totals[i] += float(reward)
                dense[i] += float(info.get("dense_reward", reward))
                lengths[i] += 1
                running[i] = not (terminated or truncated)
        for i in range(s):
            results[i]["returns"].append(totals[i])
            results[i]["dense"].append(dense[i])
            results[i]["lengths"].append(lengths[i])
    return [
        {
            "eval_return_mean": float(np.mean(r["returns"])),
            "eval_return_std": float(np.std(r["returns"])),
            "eval_dense_return_mean": float(np.mean(r["dense"])),
            "eval_dense_return_std": float(np.std(r["dense"])),
            "eval_length_mean": float(np.mean(r["lengths"])),
        }
        for r in results
    ]


def _common_checkpoints(dirs: list[Path | None]) -> list[tuple[dict[str, Any], Path]]:
    """The newest step every seed has a readable checkpoint of, read for every seed (a
    process killed between two seeds' writes left some seeds one checkpoint ahead)."""
    if any(d is None for d in dirs):
        raise ConfigError("resuming needs the run directory (--out)")
    steps = None
    for d in dirs:
        assert d is not None
        mine = {int(p.stem.split("-")[1]) for p in list_checkpoints(d)}
        steps = mine if steps is None else steps & mine
    errors = []
    for step in sorted(steps or (), reverse=True):
        try:
            return [(read_checkpoint(checkpoint_path(d, step)), checkpoint_path(d, step))
                    for d in dirs if d is not None]  # fmt: skip
        except CheckpointError as exc:
            errors.append(str(exc))
    raise CheckpointError("no step with a readable checkpoint of every seed"
                          + (": " + "; ".join(errors) if errors else ""))  # fmt: skip


def _seed_dirs(root: Path) -> dict[int, Path]:
    """The ``seed<k>`` run directories under ``root`` that hold checkpoints, by seed."""
    found = {}
    for d in root.glob("seed*"):
        if d.name[4:].isdigit() and (d / "checkpoints").is_dir():
            found[int(d.name[4:])] = d
    return dict(sorted(found.items()))


def is_seeds_root(root: Path) -> bool:
    """Whether ``root`` is the ``--out`` of a ``--seeds`` process (seed<k>/ run directories
    with checkpoints, none of its own)."""
    return not (root / "checkpoints").is_dir() and bool(_seed_dirs(root))


def resume_seeds_config(root: Path) -> Config:
    """The config of the ``--seeds`` process whose runs are in ``root``: the first seed's
    saved config, with every seed found."""
    from idsrl.agent import resume_config

    dirs = _seed_dirs(root)
    first = resume_config(next(iter(dirs.values())))
    return dataclasses.replace(first, seeds=tuple(dirs), out=root)


def train_seeds(config: Config, *, resume: bool = False, overwrite: bool = False) -> Any:
    """Train (or resume) the runs of ``config.seeds`` in one process; returns one
    :class:`idsrl.agent.TrainResult` per seed (its agent is the seed's lone learner)."""
    from idsrl.agent import (
        RUN_FILES,
        Agent,
        TrainResult,
        _check_resumable,
        _check_same_run,
        _clear_run,
    )

    resolved = resolve(config)
    per_seed = seed_configs(resolved)
    dirs = [None if c.out is None else Path(c.out) for c in per_seed]
    with contextlib.ExitStack() as stack:
        # One process per run directory: those that exist are locked now, the others once
        # everything is built, so that a config that fails to build creates no directory.
        locked = [d is not None and d.is_dir() for d in dirs]
        for d, lock in zip(dirs, locked, strict=True):
            if lock:
                assert d is not None
                stack.enter_context(run_lock(d))
        saved_dtype = None
        for c, d in zip(per_seed, dirs, strict=True):
            if d is None:
                continue
            if resume:
                _check_resumable(d)
                saved = load_latest(d)[0]["config"]  # falls back past an unreadable newest
                saved_dtype = saved_dtype or saved.get("matmul_dtype", "float32")
                if c.matmul_dtype == "auto":
                    c = dataclasses.replace(c, matmul_dtype=saved.get("matmul_dtype", "float32"))
                _check_same_run(resolve(from_json_dict(saved)), c)
            elif any((d / name).exists() for name in RUN_FILES) and not overwrite:
                raise ConfigError(f"{d} already holds a run; pass --resume to continue it or "
                                  "--overwrite to replace it")  # fmt: skip
        if saved_dtype is not None and resolved.matmul_dtype == "auto":
            # A resumed run keeps the precision it was started with.
            resolved = dataclasses.replace(resolved, matmul_dtype=saved_dtype)
        trainer = SeedsTrainer(resolved, resume=resume)
        try:
            for d, lock in zip(dirs, locked, strict=True):
                if d is not None and not lock:
                    d.mkdir(parents=True, exist_ok=True)
                    stack.enter_context(run_lock(d))
            if overwrite and not resume:
                for d in dirs:
                    if d is not None:
                        _clear_run(d)
            metrics = trainer.train()
        finally:
            trainer.close()
    space = trainer.envs[0].action_space
    assert isinstance(space, gym.spaces.Box)
    results = []
    for i, d in enumerate(dirs):
        lone = cast(SeedView, trainer.runs[i].learner).single()
        results.append(TrainResult(Agent(lone, space), metrics[i], d))
    return results
