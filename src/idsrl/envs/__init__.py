"""The environment layer: ``make_env`` (and ``build_env`` for a config), the agent's action
scaling, the sparse-reward benchmark and its calibration, the action cost, and the tasks
table of success thresholds (:mod:`idsrl.envs.tasks`).

See docs/sparse.md for the sparse benchmark and the shipped thresholds.
"""

from __future__ import annotations

from idsrl.envs.calibrate import (
    DEFAULT_CALIBRATION_STEPS,
    CalibrateArgs,
    CalibrationResult,
    calibrate,
    episode_confidence_interval,
    random_rollout,
    run_calibrate,
    sparse_quantile,
    zeroed_mask,
)
from idsrl.envs.cost import ACTION_COST_KEY, ActionCost, action_cost
from idsrl.envs.make import (
    ActionScaler,
    build_env,
    env_dims,
    env_record,
    make_env,
    resolve_threshold,
)
from idsrl.envs.sparse import DENSE_REWARD_KEY, DenseRewardInfo, SparseReward, sparsify_reward
from idsrl.envs.tasks import (
    SUCCESS_THRESHOLDS,
    register_success_threshold,
    shipped_success_threshold,
    success_threshold,
)
from idsrl.envs.thresholds import SHIPPED_TABLE_PATH, shipped_table, shipped_threshold

__all__ = [
    "ACTION_COST_KEY",
    "DEFAULT_CALIBRATION_STEPS",
    "DENSE_REWARD_KEY",
    "SHIPPED_TABLE_PATH",
    "SUCCESS_THRESHOLDS",
    "ActionCost",
    "ActionScaler",
    "CalibrateArgs",
    "CalibrationResult",
    "DenseRewardInfo",
    "SparseReward",
    "action_cost",
    "build_env",
    "calibrate",
    "env_dims",
    "env_record",
    "episode_confidence_interval",
    "make_env",
    "random_rollout",
    "register_success_threshold",
    "resolve_threshold",
    "run_calibrate",
    "shipped_success_threshold",
    "shipped_table",
    "shipped_threshold",
    "sparse_quantile",
    "sparsify_reward",
    "success_threshold",
    "zeroed_mask",
]
