"""The learner's running statistics: sums kept on the device (no host sync per update), one
entry per seed, read (one host sync) as a row's averages."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
from torch import Tensor

#: The per-seed running sums, in the order of a critic update's values.
CRITIC_SUMS = ("critic_loss", "target_var", "q_mean", "q_std")


@dataclass
class UpdateStats:
    """Running sums of S seeds, ``[S]`` tensors on the device; ``critic_updates`` counts
    every seed's critic updates together, ``seed_critic_updates`` each seed's."""

    critic_loss: Tensor
    actor_loss: Tensor
    alpha_loss: Tensor
    target_var: Tensor
    q_mean: Tensor
    q_std: Tensor
    critic_updates: int = 0
    actor_updates: int = 0
    env_steps: int = 0
    seed_critic_updates: list[int] = field(default_factory=list)

    @classmethod
    def zeros(cls, seeds: int, device: torch.device) -> UpdateStats:
        z = lambda: torch.zeros(seeds, device=device)  # noqa: E731
        return cls(z(), z(), z(), z(), z(), z(), seed_critic_updates=[0] * seeds)

    def add_critic_update(
        self,
        values: tuple[Tensor, Tensor, Tensor, Tensor],
        positions: Tensor | None,
        active: Sequence[bool] | None,
    ) -> Tensor:
        """Add one critic update's ``(loss, target variance, q mean, q std)`` of the seeds
        that stepped (at ``positions`` of all S when some sat out, which add nothing); returns
        the target variances ``[S]``."""
        if positions is not None:
            s = self.critic_loss.shape[0]
            values = tuple(  # type: ignore[assignment]
                torch.zeros(s, device=x.device).index_copy_(0, positions, x) for x in values
            )
        for name, value in zip(CRITIC_SUMS, values, strict=True):
            getattr(self, name).add_(value)
        self.critic_updates += len(self.seed_critic_updates) if active is None else sum(active)
        for i in range(len(self.seed_critic_updates)):
            self.seed_critic_updates[i] += 1 if active is None else int(active[i])
        return values[1]

    def add_actor_update(self, actor_loss: Tensor, alpha_loss: Tensor) -> None:
        """Add one actor and temperature update's losses ``[S]``."""
        self.actor_loss += actor_loss
        self.alpha_loss += alpha_loss
        self.actor_updates += 1

    def seed(self, which: int) -> UpdateStats:
        """Seed ``which``'s sums as a lone run's (0-d tensors, copies): what its checkpoint
        holds."""
        tensors = {f.name: getattr(self, f.name)[which].clone()
                   for f in dataclasses.fields(self) if f.name in _TENSORS}  # fmt: skip
        return UpdateStats(**tensors, critic_updates=self.seed_critic_updates[which],
                           actor_updates=self.actor_updates, env_steps=self.env_steps)  # fmt: skip

    def load_seed(self, which: int, saved: dict[str, object]) -> None:
        """Set seed ``which``'s sums from a lone run's (a checkpoint's ``stats``)."""
        with torch.no_grad():
            for name in _TENSORS:
                value = saved[name]
                assert isinstance(value, Tensor)
                getattr(self, name)[which] = value.to(self.critic_loss.device)
        self.seed_critic_updates[which] = int(saved["critic_updates"])  # type: ignore[call-overload]
        self.actor_updates = int(saved["actor_updates"])  # type: ignore[call-overload]
        self.env_steps = int(saved["env_steps"])  # type: ignore[call-overload]
        self.critic_updates = sum(self.seed_critic_updates)


_TENSORS = ("critic_loss", "actor_loss", "alpha_loss", "target_var", "q_mean", "q_std")
