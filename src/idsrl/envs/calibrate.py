"""Calibrating the sparse-reward threshold tau of an env (SPEC §6; see docs/sparse.md).

Procedure: run the uniform random policy for ``steps`` steps (``action_space.sample()`` with
the action space seeded by ``seed``; the first ``reset`` seeded by ``seed``, later resets
unseeded so they continue the env's RNG; a reset after every termination or truncation),
record every per-step reward, and pick tau with :func:`sparse_quantile` so that the fraction
of steps whose sparse reward is zero is as close to ``sparsity`` as the data allow. The
achieved zero fraction gets a 95% confidence interval from :func:`episode_confidence_interval`,
which treats episodes (not steps, which are correlated within an episode) as the
independent units.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from idsrl.envs.make import make_env, package_version
from idsrl.envs.thresholds import SHIPPED_TABLE_PATH, check_sparsity, write_entry
from idsrl.errors import ConfigError, EnvError

DEFAULT_CALIBRATION_STEPS = 100_000
"""Random-policy steps per calibration. At sparsity 0.9 the shipped MuJoCo v5 calibrations
then have 95% CI half-widths of 0.003-0.010 on the zero fraction (docs/sparse.md)."""

MIN_CALIBRATION_STEPS = 100
CI_METHOD = "episode-level ratio estimator (cluster-robust variance), Student-t, 95%"
QUANTILE_METHOD = (
    "tau = the observed reward value u minimising |zero_fraction(u) - sparsity|, where "
    "zero_fraction(u) = #{r < u or r == 0} / n (ties: the smaller u); with no ties and no "
    "exact zeros, tau = sorted(r)[round(sparsity * n)]"
)


def sparse_quantile(rewards: ArrayLike, sparsity: float) -> float:
    """The threshold tau that zeroes a fraction of ``rewards`` closest to ``sparsity``.

    The sparse wrapper keeps ``r >= tau`` and zeroes ``r < tau``, so the fraction of steps
    with zero sparse reward at a candidate ``u`` is ``(#{r < u} + #{r == 0 and r >= u}) / n``
    (a reward that is already exactly zero stays zero). Candidates are the distinct observed
    rewards; tau is the one whose fraction is nearest ``sparsity``, the smaller on a tie.
    Without tied rewards or exact zeros (the MuJoCo tasks) this is the order statistic
    ``sorted(rewards)[round(sparsity * n)]`` (0-based; ``round`` halves down): exactly
    ``round(sparsity * n)`` rewards lie strictly below it. With ties (e.g. a reward that is
    constant on many steps) the whole tie is kept or zeroed together, so the achieved
    fraction can differ from ``sparsity``; :func:`calibrate` reports the achieved value.
    """
    s = check_sparsity(sparsity)
    r = np.asarray(rewards, dtype=np.float64).ravel()
    if r.size == 0:
        raise ConfigError("cannot calibrate a threshold from zero rewards")
    if not np.all(np.isfinite(r)):
        raise EnvError("the env returned non-finite rewards; cannot calibrate a threshold")
    values, counts = np.unique(r, return_counts=True)
    below = np.concatenate(([0], np.cumsum(counts)[:-1]))
    n_zero = int(np.count_nonzero(r == 0.0))
    zeroed = below + np.where(values <= 0.0, n_zero, 0)
    j = int(np.argmin(np.abs(zeroed / r.size - s)))
    return float(values[j])


def zeroed_mask(rewards: ArrayLike, threshold: float) -> np.ndarray:
    """Which steps get sparse reward zero at ``threshold`` (``r < tau`` or ``r == 0``)."""
    r = np.asarray(rewards, dtype=np.float64)
    return np.asarray((r < threshold) | (r == 0.0))


def _t_quantile_975(dof: int) -> float:
    """The 0.975 quantile of Student's t with ``dof`` degrees of freedom.

    Cornish-Fisher expansion about the normal quantile 1.959964 (four terms): good to 1e-3
    for ``dof >= 5``, to 1% at ``dof = 2`` and 11% low at ``dof = 1``. The shipped
    calibrations have at least 100 episodes, where it is within 1e-4 of the exact value.
    """
    z = 1.959963984540054
    n = float(dof)
    g1 = (z**3 + z) / 4
    g2 = (5 * z**5 + 16 * z**3 + 3 * z) / 96
    g3 = (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / 384
    g4 = (79 * z**9 + 776 * z**7 + 1482 * z**5 - 1920 * z**3 - 945 * z) / 92160
    return z + g1 / n + g2 / n**2 + g3 / n**3 + g4 / n**4


def episode_confidence_interval(
    zeroed: ArrayLike, episode: ArrayLike
) -> tuple[float, float, float]:
    """The zero fraction and its 95% confidence interval, with episodes as independent units.

    Steps of one episode are correlated (a fallen Hopper keeps earning little), so a
    binomial interval over steps would be too narrow. Episodes of the random policy are
    independent, so the fraction ``p = sum_e z_e / sum_e n_e`` (``z_e`` zeroed steps of the
    ``n_e`` in episode ``e``; the run's last, cut-off episode counts as one) is a ratio
    estimator with cluster-robust variance
    ``E / (E - 1) * sum_e (z_e - p n_e)^2 / (sum_e n_e)^2`` over ``E`` episodes, and the
    interval is ``p +- t_{E-1} * sqrt(var)``, clipped to [0, 1]. With fewer than two
    episodes there is no information on the variance and the interval is [0, 1].

    Returns:
        ``(zero_fraction, ci_low, ci_high)``.
    """
    z = np.asarray(zeroed, dtype=np.float64).ravel()
    ep = np.asarray(episode).ravel()
    if z.shape != ep.shape or z.size == 0:
        raise ValueError("zeroed and episode must be non-empty and of equal length")
    _, ep_index = np.unique(ep, return_inverse=True)
    z_e = np.bincount(ep_index, weights=z)
    n_e = np.bincount(ep_index).astype(np.float64)
    total = float(n_e.sum())
    p = float(z_e.sum() / total)
    n_episodes = z_e.size
    if n_episodes < 2:
        return p, 0.0, 1.0
    var = n_episodes / (n_episodes - 1) * float(np.sum((z_e - p * n_e) ** 2)) / total**2
    half = _t_quantile_975(n_episodes - 1) * math.sqrt(var)
    return p, max(0.0, p - half), min(1.0, p + half)


@dataclass(frozen=True)
class CalibrationResult:
    """The outcome of :func:`calibrate`."""

    env_id: str
    sparsity: float
    steps: int
    seed: int
    threshold: float
    """tau: rewards strictly below it become zero."""
    zero_fraction: float
    """Fraction of the calibration steps whose sparse reward is zero."""
    ci_low: float
    ci_high: float
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    episodes: int = 0
    """Episodes in the run (the last one usually cut off by ``steps``)."""
    seconds: float = 0.0
    reward_min: float = math.nan
    reward_median: float = math.nan
    reward_mean: float = math.nan
    reward_max: float = math.nan

    def table_entry(self) -> dict[str, Any]:
        """The entry stored in a threshold table (everything but the machine-dependent time)."""
        entry = asdict(self)
        for key in ("env_id", "sparsity", "seconds"):
            entry.pop(key)
        entry["quantile_method"] = QUANTILE_METHOD
        entry["ci_method"] = CI_METHOD
        entry["gymnasium"] = package_version("gymnasium")
        entry["mujoco"] = package_version("mujoco")
        return entry


def _check_steps(steps: int) -> int:
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < MIN_CALIBRATION_STEPS:
        raise ConfigError(
            f"calibration steps must be an integer >= {MIN_CALIBRATION_STEPS}, got {steps!r}"
        )
    return steps


def random_rollout(
    env_id: str,
    steps: int = DEFAULT_CALIBRATION_STEPS,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
    *,
    progress: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Run the uniform random policy for ``steps`` steps of the dense env ``env_id``.

    The action space is seeded with ``seed`` and the first ``reset`` gets ``seed``; later
    resets (after every termination or truncation) are unseeded, continuing the env's RNG.

    Returns:
        ``(rewards, episode)``: the float64 per-step rewards and, for each step, the index
        of its episode (0, 1, ...).
    """
    _check_steps(steps)
    env = make_env(env_id, env_kwargs=dict(env_kwargs or {}))
    rewards = np.empty(steps, dtype=np.float64)
    episode = np.empty(steps, dtype=np.int64)
    try:
        from tqdm import tqdm

        bar = tqdm(total=steps, unit="step", disable=not progress, mininterval=0.5, desc=env_id)
        env.action_space.seed(seed)
        env.reset(seed=seed)
        ep = 0
        for t in range(steps):
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            rewards[t] = float(reward)
            episode[t] = ep
            if terminated or truncated:
                ep += 1
                env.reset()
            if (t + 1) % 1000 == 0:
                bar.update(1000)
        bar.update(steps - bar.n)
        bar.close()
    finally:
        env.close()
    return rewards, episode


def calibrate(
    env_id: str,
    sparsity: float = 0.9,
    steps: int = DEFAULT_CALIBRATION_STEPS,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
    *,
    progress: bool = False,
) -> CalibrationResult:
    """Calibrate tau for ``env_id`` so that a fraction ``sparsity`` of random steps get zero.

    Runs :func:`random_rollout`, then takes tau by :func:`sparse_quantile` and the achieved
    zero fraction's 95% CI by :func:`episode_confidence_interval`. Deterministic for a given
    ``(env_id, env_kwargs, steps, seed)`` and installed gymnasium/MuJoCo.

    Args:
        env_id: Gymnasium id (anything :func:`idsrl.envs.make_env` accepts).
        sparsity: Target fraction of zero-reward steps, in (0, 1).
        steps: Random-policy steps to record (at least 100).
        seed: Seeds the action space and the first reset.
        env_kwargs: Passed to ``make_env``; thresholds depend on them.
        progress: Show a tqdm progress bar on stderr.
    """
    s = check_sparsity(sparsity)
    kwargs = dict(env_kwargs or {})
    start = time.perf_counter()
    rewards, episode = random_rollout(env_id, steps, seed, kwargs, progress=progress)
    seconds = time.perf_counter() - start
    tau = sparse_quantile(rewards, s)
    frac, lo, hi = episode_confidence_interval(zeroed_mask(rewards, tau), episode)
    return CalibrationResult(
        env_id=env_id,
        sparsity=s,
        steps=steps,
        seed=seed,
        threshold=tau,
        zero_fraction=frac,
        ci_low=lo,
        ci_high=hi,
        env_kwargs=kwargs,
        episodes=int(episode[-1]) + 1,
        seconds=seconds,
        reward_min=float(rewards.min()),
        reward_median=float(np.median(rewards)),
        reward_mean=float(rewards.mean()),
        reward_max=float(rewards.max()),
    )


@dataclass
class CalibrateArgs:
    """Calibrate the sparse-reward threshold tau of an env with the uniform random policy."""

    env: str = "Hopper-v5"
    """Gymnasium env id, e.g. Hopper-v5 or dm_control/cheetah-run-v0."""
    sparsity: float = 0.9
    """Target fraction of random-policy steps whose reward becomes zero, in (0, 1)."""
    steps: int = DEFAULT_CALIBRATION_STEPS
    """Random-policy steps to record (the shipped table uses 100000)."""
    seed: int = 0
    """Seed of the action space and of the first env reset (the shipped table uses 0)."""
    env_kwargs: str = "{}"
    """Keyword arguments for gymnasium.make, as a JSON object, e.g. '{"frame_skip": 2}'."""
    write: bool = False
    """Store the result in the threshold table (the shipped one unless --table is given)."""
    table: Path | None = None
    """Threshold table (JSON) that --write updates; default: the shipped table."""
    progress: bool = True
    """Show a progress bar over the steps."""


def parse_env_kwargs(text: str | Mapping[str, Any] | None) -> dict[str, Any]:
    """Parse ``--env-kwargs``: a JSON object string (or an already-parsed mapping)."""
    if text is None:
        return {}
    if isinstance(text, Mapping):
        return dict(text)
    try:
        value = json.loads(text) if text.strip() else {}
    except json.JSONDecodeError as exc:
        raise ConfigError(f"env_kwargs is not valid JSON ({exc}): {text!r}") from exc
    if not isinstance(value, dict):
        raise ConfigError(f"env_kwargs must be a JSON object, got {text!r}")
    return value


def format_result(result: CalibrationResult) -> str:
    """A readable multi-line summary of a calibration."""
    kw = f", env_kwargs={json.dumps(result.env_kwargs)}" if result.env_kwargs else ""
    return "\n".join(
        [
            f"{result.env_id}{kw}: sparsity {result.sparsity} calibrated on {result.steps} "
            f"random-policy steps ({result.episodes} episodes, seed {result.seed}, "
            f"{result.seconds:.1f} s)",
            f"  tau (sparse threshold): {result.threshold!r}",
            f"  zero fraction:          {result.zero_fraction:.4f}  "
            f"(95% CI {result.ci_low:.4f} .. {result.ci_high:.4f}, episode-level)",
            f"  dense reward per step:  min {result.reward_min:.4g}, median "
            f"{result.reward_median:.4g}, mean {result.reward_mean:.4g}, max "
            f"{result.reward_max:.4g}",
            f"  use it with: --env {result.env_id} --sparse-threshold {result.threshold!r}",
        ]
    )


def run_calibrate(args: CalibrateArgs) -> CalibrationResult:
    """``idsrl calibrate``: calibrate, print the result and optionally store it."""
    kwargs = parse_env_kwargs(args.env_kwargs)
    result = calibrate(
        args.env,
        sparsity=args.sparsity,
        steps=args.steps,
        seed=args.seed,
        env_kwargs=kwargs,
        progress=args.progress,
    )
    print(format_result(result))
    if result.episodes < 2:
        print("  warning: fewer than 2 episodes, so the CI is vacuous; use more steps")
    if args.write:
        path = args.table if args.table is not None else SHIPPED_TABLE_PATH
        write_entry(path, result.env_id, result.sparsity, result.table_entry())
        print(f"  wrote the entry to {path}")
    return result
