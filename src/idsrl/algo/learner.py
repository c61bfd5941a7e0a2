"""The one ensemble learner. IDS, SAC, REDQ and SUNRISE differ only in its configuration.

Learning only: targets, losses and optimizer steps (SPEC §3-§5). Choosing actions lives in
:mod:`idsrl.algo.acting`, the environment loop in :mod:`idsrl.training.trainer`.

One learner can also hold S independent runs (``seeds``: one per seed, as ``idsrl train
--seeds`` trains them): every network then has ``S * N`` members along its leading axis, so a
layer is still one batched matmul for all of them, while each seed keeps its own random
streams (initial weights, noise, target subsets, UTD coins, from generators seeded as its
single run's), its own temperatures and its own optimizer state (:class:`SlotAdam`). A seed's
computation never reads another seed's numbers: its losses are computed on its own slices and
summed, so each seed's gradients are its own, and a seed whose dynamic-UTD coin said stop
sits out the remaining critic updates of that step exactly (no draw, no step, no Polyak).
Batches then carry a leading seed axis: ``obs`` ``[S, B, obs]``, ``reward`` ``[S, B]``,
``mask`` ``[S, N, B]``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import torch
from torch import Tensor

from idsrl.algo.acting_stats import ActingStats, RunningScale
from idsrl.algo.config import Config
from idsrl.core import formulas as fm
from idsrl.core.buffer import Batch, ReplayBuffer
from idsrl.core.nets import EnsembleActor, EnsembleCritic, polyak_update
from idsrl.core.optim import SlotAdam
from idsrl.core.precision import resolve_matmul_dtype
from idsrl.core.seeding import torch_generator

_CPU_FUSED_ADAM = tuple(int(v) for v in torch.__version__.split(".")[:2]) >= (2, 4)


def _adam(params: list[Tensor], lr: float, device: torch.device) -> torch.optim.Adam:
    # One optimizer per module kind, with the fused kernel: on CUDA, and on CPU since torch
    # 2.4 (4-8% faster per update than the multi-tensor one there, docs/performance.md).
    if device.type == "cuda" or _CPU_FUSED_ADAM:
        return torch.optim.Adam(params, lr=lr, fused=True)
    return torch.optim.Adam(params, lr=lr, foreach=True)


class SeedSampler(Protocol):
    """Replay of S seeds: one minibatch per seed, stacked along a leading seed axis."""

    def sample(self, batch_size: int, active: Sequence[bool] | None = None) -> Batch:
        """A new minibatch for every seed where ``active`` (None: all), the previous one for
        the others (drawing nothing from their generators)."""
        ...


@dataclass
class UpdateStats:
    """Running sums kept on the device (no host sync per update); read with :meth:`drain`.
    With S seeds the tensors are ``[S]`` and ``critic_updates`` counts the updates summed
    over the seeds (``seed_critic_updates`` per seed)."""

    critic_loss: Tensor
    actor_loss: Tensor
    alpha_loss: Tensor
    target_var: Tensor
    q_mean: Tensor
    q_std: Tensor
    critic_updates: int = 0
    actor_updates: int = 0
    env_steps: int = 0
    seed_critic_updates: list[int] | None = None


class EnsembleLearner:
    """Actor, critic and target-critic ensembles with per-member temperatures.

    ``seeds``: train these S runs side by side (see the module docstring); None is the one
    run of ``config.seed``, with ``torch.optim.Adam``. Seed ``s`` owns members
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
        self.config = config
        self.device = device
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.batched = seeds is not None
        self.seeds = [config.seed] if seeds is None else list(seeds)
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds must be distinct and at least one, got {self.seeds}")
        self.s = len(self.seeds)
        self.n = config.num_members
        self.per = config.critics_per_member
        self.num_critics = self.n * self.per
        self.target_entropy = (
            float(-act_dim) if config.target_entropy is None else config.target_entropy
        )
        hidden = config.hidden_sizes
        low: torch.dtype = getattr(torch, resolve_matmul_dtype(config.matmul_dtype, device))
        ref = config.compile  # torch.compile traces the plain-autograd forward
        n, e = self.s * self.n, self.s * self.num_critics
        # Randomized prior functions (Config.critic_prior_scale): every critic's fixed prior
        # network, drawn from the seed's own ``critic_prior`` stream (none when beta = 0).
        beta = config.critic_prior_scale
        actors, critics = [], []
        for seed in self.seeds:
            # Each seed's initial weights are its single run's: actor, then critic, from the
            # seed's ``weights`` stream (idsrl.core.seeding).
            init = torch_generator(seed, "weights")
            prior = torch_generator(seed, "critic_prior") if beta > 0 else None
            actors.append(EnsembleActor(self.n, obs_dim, act_dim, hidden, init, low, ref))
            critics.append(EnsembleCritic(self.num_critics, obs_dim, act_dim, hidden, init,
                                          low, True, ref, beta, prior))  # fmt: skip
        # The whole critic of several seeds and the target critic load their weights (and
        # priors) from the critics above: their own initial draws are overwritten.
        spare = torch.Generator().manual_seed(0)
        if self.s == 1:
            self.actor, self.critic = actors[0].to(device), critics[0].to(device)
        else:
            self.actor = EnsembleActor(n, obs_dim, act_dim, hidden, spare, low, ref)
            self.critic = EnsembleCritic(e, obs_dim, act_dim, hidden, spare, low, True, ref,
                                         beta, spare)  # fmt: skip
            for whole, parts in ((self.actor, actors), (self.critic, critics)):
                whole.load_state_dict(
                    {
                        k: torch.cat([part.state_dict()[k] for part in parts])
                        for k in whole.state_dict()
                    }
                )
            self.actor.to(device)
            self.critic.to(device)
        # No bfloat16 shadow for the target critics: Polyak changes them every critic update
        # and the ensemble target uses a subset of them, cast on the fly.
        # The target's prior is its online critic's (copied with the state dict, never
        # changed: Polyak steps the trained weights only), so its Q is f_target + beta * p.
        self.target_critic = EnsembleCritic(e, obs_dim, act_dim, hidden, None, low, False,
                                            ref, beta, spare).to(device)  # fmt: skip
        self.target_critic.load_state_dict(self.critic.state_dict())
        self.target_critic.requires_grad_(False)
        self.log_alpha = torch.full(
            (n,), float(torch.tensor(config.init_alpha).log()), device=device
        ).requires_grad_(True)
        self.actor_opt = self._optimizer(list(self.actor.parameters()), config.actor_lr)
        # The trained part of the critics only (not the fixed priors).
        self.critic_opt = self._optimizer(list(self.critic.net.parameters()), config.critic_lr)
        self.alpha_opt = self._optimizer([self.log_alpha], config.alpha_lr)
        # Noise for actions, target subsets and the dynamic-UTD coin, on the learner's
        # device: one generator per seed, its ``noise`` stream (as that seed's single run).
        self.generators = [torch_generator(seed, "noise", device) for seed in self.seeds]
        self.generator = self.generators[0]
        # Member index of every critic of a seed (member-major order).
        self.critic_member = torch.arange(self.n, device=device).repeat_interleave(self.per)
        # First critic of every member, [N, 1]: own-pool subsets index from it.
        self._member_first = (torch.arange(self.n, device=device) * self.per).unsqueeze(1)
        # Offsets of every seed's first member and first critic, [S, 1].
        self._seed_member = (torch.arange(self.s, device=device) * self.n).unsqueeze(1)
        self._seed_critic = self._seed_member * self.per
        self.stats = self._zero_stats()
        # Index tensors of subsets of seeds (_blocks), kept so a partial update allocates none.
        self._block_index: dict[tuple[tuple[int, ...], int], Tensor] = {}
        # Diagnostics of the behaviour steps, and the running Q scale of --ids-scale sigma:
        # acting (idsrl.algo.acting) writes them, peek_stats reads the one and checkpoints both.
        # One of each per seed (the first is the one run's).
        self.seed_acting = [ActingStats(config, device) for _ in self.seeds]
        self.seed_scales = [RunningScale(config, device) for _ in self.seeds]
        # The network passes of the updates, torch.compile'd with ``config.compile`` (acting,
        # at batch 1, stays eager). The compiled wrappers share the modules' parameters.
        self._actor_fn: Callable[..., Any] = self.actor
        self._critic_fn: Callable[..., Any] = self.critic
        self._target_fn: Callable[..., Any] = self.target_critic
        if config.compile:
            self._actor_fn = torch.compile(self.actor, dynamic=False)
            self._critic_fn = torch.compile(self.critic, dynamic=False)
            self._target_fn = torch.compile(self.target_critic, dynamic=False)

    @property
    def acting_stats(self) -> ActingStats:
        """The acting diagnostics of the (first) seed."""
        return self.seed_acting[0]

    @acting_stats.setter
    def acting_stats(self, value: ActingStats) -> None:
        self.seed_acting[0] = value

    @property
    def running_scale(self) -> RunningScale:
        """The running Q scale of ``--ids-scale sigma`` of the (first) seed."""
        return self.seed_scales[0]

    def _optimizer(self, params: list[Tensor], lr: float) -> Any:
        if self.batched:
            return SlotAdam(params, self.s, lr)
        return _adam(params, lr, self.device)

    def _per_seed(self, x: Tensor, copies: int) -> Tensor:
        """``x`` ``[S, B, d]`` as the input of ``copies`` networks per seed, ``[S*copies, B,
        d]``; one seed's stays ``[1, B, d]`` (broadcast by the networks, no copy)."""
        if self.s == 1:
            return x
        return x.unsqueeze(1).expand(-1, copies, -1, -1).reshape(-1, *x.shape[1:])

    # --- policy sampling ------------------------------------------------------------------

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
            obs = self._per_seed(obs, self.n)
        index = None if rows is None else self._blocks(rows, self.n)
        mean, log_std = self._actor_fn(obs, index)
        shape = (self.n, *mean.shape[1:])
        noise = torch.cat([
            torch.randn(shape, generator=g, device=self.device)
            for g in self._seed_generators(rows)
        ]) if self.s > 1 else torch.randn(mean.shape, generator=self.generator,
                                          device=self.device)  # fmt: skip
        pre_tanh = mean + log_std.exp() * noise
        log_pi = fm.squashed_gaussian_log_prob(pre_tanh, mean, log_std)
        return torch.tanh(pre_tanh), pre_tanh, log_pi, mean, log_std

    def _seed_generators(self, rows: Sequence[int] | None) -> list[torch.Generator]:
        """The generators of the seeds at ``rows`` (all seeds' without)."""
        return self.generators if rows is None else [self.generators[i] for i in rows]

    def _blocks(self, rows: Sequence[int], size: int) -> Tensor:
        """The indices of the ``size`` consecutive networks of each seed at ``rows`` in the
        ensemble's member axis (``size`` = N: actors; = E: critics), ``[len(rows) * size]``."""
        key = (tuple(rows), size)
        if key not in self._block_index:  # at most 2**S subsets: built once each, then reused
            first = torch.tensor(list(rows), device=self.device).unsqueeze(1) * size
            self._block_index[key] = (first + torch.arange(size, device=self.device)).flatten()
        return self._block_index[key]

    @staticmethod
    def _active_rows(active: Sequence[bool] | None) -> list[int] | None:
        """The positions of the ``active`` seeds when some sit out; None when all step."""
        if active is None or all(active):
            return None
        return [i for i, on in enumerate(active) if on]

    def _subset(self, size: int, rows: Sequence[int] | None = None) -> Tensor | None:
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
            for g in self._seed_generators(rows)
        ])  # fmt: skip

    # --- critic ---------------------------------------------------------------------------

    @torch.no_grad()
    def targets(self, batch: Batch) -> tuple[Tensor, Tensor | None]:
        """SPEC §3 targets ``y`` ``[N, B]``, and SUNRISE's backup weight ``[B]`` (or None);
        for a seed-axis batch ``[S, N, B]`` and ``[S, B]``."""
        if batch.reward.dim() == 1:
            y, weight = self._targets(_with_seed_axis(batch), None)
            return y[0], None if weight is None else weight[0]
        return self._targets(batch, None)

    @torch.no_grad()
    def _targets(self, batch: Batch, rows: Sequence[int] | None) -> tuple[Tensor, Tensor | None]:
        """The targets of a seed-axis batch; ``rows``: the positions of the seeds it holds
        when not all of them (only their networks run, only their generators draw)."""
        c = self.config
        n, e, a_dim = self.n, self.num_critics, self.act_dim
        seeds, batch_size = batch.reward.shape
        next_a, pre_tanh, log_pi, mean, log_std = self.sample_actions(batch.next_obs, rows)
        alpha = self.log_alpha.detach().exp()
        seed_critic = self._seed_critic  # [S, 1]: each seed's first critic
        if rows is not None:
            alpha = alpha[self._blocks(rows, n)]
            seed_critic = self._blocks(rows, e).view(-1, e)[:, :1]  # each seed's first critic
        own_entropy = (alpha.unsqueeze(-1) * log_pi).view(seeds, 1, n, batch_size)
        if c.target_pool == "ensemble":
            subset = self._subset(e, rows)  # [S, M] critic ids, shared by a seed's members
            m = e if subset is None else subset.shape[1]
            flat_a = next_a.reshape(seeds, 1, n * batch_size, a_dim).expand(-1, m, -1, -1)
            flat_a = flat_a.reshape(seeds * m, n * batch_size, a_dim)
            flat_obs = self._per_seed(batch.next_obs.repeat(1, n, 1), m)
            if subset is None:
                index = None if rows is None else self._blocks(rows, e)
            else:
                index = (subset + seed_critic).flatten()
            next_q = self._target_fn(flat_obs, flat_a, index=index)
            next_q = next_q.view(seeds, m, n, batch_size)
            if c.entropy_term == "member":
                j = self.critic_member.expand(seeds, -1) if subset is None else (
                    self.critic_member[subset])  # fmt: skip
                # [S*M] actor members, as positions in this call's sampled actions.
                jg = (j + self._seed_member[:seeds]).flatten()
                log_pi_j = fm.squashed_gaussian_log_prob(
                    pre_tanh.view(seeds, 1, n, batch_size, a_dim),
                    mean[jg].view(seeds, m, 1, batch_size, a_dim),
                    log_std[jg].view(seeds, m, 1, batch_size, a_dim),
                )  # [S, M, N, B]: log pi_j(a'_i | s')
                entropy = alpha[jg].view(seeds, m, 1, 1) * log_pi_j
            else:
                entropy = own_entropy
        else:
            s = self._subset(self.per, rows)  # [S, M] positions within a member's critics
            m = self.per if s is None else s.shape[1]
            index = None if rows is None else self._blocks(rows, e)
            if s is not None:
                index = self._member_first + s.unsqueeze(1) + seed_critic.unsqueeze(1)
                index = index.flatten()  # [S*N*M]
            own_a = next_a.view(seeds, n, 1, batch_size, a_dim).expand(-1, -1, m, -1, -1)
            own_a = own_a.reshape(seeds * n * m, batch_size, a_dim)
            next_obs = self._per_seed(batch.next_obs, n * m)
            next_q = self._target_fn(next_obs, own_a, index=index)
            next_q = next_q.view(seeds, n, m, batch_size).transpose(1, 2)  # [S, M, N, B]
            entropy = own_entropy
        y = fm.randomized_ensemble_target(
            batch.reward.unsqueeze(1), batch.terminated.unsqueeze(1), c.gamma,
            next_q.transpose(0, 1), entropy.transpose(0, 1),
        )  # fmt: skip
        weight = None
        assert c.backup_temperature is not None
        if c.backup_temperature > 0:
            # Per seed, so that each seed's sigmoid runs on a tensor of its lone run's size:
            # torch's CPU kernels compute the last partial chunk of a tensor (under 2 SIMD
            # vectors) with scalar code that rounds transcendentals differently from the
            # vector code, and where that chunk falls depends on the tensor's size.
            weight = _stack([
                fm.sunrise_backup_weight(
                    fm.ensemble_mean_var(next_q[i].reshape(-1, batch_size), dim=0)[1].sqrt(),
                    c.backup_temperature,
                )
                for i in range(seeds)
            ])  # fmt: skip
        return y, weight

    def update_critic(self, batch: Batch, active: Sequence[bool] | None = None) -> Tensor:
        """One critic update of all members; returns the target variance ``v`` (a 0-d tensor;
        ``[S]`` for a seed-axis batch, where only the ``active`` seeds step)."""
        c = self.config
        assert c.loss_normalization is not None
        plain = batch.reward.dim() == 1
        seed_batch = _with_seed_axis(batch) if plain else batch
        # When some seeds sit out, only the others' networks run: their rows of the batch,
        # their critics (gathered by index; the gradients of the rest are zeros, and the
        # optimizer does not step them), their targets.
        rows = self._active_rows(active)
        pos = None if rows is None else self._blocks(rows, 1)
        if pos is not None:
            seed_batch = Batch(*(getattr(seed_batch, f.name).index_select(0, pos)
                                 for f in dataclasses.fields(Batch)))  # fmt: skip
        seeds = seed_batch.reward.shape[0]
        y, weight = self._targets(seed_batch, rows)
        obs = self._per_seed(seed_batch.obs, self.num_critics)
        act = seed_batch.act.unsqueeze(1).expand(-1, self.num_critics, -1, -1)
        index = None if rows is None else self._blocks(rows, self.num_critics)
        q = self._critic_fn(obs, act.reshape(-1, *act.shape[2:]), index)  # [S*E, B]
        q_seed = q.view(seeds, self.n, self.per, -1)
        losses = _stack([
            fm.critic_loss(q_seed[i], y[i], seed_batch.mask[i], c.loss_normalization,
                           None if weight is None else weight[i])
            for i in range(seeds)
        ])  # fmt: skip
        self.critic_opt.zero_grad(set_to_none=True)
        (losses[0] if seeds == 1 else losses.sum()).backward()
        if self.batched:
            self.critic_opt.step(active)
        else:
            self.critic_opt.step()
        self.critic.net.refresh_shadow()
        online = self.critic.net.flat_parameters()
        target = self.target_critic.net.flat_parameters()
        if active is None or all(active):
            polyak_update(target, online, c.tau)
        else:  # the stepping seeds' critics only, each block as a lone run's
            e = self.num_critics
            for i in (i for i, on_i in enumerate(active) if on_i):
                block = slice(i * e, (i + 1) * e)
                polyak_update([t[block] for t in target], [o[block] for o in online], c.tau)
        v = _stack([fm.target_variance(y[i]) for i in range(seeds)])
        with torch.no_grad():
            st = self.stats
            q_std = _stack([fm.ensemble_mean_var(q_seed[i].reshape(self.num_critics, -1),
                                                 dim=0)[1].sqrt().mean()
                            for i in range(seeds)])  # fmt: skip
            q_mean = _stack([q_seed[i].mean() for i in range(seeds)])
            values: tuple[Tensor, ...] = (losses.detach(), v, q_mean, q_std)
            if plain:
                values = tuple(x[0] for x in values)
            elif pos is not None:  # the seeds that sat out add nothing
                values = tuple(torch.zeros(self.s, device=self.device).index_copy_(0, pos, x)
                               for x in values)  # fmt: skip
            st.critic_loss += values[0]
            st.target_var += values[1]
            st.q_mean += values[2]
            st.q_std += values[3]
            st.critic_updates += 1 if active is None else sum(active)
            if st.seed_critic_updates is not None:
                for i in range(self.s):
                    st.seed_critic_updates[i] += 1 if active is None else int(active[i])
        return v[0] if plain else values[1]

    # --- actor and temperature ------------------------------------------------------------

    def update_actor(self, batch: Batch) -> None:
        """One actor update and one temperature update of all members (of every seed)."""
        c = self.config
        assert c.loss_normalization is not None
        plain = batch.reward.dim() == 1
        sb = _with_seed_axis(batch) if plain else batch
        seeds, batch_size = sb.reward.shape
        a, _, log_pi, _, _ = self.sample_actions(sb.obs)
        if c.actor_q == "own":
            own_a = a.view(seeds, self.n, 1, batch_size, self.act_dim)
            own_a = own_a.expand(-1, -1, self.per, -1, -1).reshape(-1, batch_size, self.act_dim)
            obs = self._per_seed(sb.obs, self.num_critics)
            q = self._critic_fn(obs, own_a, frozen=True).view(seeds, self.n, self.per, -1)
            q = q.amin(2)
        else:
            all_a = a.reshape(seeds, 1, self.n * batch_size, self.act_dim)
            all_a = all_a.expand(-1, self.num_critics, -1, -1).reshape(
                seeds * self.num_critics, -1, self.act_dim)  # fmt: skip
            obs = self._per_seed(sb.obs.repeat(1, self.n, 1), self.num_critics)
            q = self._critic_fn(obs, all_a, frozen=True)
            q = q.view(seeds, self.num_critics, self.n, -1).mean(1)
        alpha = self.log_alpha.detach().exp().view(seeds, self.n)
        log_alpha = self.log_alpha.view(seeds, self.n)
        log_pi = log_pi.view(seeds, self.n, batch_size)
        losses, a_losses = [], []
        for i in range(seeds):
            losses.append(fm.actor_loss(log_pi[i], q[i], alpha[i], sb.mask[i],
                                        c.loss_normalization))  # fmt: skip
            a_losses.append(fm.temperature_loss(
                log_alpha[i], log_pi[i].detach(), self.target_entropy, sb.mask[i],
                c.loss_normalization,
            ))  # fmt: skip
        loss, a_loss = _stack(losses), _stack(a_losses)
        # One backward pass for both: the actor loss holds alpha constant and the temperature
        # loss log_pi, so each loss's gradient reaches only its own parameters.
        self.actor_opt.zero_grad(set_to_none=True)
        self.alpha_opt.zero_grad(set_to_none=True)
        if seeds == 1:
            (loss[0] + a_loss[0]).backward()
        else:
            (loss + a_loss).sum().backward()
        self.actor_opt.step()
        self.actor.net.refresh_shadow()
        self.alpha_opt.step()
        self.stats.actor_loss += loss[0].detach() if plain else loss.detach()
        self.stats.alpha_loss += a_loss[0].detach() if plain else a_loss.detach()
        self.stats.actor_updates += 1

    # --- one environment step's worth of learning (SPEC §4) --------------------------------

    def update(self, buffer: ReplayBuffer | SeedSampler) -> int:
        """Critic updates (fixed G, or dynamic) then one actor update; returns critic updates
        (summed over the seeds of a :class:`SeedSampler`)."""
        c = self.config
        assert c.critic_updates is not None
        if c.utd == "fixed":
            for _ in range(c.critic_updates):
                batch = buffer.sample(c.batch_size)
                self.update_critic(batch)
            done = c.critic_updates * (1 if isinstance(buffer, ReplayBuffer) else self.s)
        elif isinstance(buffer, ReplayBuffer):
            batch, done = self._dynamic_one(buffer)
        else:
            batch, done = self._dynamic_seeds(buffer)
        self.update_actor(batch)
        self.stats.env_steps += 1
        return done

    def _dynamic_one(self, buffer: ReplayBuffer) -> tuple[Batch, int]:
        """SPEC §4's loop: critic updates until the coin says stop (or the cap)."""
        c = self.config
        done = 0
        while True:
            batch = buffer.sample(c.batch_size)
            v = self.update_critic(batch)
            done += 1
            if done >= c.max_critic_updates:
                break
            coin = torch.rand((), generator=self.generator, device=self.device)
            # The one host sync per critic update: §4's loop length depends on it.
            if bool(coin < fm.stop_probability(v, c.utd_variance_scale)):
                break
        return batch, done

    def _dynamic_seeds(self, sampler: SeedSampler) -> tuple[Batch, int]:
        """:meth:`_dynamic_one` for every seed at once: each seed's loop runs until its own
        coin says stop, sitting out (exactly) while the others go on."""
        c = self.config
        active = [True] * self.s
        counts = [0] * self.s
        while True:
            batch = sampler.sample(c.batch_size, active)
            v = self.update_critic(batch, active)
            counts = [k + int(on) for k, on in zip(counts, active, strict=True)]
            # A seed at the cap stops without a coin, as one run does.
            active = [on and k < c.max_critic_updates for on, k in zip(active, counts, strict=True)]
            if not any(active):
                break
            coins = torch.stack([
                torch.rand((), generator=g, device=self.device) if on
                else torch.zeros((), device=self.device)
                for g, on in zip(self.generators, active, strict=True)
            ])  # fmt: skip
            go = coins >= fm.stop_probability(v, c.utd_variance_scale)
            # The one host sync per critic update, as for one seed.
            active = [on and bool(x) for on, x in zip(active, go.tolist(), strict=True)]
            if not any(active):
                break
        return batch, sum(counts)

    # --- logging --------------------------------------------------------------------------

    def _zero_stats(self) -> UpdateStats:
        shape = (self.s,) if self.batched else ()
        z = lambda: torch.zeros(shape, device=self.device)  # noqa: E731
        counts = [0] * self.s if self.batched else None
        return UpdateStats(z(), z(), z(), z(), z(), z(), seed_critic_updates=counts)

    def peek_stats(self, seed: int | None = None) -> dict[str, float]:
        """Averages of the running sums and of the acting diagnostics (one host sync), and
        the members' temperatures now (mean, min, max), leaving the sums as they are.
        ``seed``: the position of a seed of a batched learner (its own figures)."""
        s = self.stats
        alpha = self.log_alpha.detach().exp()
        sums = [s.critic_loss, s.actor_loss, s.alpha_loss, s.target_var, s.q_mean, s.q_std]
        critic_updates = s.critic_updates
        if self.batched:
            which = 0 if seed is None else seed
            sums = [x[which] for x in sums]
            alpha = alpha[which * self.n : (which + 1) * self.n]
            assert s.seed_critic_updates is not None
            critic_updates = s.seed_critic_updates[which]
        cu, au = max(critic_updates, 1), max(s.actor_updates, 1)
        critic_loss, actor_loss, alpha_loss, target_var, q_mean, q_std = sums
        learner = torch.stack(
            [critic_loss / cu, actor_loss / au, alpha_loss / au, target_var / cu,
             q_mean / cu, q_std / cu, alpha.mean(), alpha.min(), alpha.max()]
        )  # fmt: skip
        acting = self.seed_acting[0 if seed is None else seed]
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
        """:meth:`peek_stats`, then reset the sums."""
        out = self.peek_stats()
        self.stats = self._zero_stats()
        self.seed_acting = [ActingStats(self.config, self.device) for _ in self.seeds]
        return out

    # --- persistence ----------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "target_critic": self.target_critic.state_dict(),
            "log_alpha": self.log_alpha.detach().cpu(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "alpha_opt": self.alpha_opt.state_dict(),
            "generator": self.generator.get_state(),
            "stats": dataclasses.asdict(self.stats),
            "acting_stats": self.acting_stats.state_dict(),
            "running_scale": self.running_scale.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.target_critic.load_state_dict(state["target_critic"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"].to(self.device))
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.alpha_opt.load_state_dict(state["alpha_opt"])
        self.generator.set_state(state["generator"])
        stats = dict(state["stats"])
        for name, value in stats.items():
            if isinstance(value, torch.Tensor):
                stats[name] = value.to(self.device)
        self.stats = UpdateStats(**stats)
        # Checkpoints older than the acting diagnostics hold neither (and only ids_scale=none).
        self.acting_stats = ActingStats(self.config, self.device)
        if "acting_stats" in state:
            self.acting_stats.load_state_dict(state["acting_stats"])
        if "running_scale" in state:
            self.running_scale.load_state_dict(state["running_scale"])

    # --- one seed of a batched learner as a single run ------------------------------------

    def _rows(self, which: int, tensors: dict[str, Tensor], block: int) -> dict[str, Tensor]:
        return {k: v[which * block : (which + 1) * block].clone() for k, v in tensors.items()}

    def _adam_groups(self, opt: SlotAdam) -> list[dict[str, Any]]:
        """The ``param_groups`` a single run's optimizer over these parameters saves."""
        spare = [torch.zeros(1, device=self.device, requires_grad=True) for _ in opt.params]
        groups: list[dict[str, Any]] = _adam(spare, opt.lr, self.device).state_dict()[
            "param_groups"
        ]
        return groups

    def seed_state_dict(self, which: int) -> dict[str, Any]:
        """Seed ``which`` of a batched learner as a single run's :meth:`state_dict` (the
        same keys, shapes and optimizer format): its run directory's checkpoints are
        ordinary ones, which ``evaluate``, resume and a single-run learner load."""
        assert self.batched
        n, e = self.n, self.num_critics
        st = self.stats
        assert st.seed_critic_updates is not None
        stats = UpdateStats(
            st.critic_loss[which].clone(), st.actor_loss[which].clone(),
            st.alpha_loss[which].clone(), st.target_var[which].clone(),
            st.q_mean[which].clone(), st.q_std[which].clone(),
            critic_updates=st.seed_critic_updates[which], actor_updates=st.actor_updates,
            env_steps=st.env_steps,
        )  # fmt: skip
        optimizers = {}
        for name in ("actor_opt", "critic_opt", "alpha_opt"):
            opt = getattr(self, name)
            optimizers[name] = {"state": opt.slot_state(which),
                                "param_groups": self._adam_groups(opt)}  # fmt: skip
        return {
            "actor": self._rows(which, self.actor.state_dict(), n),
            "critic": self._rows(which, self.critic.state_dict(), e),
            "target_critic": self._rows(which, self.target_critic.state_dict(), e),
            "log_alpha": self.log_alpha.detach()[which * n : (which + 1) * n].cpu().clone(),
            **optimizers,
            "generator": self.generators[which].get_state(),
            "stats": dataclasses.asdict(stats),
            "acting_stats": self.seed_acting[which].state_dict(),
            "running_scale": self.seed_scales[which].state_dict(),
        }

    def load_seed_state_dict(self, which: int, state: dict[str, Any]) -> None:
        """Load a single run's :meth:`state_dict` (e.g. a checkpoint of its run directory)
        into seed ``which`` of a batched learner."""
        assert self.batched
        n, e = self.n, self.num_critics
        with torch.no_grad():
            for module, block, key in ((self.actor, n, "actor"), (self.critic, e, "critic"),
                                       (self.target_critic, e, "target_critic")):  # fmt: skip
                mine = module.state_dict()
                for name, value in state[key].items():
                    mine[name][which * block : (which + 1) * block] = value.to(self.device)
            self.log_alpha[which * n : (which + 1) * n] = state["log_alpha"].to(self.device)
        self.actor.net.refresh_shadow()
        self.critic.net.refresh_shadow()
        for name in ("actor_opt", "critic_opt", "alpha_opt"):
            getattr(self, name).load_slot_state(which, state[name]["state"])
        self.generators[which].set_state(state["generator"])
        saved = state["stats"]
        st = self.stats
        assert st.seed_critic_updates is not None
        with torch.no_grad():
            for name in ("critic_loss", "actor_loss", "alpha_loss", "target_var", "q_mean",
                         "q_std"):  # fmt: skip
                getattr(st, name)[which] = saved[name].to(self.device)
        st.seed_critic_updates[which] = int(saved["critic_updates"])
        st.actor_updates, st.env_steps = int(saved["actor_updates"]), int(saved["env_steps"])
        self.seed_acting[which] = ActingStats(self.config, self.device)
        if "acting_stats" in state:
            self.seed_acting[which].load_state_dict(state["acting_stats"])
        if "running_scale" in state:
            self.seed_scales[which].load_state_dict(state["running_scale"])
        st.critic_updates = sum(st.seed_critic_updates)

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
        """A learner of seed ``which`` alone (no seed axis), holding its current state: the
        agent of a finished run, and the non-finite report's probe. ``config``: the run's
        own (default: this learner's, with that seed)."""
        if config is None:
            config = dataclasses.replace(self.config, seed=self.seeds[which], seeds=None)
        single = EnsembleLearner(config, self.obs_dim, self.act_dim, self.device)
        single.load_state_dict(self.seed_state_dict(which) if self.batched else self.state_dict())
        return single


def _with_seed_axis(batch: Batch) -> Batch:
    """One seed's batch with a leading seed axis of size 1 (views, no copies)."""
    return Batch(
        obs=batch.obs.unsqueeze(0), act=batch.act.unsqueeze(0),
        reward=batch.reward.unsqueeze(0), next_obs=batch.next_obs.unsqueeze(0),
        terminated=batch.terminated.unsqueeze(0), mask=batch.mask.unsqueeze(0),
    )  # fmt: skip


def _stack(values: list[Tensor]) -> Tensor:
    """``torch.stack(values)``; one value as a view (no copy kernel on the one-run path)."""
    return values[0].unsqueeze(0) if len(values) == 1 else torch.stack(values)
