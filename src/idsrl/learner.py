"""The one ensemble learner. IDS, SAC, REDQ and SUNRISE differ only in its configuration.

Learning only: targets, losses and optimizer steps (SPEC §3-§5). Choosing actions lives in
:mod:`idsrl.acting`, the environment loop in :mod:`idsrl.trainer`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from idsrl import formulas as fm
from idsrl.acting_stats import ActingStats, RunningScale
from idsrl.buffer import Batch, ReplayBuffer
from idsrl.config import Config
from idsrl.nets import EnsembleActor, EnsembleCritic, polyak_update
from idsrl.resources import resolve_matmul_dtype

_CPU_FUSED_ADAM = tuple(int(v) for v in torch.__version__.split(".")[:2]) >= (2, 4)


def _adam(params: list[Tensor], lr: float, device: torch.device) -> torch.optim.Adam:
    # One optimizer per module kind, with the fused kernel: on CUDA, and on CPU since torch
    # 2.4 (4-8% faster per update than the multi-tensor one there, docs/performance.md).
    if device.type == "cuda" or _CPU_FUSED_ADAM:
        return torch.optim.Adam(params, lr=lr, fused=True)
    return torch.optim.Adam(params, lr=lr, foreach=True)


@dataclass
class UpdateStats:
    """Running sums kept on the device (no host sync per update); read with :meth:`drain`."""

    critic_loss: Tensor
    actor_loss: Tensor
    alpha_loss: Tensor
    target_var: Tensor
    q_mean: Tensor
    q_std: Tensor
    critic_updates: int = 0
    actor_updates: int = 0
    env_steps: int = 0


class EnsembleLearner:
    """Actor, critic and target-critic ensembles with per-member temperatures."""

    def __init__(self, config: Config, obs_dim: int, act_dim: int, device: torch.device) -> None:
        assert config.num_members is not None and config.critics_per_member is not None
        self.config = config
        self.device = device
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.n = config.num_members
        self.per = config.critics_per_member
        self.num_critics = self.n * self.per
        self.target_entropy = (
            float(-act_dim) if config.target_entropy is None else config.target_entropy
        )
        init = torch.Generator().manual_seed(config.seed)
        hidden = config.hidden_sizes
        low: torch.dtype = getattr(torch, resolve_matmul_dtype(config.matmul_dtype, device))
        e = self.num_critics
        ref = config.compile  # torch.compile traces the plain-autograd forward
        self.actor = EnsembleActor(self.n, obs_dim, act_dim, hidden, init, low, ref).to(device)
        self.critic = EnsembleCritic(e, obs_dim, act_dim, hidden, init, low, True, ref).to(device)
        # No bfloat16 shadow for the target critics: Polyak changes them every critic update
        # and the ensemble target uses a subset of them, cast on the fly.
        self.target_critic = EnsembleCritic(e, obs_dim, act_dim, hidden, None, low, False,
                                            ref).to(device)  # fmt: skip
        self.target_critic.load_state_dict(self.critic.state_dict())
        self.target_critic.requires_grad_(False)
        self.log_alpha = torch.full(
            (self.n,), float(torch.tensor(config.init_alpha).log()), device=device
        ).requires_grad_(True)
        self.actor_opt = _adam(list(self.actor.parameters()), config.actor_lr, device)
        self.critic_opt = _adam(list(self.critic.parameters()), config.critic_lr, device)
        self.alpha_opt = _adam([self.log_alpha], config.alpha_lr, device)
        # Noise for actions, target subsets and the dynamic-UTD coin, on the learner's device.
        self.generator = torch.Generator(device=device)
        self.generator.manual_seed(config.seed + 1)
        # Member index of every critic (member-major order).
        self.critic_member = torch.arange(self.n, device=device).repeat_interleave(self.per)
        # First critic of every member, [N, 1]: own-pool subsets index from it.
        self._member_first = (torch.arange(self.n, device=device) * self.per).unsqueeze(1)
        self.stats = self._zero_stats()
        # Diagnostics of the behaviour steps, and the running Q scale of --ids-scale sigma:
        # acting (idsrl.acting) writes them, peek_stats reads the one and checkpoints both.
        self.acting_stats = ActingStats(config, device)
        self.running_scale = RunningScale(config, device)
        # The network passes of the updates, torch.compile'd with ``config.compile`` (acting,
        # at batch 1, stays eager). The compiled wrappers share the modules' parameters.
        self._actor_fn: Callable[..., Any] = self.actor
        self._critic_fn: Callable[..., Any] = self.critic
        self._target_fn: Callable[..., Any] = self.target_critic
        if config.compile:
            self._actor_fn = torch.compile(self.actor, dynamic=False)
            self._critic_fn = torch.compile(self.critic, dynamic=False)
            self._target_fn = torch.compile(self.target_critic, dynamic=False)

    # --- policy sampling ------------------------------------------------------------------

    def sample_actions(self, obs: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """Reparameterised actions of every member: ``(a, pre_tanh, log_pi, mean, log_std)``.

        ``a`` and the rest are ``[N, B, A]``; ``log_pi`` is ``[N, B]``.
        """
        mean, log_std = self._actor_fn(obs)
        noise = torch.randn(mean.shape, generator=self.generator, device=self.device)
        pre_tanh = mean + log_std.exp() * noise
        log_pi = fm.squashed_gaussian_log_prob(pre_tanh, mean, log_std)
        return torch.tanh(pre_tanh), pre_tanh, log_pi, mean, log_std

    def _subset(self, size: int) -> Tensor | None:
        """A random ``target_subset`` of ``range(size)``, or None when that is all of it.

        The min over the subset does not depend on its order, so a subset of everything is
        the whole pool (SAC's twin-min, SUNRISE): no draw, and no gather of target weights.
        """
        assert self.config.target_subset is not None
        if self.config.target_subset >= size:
            return None
        return torch.randperm(size, generator=self.generator, device=self.device)[
            : self.config.target_subset
        ]

    # --- critic ---------------------------------------------------------------------------

    @torch.no_grad()
    def targets(self, batch: Batch) -> tuple[Tensor, Tensor | None]:
        """SPEC §3 targets ``y`` ``[N, B]``, and SUNRISE's backup weight ``[B]`` (or None)."""
        c = self.config
        next_a, pre_tanh, log_pi, mean, log_std = self.sample_actions(batch.next_obs)
        alpha = self.log_alpha.detach().exp()
        own_entropy = (alpha.unsqueeze(-1) * log_pi).unsqueeze(0)  # [1, N, B]
        batch_size = batch.reward.shape[0]
        if c.target_pool == "ensemble":
            subset = self._subset(self.num_critics)  # critic ids, shared by all members i
            m = self.num_critics if subset is None else subset.shape[0]
            flat_a = next_a.reshape(1, self.n * batch_size, self.act_dim).expand(m, -1, -1)
            flat_obs = batch.next_obs.repeat(self.n, 1).unsqueeze(0)
            next_q = self._target_fn(flat_obs, flat_a, index=subset).view(m, self.n, -1)
            if c.entropy_term == "member":
                j = self.critic_member if subset is None else self.critic_member[subset]
                log_pi_j = fm.squashed_gaussian_log_prob(
                    pre_tanh.unsqueeze(0), mean[j].unsqueeze(1), log_std[j].unsqueeze(1)
                )  # [M, N, B]: log pi_j(a'_i | s')
                entropy = alpha[j].view(m, 1, 1) * log_pi_j
            else:
                entropy = own_entropy
        else:
            s = self._subset(self.per)  # positions within each member's own critics
            m = self.per if s is None else s.shape[0]
            index = None if s is None else (self._member_first + s).flatten()
            own_a = next_a.unsqueeze(1).expand(-1, m, -1, -1).reshape(self.n * m, -1, self.act_dim)
            next_q = self._target_fn(batch.next_obs, own_a, index=index)
            next_q = next_q.view(self.n, m, -1).transpose(0, 1)  # [M, N, B]
            entropy = own_entropy
        y = fm.randomized_ensemble_target(batch.reward, batch.terminated, c.gamma, next_q, entropy)
        weight = None
        assert c.backup_temperature is not None
        if c.backup_temperature > 0:
            std = fm.ensemble_mean_var(next_q.reshape(-1, batch_size), dim=0)[1].sqrt()
            weight = fm.sunrise_backup_weight(std, c.backup_temperature)
        return y, weight

    def update_critic(self, batch: Batch) -> Tensor:
        """One critic update of all members; returns the target variance ``v`` (a 0-d tensor)."""
        c = self.config
        assert c.loss_normalization is not None
        y, weight = self.targets(batch)
        q = self._critic_fn(batch.obs, batch.act.unsqueeze(0).expand(self.num_critics, -1, -1))
        loss = fm.critic_loss(
            q.view(self.n, self.per, -1), y, batch.mask, c.loss_normalization, weight
        )
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()
        self.critic.net.refresh_shadow()
        polyak_update(
            self.target_critic.net.flat_parameters(), self.critic.net.flat_parameters(), c.tau
        )
        v = fm.target_variance(y)
        with torch.no_grad():
            s = self.stats
            s.critic_loss += loss.detach()
            s.target_var += v
            s.q_mean += q.mean()
            s.q_std += fm.ensemble_mean_var(q, dim=0)[1].sqrt().mean()
            s.critic_updates += 1
        return v

    # --- actor and temperature ------------------------------------------------------------

    def update_actor(self, batch: Batch) -> None:
        """One actor update and one temperature update of all members."""
        c = self.config
        assert c.loss_normalization is not None
        a, _, log_pi, _, _ = self.sample_actions(batch.obs)
        if c.actor_q == "own":
            own_a = a.unsqueeze(1).expand(-1, self.per, -1, -1).reshape(self.num_critics, -1,
                                                                        self.act_dim)  # fmt: skip
            q = self._critic_fn(batch.obs, own_a, frozen=True).view(self.n, self.per, -1).amin(1)
        else:
            batch_size = batch.obs.shape[0]
            all_a = a.reshape(1, self.n * batch_size, self.act_dim).expand(self.num_critics, -1, -1)
            obs = batch.obs.repeat(self.n, 1).unsqueeze(0)
            q = self._critic_fn(obs, all_a, frozen=True).view(self.num_critics, self.n, -1).mean(0)
        alpha = self.log_alpha.detach().exp()
        loss = fm.actor_loss(log_pi, q, alpha, batch.mask, c.loss_normalization)
        a_loss = fm.temperature_loss(
            self.log_alpha, log_pi.detach(), self.target_entropy, batch.mask, c.loss_normalization
        )
        # One backward pass for both: the actor loss holds alpha constant and the temperature
        # loss log_pi, so each loss's gradient reaches only its own parameters.
        self.actor_opt.zero_grad(set_to_none=True)
        self.alpha_opt.zero_grad(set_to_none=True)
        (loss + a_loss).backward()
        self.actor_opt.step()
        self.actor.net.refresh_shadow()
        self.alpha_opt.step()
        self.stats.actor_loss += loss.detach()
        self.stats.alpha_loss += a_loss.detach()
        self.stats.actor_updates += 1

    # --- one environment step's worth of learning (SPEC §4) --------------------------------

    def update(self, buffer: ReplayBuffer) -> int:
        """Critic updates (fixed G, or dynamic) then one actor update; returns critic updates."""
        c = self.config
        assert c.critic_updates is not None
        if c.utd == "fixed":
            for _ in range(c.critic_updates):
                batch = buffer.sample(c.batch_size)
                self.update_critic(batch)
            done = c.critic_updates
        else:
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
        self.update_actor(batch)
        self.stats.env_steps += 1
        return done

    # --- logging --------------------------------------------------------------------------

    def _zero_stats(self) -> UpdateStats:
        z = lambda: torch.zeros((), device=self.device)  # noqa: E731
        return UpdateStats(z(), z(), z(), z(), z(), z())

    def peek_stats(self) -> dict[str, float]:
        """Averages of the running sums and of the acting diagnostics (one host sync), and
        the members' temperatures now (mean, min, max), leaving the sums as they are."""
        s = self.stats
        cu, au = max(s.critic_updates, 1), max(s.actor_updates, 1)
        alpha = self.log_alpha.detach().exp()
        learner = torch.stack(
            [s.critic_loss / cu, s.actor_loss / au, s.alpha_loss / au, s.target_var / cu,
             s.q_mean / cu, s.q_std / cu, alpha.mean(), alpha.min(), alpha.max()]
        )  # fmt: skip
        values = torch.cat([learner, self.acting_stats.sums()]).tolist()
        names = ["critic_loss", "actor_loss", "alpha_loss", "target_var", "q_mean", "q_std",
                 "alpha", "alpha_min", "alpha_max"]  # fmt: skip
        out = dict(zip(names, values[: len(names)], strict=True))
        out.update(self.acting_stats.averages(values[len(names) :]))
        out["utd"] = s.critic_updates / s.env_steps if s.env_steps else 0.0
        out["critic_updates"] = float(s.critic_updates)
        out["actor_updates"] = float(s.actor_updates)
        return out

    def drain_stats(self) -> dict[str, float]:
        """:meth:`peek_stats`, then reset the sums."""
        out = self.peek_stats()
        self.stats = self._zero_stats()
        self.acting_stats = ActingStats(self.config, self.device)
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
