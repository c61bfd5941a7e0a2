"""Pink (1/f) action noise: the correlated-noise control of the exploration study.

Eberhard et al., "Pink Noise Is All You Need: Colored Noise Exploration in Deep
Reinforcement Learning" (ICLR 2023): SAC whose behaviour action at step t of an episode is
``tanh(mean + std * eps_t)``, where ``eps`` is, per action dimension, a Gaussian sequence
over the episode with power spectrum ``∝ 1/f`` (exponent beta = 1) and unit variance at
every step, instead of i.i.d. ``N(0, 1)`` draws. A new sequence starts with every episode.

The sequences are drawn by :func:`powerlaw_sequences`, the FFT method of Timmer and Koenig
(1995) that the paper's code uses through the ``colorednoise`` package, here in a few lines
of our own with the exact per-step normalisation (see there), from a NumPy generator on the
run's ``action_noise`` stream (:mod:`idsrl.core.seeding`). A sequence is as long
as the env's episodes (its time limit, e.g. 200 steps on Pendulum-v1, 999 on
MountainCarContinuous-v0; :data:`DEFAULT_LENGTH` where the env has none); an episode that
outlasts it goes on with a fresh sequence.

:class:`PinkActionNoise` is part of a run's state (:class:`idsrl.training.runstate.RunState` holds
one per run and advances it with every env step, the warm-up's too; its generator state,
the current sequence and the position in it are checkpointed), so a resumed run continues
on exactly the numbers the uninterrupted one draws, and every seed of ``--seeds`` draws its
own, its lone run's.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from idsrl.core.seeding import numpy_generator

#: The power-law exponent beta of the spectrum ``S(f) ∝ 1 / f**beta``: 1 is pink noise.
PINK_EXPONENT = 1.0
#: The length of a sequence where the env has no time limit.
DEFAULT_LENGTH = 1000


def episode_length(env: gym.Env[Any, Any]) -> int:
    """The env's episode length: its time limit (``spec.max_episode_steps``, e.g. 200 for
    Pendulum-v1), or :data:`DEFAULT_LENGTH` where it has none."""
    spec = getattr(env, "spec", None)
    steps = None if spec is None else spec.max_episode_steps
    return int(steps) if steps else DEFAULT_LENGTH


def powerlaw_sequences(
    rng: np.random.Generator, length: int, dims: int, exponent: float = PINK_EXPONENT
) -> np.ndarray:
    """``dims`` independent Gaussian sequences of ``length`` steps with power spectrum
    ``∝ 1 / f**exponent`` and variance 1 at every step, as ``[length, dims]`` float64 (row
    t: every dimension's value at step t). ``exponent`` 0 is white noise.

    Timmer and Koenig's method, as :func:`colorednoise.powerlaw_psd_gaussian` (2.2.0)
    implements it and draws it from ``rng``: a Gaussian Fourier coefficient of standard
    deviation ``max(f, 1/length) ** (-exponent / 2)`` per frequency ``f`` of
    ``rfftfreq(length)`` (real ones, of ``sqrt(2)`` times that, at f = 0 and 1/2), then the
    inverse real FFT. It differs from colorednoise in the scale only: colorednoise divides
    by a standard deviation that leaves out the f = 0 term (and half the f = 1/2 one), so
    its values have variance ~1.07 at every step for 1000 steps of pink noise (~1.10 for
    200); here the divisor is the exact per-step standard deviation, with every term.
    """
    freqs = np.fft.rfftfreq(length)  # [F], F = length // 2 + 1
    scale = np.maximum(freqs, 1.0 / length) ** (-exponent / 2.0)
    real = rng.normal(scale=scale, size=(dims, len(freqs)))
    imag = rng.normal(scale=scale, size=(dims, len(freqs)))
    # y_t = (c_0 + 2 sum_k Re(c_k e^{2 pi i k t / T}) + c_{T/2} (-1)^t) / T: the f = 0 and
    # (T even) f = 1/2 coefficients are real, with sqrt(2) to keep their magnitude; each
    # term's share of the variance of y_t is (its multiplicity) * scale**2 / T**2.
    weight = np.full(len(freqs), 4.0)
    weight[0] = 2.0
    imag[:, 0] = 0.0
    real[:, 0] *= np.sqrt(2.0)
    if length % 2 == 0 and length > 1:
        weight[-1] = 2.0
        imag[:, -1] = 0.0
        real[:, -1] *= np.sqrt(2.0)
    std = np.sqrt(np.sum(weight * scale**2)) / length
    out = np.fft.irfft(real + 1j * imag, n=length, axis=-1) / std
    return np.ascontiguousarray(out.T)


class PinkActionNoise:
    """The pink noise of one run's behaviour actions: one sequence per episode, one value
    per step and action dimension (see the module docstring). Call :meth:`new_episode` at
    every episode start, the first one's too (it draws nothing before that)."""

    def __init__(
        self, seed: int, act_dim: int, length: int, exponent: float = PINK_EXPONENT
    ) -> None:
        if length < 1:
            raise ValueError(f"a noise sequence needs at least one step, got {length}")
        self.act_dim, self.length, self.exponent = act_dim, length, exponent
        self.rng = numpy_generator(seed, "action_noise")
        self.sequence = np.zeros((length, act_dim))
        self.position = 0

    def new_episode(self) -> None:
        """Draw the sequence of a new episode and stand at its first step."""
        self.sequence = powerlaw_sequences(self.rng, self.length, self.act_dim, self.exponent)
        self.position = 0

    def current(self) -> np.ndarray:
        """The noise of the current step of the episode, ``[act_dim]`` (draws nothing)."""
        return self.sequence[self.position]

    def advance(self) -> None:
        """Go to the episode's next step; past the sequence's end, on a fresh sequence."""
        self.position += 1
        if self.position == self.length:
            self.new_episode()

    def state_dict(self) -> dict[str, Any]:
        return {
            "rng": self.rng.bit_generator.state,
            "sequence": self.sequence.copy(),
            "position": self.position,
            "exponent": self.exponent,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        sequence = np.asarray(state["sequence"], dtype=np.float64)
        if sequence.shape != (self.length, self.act_dim):
            raise ValueError(
                f"the saved action noise is a {sequence.shape} sequence; this run's is "
                f"{(self.length, self.act_dim)} (another env or time limit)"
            )
        self.rng.bit_generator.state = state["rng"]
        self.sequence = sequence.copy()
        self.position = int(state["position"])
        self.exponent = float(state["exponent"])


def noise_streams(explore: str, num_members: int, candidates_per_actor: int) -> int:
    """How many action-sized noise sequences a behaviour step of the rule ``explore`` uses:
    1 for ``'sample'`` (the chosen member samples with it), one per candidate for the rules
    that choose among candidates: N for ``'ucb'``, k*N for ``'ids'``."""
    if explore == "sample":
        return 1
    if explore == "ucb":
        return num_members
    if explore == "ids":
        return num_members * candidates_per_actor
    raise ValueError(f"unknown exploration rule {explore!r}")


def make_action_noise(
    action_noise: str | None,
    seed: int,
    env: gym.Env[Any, Any],
    act_dim: int,
    streams: int = 1,
) -> PinkActionNoise | None:
    """The run's pink noise under ``config.action_noise == "pink"``, ``streams`` sequences of
    ``act_dim`` dimensions each (:func:`noise_streams`; stream-major in a step's values);
    None for white noise (the learner's i.i.d. draws, as before). One stream draws exactly
    what the single sequence of ``sac-pink`` always drew."""
    if action_noise != "pink":
        return None
    if streams < 1:
        raise ValueError(f"pink noise needs at least one stream, got {streams}")
    return PinkActionNoise(seed, streams * act_dim, episode_length(env))


def noise_tensor(noises: list[PinkActionNoise | None], device: torch.device) -> Tensor | None:
    """The current step's noise of every run (seed ``i``'s in row ``i``) as a float32
    ``[S, streams * act_dim]`` tensor on ``device``, what
    :func:`idsrl.algo.acting.explore_actions` takes; None when the runs act with white noise."""
    if all(n is None for n in noises):
        return None
    rows = []
    for n in noises:
        if n is None:
            raise ValueError("either every seed acts with pink noise or none does")
        rows.append(n.current())
    return torch.as_tensor(np.stack(rows), dtype=torch.float32, device=device)
