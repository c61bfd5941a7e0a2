"""What stops a run: the non-finite guard and the stop signals.

:class:`NonFiniteGuard` checks the behaviour actions, the env's observations and rewards,
the learner's running statistics, the evaluations and (before every checkpoint) the
parameters for NaN and inf; the first one found stops the run with
:class:`~idsrl.errors.NonFiniteError` and a ``nonfinite.json`` report (statistics of the
parameters, the replay and one probe minibatch). :class:`StopSignals` turns SIGINT and
SIGTERM into a flag the loop reads after each step; :func:`interruption` is the error that
then ends the run. docs/reliability.md describes both.
"""

from __future__ import annotations

import json
import math
import shlex
import signal
import threading
from pathlib import Path
from types import FrameType
from typing import Any, NoReturn

import numpy as np
import torch

from idsrl.core.io import atomic_write_bytes
from idsrl.errors import NonFiniteError, TrainingInterrupted
from idsrl.training.runstate import RunState

NONFINITE_REPORT = "nonfinite.json"
#: The learner's running sums (``UpdateStats``) whose finiteness is counted per update.
STAT_NAMES = ("critic_loss", "actor_loss", "alpha_loss", "target_var", "q_mean", "q_std")
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def finite_sums(stats: Any) -> torch.Tensor:
    """Whether each seed's running sums (``UpdateStats``, :data:`STAT_NAMES`) are all finite,
    ``[S]`` bool on the device: one check for every run of a step, no host sync."""
    return torch.isfinite(torch.stack([getattr(stats, name) for name in STAT_NAMES])).all(0)


class NonFiniteGuard:
    """The NaN/inf checks of one run, and the report that names the first bad value."""

    def __init__(self, run: RunState, run_dir: Path | None) -> None:
        self.run, self.run_dir = run, run_dir
        learner = run.learner
        # Learner updates since the last drain whose running sums were all finite (counted
        # on the device, no sync): the step of the first non-finite update follows from it.
        # Those a resumed learner already holds were checked before their checkpoint.
        self.finite_updates = torch.full(
            (), learner.stats.env_steps, dtype=torch.int64, device=learner.device
        )

    # --- the checks --------------------------------------------------------------------------

    def count_update(self, finite: torch.Tensor) -> None:
        """After each learner update: count it (on the device) if its run's sums are finite
        (``finite``: this run's entry of :func:`finite_sums`)."""
        self.finite_updates += finite

    def drained(self) -> None:
        """The learner's sums were moved to the host: the count starts again."""
        self.finite_updates.zero_()

    def check_action(self, action: np.ndarray) -> None:
        """The behaviour action of the next step."""
        if not np.all(np.isfinite(action)):
            self.check_finite()  # a non-finite learner is the likelier cause: name it first
            self.fail("action", self.run.step + 1,
                      f"chosen by the {self.run.config.algo} policy: {action}",
                      transition={"obs": self.run.obs, "action": action})  # fmt: skip

    def check_transition(self, action: np.ndarray, reward: Any, next_obs: np.ndarray) -> None:
        """What the env returned for the next step's ``action``."""
        run = self.run
        for quantity, value in (("observation", next_obs), ("reward", reward)):
            if not np.all(np.isfinite(np.asarray(value, dtype=np.float64))):
                self.fail(
                    quantity, run.step + 1, f"from {run.config.env}: {value}",
                    transition={"obs": run.obs, "action": action, "reward": reward,
                                "next_obs": next_obs},
                )  # fmt: skip

    def check_evaluation(self, evaluation: dict[str, float]) -> None:
        for name, value in evaluation.items():
            if not math.isfinite(value):
                self.fail(name, self.run.step, "in the greedy evaluation")

    def check_stats(self, stats: dict[str, float]) -> None:
        """The learner's averages (``peek_stats``); a bad one is dated to the first update
        whose sums were not finite."""
        bad = [name for name in STAT_NAMES if not math.isfinite(stats.get(name, 0.0))]
        if not math.isfinite(stats.get("alpha", 0.0)):
            bad.append("alpha")
        if not bad:
            return
        step, updates = self.run.step, self.run.learner.stats.env_steps
        first = step - updates + 1 + int(self.finite_updates.item())
        self.fail(bad[0], first, f"in the learner's update (non-finite: {', '.join(bad)}; "
                  f"detected at step {step})", learner_stats=stats)  # fmt: skip

    def check_finite(self) -> None:
        """Raise :class:`NonFiniteError` (writing ``nonfinite.json``) if the learner's running
        statistics or any network parameter hold a NaN or inf. Run before every checkpoint."""
        learner = self.run.learner
        if learner.stats.env_steps:
            self.check_stats(learner.peek_stats(self.run.index))
        params = self._parameters()
        flags = torch.stack([torch.isfinite(t).all() for t in params.values()]).cpu().tolist()
        bad = [name for name, ok in zip(params, flags, strict=True) if not ok]
        if bad:
            self.fail(f"parameter {bad[0]}", self.run.step,
                      f"({len(bad)} tensor(s) hold NaN or inf: "
                      f"{', '.join(bad[:5])}{' ...' if len(bad) > 5 else ''})")  # fmt: skip

    # --- the report --------------------------------------------------------------------------

    def fail(
        self,
        quantity: str,
        step: int,
        detail: str,
        *,
        transition: dict[str, Any] | None = None,
        learner_stats: dict[str, float] | None = None,
    ) -> NoReturn:
        """Stop the run: write the debugging report and raise :class:`NonFiniteError`."""
        run = self.run
        report: dict[str, Any] = {
            "quantity": quantity,
            "step": step,
            "detected_at_step": run.step,
            "detail": detail,
            "env": run.config.env,
            "last_checkpoint": run.last_checkpoint and str(run.last_checkpoint),
        }
        if learner_stats is not None:
            report["learner_stats"] = learner_stats
            report["learner_updates_in_window"] = run.learner.stats.env_steps
        if transition is not None:
            report["transition"] = {k: _summary(v) for k, v in transition.items()}
        report.update(_safe(self._diagnostics))
        where = ""
        if self.run_dir is not None:
            path = self.run_dir / NONFINITE_REPORT
            try:
                atomic_write_bytes(path, json.dumps(_json_safe(report), indent=2).encode())
                where = f"; batch and parameter statistics in {path}"
            except OSError as exc:
                where = f"; could not write {path}: {exc}"
        kept = (
            f"the last good checkpoint, {run.last_checkpoint}, is untouched"
            if run.last_checkpoint is not None
            else "no checkpoint was written"
        )
        raise NonFiniteError(f"non-finite {quantity} at step {step} {detail}; the run was "
                             f"stopped and {kept}{where}")  # fmt: skip

    def _parameters(self) -> dict[str, torch.Tensor]:
        return self.run.learner.seed_parameters(self.run.index)

    def _diagnostics(self) -> dict[str, Any]:
        """Statistics of the parameters, of the replay contents and of one probe minibatch
        (the batch that failed is not kept; a fresh uniform one from the same replay is)."""
        run, buffer = self.run, self.run.buffer
        out: dict[str, Any] = {
            "parameters": {name: _summary(t) for name, t in self._parameters().items()}
        }
        size = buffer.size
        out["replay"] = {"size": size}
        if size:
            for name, tensor in buffer.fields().items():
                out["replay"][name] = _summary(tensor[:size])
        if size and run.step >= run.config.learning_starts:
            with torch.no_grad():
                batch = buffer.sample(min(run.config.batch_size, size))
                probe: dict[str, Any] = {
                    name: _summary(getattr(batch, name))
                    for name in ("obs", "act", "reward", "next_obs", "terminated")
                }
                learner = run.learner.lone(run.index, run.config)  # this run's networks
                n = learner.num_critics
                probe["q"] = _summary(
                    learner.critic(batch.obs, batch.act.unsqueeze(0).expand(n, -1, -1))
                )
                probe["target_y"] = _summary(learner.targets(batch)[0])
                out["probe_batch"] = probe
        return out


def _summary(value: Any) -> Any:
    """min/max/mean over the finite entries of an array, and how many are NaN or inf."""
    t = torch.as_tensor(np.asarray(value.detach().cpu() if torch.is_tensor(value) else value,
                                   dtype=np.float64))  # fmt: skip
    finite = t[torch.isfinite(t)]
    return {
        "shape": list(t.shape),
        "nan": int(torch.isnan(t).sum()),
        "inf": int(torch.isinf(t).sum()),
        "min": float(finite.min()) if finite.numel() else None,
        "max": float(finite.max()) if finite.numel() else None,
        "mean": float(finite.mean()) if finite.numel() else None,
    }


def _safe(fn: Any) -> dict[str, Any]:
    # The report must never hide the error it reports.
    try:
        result: dict[str, Any] = fn()
        return result
    except Exception as exc:
        return {"diagnostics_error": repr(exc)}


def _json_safe(value: Any) -> Any:
    """Strict JSON: NaN and inf become the strings "nan", "inf", "-inf"."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


# --- the stop signals ----------------------------------------------------------------------


class StopSignals:
    """While entered, SIGINT/SIGTERM set :attr:`signum`: the loop finishes its step,
    checkpoints and stops. A second signal raises KeyboardInterrupt at once (the last
    checkpoint stays valid). Outside the main thread no handler can be set, and none is."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StopSignals:
        self.signum = None
        if threading.current_thread() is not threading.main_thread():
            return self

        def handler(signum: int, frame: FrameType | None) -> None:
            if self.signum is not None:
                raise KeyboardInterrupt
            self.signum = signum

        for signum in STOP_SIGNALS:
            self._previous[signum] = signal.signal(signum, handler)
        return self

    def __exit__(self, *exc: object) -> None:
        for signum, old in self._previous.items():
            signal.signal(signum, old)
        self._previous = {}


def interruption(signum: int, run: RunState, run_dir: Path | None) -> TrainingInterrupted:
    """The error that ends a run stopped by ``signum``, saying how to resume it (the
    checkpoint of the current step is already written when there is a run directory)."""
    name = signal.Signals(signum).name
    step = run.step
    if run_dir is None:
        return TrainingInterrupted(
            f"stopped by {name} at step {step}; nothing was saved (no run directory)",
            signum=signum, step=step,
        )  # fmt: skip
    command = f"idsrl train --resume {shlex.quote(str(run_dir))}"
    return TrainingInterrupted(
        f"stopped by {name} at step {step}/{run.config.steps}; checkpoint written to "
        f"{run.last_checkpoint}. Resume with: {command}",
        signum=signum, step=step, checkpoint=str(run.last_checkpoint),
    )  # fmt: skip
