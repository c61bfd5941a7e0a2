"""Replay buffer: preallocated tensors on the learner's device, with per-member bootstrap masks."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor


@dataclass
class Batch:
    """A minibatch; ``mask`` is ``[N, B]`` (member n trains on sample b iff mask[n, b] = 1)."""

    obs: Tensor
    act: Tensor
    reward: Tensor
    next_obs: Tensor
    terminated: Tensor
    mask: Tensor


def bootstrap_masks(
    count: int, members: int, prob: float, generator: torch.Generator, device: torch.device
) -> Tensor:
    """SPEC §1: ``m_n ~ Bernoulli(beta)`` per member, ``[count, members]`` floats.

    An all-zero row gets one uniformly random member set to 1 (SUNRISE's fix), so no stored
    transition is wasted; with ``beta = 1`` every entry is 1.
    """
    if prob >= 1.0:
        return torch.ones(count, members, device=device)
    masks = (torch.rand(count, members, generator=generator, device=device) < prob).float()
    empty = masks.sum(1) == 0
    pick = torch.randint(members, (count,), generator=generator, device=device)
    masks[empty, pick[empty]] = 1.0
    return masks


class ReplayBuffer:
    """FIFO replay of ``capacity`` transitions; ``terminated`` and ``truncated`` kept apart."""

    def __init__(
        self,
        capacity: int,
        obs_dim: int,
        act_dim: int,
        members: int,
        bootstrap_prob: float,
        device: torch.device,
        seed: int,
    ) -> None:
        self.capacity = capacity
        self.members = members
        self.bootstrap_prob = bootstrap_prob
        self.device = device
        self.generator = torch.Generator(device=device)
        self.generator.manual_seed(seed)

        def zeros(*shape: int) -> Tensor:
            return torch.zeros(capacity, *shape, dtype=torch.float32, device=device)

        self.obs = zeros(obs_dim)
        self.act = zeros(act_dim)
        self.reward = zeros()
        self.next_obs = zeros(obs_dim)
        self.terminated = zeros()
        self.truncated = zeros()
        self.mask = zeros(members)
        self.ptr = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def nbytes(self) -> int:
        """Bytes held by the preallocated storage."""
        return sum(t.numel() * t.element_size() for t in self._tensors().values())

    def _tensors(self) -> dict[str, Tensor]:
        return {
            "obs": self.obs,
            "act": self.act,
            "reward": self.reward,
            "next_obs": self.next_obs,
            "terminated": self.terminated,
            "truncated": self.truncated,
            "mask": self.mask,
        }

    def add(
        self,
        obs: np.ndarray,
        act: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
    ) -> None:
        """Store one transition (``act`` in the normalised ``[-1, 1]`` space)."""
        i = self.ptr
        row = torch.as_tensor(
            np.concatenate(
                [obs, act, [reward], next_obs, [float(terminated), float(truncated)]]
            ).astype(np.float32)
        ).to(self.device, non_blocking=True)
        o, a = self.obs.shape[1], self.act.shape[1]
        self.obs[i] = row[:o]
        self.act[i] = row[o : o + a]
        self.reward[i] = row[o + a]
        self.next_obs[i] = row[o + a + 1 : 2 * o + a + 1]
        self.terminated[i] = row[-2]
        self.truncated[i] = row[-1]
        if self.bootstrap_prob >= 1.0:
            self.mask[i].fill_(1.0)  # every member trains on it: no draw, no allocation
        else:
            self.mask[i] = bootstrap_masks(
                1, self.members, self.bootstrap_prob, self.generator, self.device
            )[0]
        self.ptr = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int) -> Batch:
        """One uniform minibatch, shared by all members (their masks differ)."""
        idx = torch.randint(self.size, (batch_size,), generator=self.generator, device=self.device)
        return Batch(
            obs=self.obs[idx],
            act=self.act[idx],
            reward=self.reward[idx],
            next_obs=self.next_obs[idx],
            terminated=self.terminated[idx],
            mask=self.mask[idx].T,
        )

    def state_dict(self) -> dict[str, Any]:
        """The stored transitions (only the filled part), pointer and sampling RNG."""
        tensors = {k: v[: self.size].cpu() for k, v in self._tensors().items()}
        return {
            "tensors": tensors,
            "ptr": self.ptr,
            "size": self.size,
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        size = int(state["size"])
        if size > self.capacity:
            raise ValueError(f"checkpoint holds {size} transitions, capacity is {self.capacity}")
        for name, tensor in self._tensors().items():
            stored = state["tensors"][name]
            if stored.shape[1:] != tensor.shape[1:] or stored.shape[0] != size:
                raise ValueError(f"replay field {name!r} has shape {tuple(stored.shape)}")
            tensor[:size] = stored.to(self.device)
        self.ptr = int(state["ptr"])
        self.size = size
        self.generator.set_state(state["generator"])
