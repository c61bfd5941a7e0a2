"""The one ensemble learner. IDS, SAC, REDQ and SUNRISE differ only in its configuration.

Learning only: targets, losses and optimizer steps (SPEC §3-§5). Choosing actions lives in
:mod:`idsrl.algo.acting`, the environment loop in :mod:`idsrl.training.trainer`.

A learner holds S >= 1 independent runs (``seeds``: one per seed, as ``idsrl train --seeds``
trains them; a lone run is S = 1): every network has ``S * N`` members along its leading
axis, so a layer is one batched matmul for all of them, while each seed keeps its own random
streams (initial weights, noise, target subsets, UTD coins, from generators seeded as its
lone run's), its own temperatures and its own optimizer state (:class:`SlotAdam`). A seed's
computation never reads another seed's numbers. Batches carry a leading seed axis: ``obs``
``[S, B, obs]``, ``reward`` ``[S, B]``, ``mask`` ``[S, N, B]``; a batch without it is one
seed's.

The learner is laid out in rooms, each a module that uses only this class's public
attributes: the ensemble's state and seed packing (here), the targets
(:mod:`idsrl.algo.targets`), the critic, actor and temperature updates
(:mod:`idsrl.algo.updates`), the fixed and dynamic UTD step (:mod:`idsrl.algo.utd`), the
running statistics (:mod:`idsrl.algo.learner_stats`) and the one persistence format
(:mod:`idsrl.algo.persistence`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import Tensor

from idsrl.algo import persistence
from idsrl.algo.acting_stats import ActingStats, RunningScale
from idsrl.algo.config import Config
from idsrl.algo.learner_stats import UpdateStats
from idsrl.algo.targets import bellman_targets
from idsrl.algo.updates import actor_update, critic_update
from idsrl.algo.utd import SeedSampler, learn_step
from idsrl.core import formulas as fm
from idsrl.core.buffer import Batch, ReplayBuffer, SeedReplay
from idsrl.core.nets import EnsembleActor, EnsembleCritic
from idsrl.core.optim import SlotAdam
from idsrl.core.precision import resolve_matmul_dtype
from idsrl.core.seeding import torch_generator

__all__ = ["EnsembleLearner", "SeedSampler", "UpdateStats"]


class EnsembleLearner:
    """Actor, critic and target-critic ensembles of S seeds, with per-member temperatures.

    ``seeds``: the S runs (default: the one run of ``config.seed``). Seed ``s`` owns members
    ``s*N ... s*N + N - 1`` of the actor and critics ``s*E ... s*E + E - 1``.
    """

    def __init__(
        self,
        config: Config,
        obs_dim: int,
        act_dim: int,
        device: torch.device,
        seeds: Sequence[int] | None = None,
    ) -> None:
        assert config.num_members is not None and config.critics_per_member is not None
        self.config, self.device = config, device
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.seeds = [config.seed] if seeds is None else list(seeds)
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds must be distinct and at least one, got {self.seeds}")
        self.s, self.n, self.per = len(self.seeds), config.num_members, config.critics_per_member
        self.num_critics = self.n * self.per
        self.target_entropy = (
            float(-act_dim) if config.target_entropy is None else config.target_entropy
        )
        self.actor, self.critic, self.target_critic = self._networks()
        self.log_alpha = torch.full(
            (self.s * self.n,), float(torch.tensor(config.init_alpha).log()), device=device
        ).requires_grad_(True)
        self.actor_opt = SlotAdam(list(self.actor.parameters()), self.s, config.actor_lr)
        # The trained part of the critics only (not the fixed priors).
        self.critic_opt = SlotAdam(list(self.critic.net.parameters()), self.s, config.critic_lr)
        self.alpha_opt = SlotAdam([self.log_alpha], self.s, config.alpha_lr)
        # Noise for actions, target subsets and the dynamic-UTD coin, on the learner's
        # device: one generator per seed, its ``noise`` stream (as that seed's lone run).
        self.generators = [torch_generator(seed, "noise", device) for seed in self.seeds]
        self.generator = self.generators[0]
        # Member index of every critic of a seed (member-major order).
        self.critic_member = torch.arange(self.n, device=device).repeat_interleave(self.per)
        # First critic of every member, [N, 1]: own-pool subsets index from it.
        self.member_first_critic = (torch.arange(self.n, device=device) * self.per).unsqueeze(1)
        # Offsets of every seed's first member and first critic, [S, 1].
        self.seed_first_member = (torch.arange(self.s, device=device) * self.n).unsqueeze(1)
        self.seed_first_critic = self.seed_first_member * self.per
        self.stats = UpdateStats.zeros(self.s, device)
        # Index tensors of subsets of seeds (blocks), kept so a partial update allocates none.
        self._block_index: dict[tuple[tuple[int, ...], int], Tensor] = {}
        # Diagnostics of the behaviour steps, and the running Q scale of --ids-scale sigma:
        # acting (idsrl.algo.acting) writes them, peek_stats reads the one and checkpoints
        # both. One of each per seed.
        self.seed_acting = [ActingStats(config, device) for _ in self.seeds]
        self.seed_scales = [RunningScale(config, device) for _ in self.seeds]
        # The network passes of the updates, torch.compile'd with ``config.compile`` (acting,
        # at batch 1, stays eager). The compiled wrappers share the modules' parameters.
        self.actor_fn: Callable[..., Any] = self.actor
        self.critic_fn: Callable[..., Any] = self.critic
        self.target_fn: Callable[..., Any] = self.target_critic
        if config.compile:
            self.actor_fn = torch.compile(self.actor, dynamic=False)
            self.critic_fn = torch.compile(self.critic, dynamic=False)
            self.target_fn = torch.compile(self.target_critic, dynamic=False)

    def _networks(self) -> tuple[EnsembleActor, EnsembleCritic, EnsembleCritic]:
        """The actor, critic and target critic of all seeds, each seed's initial weights (and
        critic priors, Config.critic_prior_scale) its lone run's: actor, then critic, from
        the seed's ``weights`` stream, priors from its ``critic_prior`` stream."""
        c, device = self.config, self.device
        low: torch.dtype = getattr(torch, resolve_matmul_dtype(c.matmul_dtype, device))
        ref, beta, hidden = c.compile, c.critic_prior_scale, c.hidden_sizes
        obs_dim, act_dim = self.obs_dim, self.act_dim
        actors, critics = [], []
        for seed in self.seeds:
            init = torch_generator(seed, "weights")
            prior = torch_generator(seed, "critic_prior") if beta > 0 else None
            actors.append(EnsembleActor(self.n, obs_dim, act_dim, hidden, init, low, ref))
            critics.append(EnsembleCritic(self.num_critics, obs_dim, act_dim, hidden, init,
                                          low, True, ref, beta, prior))  # fmt: skip
        # The whole critic of several seeds and the target critic load their weights (and
        # priors) from the critics above: their own initial draws are overwritten.
        spare = torch.Generator().manual_seed(0)
        n, e = self.s * self.n, self.s * self.num_critics
        if self.s == 1:
            actor, critic = actors[0], critics[0]
        else:
            actor = EnsembleActor(n, obs_dim, act_dim, hidden, spare, low, ref)
            critic = EnsembleCritic(e, obs_dim, act_dim, hidden, spare, low, True, ref, beta,
                                    spare)  # fmt: skip
            for whole, parts in ((actor, actors), (critic, critics)):
                whole.load_state_dict({k: torch.cat([p.state_dict()[k] for p in parts])
                                       for k in whole.state_dict()})  # fmt: skip
        # No bfloat16 shadow for the target critics: Polyak changes them every critic update
        # and the ensemble target uses a subset of them, cast on the fly. The target's prior
        # is its online critic's (copied with the state dict; Polyak steps the trained
        # weights only), so its Q is f_target + beta * p.
        target = EnsembleCritic(e, obs_dim, act_dim, hidden, None, low, False, ref, beta, spare)
        target.load_state_dict(critic.state_dict())
        target.requires_grad_(False)
        return actor.to(device), critic.to(device), target.to(device)

    @property
    def acting_stats(self) -> ActingStats:
        """The acting diagnostics of the (first) seed."""
        return self.seed_acting[0]

    @property
    def running_scale(self) -> RunningScale:
        """The running Q scale of ``--ids-scale sigma`` of the (first) seed."""
        return self.seed_scales[0]

    # --- seed packing ------------------------------------------------------------------------

    def per_seed(self, x: Tensor, copies: int) -> Tensor:
        """``x`` ``[S, B, d]`` as the input of ``copies`` networks per seed, ``[S*copies, B,
        d]``; one seed's stays ``[1, B, d]`` (broadcast by the networks, no copy)."""
        if self.s == 1:
            return x
        return x.unsqueeze(1).expand(-1, copies, -1, -1).reshape(-1, *x.shape[1:])

    def seed_generators(self, rows: Sequence[int] | None) -> list[torch.Generator]:
        """The generators of the seeds at ``rows`` (all seeds' without)."""
        return self.generators if rows is None else [self.generators[i] for i in rows]

    def blocks(self, rows: Sequence[int], size: int) -> Tensor:
        """The indices of the ``size`` consecutive networks of each seed at ``rows`` in the
        ensemble's member axis (``size`` = N: actors; = E: critics), ``[len(rows) * size]``."""
        key = (tuple(rows), size)
        if key not in self._block_index:  # at most 2**S subsets: built once each, then reused
            first = torch.tensor(list(rows), device=self.device).unsqueeze(1) * size
            self._block_index[key] = (first + torch.arange(size, device=self.device)).flatten()
        return self._block_index[key]

    @staticmethod
    def active_rows(active: Sequence[bool] | None) -> list[int] | None:
        """The positions of the ``active`` seeds when some sit out; None when all step."""
        if active is None or all(active):
            return None
        return [i for i, on in enumerate(active) if on]

    def target_subset(self, size: int, rows: Sequence[int] | None = None) -> Tensor | None:
        """A random ``target_subset`` of ``range(size)`` per seed (of the seeds at ``rows``,
        whose generators alone draw), ``[S, M]``, or None when that is all of it.

        The min over the subset does not depend on its order, so a subset of everything is
        the whole pool (SAC's twin-min, SUNRISE): no draw, and no gather of target weights.
        """
        k = self.config.target_subset
        assert k is not None
        if k >= size:
            return None
        return torch.stack([
            torch.randperm(size, generator=g, device=self.device)[:k]
            for g in self.seed_generators(rows)
        ])  # fmt: skip

    # --- policy sampling ---------------------------------------------------------------------

    def sample_actions(
        self, obs: Tensor, rows: Sequence[int] | None = None
    ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """Reparameterised actions of every member: ``(a, pre_tanh, log_pi, mean, log_std)``.

        ``obs`` is ``[B, obs]`` (one seed) or ``[S, B, obs]``; ``a`` and the rest are ``[S*N,
        B, A]``, ``log_pi`` is ``[S*N, B]``. ``rows``: the positions of the seeds ``obs``
        holds (``[len(rows), B, obs]``), when not all of them; only those seeds' policies run
        and only their generators draw.
        """
        if obs.dim() == 3:
            obs = self.per_seed(obs, self.n)
        index = None if rows is None else self.blocks(rows, self.n)
        mean, log_std = self.actor_fn(obs, index)
        shape = (self.n, *mean.shape[1:])
        noise = torch.cat([
            torch.randn(shape, generator=g, device=self.device)
            for g in self.seed_generators(rows)
        ]) if self.s > 1 else torch.randn(mean.shape, generator=self.generator,
                                          device=self.device)  # fmt: skip
        pre_tanh = mean + log_std.exp() * noise
        log_pi = fm.squashed_gaussian_log_prob(pre_tanh, mean, log_std)
        return torch.tanh(pre_tanh), pre_tanh, log_pi, mean, log_std

    # --- learning (idsrl.algo.targets, idsrl.algo.updates, idsrl.algo.utd) -------------------

    def targets(self, batch: Batch) -> tuple[Tensor, Tensor | None]:
        """SPEC §3 targets ``y`` ``[S, N, B]`` and SUNRISE's backup weight ``[S, B]`` (or
        None) of a seed-axis batch; ``[N, B]`` and ``[B]`` for one seed's batch."""
        if batch.reward.dim() > 1:
            return bellman_targets(self, batch)
        y, weight = bellman_targets(self, _with_seed_axis(batch))
        return y[0], None if weight is None else weight[0]

    def update_critic(self, batch: Batch, active: Sequence[bool] | None = None) -> Tensor:
        """One critic update; returns the target variance ``v``: ``[S]`` for a seed-axis
        batch (where only the ``active`` seeds step), a 0-d tensor for one seed's batch."""
        if batch.reward.dim() > 1:
            return critic_update(self, batch, active)
        return critic_update(self, _with_seed_axis(batch), active)[0]

    def update_actor(self, batch: Batch) -> None:
        """One actor update and one temperature update of all members (of every seed)."""
        actor_update(self, batch if batch.reward.dim() > 1 else _with_seed_axis(batch))

    def update(self, replay: ReplayBuffer | SeedSampler) -> int:
        """One env step's learning (SPEC §4): critic updates (fixed G, or dynamic) then one
        actor update; returns the critic updates, summed over the seeds. A
        :class:`ReplayBuffer` is one seed's replay."""
        sampler = SeedReplay([replay]) if isinstance(replay, ReplayBuffer) else replay
        return learn_step(self, sampler)

    # --- statistics ----------------------------------------------------------------------------

    def peek_stats(self, seed: int = 0) -> dict[str, float]:
        """Seed ``seed``'s averages of the running sums and of the acting diagnostics (one
        host sync), and its members' temperatures now (mean, min, max), leaving the sums as
        they are; ``seed`` is a position in ``seeds``."""
        s, n = self.stats, self.n
        sums = [x[seed] for x in (s.critic_loss, s.actor_loss, s.alpha_loss, s.target_var,
                                  s.q_mean, s.q_std)]  # fmt: skip
        alpha = self.log_alpha.detach().exp()[seed * n : (seed + 1) * n]
        critic_updates = s.seed_critic_updates[seed]
        cu, au = max(critic_updates, 1), max(s.actor_updates, 1)
        critic_loss, actor_loss, alpha_loss, target_var, q_mean, q_std = sums
        learner = torch.stack(
            [critic_loss / cu, actor_loss / au, alpha_loss / au, target_var / cu,
             q_mean / cu, q_std / cu, alpha.mean(), alpha.min(), alpha.max()]
        )  # fmt: skip
        acting = self.seed_acting[seed]
        values = torch.cat([learner, acting.sums()]).tolist()
        names = ["critic_loss", "actor_loss", "alpha_loss", "target_var", "q_mean", "q_std",
                 "alpha", "alpha_min", "alpha_max"]  # fmt: skip
        out = dict(zip(names, values[: len(names)], strict=True))
        out.update(acting.averages(values[len(names) :]))
        out["utd"] = critic_updates / s.env_steps if s.env_steps else 0.0
        out["critic_updates"] = float(critic_updates)
        out["actor_updates"] = float(s.actor_updates)
        return out

    def drain_stats(self) -> dict[str, float]:
        """:meth:`peek_stats` of the first seed, then reset every seed's sums."""
        out = self.peek_stats()
        self.stats = UpdateStats.zeros(self.s, self.device)
        self.seed_acting = [acting.next_window(self.config) for acting in self.seed_acting]
        return out

    # --- persistence (idsrl.algo.persistence): one format, a seed as a lone run ------------

    def state_dict(self, which: int = 0) -> dict[str, Any]:
        """Seed ``which``'s state as a lone run's: what its checkpoints hold."""
        return persistence.seed_state(self, which)

    def load_state_dict(self, state: dict[str, Any], which: int = 0) -> None:
        """Load a lone run's state (a checkpoint's ``"learner"``) into seed ``which``."""
        persistence.load_seed_state(self, which, state)

    def seed_parameters(self, which: int) -> dict[str, Tensor]:
        """Seed ``which``'s parameters by name (views: ``log_alpha`` and every tensor of the
        actor, critic and target critic state dicts, its rows only), as a lone run's."""
        n, e = self.n, self.num_critics
        named: dict[str, Tensor] = {
            "log_alpha": self.log_alpha.detach()[which * n : (which + 1) * n]
        }
        for prefix, module, block in (("actor", self.actor, n), ("critic", self.critic, e),
                                      ("target_critic", self.target_critic, e)):  # fmt: skip
            for name, tensor in module.state_dict().items():
                named[f"{prefix}.{name}"] = tensor[which * block : (which + 1) * block]
        return named

    def lone(self, which: int, config: Config | None = None) -> EnsembleLearner:
        """A learner of seed ``which`` alone (S = 1), holding its current state: the agent of
        a finished run, and the non-finite report's probe. ``config``: the run's own
        (default: this learner's, with that seed)."""
        if config is None:
            config = dataclasses.replace(self.config, seed=self.seeds[which], seeds=None)
        single = EnsembleLearner(config, self.obs_dim, self.act_dim, self.device)
        single.load_state_dict(self.state_dict(which))
        return single


def _with_seed_axis(batch: Batch) -> Batch:
    """One seed's batch with a leading seed axis of size 1 (views, no copies)."""
    return Batch(
        obs=batch.obs.unsqueeze(0), act=batch.act.unsqueeze(0),
        reward=batch.reward.unsqueeze(0), next_obs=batch.next_obs.unsqueeze(0),
        terminated=batch.terminated.unsqueeze(0), mask=batch.mask.unsqueeze(0),
    )  # fmt: skip
