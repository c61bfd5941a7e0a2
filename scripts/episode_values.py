"""What the critics value along one episode against what the episode earns. Markdown.

    python scripts/episode_values.py RUN [--episode greedy explore] [--every 50]
        [--seed SEED] [--max-steps N]

Loads RUN's newest checkpoint (idsrl.Agent.load) and plays one episode per --episode kind
from the same reset seed (by default the run's first evaluation start state): 'greedy' is the
evaluation rule, 'explore' the behaviour rule (IDS). Every --every steps a row gives the
ensemble's mean Q of the action taken (mean over every critic), the discounted return the
episode then collected from that step on (its rewards, gamma from the run's config, 0 after
the episode's end: a time limit counts as the end here too), and the first observation
coordinate (MountainCar's position). With an optimistic backup (--backup-optimism, capped at
C by --backup-optimism-cap) the critics learn up to gamma * C / (1 - gamma) above the returns
from the bonus alone; the last line prints that ceiling, which a critic can reach only where
no episode ends.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from idsrl import Agent
from idsrl.algo import acting
from idsrl.envs import ActionScaler, build_env
from idsrl.training.evaluation import eval_start_seed


def play(agent: Agent, explore: bool, seed: int, max_steps: int) -> dict[str, np.ndarray]:
    """One episode: per step the observation's first coordinate, the mean Q of the action
    taken, and the reward."""
    learner = agent.learner
    env = build_env(agent.config)
    scaler = ActionScaler(env.action_space)
    first, qs, rewards = [], [], []
    try:
        obs, _ = env.reset(seed=seed)
        for _ in range(max_steps):
            state = torch.as_tensor(obs, dtype=torch.float32, device=learner.device)
            rule = acting.explore_action if explore else acting.greedy_action
            with torch.no_grad():
                action = rule(learner, state)  # [A], in [-1, 1]
                every_critic = action.view(1, 1, -1).expand(learner.num_critics, 1, -1)
                q = learner.critic(state.view(1, 1, -1), every_critic)  # [E, 1]
            first.append(float(np.asarray(obs).reshape(-1)[0]))
            qs.append(float(q.mean()))
            obs, reward, terminated, truncated, _ = env.step(scaler.to_env(action.cpu().numpy()))
            rewards.append(float(reward))
            if terminated or truncated:
                break
    finally:
        env.close()
    return {"x": np.array(first), "q": np.array(qs), "r": np.array(rewards)}


def returns_to_go(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """G_t = sum_k gamma^k r_{t+k} over the rest of the episode."""
    out = np.zeros_like(rewards)
    total = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        total = rewards[t] + gamma * total
        out[t] = total
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a run directory with checkpoints")
    parser.add_argument("--episode", nargs="+", choices=["greedy", "explore"],
                        default=["greedy", "explore"], help="which rules to play")  # fmt: skip
    parser.add_argument("--every", type=int, default=50, help="a row every this many steps")
    parser.add_argument("--seed", type=int, help="reset seed (default: the first eval start)")
    parser.add_argument("--max-steps", type=int, default=1000, help="steps at most")
    args = parser.parse_args()
    if args.every < 1 or args.max_steps < 1:
        parser.error("--every and --max-steps must be at least 1")
    agent = Agent.load(args.run, device="cpu")
    config = agent.config
    seed = eval_start_seed(config.seed) if args.seed is None else args.seed
    print("| episode | step | position | mean Q of the action | return to go | Q − return |")
    print("|---|---:|---:|---:|---:|---:|")
    for kind in args.episode:
        ep = play(agent, kind == "explore", seed, args.max_steps)
        g = returns_to_go(ep["r"], config.gamma)
        steps = list(range(0, len(g), args.every))
        if steps[-1] != len(g) - 1:
            steps.append(len(g) - 1)
        label = f"{kind} ({len(g)} steps, return {ep['r'].sum():.1f})"
        for t in steps:
            print(f"| {label} | {t} | {ep['x'][t]:.3f} | {ep['q'][t]:.1f} | {g[t]:.1f} "
                  f"| {ep['q'][t] - g[t]:+.1f} |")  # fmt: skip
    cap = config.backup_optimism_cap
    if config.backup_optimism > 0 and cap > 0:
        ceiling = config.gamma * cap / (1 - config.gamma)
        print(
            f"\nbonus ceiling gamma * C / (1 - gamma) = {ceiling:.1f} (C = {cap:g}, "
            f"gamma = {config.gamma:g}); reset seed {seed}"
        )
    else:
        print(f"\nreset seed {seed}")


if __name__ == "__main__":
    main()
