"""What the acting rule chose, and whether the policies collapsed (issue 13): running sums.

:class:`ActingStats` sums, on the device, one vector of diagnostics per behaviour step of the
training loop (:func:`idsrl.algo.acting.explore_action` with ``training=True``), and counts those
steps on the host: no host sync per step. The learner reads the sums with its once-per-window
sync (:meth:`EnsembleLearner.peek_stats`) and checkpoints them. :class:`RunningScale` is the
running Q scale ``s`` of ``--ids-scale sigma`` (the eq. 6 variant of
:func:`idsrl.core.formulas.scale_free_ids_scores`). The README's metrics.csv table defines every
column.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

from idsrl.algo.config import Config
from idsrl.core import formulas as fm

#: Averaged over the window's behaviour steps after ``learning_starts`` (every algorithm).
#: ``member_spread`` (last) applies only where N > 1.
POLICY_FIELDS = ("policy_entropy", "policy_std", "action_abs", "action_sign_repeat",
                 "member_spread")  # fmt: skip
#: Averaged over the window's IDS or UCB steps. The first six apply to both rules, the
#: ``ids_`` ones to IDS only, ``ids_scale`` only under ``--ids-scale sigma`` and
#: ``pick_uniform_share`` only under ``--uniform-candidates M`` (M > 0).
CHOICE_FIELDS = (
    "pick_lcb_share", "pick_sigma_share", "pick_mean_share", "cand_sigma", "cand_abs_mu",
    "pick_repeat_share", "ids_delta2", "ids_delta2_all", "ids_info", "ids_info_all", "ids_scale",
    "pick_uniform_share",
)  # fmt: skip
#: The steps each group averages over, also columns of metrics.csv.
COUNTS = ("policy_steps", "choice_steps")
#: The metrics.csv columns of this module, in order.
COLUMNS = ("policy_steps", *POLICY_FIELDS, "choice_steps", *CHOICE_FIELDS)
#: Each averaged column and the count it averages over.
WEIGHT_OF = {
    **{name: "policy_steps" for name in POLICY_FIELDS},
    **{name: "choice_steps" for name in CHOICE_FIELDS},
}


def _applying(config: Config) -> tuple[int, tuple[str, ...]]:
    """How many leading :data:`POLICY_FIELDS` apply to this config, and which
    :data:`CHOICE_FIELDS`, in their order (the others are NaN)."""
    policy = len(POLICY_FIELDS) - (1 if config.num_members == 1 else 0)
    if config.explore == "ids":
        absent = {"ids_scale"} if config.ids_scale != "sigma" else set()
        if config.uniform_candidates == 0:
            absent.add("pick_uniform_share")
        choice = tuple(name for name in CHOICE_FIELDS if name not in absent)
    elif config.explore == "ucb":
        choice = CHOICE_FIELDS[:6]
    else:
        choice = ()
    return policy, choice


class ActingStats:
    """Running sums of the behaviour steps' diagnostics, on the device, with host counts,
    and the last executed action and pick's source (``action_sign_repeat``,
    ``pick_repeat_share``), which outlive a window: :meth:`next_window`."""

    def __init__(self, config: Config, device: torch.device) -> None:
        self.policy_len, self.choice_names = _applying(config)
        self.choice_len = len(self.choice_names)
        self.policy = torch.zeros(self.policy_len, device=device)
        self.choice = torch.zeros(self.choice_len, device=device)
        self.policy_steps = 0
        self.choice_steps = 0
        # -1 and None: no pick, no action yet (the run's first step repeats nothing).
        self.last_source = torch.full((), -1, dtype=torch.long, device=device)
        self.last_action: Tensor | None = None

    def sign_repeats(self, action: Tensor) -> Tensor:
        """The share of the executed ``action``'s dimensions whose sign is the previous
        behaviour step's (0.0 at the first step); remembers ``action`` (a reference: acting
        never writes into the actions it returns). On the device."""
        last, self.last_action = self.last_action, action
        if last is None:
            return torch.zeros((), dtype=action.dtype, device=action.device)
        return (torch.sign(action) == torch.sign(last)).to(action.dtype).mean()

    def repeats(self, source: Tensor) -> Tensor:
        """True if this choice step's pick came from the same source as the previous one's
        (a member's candidates, or the uniform ones); remembers ``source``. On the device:
        no host sync."""
        same, self.last_source = source == self.last_source, source
        return same

    def next_window(self, config: Config) -> ActingStats:
        """Empty sums for the next metrics window, keeping the last pick's source, so that a
        window's first step is compared with the step before it."""
        fresh = ActingStats(config, self.policy.device)
        fresh.last_source, fresh.last_action = self.last_source, self.last_action
        return fresh

    def add_policy(self, values: Tensor) -> None:
        """One behaviour step's values of the applying :data:`POLICY_FIELDS`."""
        assert values.shape == (self.policy_len,), values.shape
        self.policy += values
        self.policy_steps += 1

    def add_choice(self, values: Tensor) -> None:
        """One IDS or UCB step's values of the applying :data:`CHOICE_FIELDS`."""
        assert values.shape == (self.choice_len,), values.shape
        self.choice += values
        self.choice_steps += 1

    def sums(self) -> Tensor:
        """Every sum as one vector, for the caller's single host sync."""
        return torch.cat([self.policy, self.choice])

    def averages(self, sums: list[float]) -> dict[str, float]:
        """The columns from :meth:`sums` read on the host: means over each group's steps,
        NaN where a field does not apply or no step was taken, and the two counts."""
        out: dict[str, float] = {"policy_steps": float(self.policy_steps),
                                 "choice_steps": float(self.choice_steps)}  # fmt: skip
        policy = dict(zip(POLICY_FIELDS, sums[: self.policy_len], strict=False))
        choice = dict(zip(self.choice_names, sums[self.policy_len :], strict=True))
        for names, values, steps in ((POLICY_FIELDS, policy, self.policy_steps),
                                     (CHOICE_FIELDS, choice, self.choice_steps)):  # fmt: skip
            for name in names:
                applies = name in values and steps > 0
                out[name] = values[name] / steps if applies else math.nan
        return out

    def state_dict(self) -> dict[str, Any]:
        last_action = None if self.last_action is None else self.last_action.cpu()
        return {"policy": self.policy.cpu(), "choice": self.choice.cpu(),
                "policy_steps": self.policy_steps, "choice_steps": self.choice_steps,
                "last_source": self.last_source.cpu(), "last_action": last_action}  # fmt: skip

    def load_state_dict(self, state: dict[str, Any]) -> None:
        device = self.policy.device
        self.policy = state["policy"].to(device)
        self.choice = state["choice"].to(device)
        self.policy_steps = int(state["policy_steps"])
        self.choice_steps = int(state["choice_steps"])
        if "last_source" in state:  # checkpoints before pick_repeat_share: no pick yet
            self.last_source = state["last_source"].to(device)
        last = state.get("last_action")
        self.last_action = None if last is None else last.to(device)


class RunningScale:
    """``s`` of ``--ids-scale sigma``: the running mean (:func:`fm.running_mean_update`) of
    the candidates' mean sigma over the IDS steps of training, floored, on the device."""

    def __init__(self, config: Config, device: torch.device) -> None:
        self.horizon, self.floor = config.ids_scale_horizon, config.ids_scale_floor
        self.mean = torch.zeros((), device=device)
        self.count = 0

    def update(self, value: Tensor) -> Tensor:
        """Count one training step's mean candidate sigma ``value``; return the new ``s``."""
        self.count += 1
        self.mean = fm.running_mean_update(self.mean, value, self.count, self.horizon)
        return self.mean.clamp_min(self.floor)

    def peek(self, value: Tensor) -> Tensor:
        """``s`` for a step outside training (nothing changes): the running value, or this
        step's ``value`` before the first training step."""
        return (self.mean if self.count else value).clamp_min(self.floor)

    def state_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.cpu(), "count": self.count}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.mean = state["mean"].to(self.mean.device)
        self.count = int(state["count"])
