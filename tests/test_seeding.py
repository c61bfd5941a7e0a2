"""Independent random streams: no two seeds or roles of a run share one (idsrl.core.seeding)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import torch
from gymnasium.utils.seeding import np_random

from idsrl.algo.config import Config
from idsrl.core import seeding
from idsrl.training.evaluation import eval_start_seed

SEEDS = range(10)
PREFIX = 8  # draws compared per stream


#: How each role's stream is drawn in a run (the generator kinds the code uses for it).
def _torch_draw(role: str) -> Callable[[int], np.ndarray]:
    return lambda s: torch.rand(PREFIX, generator=seeding.torch_generator(s, role)).numpy()


DRAWS: dict[str, Callable[[int], np.ndarray]] = {
    **{role: _torch_draw(role) for role in ("weights", "noise", "replay", "masks", "critic_prior")},
    "warmup": lambda s: seeding.numpy_generator(s, "warmup").random(PREFIX),
    "env": lambda s: np_random(seeding.int_seed(s, "env"))[0].random(PREFIX),
    "action_noise": lambda s: seeding.numpy_generator(s, "action_noise").random(PREFIX),
}


def shared_prefixes(streams: dict[tuple[object, ...], np.ndarray]) -> list[tuple[object, ...]]:
    """Pairs of streams whose first draws agree (any of their first PREFIX values in common
    counts: a stream offset by a few draws from another shares values with it too)."""
    seen: dict[float, tuple[object, ...]] = {}
    clashes = []
    for name, values in streams.items():
        for v in np.asarray(values, dtype=np.float32).tolist():
            if v in seen and seen[v] != name:
                clashes.append((seen[v], name))
            seen.setdefault(v, name)
    return clashes


def test_roles_are_a_fixed_list() -> None:
    # The order is part of what a seed means: appending a role keeps every earlier stream.
    assert seeding.ROLES[:7] == ("weights", "noise", "replay", "masks", "warmup", "env", "global")
    assert set(DRAWS) | {"global"} == set(seeding.ROLES)
    with pytest.raises(ValueError, match="unknown random stream role 'wieghts'"):
        seeding.seed_sequence(0, "wieghts")


def test_seeds_0_to_9_share_no_stream_prefix_across_roles() -> None:
    streams: dict[tuple[object, ...], np.ndarray] = {}
    for s in SEEDS:
        for role, draw in DRAWS.items():
            streams[(s, role)] = draw(s)
        torch.manual_seed(seeding.torch_seed(s, "global"))
        streams[(s, "global")] = torch.rand(PREFIX).numpy()
        for episode in range(10):  # the evaluation start states (env resets) of the run
            streams[(s, "eval", episode)] = np_random(eval_start_seed(s) + episode)[0].random(
                PREFIX
            )
    assert len(streams) == len(SEEDS) * (len(seeding.ROLES) + 10)
    assert shared_prefixes(streams) == []


def test_the_check_finds_the_old_overlapping_scheme() -> None:
    """Before idsrl.core.seeding, seed s's weights came from s, its noise from s + 1, replay from
    s + 2: seed s's noise was seed s + 1's weights. The check above sees that."""
    old = {}
    for s in range(3):
        for offset, role in enumerate(("weights", "noise", "replay")):
            g = torch.Generator().manual_seed(s + offset)
            old[(s, role)] = torch.rand(PREFIX, generator=g).numpy()
    assert ((1, "weights"), (0, "noise")) in shared_prefixes(old) or (
        (0, "noise"),
        (1, "weights"),
    ) in shared_prefixes(old)


def test_a_run_draws_every_role_from_its_own_stream() -> None:
    """The generators a lone run builds hold exactly its streams (wiring, not just the
    scheme): weights, noise, replay, masks, warm-up, the env's first reset."""
    from idsrl.training.trainer import Trainer

    config = Config(algo="ids", env="Pendulum-v1", seed=3, steps=30, learning_starts=10,
                    num_members=2, hidden_sizes=(8,), batch_size=4, buffer_size=32,
                    bootstrap_prob=0.5, progress=False, tensorboard=False)  # fmt: skip
    trainer = Trainer(config)
    try:
        learner, buffer, run = trainer.learner, trainer.buffers[0], trainer.runs[0]
        noise = seeding.torch_generator(3, "noise")
        assert torch.equal(learner.generator.get_state(), noise.get_state())
        assert torch.equal(buffer.generator.get_state(),
                           seeding.torch_generator(3, "replay").get_state())  # fmt: skip
        assert torch.equal(buffer.mask_generator.get_state(),
                           seeding.torch_generator(3, "masks").get_state())  # fmt: skip
        assert run.rng.random() == seeding.numpy_generator(3, "warmup").random()
        assert run.episode.reset_seed == seeding.int_seed(3, "env")
        # The initial weights: the actor's first layer is the first draw of "weights".
        w = learner.actor.net.weights[0]
        bound = 1.0 / w.shape[1] ** 0.5
        first = torch.rand(w.shape, generator=seeding.torch_generator(3, "weights"))
        torch.testing.assert_close(w.detach(), (first * 2 - 1) * bound)
    finally:
        trainer.close()
