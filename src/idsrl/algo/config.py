"""Typed configuration. Every field is a CLI flag of ``idsrl train``; its docstring is the help.

:class:`Config` is flat and made of groups of fields (:mod:`idsrl.algo.fields`): the task,
the run, the session and the algorithm; what a resumed run may change follows from them
(:data:`RESUMABLE_FIELDS`, the session's). Fields whose default is ``None`` take the value of
the chosen ``algo``'s preset (see :data:`ALGO_PRESETS` and the README's table); :func:`resolve`
fills them in and validates the result. The resolved config is what a run saves and what a
checkpoint restores.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from idsrl.algo.fields import (
    Algo,
    AlgoConfig,
    JsonDict,
    PresetConfig,
    RunConfig,
    SessionConfig,
    TaskConfig,
)
from idsrl.core.typecheck import check_field_types
from idsrl.errors import ConfigError

__all__ = [
    "ALGOS",
    "ALGO_PRESETS",
    "RESUMABLE_FIELDS",
    "Algo",
    "AlgoConfig",
    "Config",
    "JsonDict",
    "RunConfig",
    "SessionConfig",
    "TaskConfig",
    "from_json_dict",
    "load_json",
    "resolve",
    "to_json_dict",
    "validate",
]

ALGOS: tuple[str, ...] = ("ids", "ids-fixed", "sac", "sac-pink", "redq", "sunrise")


@dataclass
class Config(AlgoConfig, SessionConfig, RunConfig, TaskConfig, PresetConfig):
    """Configuration of one training run: its task, run, session and algorithm fields
    (:mod:`idsrl.algo.fields`), flat (``config.env``, ``config.steps``, ``config.ids_eta``)."""


#: The fields a resumed run may change (:class:`SessionConfig`'s); any other difference
#: would make it another run.
RESUMABLE_FIELDS = frozenset(f.name for f in dataclasses.fields(SessionConfig))


_SAC: dict[str, Any] = dict(
    num_members=1, critics_per_member=2, target_pool="own", target_subset=2,
    actor_q="own", explore="sample", eval_action="mean_action", utd="fixed",
    critic_updates=1, bootstrap_prob=1.0, loss_normalization="mean", backup_temperature=0.0,
    action_noise="white",
)  # fmt: skip

ALGO_PRESETS: dict[str, dict[str, Any]] = {
    "ids": dict(
        num_members=8, critics_per_member=1, target_pool="ensemble", target_subset=2,
        actor_q="own", explore="ids", eval_action="greedy_q", utd="dynamic", critic_updates=1,
        bootstrap_prob=1.0, loss_normalization="mean", backup_temperature=0.0,
        action_noise="white",
    ),
    "ids-fixed": dict(
        num_members=8, critics_per_member=1, target_pool="ensemble", target_subset=2,
        actor_q="own", explore="ids", eval_action="greedy_q", utd="fixed", critic_updates=1,
        bootstrap_prob=1.0, loss_normalization="mean", backup_temperature=0.0,
        action_noise="white",
    ),
    "sac": _SAC,
    # sac with pink behaviour noise: the correlated-noise control of the exploration study.
    "sac-pink": dict(_SAC, action_noise="pink"),
    "redq": dict(
        num_members=1, critics_per_member=10, target_pool="own", target_subset=2,
        actor_q="mean", explore="sample", eval_action="mean_action", utd="fixed",
        critic_updates=20, bootstrap_prob=1.0, loss_normalization="mean", backup_temperature=0.0,
        action_noise="white",
    ),
    "sunrise": dict(
        num_members=5, critics_per_member=2, target_pool="own", target_subset=2,
        actor_q="own", explore="ucb", eval_action="mean_action", utd="fixed", critic_updates=1,
        bootstrap_prob=0.5, loss_normalization="sunrise", backup_temperature=20.0,
        action_noise="white",
    ),
}  # fmt: skip


def resolve(config: Config) -> Config:
    """Return a copy with every ``None`` preset field filled from the algo, validated."""
    check_types(config)
    if config.algo not in ALGO_PRESETS:
        raise ConfigError(f"unknown algo {config.algo!r}; choose one of {', '.join(ALGOS)}")
    values = dataclasses.asdict(config)
    for name, value in ALGO_PRESETS[config.algo].items():
        if values[name] is None:
            values[name] = value
    values["hidden_sizes"] = tuple(values["hidden_sizes"])
    if values["seeds"] is not None:
        values["seeds"] = tuple(values["seeds"])
    resolved = Config(**values)
    validate(resolved)
    return resolved


#: Seeds are offset (``10_000 + 1_000 * seed + episode`` for evaluation) and fed to torch,
#: NumPy and Gymnasium; torch's range is the 64-bit integers (NumPy and Gymnasium take any
#: non-negative integer).
MAX_SEED = 2**62


def check_types(config: Config) -> None:
    """Raise :class:`ConfigError` naming the first field whose value has the wrong type.

    A dataclass does not check its field types, and a config can come from a JSON file or
    Python code; a wrong type would otherwise surface later as an unrelated traceback.
    """
    check_field_types(config)


def validate(c: Config) -> None:
    """Raise :class:`ConfigError` naming the first invalid field of a resolved config."""
    check_types(c)
    _validate_values(c)
    _validate_algorithm(c)
    _validate_schedule(c)


def need(ok: bool, message: str) -> None:
    """Raise :class:`ConfigError` with ``message`` unless ``ok``."""
    if not ok:
        raise ConfigError(message)


def _validate_values(c: Config) -> None:
    """Finite floats, the seeds and the env id."""
    for f in dataclasses.fields(c):
        value = getattr(c, f.name)
        if isinstance(value, float):
            need(math.isfinite(value), f"{f.name} must be finite, got {value}")
    need(0 <= c.seed < MAX_SEED, f"seed must be in [0, 2**62), got {c.seed}")
    if c.seeds is not None:
        need(len(c.seeds) >= 1, "seeds must name at least one seed")
        need(len(set(c.seeds)) == len(c.seeds), f"seeds must be distinct, got {list(c.seeds)}")
        bad = [s for s in c.seeds if not 0 <= s < MAX_SEED]
        need(not bad, f"seeds must be in [0, 2**62), got {bad[0] if bad else ''}")
    need(isinstance(c.env, str) and c.env.strip() != "", "env must be a Gymnasium env id")


def _validate_algorithm(c: Config) -> None:
    """The ensemble, targets, exploration and UTD fields."""
    n, per = c.num_members, c.critics_per_member
    assert n is not None and per is not None and c.target_subset is not None
    need(n >= 1, f"num_members (N) must be >= 1, got {n}")
    need(per >= 1, f"critics_per_member must be >= 1, got {per}")
    pool = n * per if c.target_pool == "ensemble" else per
    need(
        1 <= c.target_subset <= pool,
        f"target_subset (|M|) must be in [1, {pool}] for target_pool={c.target_pool!r} "
        f"with N={n} and {per} critic(s) per member, got {c.target_subset}",
    )
    need(c.candidates_per_actor >= 1, f"candidates_per_actor (k) must be >= 1, got "
         f"{c.candidates_per_actor}")  # fmt: skip
    need(c.uniform_candidates >= 0, f"uniform_candidates (M) must be >= 0, got "
         f"{c.uniform_candidates}")  # fmt: skip
    need(c.uniform_candidates == 0 or c.explore == "ids", "uniform_candidates adds "
         f"candidates to the IDS rule; explore={c.explore!r} has none: set it to 0")  # fmt: skip
    need(c.ids_lambda >= 0, f"ids_lambda must be >= 0, got {c.ids_lambda}")
    need(c.ids_eta >= 0, f"ids_eta must be >= 0, got {c.ids_eta}")
    need(c.ucb_lambda >= 0, f"ucb_lambda must be >= 0, got {c.ucb_lambda}")
    need(c.critic_prior_scale >= 0, f"critic_prior_scale must be >= 0, got "
         f"{c.critic_prior_scale}")  # fmt: skip
    need(c.backup_optimism >= 0, f"backup_optimism (beta_b) must be >= 0, got "
         f"{c.backup_optimism}")  # fmt: skip
    need(c.backup_optimism == 0 or n * per >= 2, "backup_optimism needs the std of >= 2 "
         f"critics; N={n} with {per} critic(s) per member has {n * per}")  # fmt: skip
    need(c.backup_optimism_cap >= 0, f"backup_optimism_cap must be >= 0, got "
         f"{c.backup_optimism_cap}")  # fmt: skip
    need(c.backup_optimism_cap == 0 or c.backup_optimism > 0, "backup_optimism_cap caps the "
         "optimistic backup's bonus: set backup_optimism > 0 too")  # fmt: skip
    need(c.actor_optimism >= 0, f"actor_optimism (kappa) must be >= 0, got "
         f"{c.actor_optimism}")  # fmt: skip
    need(c.ids_scale_horizon >= 1, f"ids_scale_horizon must be >= 1, got "
         f"{c.ids_scale_horizon}")  # fmt: skip
    need(c.ids_scale_floor > 0, f"ids_scale_floor must be > 0, got {c.ids_scale_floor}")
    assert c.bootstrap_prob is not None and c.critic_updates is not None
    need(0 < c.bootstrap_prob <= 1, f"bootstrap_prob must be in (0, 1], got {c.bootstrap_prob}")
    need(c.critic_updates >= 1, f"critic_updates (G) must be >= 1, got {c.critic_updates}")
    need(c.max_critic_updates >= 1, f"max_critic_updates must be >= 1, got "
         f"{c.max_critic_updates}")  # fmt: skip
    need(c.utd_variance_scale > 0, f"utd_variance_scale must be > 0, got {c.utd_variance_scale}")


def _validate_schedule(c: Config) -> None:
    """Steps, batches, learning rates, evaluation, threads, the backup and the reward."""
    need(c.steps >= 1, f"steps must be >= 1, got {c.steps}")
    need(c.learning_starts >= 0, f"learning_starts must be >= 0, got {c.learning_starts}")
    need(
        c.steps > c.learning_starts,
        f"steps ({c.steps}) must exceed learning_starts ({c.learning_starts}), "
        "or the run would never update",
    )
    need(c.batch_size >= 1, f"batch_size must be >= 1, got {c.batch_size}")
    need(c.buffer_size >= c.batch_size, f"buffer_size must be >= batch_size, got {c.buffer_size}")
    need(0 <= c.gamma < 1, f"gamma must be in [0, 1), got {c.gamma}")
    need(0 < c.tau <= 1, f"tau must be in (0, 1], got {c.tau}")
    for name in ("actor_lr", "critic_lr", "alpha_lr", "init_alpha"):
        need(getattr(c, name) > 0, f"{name} must be > 0, got {getattr(c, name)}")
    need(all(h >= 1 for h in c.hidden_sizes), f"hidden_sizes must be positive, got "
         f"{c.hidden_sizes}")  # fmt: skip
    need(c.eval_every >= 1, f"eval_every must be >= 1, got {c.eval_every}")
    need(c.eval_episodes >= 1, f"eval_episodes must be >= 1, got {c.eval_episodes}")
    # Seeds' evaluation start states are 1,000 reset seeds apart (evaluation.eval_start_seed).
    need(
        c.eval_episodes <= 1000,
        f"eval_episodes must be <= 1000 (each run seed has 1,000 "
        f"evaluation start states), got {c.eval_episodes}",
    )
    need(c.threads >= 0, f"threads must be >= 0, got {c.threads}")
    need(c.checkpoint_every >= 0, f"checkpoint_every must be >= 0, got {c.checkpoint_every}")
    assert c.backup_temperature is not None
    need(c.backup_temperature >= 0, f"backup_temperature must be >= 0, got "
         f"{c.backup_temperature}")  # fmt: skip
    if c.backup_temperature > 0:
        need(
            c.target_pool == "own" and c.target_subset == c.critics_per_member,
            "the weighted Bellman backup (backup_temperature > 0) needs target_pool='own' and "
            "target_subset equal to critics_per_member (the std is over all 2N target values)",
        )
    need(c.action_cost >= 0, f"action_cost must be >= 0, got {c.action_cost}")
    if c.sparsity is not None:
        need(0 < c.sparsity < 1, f"sparsity must be in (0, 1), got {c.sparsity}")
        need(c.sparse_threshold is None, "give either sparsity or sparse_threshold, not both")


def to_json_dict(config: Config) -> dict[str, Any]:
    """A JSON-serialisable dict of the config (paths as strings, tuples as lists)."""
    values = dataclasses.asdict(config)
    values["out"] = None if config.out is None else str(config.out)
    values["hidden_sizes"] = list(config.hidden_sizes)
    return values


def from_json_dict(values: dict[str, Any]) -> Config:
    """Inverse of :func:`to_json_dict`; unknown keys are an error, not silently dropped."""
    known = {f.name for f in dataclasses.fields(Config)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigError(f"unknown config key(s): {', '.join(unknown)}")
    values = dict(values)
    if isinstance(values.get("out"), str):
        values["out"] = Path(values["out"])
    for name in ("hidden_sizes", "seeds"):
        if isinstance(values.get(name), list):
            values[name] = tuple(values[name])
    config = Config(**values)
    check_types(config)
    return config


def load_json(path: Path) -> Config:
    """Read a config file: a JSON object of :class:`Config` fields (any subset; the rest keep
    their defaults), or a run's ``config.json`` (whose ``"config"`` entry is used).

    Unknown keys and values of the wrong type are a :class:`ConfigError` naming the file.
    """
    try:
        values = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"cannot read config file {path}: {exc}") from exc
    if not isinstance(values, dict):
        raise ConfigError(f"config file {path} does not hold a JSON object")
    if isinstance(values.get("config"), dict) and "versions" in values:
        values = values["config"]  # a run directory's config.json record
    try:
        return from_json_dict(values)
    except ConfigError as exc:
        raise ConfigError(f"config file {path}: {exc}") from exc
