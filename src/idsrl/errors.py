"""Exceptions that carry a user-facing message (the CLI prints them without a traceback)."""

from __future__ import annotations

import functools
from typing import Any


class IdsrlError(Exception):
    """Base class of every error idsrl raises on purpose."""


class ConfigError(IdsrlError, ValueError):
    """An invalid configuration or command-line value."""


class EnvError(IdsrlError, ValueError):
    """An environment that idsrl cannot train on (unknown id, discrete actions, ...)."""


class CheckpointError(IdsrlError):
    """A checkpoint that is missing, truncated or corrupt."""


class NonFiniteError(IdsrlError, FloatingPointError):
    """A NaN or inf appeared in a loss, a Q value or an observation."""


class TrainingInterrupted(IdsrlError):
    """SIGINT or SIGTERM stopped a run after its current step (and, with a run directory,
    after writing a checkpoint). ``exit_code`` is ``128 + signum`` (130 or 143)."""

    def __init__(
        self, message: str, *, signum: int, step: int, checkpoint: str | None = None
    ) -> None:
        super().__init__(message)
        self.signum = signum
        self.step = step
        self.checkpoint = checkpoint

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    def __reduce__(self) -> tuple[Any, ...]:
        # Picklable (a process pool returns it from a worker): the fields are keyword-only.
        rebuild = functools.partial(
            TrainingInterrupted, signum=self.signum, step=self.step, checkpoint=self.checkpoint
        )
        return (rebuild, (str(self),))
