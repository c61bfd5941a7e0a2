"""Time ``EnsembleLearner.update`` alone on a filled replay buffer (Hopper-v5 shapes).

The lever A/Bs of docs/performance.md: run it with the old tree and the new one on
``PYTHONPATH``, alternating, e.g.::

    for i in 1 2 3 4; do for src in /tmp/old/src src; do
        PYTHONPATH=$src python scripts/bench_update.py sac --updates 500; done; done

It prints the mean milliseconds per update over ``--updates`` updates after 20 untimed ones.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from idsrl.algo.config import Config, resolve
from idsrl.algo.learner import EnsembleLearner
from idsrl.core.buffer import ReplayBuffer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("algo", choices=["ids", "ids-fixed", "sac", "redq", "sunrise"])
    parser.add_argument("--updates", type=int, default=100)
    parser.add_argument("--threads", type=int, default=0)
    parser.add_argument("--matmul-dtype", default="float32", choices=["float32", "bfloat16"])
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    obs_dim, act_dim = 11, 3  # Hopper-v5
    config = resolve(Config(algo=args.algo, env="Hopper-v5", matmul_dtype=args.matmul_dtype))
    device = torch.device("cpu")
    learner = EnsembleLearner(config, obs_dim, act_dim, device)
    assert config.num_members is not None and config.bootstrap_prob is not None
    buffer = ReplayBuffer(10_000, obs_dim, act_dim, config.num_members, config.bootstrap_prob,
                          device, 0)  # fmt: skip
    rng = np.random.default_rng(0)
    for _ in range(5_000):
        buffer.add(rng.normal(size=obs_dim), rng.uniform(-1, 1, act_dim), 1.0,
                   rng.normal(size=obs_dim), False, False)  # fmt: skip
    for _ in range(20):
        learner.update(buffer)
    start = time.perf_counter()
    for _ in range(args.updates):
        learner.update(buffer)
    ms = (time.perf_counter() - start) / args.updates * 1e3
    print(f"{args.algo} {args.matmul_dtype} update ms {ms:.2f}")


if __name__ == "__main__":
    main()
