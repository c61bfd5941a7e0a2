"""Greedy evaluation and the metrics row.

:func:`evaluate_policies` runs whole episodes of S policies at once (the trainer's
evaluations of its S seeds; :func:`evaluate_policy` of one, ``Agent.evaluate``);
:class:`HostStats` sums the learner's running statistics on the host between two rows;
:func:`metrics_row` puts an evaluation, the training returns, the timing and those
statistics into one row of ``records.METRIC_FIELDS``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from idsrl.algo import acting
from idsrl.algo.acting_stats import COUNTS, WEIGHT_OF
from idsrl.algo.learner import EnsembleLearner
from idsrl.envs import ActionScaler

#: The learner statistics of a row: env-step-weighted means over the row's window.
MEAN_STATS = ("target_var", "critic_loss", "actor_loss", "alpha_loss", "alpha", "q_mean",
              "q_std", "alpha_min", "alpha_max")  # fmt: skip
_COUNTS = ("critic_updates", "actor_updates", *COUNTS)

#: Reset seed of the first evaluation episode of seed 0's run, and the distance between the
#: first evaluation episodes of consecutive run seeds (see :func:`eval_start_seed`).
EVAL_SEED, EVAL_STRIDE = 10_000, 1_000

#: The training returns of a row are the mean over this many last episodes, as
#: Stable-Baselines3's ``rollout/ep_rew_mean`` (its episode-info buffer keeps 100).
TRAIN_RETURN_WINDOW = 100


def eval_start_seed(seed: int) -> int:
    """The reset seed of the first evaluation episode of run seed ``seed``; episode ``i`` of
    every evaluation of that run resets with ``eval_start_seed(seed) + i``.

    ``10_000 + 1_000 * seed``: the start states are the same at every evaluation of a run (its
    curve measures the policy, not the draw of start states), and runs of different seeds
    evaluate on disjoint start states as long as ``eval_episodes <= 1_000`` (the config
    refuses more). Training episodes reset with seed ``seed`` once, then continue the env's
    own stream, so they never replay an evaluation's start state seed. Runs written before
    this scheme used ``10_000 + seed``, which shares 9 of 10 start states between seeds 0
    and 1; seed 0's start states are the same in both schemes.
    """
    return EVAL_SEED + EVAL_STRIDE * seed


def dense_reward(info: dict[str, Any]) -> float | None:
    """The reward before sparsification of one env step (``info["dense_reward"]``, set by the
    sparse wrapper), or None on a dense task."""
    value = info.get("dense_reward")
    return None if value is None else float(value)


def evaluate_policies(
    act: Callable[[np.ndarray], np.ndarray],
    envs: Sequence[gym.Env[Any, Any]],
    episodes: int,
    first_seeds: Sequence[int],
) -> list[dict[str, float]]:
    """Whole episodes of S policies at once: run ``i`` plays ``episodes`` episodes on
    ``envs[i]``, episode ``e`` reset with seed ``first_seeds[i] + e``. ``act`` maps the
    runs' observations ``[S, obs]`` (row ``i``: run ``i``'s latest) to their env actions
    ``[S, A]``; a run whose episode ended waits, its action unused, for the others.

    Returns per run the mean and std of the env's return (sparse when sparsified), of the
    dense return (``info["dense_reward"]``) and the mean episode length.
    """
    s = len(envs)
    returns: list[list[float]] = [[] for _ in range(s)]
    dense: list[list[float]] = [[] for _ in range(s)]
    lengths: list[list[int]] = [[] for _ in range(s)]
    for episode in range(episodes):
        obs = [env.reset(seed=first + episode)[0]
               for env, first in zip(envs, first_seeds, strict=True)]  # fmt: skip
        total, dense_total, length = [0.0] * s, [0.0] * s, [0] * s
        running = [True] * s
        while any(running):
            actions = act(np.stack(obs))
            for i in (i for i in range(s) if running[i]):
                obs[i], reward, terminated, truncated, info = envs[i].step(actions[i])
                total[i] += float(reward)
                dense_total[i] += float(info.get("dense_reward", reward))
                length[i] += 1
                running[i] = not (terminated or truncated)
        for i in range(s):
            returns[i].append(total[i])
            dense[i].append(dense_total[i])
            lengths[i].append(length[i])
    return [
        {
            "eval_return_mean": float(np.mean(returns[i])),
            "eval_return_std": float(np.std(returns[i])),
            "eval_dense_return_mean": float(np.mean(dense[i])),
            "eval_dense_return_std": float(np.std(dense[i])),
            "eval_length_mean": float(np.mean(lengths[i])),
        }
        for i in range(s)
    ]


def evaluate_policy(
    policy: Callable[[np.ndarray], np.ndarray], env: gym.Env[Any, Any], episodes: int, seed: int
) -> dict[str, float]:
    """:func:`evaluate_policies` of one ``policy(obs) -> env action``: ``episodes`` episodes
    on ``env``, reset seeds ``seed, seed+1, ...``."""
    return evaluate_policies(lambda obs: policy(obs[0])[None], [env], episodes, [seed])[0]


def greedy_env_actions(
    learner: EnsembleLearner, scaler: ActionScaler
) -> Callable[[np.ndarray], np.ndarray]:
    """``[S, obs] -> [S, A]`` env actions of the learner's greedy (evaluation) rule, one
    seed per row (one batched pass)."""

    def act(obs: np.ndarray) -> np.ndarray:
        batch = torch.as_tensor(obs, dtype=torch.float32, device=learner.device)
        return scaler.to_env(acting.greedy_actions(learner, batch).cpu().numpy())

    return act


@dataclass
class HostStats:
    """The learner's statistics since the last metrics row, summed on the host.

    ``sums`` holds the update and acting-step counts as they are and every other statistic
    times the steps it averaged over: the env steps that updated (``weight``), or for the
    acting diagnostics (:data:`idsrl.algo.acting_stats.WEIGHT_OF`) their own step count. A
    checkpoint keeps both.
    """

    sums: dict[str, float] = field(default_factory=dict)
    weight: float = 0.0

    def plus(self, stats: dict[str, float], env_steps: int) -> HostStats:
        """These sums and the learner's averages ``stats`` over ``env_steps`` more steps."""
        sums = dict(self.sums)
        for name, value in stats.items():
            if name in _COUNTS:
                sums[name] = sums.get(name, 0.0) + value
            elif name in WEIGHT_OF:
                steps = stats[WEIGHT_OF[name]]
                if steps:  # none: the average is NaN and counts for nothing
                    sums[name] = sums.get(name, 0.0) + steps * value
            elif name != "utd":
                sums[name] = sums.get(name, 0.0) + env_steps * value
        return HostStats(sums, self.weight + env_steps)

    def row(self) -> dict[str, float]:
        """The means (NaN before any update, or for an acting diagnostic without its steps),
        the counts and the realised UTD."""
        w = self.weight
        row = {name: self.sums.get(name, 0.0) / w if w else float("nan") for name in MEAN_STATS}
        cu = self.sums.get("critic_updates", 0.0)
        row["critic_updates"] = cu
        row["actor_updates"] = self.sums.get("actor_updates", 0.0)
        # Critic updates per env step that updated (warm-up steps excluded).
        row["utd"] = cu / row["actor_updates"] if row["actor_updates"] else 0.0
        for name in COUNTS:
            row[name] = self.sums.get(name, 0.0)
        for name, count in WEIGHT_OF.items():
            steps = row[count]
            # A field that does not apply to the config has steps but no sum: NaN.
            row[name] = self.sums.get(name, math.nan) / steps if steps else math.nan
        return row


def metrics_row(
    step: int,
    evaluation: dict[str, float],
    train_returns: Sequence[float],
    train_dense_returns: Sequence[float],
    wall_time: float,
    steps_per_s: float,
    stats: HostStats,
    coverage: float = math.nan,
    bound: float = math.nan,
) -> dict[str, float]:
    """One row: the evaluation at ``step``; the mean return (as the env gives it, and dense)
    of the last :data:`TRAIN_RETURN_WINDOW` finished training episodes (NaN before the first;
    fewer while there are fewer); the share of the observation grid the training has visited
    (``coverage``, :mod:`idsrl.training.coverage`; NaN where there is none); the training
    wall time and rate; the learner's statistics; the largest value the stored rewards
    allow (``bound``, :mod:`idsrl.training.value_bound`; NaN where it is not computed)."""
    row: dict[str, float] = {"step": float(step), **evaluation}
    for name, returns in (("train_return_mean", train_returns),
                          ("train_dense_return_mean", train_dense_returns)):  # fmt: skip
        recent = returns[-TRAIN_RETURN_WINDOW:]
        row[name] = float(np.mean(recent)) if len(recent) else math.nan
    row["train_episodes"] = float(len(train_returns))
    row["visit_coverage"] = coverage
    row["wall_time"] = wall_time
    row["env_steps_per_s"] = steps_per_s
    row.update(stats.row())
    row["value_bound"] = bound
    return row


def solved_step(rows: Sequence[Mapping[str, float]], threshold: float | None) -> int | None:
    """The first evaluation step whose return is at or above ``threshold``
    (``Config.success_threshold``, idsrl.envs.tasks); None when no row reaches it, or
    without a threshold. The return is the env's own (``eval_dense_return_mean``: before
    sparsification and before ``--action-cost``, what the thresholds are stated in), or
    ``eval_return_mean`` where a row has no finite dense return (runs from before it was
    logged). NaN returns never count."""
    if threshold is None:
        return None
    for row in rows:
        value = float(row.get("eval_dense_return_mean", math.nan))
        if not math.isfinite(value):
            value = float(row["eval_return_mean"])
        if math.isfinite(value) and value >= threshold:
            return int(row["step"])
    return None
