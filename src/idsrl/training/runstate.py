"""The run state: everything a checkpoint holds, how it is saved, and how it is restored.

A checkpoint (see :mod:`idsrl.training.checkpoint` for the file format) is the dict of
:meth:`RunState.state_dict`: the config, the step, the learner and the replay buffer (their
own ``state_dict``), the warm-up actions' rng, the training episode in progress, the last
observation, the training returns (as the env gives them, and dense), the metrics rows, the
training wall time, the host sums of the learner's statistics since the last row and, under
``action_noise='pink'``, the pink noise (its generator, the episode's sequence and the
position in it; :class:`idsrl.core.noise.PinkActionNoise`). A MuJoCo env cannot be pickled, so the
episode is kept as its reset (seed and the env's rng state) and its actions, and a resume
replays them (:meth:`RunState.restore`), checking that the env lands on the saved
observation.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from idsrl.algo.config import Config, to_json_dict
from idsrl.algo.learner import EnsembleLearner
from idsrl.core.buffer import ReplayBuffer
from idsrl.core.noise import make_action_noise, noise_streams
from idsrl.core.seeding import int_seed, numpy_generator
from idsrl.errors import CheckpointError, ConfigError, EnvError
from idsrl.training.checkpoint import load_latest, quarantine_newer, save_checkpoint
from idsrl.training.evaluation import MEAN_STATS, HostStats
from idsrl.training.records import METRIC_FIELDS


@dataclass
class EpisodeState:
    """What is needed to rebuild the current training episode after a resume."""

    reset_seed: int | None
    rng_state: dict[str, Any]
    actions: list[np.ndarray] = field(default_factory=list)
    ret: float = 0.0
    #: The dense return so far (the env's own reward before sparsification). NaN by default:
    #: an episode pickled before this field existed has lost its earlier dense rewards.
    dense_ret: float = math.nan


class RunState:
    """The state of one run that a checkpoint holds; the env, learner and buffer are shared
    with the trainer, which steps, updates and fills them. The run is seed ``index`` of the
    (seed-batched) learner; its checkpoint holds that seed's part, in a lone run's format
    (:meth:`EnsembleLearner.state_dict`)."""

    def __init__(
        self,
        config: Config,
        env: gym.Env[Any, Any],
        learner: EnsembleLearner,
        buffer: ReplayBuffer,
        index: int = 0,
    ) -> None:
        self.config, self.env, self.learner, self.buffer = config, env, learner, buffer
        self.index = index
        self.rng = numpy_generator(config.seed, "warmup")  # warm-up actions
        self.step = 0
        self.train_returns: list[float] = []
        self.train_dense_returns: list[float] = []  # the same episodes' dense returns
        self.metrics: list[dict[str, float]] = []
        self.elapsed = 0.0  # training wall time, summed over resumes
        self.stats = HostStats()
        self.last_checkpoint: Path | None = None
        self.obs: np.ndarray
        # Pink behaviour noise (None under white noise): a new sequence with every episode.
        act_dim = int(np.prod(env.action_space.shape or (1,)))
        assert config.explore is not None and config.num_members is not None
        streams = noise_streams(config.explore, config.num_members, config.candidates_per_actor)
        self.action_noise = make_action_noise(
            config.action_noise, config.seed, env, act_dim, streams
        )
        self.episode = self._start_episode(reset_seed=int_seed(config.seed, "env"))

    # --- episodes --------------------------------------------------------------------------

    def _start_episode(self, reset_seed: int | None) -> EpisodeState:
        state = EpisodeState(
            reset_seed,
            copy.deepcopy(dict(self.env.unwrapped.np_random.bit_generator.state)),
            dense_ret=0.0,
        )
        self.obs, _ = self.env.reset(seed=reset_seed)
        if self.action_noise is not None:
            self.action_noise.new_episode()
        return state

    def advance(
        self,
        env_action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        done: bool,
        dense_reward: float | None = None,
    ) -> None:
        """Count one env step of the training episode; a new one starts when it ``done``.
        ``dense_reward``: the env's reward before sparsification (``info["dense_reward"]``;
        None on a dense task, where it is ``reward``)."""
        self.episode.actions.append(env_action)
        self.episode.ret += reward
        self.episode.dense_ret += reward if dense_reward is None else dense_reward
        self.obs = next_obs
        self.step += 1
        if done:
            self.train_returns.append(self.episode.ret)
            self.train_dense_returns.append(self.episode.dense_ret)
            self.episode = self._start_episode(reset_seed=None)
        elif self.action_noise is not None:
            self.action_noise.advance()

    def _replay_episode(self, episode: EpisodeState, expected_obs: np.ndarray) -> None:
        """Rebuild the env mid-episode by replaying its actions from the recorded reset."""
        self.env.unwrapped.np_random.bit_generator.state = copy.deepcopy(episode.rng_state)
        self.obs, _ = self.env.reset(seed=episode.reset_seed)
        for action in episode.actions:
            self.obs, *_ = self.env.step(action)
        self.episode = episode
        if not np.allclose(self.obs, expected_obs, rtol=0, atol=1e-6):
            raise EnvError(
                f"{self.config.env} did not replay deterministically, so this run cannot be "
                "resumed exactly mid-episode"
            )

    # --- checkpoints -----------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        pink = self.action_noise
        noise = {} if pink is None else {"action_noise": pink.state_dict()}
        return {
            "config": to_json_dict(self.config),
            "step": self.step,
            "learner": self.learner.state_dict(self.index),
            "buffer": self.buffer.state_dict(),
            "rng": self.rng.bit_generator.state,
            "episode": self.episode,
            "obs": self.obs,
            "train_returns": self.train_returns,
            "train_dense_returns": self.train_dense_returns,
            "metrics": self.metrics,
            "elapsed": self.elapsed,
            "host_stats": self.stats.sums,
            "stat_weight": self.stats.weight,
            **noise,
        }

    def save(self, run_dir: Path) -> Path:
        """Write the checkpoint of the current step (the caller checks it is finite)."""
        self.last_checkpoint = save_checkpoint(run_dir, self.step, self.state_dict())
        return self.last_checkpoint

    def at_checkpoint(self) -> bool:
        """Whether the last checkpoint written (or resumed from) is of the current step."""
        last = self.last_checkpoint
        return last is not None and int(last.stem.split("-")[-1]) == self.step

    def restore(
        self, run_dir: Path | None, loaded: tuple[dict[str, Any], Path] | None = None
    ) -> None:
        """Continue from the newest readable checkpoint of ``run_dir`` (or ``loaded``, one
        already read by :func:`load_latest`, with its file); newer, unreadable ones are set
        aside (:func:`quarantine_newer`)."""
        if run_dir is None:
            raise ConfigError("resuming needs the run directory (--out or --resume DIR)")
        state, path = load_latest(run_dir) if loaded is None else loaded
        quarantine_newer(run_dir, path)
        self.last_checkpoint = path
        self.learner.load_state_dict(state["learner"], self.index)
        self.buffer.load_state_dict(state["buffer"])
        self.rng.bit_generator.state = state["rng"]
        self.step = int(state["step"])
        self.train_returns = list(state["train_returns"])
        # A checkpoint from before dense training returns were kept: NaN for its episodes.
        missing = [math.nan] * len(self.train_returns)
        self.train_dense_returns = list(state.get("train_dense_returns", missing))
        # An end-of-run row off the eval grid is superseded by the continued run's rows.
        every = self.config.eval_every
        # Rows of a run written before some columns existed get NaN in them: metrics.csv is
        # rewritten with every column of METRIC_FIELDS.
        self.metrics = [
            {name: float(m.get(name, math.nan)) for name in METRIC_FIELDS}
            for m in state["metrics"]
            if int(m["step"]) % every == 0
        ]
        self.elapsed = float(state["elapsed"])
        sums, weight = dict(state["host_stats"]), float(state["stat_weight"])
        if weight:  # a statistic newer than the checkpoint lacks its earlier steps: NaN
            sums.update({name: math.nan for name in MEAN_STATS if name not in sums})
        self.stats = HostStats(sums, weight)
        if self.action_noise is not None:
            if "action_noise" not in state:
                raise CheckpointError(
                    f"{path} holds no pink action noise state, so this action_noise='pink' "
                    "run cannot be resumed exactly"
                )
            self.action_noise.load_state_dict(state["action_noise"])
        self._replay_episode(state["episode"], state["obs"])
