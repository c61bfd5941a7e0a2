"""scripts/episode_values.py: the critics' values along an episode against its returns."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from idsrl import Config, train

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "episode_values.py"


def rows(stdout: str) -> list[list[str]]:
    lines = [line for line in stdout.splitlines() if line.startswith("| ") and "---" not in line]
    return [[c.strip() for c in line.strip("|").split("|")] for line in lines[1:]]


def test_values_and_returns_to_go_along_both_episodes(tmp_path: Path) -> None:
    # A tiny ids run with the capped optimistic backup; Pendulum's episodes are 200 steps.
    out = tmp_path / "run"
    config = Config(algo="ids", env="Pendulum-v1", steps=300, learning_starts=100,
                    eval_every=300, eval_episodes=1, hidden_sizes=(16,), batch_size=16,
                    num_members=2, buffer_size=1_000, out=out, progress=False,
                    tensorboard=False, checkpoint_every=300, seed=3, backup_optimism=10.0,
                    backup_optimism_cap=0.5)  # fmt: skip
    train(config)
    done = subprocess.run([sys.executable, str(SCRIPT), str(out), "--every", "50"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    table = rows(done.stdout)
    for kind in ("greedy", "explore"):
        mine = [r for r in table if r[0].startswith(kind)]
        assert [int(r[1]) for r in mine] == [0, 50, 100, 150, 199]
        assert mine[0][0].startswith(f"{kind} (200 steps, return -")
        for r in mine:
            q, g, gap = float(r[3]), float(r[4]), float(r[5])
            assert abs(q - g - gap) <= 0.11  # each cell rounded to 0.1
            assert g <= 0  # Pendulum's rewards are all <= 0
        # The return to go of the last step is its own reward: above the start's, which
        # discounts 200 costs.
        assert float(mine[-1][4]) > float(mine[0][4])
    assert "bonus ceiling gamma * C / (1 - gamma) = 49.5 (C = 0.5, gamma = 0.99)" in done.stdout
    bad = subprocess.run([sys.executable, str(SCRIPT), str(out), "--every", "0"],
                         capture_output=True, text=True, check=False)  # fmt: skip
    assert bad.returncode == 2 and "--every and --max-steps must be at least 1" in bad.stderr
