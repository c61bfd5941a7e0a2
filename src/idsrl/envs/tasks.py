"""Success thresholds: the evaluation return at or above which a run counts as solved.

A small table, keyed by env id, of the tasks where "solved" has a meaning of its own (the
hard-exploration tasks of issue 25, where undirected exploration usually never finds the
reward). :func:`success_threshold` resolves a config's threshold: ``Config.success_threshold``
when set, else the table's entry for ``Config.env``, else ``None`` (no threshold: nothing is
counted as solved). ``summary.json``'s ``solved_step`` and ``idsrl table``'s
"solved k/n" use it, and ``config.json`` records the resolved value (:func:`env_record`).

Shipped entries (:data:`SUCCESS_THRESHOLDS`):

``MountainCarContinuous-v0``: 90.0
    Gymnasium's own ``reward_threshold`` for this id (its registered "solved" return). The
    car gets +100 for reaching the flag minus ``0.1 * a**2`` per step, so 90 means it reached
    the flag without spending more than 10 on actions; a policy that never reaches the flag
    gets at most 0.

``dm_control/cartpole-swingup_sparse-v0``: 100.0
    The DeepMind Control Suite defines no "solved" return, only per-step rewards in [0, 1]
    and episodes of 1000 steps, so returns lie in [0, 1000]. The sparse swing-up pays 1 for
    a step with the pole within about 5.7 degrees of upright (cos >= 0.995) and the cart
    within 0.25 of the centre, 0 otherwise. 100 means upright and centred for a tenth of the
    episode (1 s of its 10 s). The uniform random policy scores 0 (it never lifts the pole),
    and a pole that only swings through the upright band stays in it for a few steps a
    swing, a few dozen an episode; a policy that swings the pole up and then balances it
    scores several hundred (a crude hand-written energy-pumping swing-up with a linear
    balancer, tests/test_envs.py, scores about 680: its swing-up takes 300 steps). So 100
    marks finding the reward and holding on to it, which is what the exploration study
    measures, not the polish of the swing-up.

Add your own with :func:`register_success_threshold` (in the process that trains, e.g. in
the module of a ``module:EnvId`` env id, which idsrl imports before it looks the id up), or
give ``--success-threshold`` for one run.
"""

from __future__ import annotations

import contextlib
import importlib
import math
from typing import TYPE_CHECKING

from idsrl.errors import ConfigError

if TYPE_CHECKING:
    from idsrl.algo.config import Config

SUCCESS_THRESHOLDS: dict[str, float] = {
    "MountainCarContinuous-v0": 90.0,
    "dm_control/cartpole-swingup_sparse-v0": 100.0,
}
"""The shipped success thresholds, ``{env_id: return}``; extend it with
:func:`register_success_threshold` rather than by assignment, which checks the value."""


def check_success_threshold(value: float) -> float:
    """Return ``value`` as a float, or raise ``ConfigError`` unless it is a finite number."""
    if isinstance(value, bool):
        raise ConfigError(f"success threshold must be a number, got {value!r}")
    try:
        threshold = float(value)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"success threshold must be a number, got {value!r}") from exc
    if not math.isfinite(threshold):
        raise ConfigError(f"success threshold must be finite, got {threshold!r}")
    return threshold


def register_success_threshold(env_id: str, value: float) -> float | None:
    """Add (or replace) the success threshold of ``env_id`` in this process's table.

    ``value`` is an evaluation return (the undiscounted sum of the env's rewards over an
    episode); a run of ``env_id`` counts as solved at its first evaluation at or above it,
    unless its config gives ``success_threshold`` itself. Returns the value it replaced, or
    ``None``. Raises ``ConfigError`` for an empty id or a non-finite value.

    Example::

        from idsrl.envs import register_success_threshold
        register_success_threshold("dm_control/ball_in_cup-catch-v0", 900.0)
    """
    if not isinstance(env_id, str) or not env_id:
        raise ConfigError(f"env_id must be a non-empty string, got {env_id!r}")
    threshold = check_success_threshold(value)
    previous = SUCCESS_THRESHOLDS.get(env_id)
    SUCCESS_THRESHOLDS[env_id] = threshold
    return previous


def _import_plugin(env_id: str) -> None:
    """Import the module of a ``module:EnvId`` id, which may register its own threshold."""
    if ":" not in env_id:
        return
    # An import error is make_env's to report when the env is built; here: no entry.
    with contextlib.suppress(ImportError):
        importlib.import_module(env_id.split(":", 1)[0])


def shipped_success_threshold(env_id: str) -> float | None:
    """The table's success threshold for ``env_id``, or ``None`` when it has none.

    A ``module:EnvId`` id imports its module first (it may register an entry), then looks up
    the whole id and, failing that, ``EnvId``.
    """
    _import_plugin(env_id)
    if env_id in SUCCESS_THRESHOLDS:
        return SUCCESS_THRESHOLDS[env_id]
    return SUCCESS_THRESHOLDS.get(env_id.split(":")[-1])


def resolve_success_threshold(env_id: str, explicit: float | None = None) -> float | None:
    """``explicit`` (checked to be finite) when given, else the table's for ``env_id``."""
    if explicit is not None:
        return check_success_threshold(explicit)
    return shipped_success_threshold(env_id)


def success_threshold(config: Config) -> float | None:
    """The success threshold of a run: ``config.success_threshold`` when set, else the
    table's entry for ``config.env`` (:data:`SUCCESS_THRESHOLDS`), else ``None``."""
    return resolve_success_threshold(config.env, config.success_threshold)
