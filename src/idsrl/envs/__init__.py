"""The environment layer: ``make_env`` (and ``build_env`` for a config), the agent's action
scaling, the sparse-reward benchmark and its calibration.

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
from idsrl.envs.make import (
    ActionScaler,
    build_env,
    env_dims,
    env_record,
    make_env,
    resolve_threshold,
)
from idsrl.envs.sparse import DENSE_REWARD_KEY, DenseRewardInfo, SparseReward, sparsify_reward
from idsrl.envs.thresholds import SHIPPED_TABLE_PATH, shipped_table, shipped_threshold

__all__ = [
    "DEFAULT_CALIBRATION_STEPS",
    "DENSE_REWARD_KEY",
    "SHIPPED_TABLE_PATH",
    "ActionScaler",
    "CalibrateArgs",
    "CalibrationResult",
    "DenseRewardInfo",
    "SparseReward",
    "build_env",
    "calibrate",
    "env_dims",
    "env_record",
    "episode_confidence_interval",
    "make_env",
    "random_rollout",
    "resolve_threshold",
    "run_calibrate",
    "shipped_table",
    "shipped_threshold",
    "sparse_quantile",
    "sparsify_reward",
    "zeroed_mask",
]
