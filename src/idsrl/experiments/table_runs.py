"""The run directories that :mod:`idsrl.experiments.table` reads: finding them under the paths
given, and reading each one (its config.json and metrics.csv) into a :class:`TableRun`: its row
key and label, its task (the env id, with ``-sparse<s>`` or ``-tau<threshold>`` for a sparse
run), its seed, its metric per evaluation step and its success threshold and first solved
step."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from idsrl.envs.tasks import shipped_success_threshold
from idsrl.errors import ConfigError
from idsrl.experiments.plot import label_part, read_run
from idsrl.experiments.table_format import action_cost, cost_title
from idsrl.training.evaluation import solved_step
from idsrl.training.records import run_fields


@dataclass
class TableRun:
    """One run directory, read: its row key and label, task, and metric per step."""

    path: Path
    key: tuple[object, ...]
    label: str
    task: str
    title: str
    sparse: bool
    seed: str
    curve: dict[int, float]
    also: dict[int, float] = field(default_factory=dict)
    threshold: float | None = None
    """The run's success threshold (None: the task has none)."""
    solved: int | None = None
    """The first evaluation step at or above the threshold (None: never)."""


def task_name(config: dict[str, object]) -> str:
    """The task of a run config: ``env``, ``env-sparse<s>`` or ``env-tau<threshold>``, with
    ``-cost<c>`` after it for a run with an action cost."""
    name = str(config["env"])
    sparsity, threshold = config.get("sparsity"), config.get("sparse_threshold")
    if isinstance(sparsity, (int, float)) and sparsity:
        name += f"-sparse{sparsity:g}"
    elif isinstance(threshold, (int, float)):
        name += f"-tau{threshold:.4g}"
    elif threshold is not None:
        name += f"-tau{threshold}"
    return name + (f"-cost{action_cost(config):g}" if action_cost(config) else "")


def task_title(config: dict[str, object]) -> str:
    """A task as a column of ``--layout final`` names it: ``dense Hopper-v5``, ``sparse
    Hopper-v5 (0.9)``, ``sparse Hopper-v5 (tau 2.096)``, with ``, action cost c`` after it
    for a run with an action cost."""
    env = str(config["env"])
    sparsity, threshold = config.get("sparsity"), config.get("sparse_threshold")
    if isinstance(sparsity, (int, float)) and sparsity:
        title = f"sparse {env} ({sparsity:g})"
    elif isinstance(threshold, (int, float)):
        title = f"sparse {env} (tau {threshold:.4g})"
    else:
        title = f"dense {env}"
    return title + cost_title(config)


def find_runs(paths: list[Path]) -> list[Path]:
    """The run directories of ``paths``: each path that is a run (metrics.csv and config.json)
    or, for any other directory, every run directory below it; in order, without repeats."""
    if not paths:
        raise ConfigError("give at least one run directory")
    found: list[Path] = []
    seen: set[Path] = set()
    for path in paths:
        path = Path(path)
        if not path.exists():
            raise ConfigError(f"{path} does not exist")
        if _is_run(path):
            members = [path]
        elif path.is_dir():
            members = sorted(m.parent for m in path.rglob("metrics.csv") if _is_run(m.parent))
        else:
            members = []
        if not members:
            raise ConfigError(f"no run directories (metrics.csv and config.json) in {path}")
        for member in members:
            if member.resolve() not in seen:
                seen.add(member.resolve())
                found.append(member)
    return found


def _has_column(path: Path, column: str) -> bool:
    with open(path / "metrics.csv") as handle:
        return column in handle.readline().strip().split(",")


def _is_run(path: Path) -> bool:
    return (path / "metrics.csv").is_file() and (path / "config.json").is_file()


def _curve(path: Path, metric: str, group_by: tuple[str, ...]) -> dict[int, float]:
    try:
        _, _, steps, values = read_run(path, metric, group_by)
    except ConfigError:
        raise
    except (ValueError, KeyError) as exc:
        raise ConfigError(f"cannot read {metric!r} from {path / 'metrics.csv'} ({exc})") from None
    return {int(s): float(v) for s, v in zip(steps, values, strict=True) if math.isfinite(v)}


def read_table_run(
    path: Path, metric: str, group_by: tuple[str, ...], also: str | None = None
) -> TableRun:
    """The run directory ``path``, read: ``metric`` (and ``also``) per step, its row by
    ``group_by``."""
    try:
        record = json.loads((path / "config.json").read_text())
        config = run_fields(record)
    except (ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"{path / 'config.json'} is not an idsrl run config ({exc})") from None
    if not isinstance(config, dict) or "env" not in config:
        raise ConfigError(f"{path / 'config.json'} is not an idsrl run config (no env)")
    unknown = [k for k in group_by if k not in config]
    if unknown:
        raise ConfigError(f"unknown group_by field {unknown[0]!r}: not in {path / 'config.json'}")
    curve = _curve(path, metric, group_by)
    task = task_name(config)
    key = tuple(_sort_key(config[k]) for k in group_by)
    label = " ".join(label_part(k, config[k]) for k in group_by)
    seed = str(config.get("seed", path.name))
    extra = _curve(path, also, group_by) if also is not None else {}
    threshold = run_success_threshold(record)
    returns = curve if metric == "eval_return_mean" else _curve(path, "eval_return_mean", ())
    dense = (
        _curve(path, "eval_dense_return_mean", ())
        if _has_column(path, "eval_dense_return_mean")
        else {}
    )
    rows = [{"step": float(s), "eval_return_mean": v,
             "eval_dense_return_mean": dense.get(s, math.nan)}
            for s, v in sorted(returns.items())]  # fmt: skip
    return TableRun(path, key, label, task, task_title(config), task != config["env"], seed, curve,
                extra, threshold, solved_step(rows, threshold))  # fmt: skip


def run_success_threshold(record: dict[str, Any]) -> float | None:
    """A run's success threshold from its config.json record: the one it recorded (its env
    record's ``success_threshold``), else its config's, else the shipped one for its env
    (:mod:`idsrl.envs.tasks`; runs made before thresholds were recorded)."""
    env = record.get("env") or {}
    if isinstance(env, dict) and env.get("success_threshold") is not None:
        return float(env["success_threshold"])
    config = record["config"]
    if config.get("success_threshold") is not None:
        return float(config["success_threshold"])
    return shipped_success_threshold(str(config["env"]))


def _sort_key(value: object) -> object:
    # Rows sort numbers by value (ids_eta=2 before ids_eta=10), then anything else by text.
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return (0, float(value), "")
    return (1, 0.0, str(value))


def seed_key(seed: str) -> tuple[int, float, str]:
    """A seed's sort key: numbers by value, then anything else by text."""
    try:
        return (0, float(seed), seed)
    except ValueError:
        return (1, 0.0, seed)
