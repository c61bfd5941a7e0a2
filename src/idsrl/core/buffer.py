"""Replay buffer: preallocated tensors on the learner's device, with per-member bootstrap masks."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from idsrl.core.seeding import torch_generator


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


_SCALAR_FIELDS = ("reward", "terminated", "truncated")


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
        """``seed``: the run's seed; minibatch indices come from its ``replay`` stream and
        the bootstrap masks from its ``masks`` stream (:mod:`idsrl.seeding`)."""
        self.capacity = capacity
        self.members = members
        self.bootstrap_prob = bootstrap_prob
        self.device = device
        self.generator = torch_generator(seed, "replay", device)
        self.mask_generator = torch_generator(seed, "masks", device)

        # One row per transition, [obs | act | reward | next_obs | terminated | truncated |
        # masks]: a minibatch is one gather of rows instead of seven, and obs and act are
        # adjacent, as the critic's input is. The fields are column views of it.
        widths = {"obs": obs_dim, "act": act_dim, "reward": 1, "next_obs": obs_dim,
                  "terminated": 1, "truncated": 1, "mask": members}  # fmt: skip
        self.storage = torch.zeros(capacity, sum(widths.values()), device=device)
        self._columns: dict[str, slice] = {}
        start = 0
        for name, width in widths.items():
            self._columns[name] = slice(start, start + width)
            start += width
        v = self.fields()
        self.obs, self.act, self.reward = v["obs"], v["act"], v["reward"]
        self.next_obs, self.terminated = v["next_obs"], v["terminated"]
        self.truncated, self.mask = v["truncated"], v["mask"]
        self.ptr = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def nbytes(self) -> int:
        """Bytes held by the preallocated storage."""
        return self.storage.numel() * self.storage.element_size()

    def fields(self, rows: Tensor | None = None) -> dict[str, Tensor]:
        """Column views of ``rows`` (default: the whole storage), one per field; reward,
        terminated and truncated are 1-D."""
        rows = self.storage if rows is None else rows
        return {
            name: rows[:, cols.start] if name in _SCALAR_FIELDS else rows[:, cols]
            for name, cols in self._columns.items()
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
        cols = self._columns
        row = np.concatenate(
            [obs, act, [reward], next_obs, [float(terminated), float(truncated)]]
        ).astype(np.float32)
        self.storage[i, : cols["truncated"].stop] = torch.as_tensor(row).to(
            self.device, non_blocking=True
        )
        if self.bootstrap_prob >= 1.0:
            self.mask[i].fill_(1.0)  # every member trains on it: no draw, no allocation
        else:
            self.mask[i] = bootstrap_masks(
                1, self.members, self.bootstrap_prob, self.mask_generator, self.device
            )[0]
        self.ptr = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int) -> Batch:
        """One uniform minibatch, shared by all members (their masks differ). The mask is
        made contiguous: a transposed view would lay out the products it enters column-major,
        and their sums over the batch would round differently from a seed-axis batch's."""
        idx = torch.randint(self.size, (batch_size,), generator=self.generator, device=self.device)
        f = self.fields(self.storage[idx])
        return Batch(
            obs=f["obs"], act=f["act"], reward=f["reward"], next_obs=f["next_obs"],
            terminated=f["terminated"], mask=f["mask"].T.contiguous(),
        )  # fmt: skip

    def state_dict(self) -> dict[str, Any]:
        """The stored transitions (only the filled part), pointer, sampling and mask RNGs."""
        # clone: a compact copy of the filled rows. A view would make torch.save write the
        # whole preallocated storage.
        tensors = {
            k: v[: self.size].clone(memory_format=torch.contiguous_format).cpu()
            for k, v in self.fields().items()
        }
        return {
            "tensors": tensors,
            "ptr": self.ptr,
            "size": self.size,
            "generator": self.generator.get_state(),
            "mask_generator": self.mask_generator.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        size = int(state["size"])
        if size > self.capacity:
            raise ValueError(f"checkpoint holds {size} transitions, capacity is {self.capacity}")
        for name, tensor in self.fields().items():
            stored = state["tensors"][name]
            if stored.shape[1:] != tensor.shape[1:] or stored.shape[0] != size:
                raise ValueError(f"replay field {name!r} has shape {tuple(stored.shape)}")
            tensor[:size] = stored.to(self.device)
        self.ptr = int(state["ptr"])
        self.size = size
        self.generator.set_state(state["generator"])
        if "mask_generator" in state:  # checkpoints before idsrl.seeding drew both from one
            self.mask_generator.set_state(state["mask_generator"])


class SeedReplay:
    """The replay buffers of S seeds trained in one process (one :class:`ReplayBuffer` each,
    each with its own sampling generator), sampled as one seed-axis :class:`Batch`:
    ``obs`` ``[S, B, obs]``, ``reward`` ``[S, B]``, ``mask`` ``[S, N, B]``."""

    def __init__(self, buffers: Sequence[ReplayBuffer]) -> None:
        if not buffers:
            raise ValueError("SeedReplay needs at least one buffer")
        self.buffers = list(buffers)
        self._last: list[Batch] | None = None

    def __len__(self) -> int:
        return min(len(b) for b in self.buffers)

    def sample(self, batch_size: int, active: Sequence[bool] | None = None) -> Batch:
        """A new minibatch for every seed where ``active`` (None: all); a seed that sits out
        gets its previous one again and its generator draws nothing."""
        if active is None or self._last is None:
            parts = [b.sample(batch_size) for b in self.buffers]
        else:
            previous = zip(self.buffers, active, self._last, strict=True)
            parts = [b.sample(batch_size) if on else last for b, on, last in previous]
        self._last = parts
        if len(parts) == 1:  # a lone run: views with a seed axis of 1, no copy per update
            return Batch(
                *(getattr(parts[0], f.name).unsqueeze(0) for f in dataclasses.fields(Batch))
            )
        return Batch(*(torch.stack([getattr(p, f.name) for p in parts])
                       for f in dataclasses.fields(Batch)))  # fmt: skip
