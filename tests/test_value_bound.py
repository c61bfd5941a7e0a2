"""value_bound (idsrl.training.value_bound) by hand."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from idsrl import Config, train
from idsrl.training.value_bound import value_bound


def test_value_bound_by_hand() -> None:
    rewards = torch.tensor([0.5, -2.0, 3.0, 1.0])
    assert value_bound(rewards, 0.99) == pytest.approx(3.0 / 0.01)  # 300
    assert value_bound(rewards, 0.0) == 3.0  # no future: the best single reward
    # All rewards negative (Pendulum, pure costs): the bound is negative too.
    assert value_bound(torch.tensor([-4.0, -0.5]), 0.9) == pytest.approx(-5.0)
    assert math.isnan(value_bound(torch.zeros(0), 0.99))


def test_value_bound_errors() -> None:
    with pytest.raises(ValueError, match=r"gamma must be in \[0, 1\), got 1.0"):
        value_bound(torch.ones(3), 1.0)
    with pytest.raises(ValueError, match=r"rewards must be 1-D \[T\], got \(3, 1\)"):
        value_bound(torch.ones(3, 1), 0.99)


def test_the_script_reads_a_checkpoint_and_matches_the_logged_column(tmp_path: Path) -> None:
    # A tiny sac run with a checkpoint at its last step: scripts/value_bound.py recomputes
    # from the checkpoint's buffer the value_bound that metrics.csv logged at that step.
    out = tmp_path / "run"
    config = Config(algo="sac", env="Pendulum-v1", steps=200, learning_starts=100,
                    eval_every=200, eval_episodes=1, hidden_sizes=(16,), batch_size=16,
                    buffer_size=1_000, out=out, progress=False, tensorboard=False,
                    checkpoint_every=200, seed=1)  # fmt: skip
    train(config)
    with open(out / "metrics.csv") as handle:
        logged = list(csv.DictReader(handle))[-1]
    script = Path(__file__).resolve().parents[1] / "scripts" / "value_bound.py"
    done = subprocess.run([sys.executable, str(script), str(out), "--labels", "tiny"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    cells = [c.strip() for c in done.stdout.splitlines()[-1].strip("|").split("|")]
    assert cells[:2] == ["tiny", "200"]
    assert float(cells[4]) == round(float(logged["value_bound"]))
    assert float(logged["value_bound"]) < 0  # Pendulum's rewards are all <= 0
    bad = subprocess.run([sys.executable, str(script), str(out), "--labels", "a", "b"],
                         capture_output=True, text=True, check=False)  # fmt: skip
    assert bad.returncode == 2 and "give one --labels name per run: 1 runs, 2 names" in bad.stderr
