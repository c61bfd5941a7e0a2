"""How the critics' disagreement sigma(s, a) (eq. 3's std over the ensemble) varies with the
action at a state, against how it varies between states. Markdown.

    python scripts/sigma_by_action.py RUN_OR_CHECKPOINT [...] --states 400 --actions 41

States: a uniform grid (per dimension, ``--states`` in all, rounded) over the observation
box, which must be bounded (MountainCarContinuous-v0's is); actions: ``--actions`` points
per action dimension on a grid over [-1, 1]^A (A = 1), or that many uniform draws (A > 1).
Per state: the mean of sigma over the actions, its std over the actions (population), and
max/min over the actions. Columns: the mean of sigma; "within a state": the mean over states
of the std over actions; "between states": the std over states of the per-state mean; the
median over states of max/min. A within-state spread far below the between-state one says
the ensemble's disagreement tells states apart, not actions.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from idsrl import Agent
from idsrl.algo import acting
from idsrl.core import formulas as fm


def grid_states(low: np.ndarray, high: np.ndarray, count: int) -> torch.Tensor:
    per = max(2, round(count ** (1 / len(low))))
    axes = [np.linspace(lo, hi, per) for lo, hi in zip(low, high, strict=True)]
    mesh = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(low))
    return torch.as_tensor(mesh, dtype=torch.float32)


def actions_of(act_dim: int, count: int) -> torch.Tensor:
    if act_dim == 1:
        return torch.linspace(-1.0, 1.0, count).view(-1, 1)
    return torch.rand((count, act_dim), generator=torch.Generator().manual_seed(0)) * 2 - 1


def row(path: Path, states: int, actions: int) -> str:
    agent = Agent.load(path, device="cpu")
    learner = agent.learner
    env = gym.make(agent.config.env)
    box = env.observation_space
    if not isinstance(box, gym.spaces.Box):
        raise SystemExit(f"{agent.config.env}'s observations are not a Box: no state grid")
    low, high = np.asarray(box.low, dtype=np.float64), np.asarray(box.high, dtype=np.float64)
    if not (np.isfinite(low).all() and np.isfinite(high).all()):
        raise SystemExit(f"{agent.config.env}'s observation box is unbounded: no state grid")
    obs = grid_states(low, high, states).to(learner.device)  # [S, obs]
    acts = actions_of(learner.act_dim, actions).to(learner.device)  # [K, A]
    sigmas = []
    with torch.no_grad():
        for state in obs:
            q = acting._critic_values(learner, state.view(1, 1, -1), acts.unsqueeze(0))[0]
            _, var = fm.ensemble_mean_var(q, dim=0)
            sigmas.append(var.sqrt())
    sigma = torch.stack(sigmas).double()  # [S, K]
    per_state = sigma.mean(1)
    within = sigma.std(1, unbiased=False).mean()
    between = per_state.std(unbiased=False)
    ratio = (sigma.max(1).values / sigma.min(1).values.clamp_min(1e-12)).median()
    return (f"| {path.name} | {len(obs)} x {len(acts)} | {float(sigma.mean()):.3g} | "
            f"{float(within):.3g} | {float(between):.3g} | {float(ratio):.3g} |")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="+", type=Path, help="run directories or checkpoints")
    parser.add_argument("--states", type=int, default=400)
    parser.add_argument("--actions", type=int, default=41)
    args = parser.parse_args()
    if args.states < 2 or args.actions < 2:
        parser.error("--states and --actions must be >= 2")
    print(
        "| checkpoint | states x actions | mean sigma | within a state (std over actions) "
        "| between states (std of the state means) | median max/min over actions |"
    )
    print("|---|---|---:|---:|---:|---:|")
    for path in args.paths:
        print(row(path, args.states, args.actions))


if __name__ == "__main__":
    main()
