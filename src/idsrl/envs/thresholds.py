"""The shipped table of calibrated sparse-reward thresholds (``sparse_thresholds.json``).

The table maps an env id and a sparsity to one calibration entry::

    {"format": 1,
     "thresholds": {"Hopper-v5": {"0.9": {"threshold": ..., "steps": 100000, "seed": 0,
                                           "zero_fraction": ..., "ci_low": ..., "ci_high": ...,
                                           "env_kwargs": {}, "episodes": ..., ...}}}}

An entry applies only to ``make_env`` calls with the same ``env_kwargs`` as the calibration
(``{}`` for every shipped entry): kwargs such as ``ctrl_cost_weight`` change the reward.
"""

from __future__ import annotations

import copy
import functools
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from idsrl.errors import ConfigError, EnvError

TABLE_FORMAT = 1
SHIPPED_TABLE_PATH = Path(__file__).with_name("sparse_thresholds.json")
"""Where the shipped table lives (inside the installed package)."""

REQUIRED_ENTRY_KEYS = ("threshold", "steps", "seed", "zero_fraction", "ci_low", "ci_high")


def sparsity_key(sparsity: float) -> str:
    """The table key of a sparsity: its shortest round-trip decimal, e.g. ``0.9 -> "0.9"``."""
    return repr(float(sparsity))


def check_sparsity(sparsity: float) -> float:
    """Return ``sparsity`` as a float, or raise ``ConfigError`` unless it lies in (0, 1)."""
    try:
        s = float(sparsity)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"sparsity must be a number in (0, 1), got {sparsity!r}") from exc
    if not (math.isfinite(s) and 0.0 < s < 1.0):
        raise ConfigError(
            f"sparsity must lie strictly between 0 and 1 (the fraction of the random "
            f"policy's steps whose reward becomes zero), got {sparsity!r}"
        )
    return s


def _validate_table(table: Any, source: str) -> dict[str, Any]:
    if not isinstance(table, dict) or not isinstance(table.get("thresholds"), dict):
        raise EnvError(f"{source}: not a sparse-threshold table (no 'thresholds' object)")
    if table.get("format") != TABLE_FORMAT:
        raise EnvError(f"{source}: table format {table.get('format')!r}, expected {TABLE_FORMAT}")
    for env_id, by_sparsity in table["thresholds"].items():
        if not isinstance(by_sparsity, dict):
            raise EnvError(f"{source}: entry for {env_id!r} is not an object")
        for key, entry in by_sparsity.items():
            missing = [k for k in REQUIRED_ENTRY_KEYS if k not in entry]
            if missing:
                raise EnvError(f"{source}: entry {env_id!r}/{key!r} lacks {missing}")
    return table


def load_table(path: Path | str) -> dict[str, Any]:
    """Read and validate a threshold table from ``path`` (raises ``EnvError`` if malformed)."""
    p = Path(path)
    try:
        table = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise EnvError(f"sparse-threshold table not found: {p}") from exc
    except json.JSONDecodeError as exc:
        raise EnvError(f"sparse-threshold table {p} is not valid JSON: {exc}") from exc
    return _validate_table(table, str(p))


@functools.lru_cache(maxsize=1)
def _shipped() -> dict[str, Any]:
    return load_table(SHIPPED_TABLE_PATH)


def shipped_table() -> dict[str, dict[str, dict[str, Any]]]:
    """The shipped thresholds as ``{env_id: {sparsity_key: entry}}`` (a deep copy).

    Each entry holds ``threshold`` (tau), ``steps`` and ``seed`` of the calibration run,
    ``zero_fraction`` (the fraction of those steps whose sparse reward is zero) with its 95%
    confidence interval ``ci_low``/``ci_high``, ``env_kwargs`` and provenance fields.
    """
    return copy.deepcopy(_shipped()["thresholds"])


def shipped_entry(
    env_id: str, sparsity: float, env_kwargs: Mapping[str, Any] | None = None
) -> dict[str, Any] | None:
    """The shipped calibration entry for ``(env_id, sparsity, env_kwargs)``, or ``None``."""
    s = check_sparsity(sparsity)
    by_sparsity = _shipped()["thresholds"].get(env_id)
    if not by_sparsity:
        return None
    for key, entry in by_sparsity.items():
        if math.isclose(float(key), s, rel_tol=0.0, abs_tol=1e-9):
            if dict(entry.get("env_kwargs") or {}) != dict(env_kwargs or {}):
                return None
            return copy.deepcopy(entry)
    return None


def shipped_threshold(
    env_id: str, sparsity: float, env_kwargs: Mapping[str, Any] | None = None
) -> float | None:
    """The shipped tau for ``(env_id, sparsity)``, or ``None`` when the table lacks it.

    Shipped entries were calibrated with the env's default kwargs; a non-empty
    ``env_kwargs`` that differs from the entry's therefore finds nothing.
    """
    entry = shipped_entry(env_id, sparsity, env_kwargs)
    return None if entry is None else float(entry["threshold"])


def describe_shipped() -> str:
    """A one-line list of what the shipped table holds, for error messages."""
    parts = [
        f"{env_id} @ sparsity {', '.join(sorted(by_sparsity))}"
        for env_id, by_sparsity in sorted(_shipped()["thresholds"].items())
    ]
    return "; ".join(parts) if parts else "(nothing)"


def write_entry(path: Path | str, env_id: str, sparsity: float, entry: Mapping[str, Any]) -> None:
    """Insert or replace one entry in the table at ``path`` (created if absent).

    Writing the shipped table (``SHIPPED_TABLE_PATH``) also refreshes the in-process cache.
    """
    p = Path(path)
    table: dict[str, Any] = (
        load_table(p) if p.exists() else {"format": TABLE_FORMAT, "thresholds": {}}
    )
    thresholds: dict[str, Any] = table["thresholds"]
    thresholds.setdefault(env_id, {})[sparsity_key(check_sparsity(sparsity))] = dict(entry)
    table["thresholds"] = {k: thresholds[k] for k in sorted(thresholds)}
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(table, indent=2, sort_keys=False) + "\n", encoding="utf-8")
    tmp.replace(p)
    if p.resolve() == SHIPPED_TABLE_PATH.resolve():
        _shipped.cache_clear()
