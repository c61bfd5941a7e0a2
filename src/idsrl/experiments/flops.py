"""Analytic FLOP counts of one training env step, from the network shapes (SPEC §7).

Convention: only the matrix products of the MLPs are counted, 2 FLOPs per multiply-add.
Bias additions, activations, the policy's log-probabilities, losses, Adam and the Polyak
average are elementwise work and are not counted (they are a few percent of the matmul
FLOPs at width 256), so a rate computed from these counts is a lower bound of the
arithmetic done. ``tests/test_bench.py`` checks them against a hand count and against
torch's FLOP counter.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

from idsrl.algo.config import Config, resolve


def mlp_forward_flops(sizes: Sequence[int], rows: int) -> int:
    """Matmul FLOPs of one MLP forward pass over ``rows`` inputs.

    ``sizes`` is ``[in, *hidden, out]``; every layer costs ``2 * rows * fan_in * fan_out``.
    For an ensemble, ``rows`` is the number of (member, sample) pairs computed.
    """
    return sum(2 * rows * a * b for a, b in itertools.pairwise(sizes))


def mlp_backward_flops(
    sizes: Sequence[int], rows: int, *, weight_grads: bool, input_grad: bool
) -> int:
    """Matmul FLOPs of one MLP backward pass over ``rows`` inputs.

    Each layer's gradient with respect to its input (``grad @ W^T``) costs as much as its
    forward matmul, and so does its weight gradient (``x^T @ grad``). Autograd computes the
    first layer's input gradient only when the input needs one (``input_grad``: the actor loss
    differentiates the critic with respect to the action), and weight gradients only for
    trained parameters (``weight_grads``; the actor loss uses detached critic weights).
    """
    total = 0
    for layer, (a, b) in enumerate(itertools.pairwise(sizes)):
        matmul = 2 * rows * a * b
        if weight_grads:
            total += matmul
        if layer > 0 or input_grad:
            total += matmul
    return total


@dataclass(frozen=True)
class Shapes:
    """What the FLOP count of one algorithm depends on (a resolved config plus env sizes)."""

    obs_dim: int
    act_dim: int
    hidden: tuple[int, ...]
    batch: int
    members: int
    """N, the actors."""
    critics_per_member: int
    target_subset: int
    """|M|: target critics evaluated per member's next action."""
    actor_q: str
    """'own' (each member's own critics at its action) or 'mean' (all critics at all)."""
    explore: str
    """'ids', 'ucb' or 'sample'."""
    candidates_per_actor: int = 1
    actor_optimism: float = 0.0
    """kappa > 0 evaluates every critic at every member's actions, as actor_q='mean' does."""
    uniform_candidates: int = 0
    """M uniform candidates the ids rule judges beside the actors' K."""
    backup_optimism: float = 0.0
    """beta_b > 0 evaluates every target critic at one next action per transition."""

    @classmethod
    def of(cls, config: Config, obs_dim: int, act_dim: int) -> Shapes:
        c = resolve(config)
        assert c.num_members is not None and c.critics_per_member is not None
        assert c.target_subset is not None and c.actor_q is not None and c.explore is not None
        return cls(obs_dim, act_dim, tuple(c.hidden_sizes), c.batch_size, c.num_members,
                   c.critics_per_member, c.target_subset, c.actor_q, c.explore,
                   c.candidates_per_actor, c.actor_optimism,
                   c.uniform_candidates, c.backup_optimism)  # fmt: skip

    @property
    def critics(self) -> int:
        return self.members * self.critics_per_member

    @property
    def actor_sizes(self) -> list[int]:
        return [self.obs_dim, *self.hidden, 2 * self.act_dim]

    @property
    def critic_sizes(self) -> list[int]:
        return [self.obs_dim + self.act_dim, *self.hidden, 1]


def critic_update_flops(s: Shapes) -> int:
    """One critic update of all members (``EnsembleLearner.update_critic``).

    Actor forward at ``s'`` (N x B rows); target critics forward over the |M| subset critics
    at each of the N members' next actions (|M| x N x B rows, for both target pools); online
    critics forward and backward with weight gradients (E x B rows, E = N * critics per
    member); with ``backup_optimism > 0`` every target critic at one next action too (E x B
    rows).
    """
    rows = s.critics * s.batch
    return (
        (mlp_forward_flops(s.critic_sizes, rows) if s.backup_optimism > 0 else 0)
        + mlp_forward_flops(s.actor_sizes, s.members * s.batch)
        + mlp_forward_flops(s.critic_sizes, s.target_subset * s.members * s.batch)
        + mlp_forward_flops(s.critic_sizes, rows)
        + mlp_backward_flops(s.critic_sizes, rows, weight_grads=True, input_grad=False)
    )


def actor_update_flops(s: Shapes) -> int:
    """One actor (and temperature) update of all members (``EnsembleLearner.update_actor``).

    Actor forward and backward (N x B rows); critic forward and the backward to the action
    input through frozen weights: ``actor_q='own'`` evaluates each member's own critics at its
    actions (E x B rows), ``'mean'`` (or ``actor_optimism > 0``) every critic at every
    member's actions (E x N x B rows).
    """
    every = s.actor_q == "mean" or s.actor_optimism > 0
    rows = s.critics * s.batch * (s.members if every else 1)
    actor_rows = s.members * s.batch
    return (
        mlp_forward_flops(s.actor_sizes, actor_rows)
        + mlp_backward_flops(s.actor_sizes, actor_rows, weight_grads=True, input_grad=False)
        + mlp_forward_flops(s.critic_sizes, rows)
        + mlp_backward_flops(s.critic_sizes, rows, weight_grads=False, input_grad=True)
    )


def acting_flops(s: Shapes) -> int:
    """One behaviour action (``acting.explore_action``) for one observation.

    Every rule runs all N actors once; ``ids`` then evaluates all E critics at the K = k*N
    candidates and the M uniform ones, ``ucb`` at the N candidates, ``sample`` evaluates no
    critic.
    """
    actors = mlp_forward_flops(s.actor_sizes, s.members)
    if s.explore == "sample":
        return actors
    if s.explore == "ids":
        k = s.members * s.candidates_per_actor + s.uniform_candidates
    else:
        k = s.members
    return actors + mlp_forward_flops(s.critic_sizes, s.critics * k)


def env_step_flops(s: Shapes, utd: float) -> float:
    """FLOPs of one training env step: ``utd`` critic updates, one actor update, one action."""
    return utd * critic_update_flops(s) + actor_update_flops(s) + acting_flops(s)
