"""The learner's one persistence format: a seed's state as a lone run's.

:func:`seed_state` is what a checkpoint's ``"learner"`` entry holds for one run, whichever
process trained it (alone or among other seeds): the networks' rows of that seed, its
temperatures, its three optimizers as ``torch.optim.Adam`` state dicts over its blocks, its
noise generator, its running sums and acting statistics. :func:`load_seed_state` puts such a
state into any seed of a learner, so a run resumes alone or among other seeds, and
checkpoints written since the format began (a lone learner with ``torch.optim.Adam``, or a
seed of a ``--seeds`` process) load alike.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor

from idsrl.algo.acting_stats import ActingStats
from idsrl.core.optim import SlotAdam

if TYPE_CHECKING:
    from idsrl.algo.learner import EnsembleLearner

#: The learner's modules in a state: name, and whether a seed's block is its N members (the
#: actor) or its E critics.
MODULES = (("actor", "n"), ("critic", "num_critics"), ("target_critic", "num_critics"))
OPTIMIZERS = ("actor_opt", "critic_opt", "alpha_opt")


def adam_param_groups(opt: SlotAdam) -> list[dict[str, Any]]:
    """The ``param_groups`` of the ``torch.optim.Adam`` state dict a lone run's optimizer
    over one slot's blocks would save (its hyper-parameters; read back by no one but kept so
    that the optimizer states are Adam state dicts)."""
    return [
        {
            "lr": opt.lr, "betas": opt.betas, "eps": opt.eps, "weight_decay": 0.0,
            "amsgrad": False, "maximize": False, "foreach": None, "capturable": False,
            "differentiable": False, "fused": opt.fused,
            "params": list(range(len(opt.params))),
        }
    ]  # fmt: skip


def _rows(tensors: dict[str, Tensor], which: int, block: int) -> dict[str, Tensor]:
    return {k: v[which * block : (which + 1) * block].clone() for k, v in tensors.items()}


def seed_state(learner: EnsembleLearner, which: int) -> dict[str, Any]:
    """Seed ``which``'s state in the lone-run format (see the module docstring)."""
    n = learner.n
    state: dict[str, Any] = {
        name: _rows(getattr(learner, name).state_dict(), which, getattr(learner, block))
        for name, block in MODULES
    }
    state["log_alpha"] = learner.log_alpha.detach()[which * n : (which + 1) * n].cpu().clone()
    for name in OPTIMIZERS:
        opt = getattr(learner, name)
        state[name] = {"state": opt.slot_state(which), "param_groups": adam_param_groups(opt)}
    state["generator"] = learner.generators[which].get_state()
    state["stats"] = dataclasses.asdict(learner.stats.seed(which))
    state["acting_stats"] = learner.seed_acting[which].state_dict()
    state["running_scale"] = learner.seed_scales[which].state_dict()
    return state


def load_seed_state(learner: EnsembleLearner, which: int, state: dict[str, Any]) -> None:
    """Load a lone-run state (:func:`seed_state`, e.g. a checkpoint's) into seed ``which``."""
    n = learner.n
    with torch.no_grad():
        for name, block_name in MODULES:
            block = getattr(learner, block_name)
            mine = getattr(learner, name).state_dict()
            for key, value in state[name].items():
                mine[key][which * block : (which + 1) * block] = value.to(learner.device)
        learner.log_alpha[which * n : (which + 1) * n] = state["log_alpha"].to(learner.device)
    learner.actor.net.refresh_shadow()
    learner.critic.net.refresh_shadow()
    for name in OPTIMIZERS:
        getattr(learner, name).load_slot_state(which, state[name]["state"])
    learner.generators[which].set_state(state["generator"])
    learner.stats.load_seed(which, state["stats"])
    # Checkpoints older than the acting diagnostics hold neither (and only ids_scale=none).
    learner.seed_acting[which] = ActingStats(learner.config, learner.device)
    if "acting_stats" in state:
        learner.seed_acting[which].load_state_dict(state["acting_stats"])
    if "running_scale" in state:
        learner.seed_scales[which].load_state_dict(state["running_scale"])
