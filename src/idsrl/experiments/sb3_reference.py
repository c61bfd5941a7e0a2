"""Stable-Baselines3's SAC as an external reference for idsrl's ``sac`` preset.

:func:`train_sb3_sac` trains SB3's SAC on the task idsrl builds (:func:`idsrl.envs.build_env`,
sparse tasks included) with the preset's hyper-parameters, evaluates it on idsrl's schedule with
idsrl's :func:`~idsrl.training.evaluation.evaluate_policy` on idsrl's start states, and writes a
run directory (``metrics.csv`` with every column of
:data:`idsrl.training.records.METRIC_FIELDS`, ``config.json`` with ``"algo": "sb3-sac"``) that
``idsrl plot`` and ``idsrl table`` read like any idsrl run. Stable-Baselines3 is optional: ``pip
install 'idsrl[bench]'``.

What matches: the env and its reward (sparse and dense), the first training reset (seed
``config.seed``), ``learning_starts`` uniform-random warm-up steps, then one gradient step
per env step (train_freq=1, gradient_steps=1) of the actor, the ``critics_per_member`` twin
critics (the target and the actor take the min over all of them) and the temperature; the
widths (ReLU MLPs, nn.Linear's default initialisation in both), batch size, replay capacity,
gamma, tau (Polyak every step), truncations bootstrapped and terminations not, log-std
clamped to [-20, 2], the initial temperature (``ent_coef="auto_<init_alpha>"``), the entropy
target (-|A| unless ``target_entropy`` is set), the tanh(mean) evaluation action, and the
evaluation itself: ``eval_episodes`` episodes every ``eval_every`` steps (and at the end)
resetting with ``eval_start_seed(seed) + i``.

What does not: SB3 has one learning rate for the actor, the critics and the temperature
(``actor_lr``; a config whose ``critic_lr`` or ``alpha_lr`` differs is trained with
``actor_lr`` for all three, with a warning); SB3 makes its first gradient step after
``learning_starts + 1`` env steps, idsrl after ``learning_starts`` (one update fewer); SB3's
critic loss is half of idsrl's (the same Adam step but for Adam's eps; the ``critic_loss``
column is doubled to idsrl's scale); SB3's squashed log-prob adds 1e-6 inside the log of its
tanh Jacobian; SB3 steps the temperature before the critic, idsrl after the actor (both
update with the temperature from before the step); the random draws (initial weights,
replay minibatches, exploration noise) differ; SB3 computes in float32 (``matmul_dtype`` is
recorded as float32 even where idsrl's ``auto`` would run bfloat16), and ``compile`` and
``tensorboard`` are ignored. ``config.json``'s ``sb3.differences`` lists these for the run.

Columns: the learner statistics SB3 does not compute (``target_var``, ``q_mean``, ``q_std``
and the policy diagnostics) are NaN; ``critic_loss``, ``actor_loss`` and ``alpha_loss`` are
window means of SB3's own losses, ``alpha`` (and ``alpha_min``, ``alpha_max``, equal with one
member) the temperature at the row, ``critic_updates`` and ``actor_updates`` the window's
gradient steps, ``utd`` 1 once updating, ``policy_steps`` the window's steps after
``learning_starts`` and ``choice_steps`` 0, as for idsrl's sac.

No checkpoints: an interrupted SB3 reference run cannot be resumed; it starts again from
scratch (``overwrite=True``).
"""

from __future__ import annotations

import contextlib
import copy
import json
import math
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from idsrl.algo.config import Config, to_json_dict
from idsrl.core.io import atomic_write_bytes, run_lock
from idsrl.core.precision import hardware_record
from idsrl.core.provenance import code_record
from idsrl.envs import build_env, env_record
from idsrl.envs.make import package_version
from idsrl.errors import ConfigError
from idsrl.experiments.sb3_settings import checked_config, sac_args, sac_differences
from idsrl.training.evaluation import (
    HostStats,
    dense_reward,
    eval_start_seed,
    evaluate_policy,
    metrics_row,
)
from idsrl.training.records import METRIC_FIELDS, CsvSink
from idsrl.training.resources import resolve_device, set_threads, warn_if_cpu_shared
from idsrl.training.rundir import RUN_FILES, clear_run

if TYPE_CHECKING:
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

#: The ``algo`` of an SB3 reference run's config.json (and its directory name in a sweep).
SB3_ALGO = "sb3-sac"

SB3_MISSING = "the SB3 reference needs stable-baselines3: pip install 'idsrl[bench]'"


def train_sb3_sac(config: Config, *, overwrite: bool = False) -> list[dict[str, float]]:
    """Train Stable-Baselines3's SAC on ``config``'s task with its ``sac`` settings; return one
    metrics row per evaluation (every column of :data:`~idsrl.training.records.METRIC_FIELDS`).

    ``config.algo`` must be ``"sac"`` (the preset it matches; see the module docstring for
    what matches and what does not). With ``config.out`` the run directory receives
    ``config.json`` at the start and ``metrics.csv`` at every row (rewritten whole,
    atomically); a directory already holding a run is refused unless ``overwrite``, which
    clears it first. No checkpoints are written: an interrupted run starts over.

    Raises:
        ConfigError: stable-baselines3 not installed, another algo, ``seeds``, a setting
            SB3's SAC cannot match, or a run directory that cannot be used.
    """
    _import_sb3()
    c = checked_config(config)
    device = resolve_device(c.device)
    set_threads(c)
    warn_if_cpu_shared(c, device)
    differences = sac_differences(c)
    if c.critic_lr != c.actor_lr or c.alpha_lr != c.actor_lr:
        warnings.warn(differences[0], UserWarning, stacklevel=2)
    run_dir = None if c.out is None else Path(c.out)
    with contextlib.ExitStack() as stack:
        # One process per run directory, as idsrl's train: locked now if it exists, else
        # once it is created, after everything is built.
        locked = run_dir is not None and run_dir.is_dir()
        if run_dir is not None:
            if locked:
                stack.enter_context(run_lock(run_dir))
            _check_run_dir(run_dir, overwrite)
        # Everything is built before the run directory is touched: a config that fails here
        # leaves an existing run as it was.
        env, eval_env = build_env(c), build_env(c)
        stack.callback(env.close)
        stack.callback(eval_env.close)
        tracker = _Tracker(c.learning_starts)
        args = sac_args(c, device)
        model = _stats_sac(env, tracker, args)
        sink = None
        if run_dir is not None:
            if not locked:
                stack.enter_context(run_lock(run_dir))
            if overwrite:
                clear_run(run_dir)
            _write_config(run_dir, c, args, differences, device)
            sink = CsvSink(run_dir / "metrics.csv")
            sink.resume(0, [])
        bar = stack.enter_context(_progress_bar(c))
        tracker.bar = bar
        return _train(c, model, eval_env, tracker, sink, bar)


def _import_sb3() -> None:
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        raise ConfigError(SB3_MISSING) from None


def _check_run_dir(run_dir: Path, overwrite: bool) -> None:
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"the run directory {run_dir} exists and is not a directory")
    if not overwrite and any((run_dir / name).exists() for name in RUN_FILES):
        raise ConfigError(
            f"{run_dir} already holds a run; pass overwrite=True to replace it (an SB3 "
            "reference run has no checkpoints to resume)"
        )


def _write_config(
    run_dir: Path, c: Config, args: Mapping[str, Any], differences: Sequence[str],
    device: torch.device,
) -> None:  # fmt: skip
    """``config.json`` as :func:`idsrl.training.records.write_config` writes it, with the config's
    ``algo`` set to :data:`SB3_ALGO` and an ``sb3`` entry: SB3's arguments, the versions and
    what differs from idsrl's sac."""
    sb3 = {
        "args": dict(args, device=str(device)),
        "versions": {
            "stable_baselines3": package_version("stable-baselines3"),
            "torch": torch.__version__,
            "gymnasium": package_version("gymnasium"),
        },
        "differences": list(differences),
    }
    record = {
        "config": dict(to_json_dict(c), algo=SB3_ALGO),
        "sb3": sb3,
        "env": env_record(
            c.env,
            c.env_kwargs,
            c.sparse_threshold,
            c.sparsity,
            action_cost=c.action_cost,
            success_threshold=c.success_threshold,
        ),
        "versions": {"torch": torch.__version__, "numpy": np.__version__},
        "device": str(device),
        "precision_mode": "float32",  # SB3 computes in float32
        "hardware": hardware_record(device),
        "code": code_record(),
    }
    atomic_write_bytes(run_dir / "config.json", json.dumps(record, indent=2).encode())


@contextlib.contextmanager
def _progress_bar(c: Config) -> Iterator[Any]:
    if not c.progress:
        yield None
        return
    from tqdm.auto import tqdm

    bar = tqdm(total=c.steps, unit="step", dynamic_ncols=True, desc=f"{SB3_ALGO} {c.env}")
    try:
        yield bar
    finally:
        bar.close()


@dataclass
class _Tracker:
    """The training episodes (from the callback) and the window's update statistics (from
    the SAC subclass's ``train``)."""

    learning_starts: int
    bar: Any = None
    returns: list[float] = field(default_factory=list)
    dense_returns: list[float] = field(default_factory=list)
    episode_return: float = 0.0
    episode_dense: float = 0.0
    # Since the last row:
    policy_steps: int = 0
    updates: int = 0
    loss_sums: dict[str, float] = field(default_factory=dict)

    def on_step(self, step: int, locals_: Mapping[str, Any]) -> None:
        """Env step ``step`` (1-based) of SB3's rollout, from its callback's locals."""
        if step - 1 >= self.learning_starts:  # acted with the policy, not uniformly
            self.policy_steps += 1
        for reward, done, info in zip(locals_["rewards"], locals_["dones"], locals_["infos"],
                                      strict=True):  # fmt: skip
            dense = dense_reward(info)
            self.episode_return += float(reward)
            self.episode_dense += float(reward) if dense is None else dense
            if done:
                self.returns.append(self.episode_return)
                self.dense_returns.append(self.episode_dense)
                self.episode_return = self.episode_dense = 0.0
        if self.bar is not None:
            self.bar.update(1)

    def on_train(self, gradient_steps: int, logged: Mapping[str, Any]) -> None:
        """SB3's ``train`` made ``gradient_steps`` updates and logged their mean losses."""
        self.updates += gradient_steps
        # SB3's critic loss is 0.5 * sum of MSEs; idsrl's is the sum.
        for name, key, scale in (("critic_loss", "train/critic_loss", 2.0),
                                 ("actor_loss", "train/actor_loss", 1.0),
                                 ("alpha_loss", "train/ent_coef_loss", 1.0)):  # fmt: skip
            value = logged.get(key)
            if value is not None:
                total = scale * float(value) * gradient_steps
                self.loss_sums[name] = self.loss_sums.get(name, 0.0) + total

    def learner_columns(self, alpha: float) -> dict[str, float]:
        """The window's learner columns (``alpha``: the temperature now); resets the window."""
        n = self.updates
        row: dict[str, float] = {
            "critic_updates": float(n), "actor_updates": float(n), "utd": 1.0 if n else 0.0,
            "policy_steps": float(self.policy_steps), "choice_steps": 0.0,
        }  # fmt: skip
        if n:
            for name in ("critic_loss", "actor_loss", "alpha_loss"):
                row[name] = self.loss_sums.get(name, math.nan) / n
            row.update(alpha=alpha, alpha_min=alpha, alpha_max=alpha)
        self.policy_steps = self.updates = 0
        self.loss_sums = {}
        return row


def _stats_sac(env: Any, tracker: _Tracker, args: Mapping[str, Any]) -> SAC:
    """SB3's SAC on ``env`` with ``args``, whose ``train`` also reports to ``tracker``."""
    from stable_baselines3 import SAC

    class StatsSAC(SAC):
        def __init__(self, env: Any, tracker: _Tracker, **kwargs: Any) -> None:
            self.tracker = tracker
            super().__init__(env=env, **kwargs)

        def train(self, gradient_steps: int, batch_size: int = 64) -> None:
            super().train(gradient_steps, batch_size)
            self.tracker.on_train(gradient_steps, self.logger.name_to_value)

    # A copy: SB3 adds its own entries to policy_kwargs, and config.json records ours.
    return StatsSAC(env, tracker, **copy.deepcopy(dict(args)))


def _callback(tracker: _Tracker) -> BaseCallback:
    from stable_baselines3.common.callbacks import BaseCallback

    class Track(BaseCallback):
        def _on_step(self) -> bool:
            tracker.on_step(self.num_timesteps, self.locals)
            return True

    return Track()


def _eval_steps(c: Config) -> list[int]:
    """The steps of the rows: every ``eval_every``, and the last step."""
    steps = list(range(c.eval_every, c.steps + 1, c.eval_every))
    if not steps or steps[-1] != c.steps:
        steps.append(c.steps)
    return steps


def _train(
    c: Config, model: SAC, eval_env: Any, tracker: _Tracker, sink: CsvSink | None, bar: Any
) -> list[dict[str, float]]:
    """Learn up to each evaluation step in turn (SB3's ``learn`` continues exactly where
    the last one stopped, after that step's update), evaluate, record."""
    callback = _callback(tracker)
    first = eval_start_seed(c.seed)

    def policy(obs: np.ndarray) -> np.ndarray:
        return model.predict(obs, deterministic=True)[0]

    rows: list[dict[str, float]] = []
    elapsed, done = 0.0, 0
    for step in _eval_steps(c):
        tick = time.perf_counter()
        model.learn(total_timesteps=step - done, callback=callback, reset_num_timesteps=done == 0)
        lap = time.perf_counter() - tick
        elapsed += lap
        assert model.num_timesteps == step, (model.num_timesteps, step)
        evaluation = evaluate_policy(policy, eval_env, c.eval_episodes, first)
        row = metrics_row(step, evaluation, tracker.returns, tracker.dense_returns, elapsed,
                          (step - done) / lap if lap > 0 else 0.0, HostStats())  # fmt: skip
        assert model.log_ent_coef is not None
        row.update(tracker.learner_columns(float(model.log_ent_coef.detach().exp().item())))
        assert set(row) == set(METRIC_FIELDS), sorted(set(row) ^ set(METRIC_FIELDS))
        row = {name: row[name] for name in METRIC_FIELDS}
        rows.append(row)
        if sink is not None:
            sink.write(step, row)
        if bar is not None:
            bar.set_postfix(eval=f"{row['eval_return_mean']:.1f}")
        done = step
    return rows
