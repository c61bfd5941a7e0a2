"""``idsrl train --seeds``: several seeds in one process, each laid out, resumed and
checked as a lone run."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch

import idsrl_faults
from idsrl.cli import main
from idsrl.training.checkpoint import list_checkpoints

TIMING = {"wall_time", "env_steps_per_s"}
FLAGS = [
    "--algo", "ids", "--env", "Pendulum-v1", "--steps", "120", "--learning-starts", "40",
    "--eval-every", "40", "--eval-episodes", "1", "--checkpoint-every", "40",
    "--hidden-sizes", "16", "--batch-size", "16", "--buffer-size", "400",
    "--num-members", "2", "--max-critic-updates", "4", "--threads", "1", "--no-progress",
    "--no-tensorboard", "--matmul-dtype", "float32",  # the bit-for-bit claims are float32's
]  # fmt: skip


def rows(path: Path) -> list[dict[str, str]]:
    with open(path / "metrics.csv") as handle:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(handle)]


def test_each_seed_is_a_lone_run_and_learns_the_same_with_other_seeds(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    assert main(["train", *FLAGS, "--seeds", "0", "7", "--out", str(tmp_path / "both")]) == 0
    assert main(["train", *FLAGS, "--seeds", "7", "--out", str(tmp_path / "one")]) == 0
    for seed in (0, 7):
        run = tmp_path / "both" / f"seed{seed}"
        config = json.loads((run / "config.json").read_text())["config"]
        assert config["seed"] == seed and config["seeds"] is None
        assert [int(r["step"]) for r in rows(run)] == [40, 80, 120]
        assert float(rows(run)[-1]["critic_updates"]) > 0
        assert [p.name for p in list_checkpoints(run)] == [
            "checkpoint-0000000120.pt", "checkpoint-0000000080.pt"
        ]  # fmt: skip
    # Seed 7's numbers do not depend on seed 0 sharing its process, and are its lone run's
    # (idsrl train --seed 7): bitwise, every column but the timing.
    assert main(["train", *FLAGS, "--seed", "7", "--out", str(tmp_path / "lone")]) == 0
    assert rows(tmp_path / "both" / "seed7") == rows(tmp_path / "one" / "seed7")
    assert rows(tmp_path / "both" / "seed7") == rows(tmp_path / "lone")
    assert rows(tmp_path / "both" / "seed0") != rows(tmp_path / "both" / "seed7")
    # A seed's directory is an ordinary run: evaluate reads it, a lone resume continues it.
    assert main(["evaluate", str(tmp_path / "both" / "seed0"), "--episodes", "1"]) == 0
    assert main(["train", "--resume", str(tmp_path / "both" / "seed0"), "--steps", "160"]) == 0
    assert [int(r["step"]) for r in rows(tmp_path / "both" / "seed0")] == [40, 80, 120, 160]


def test_resume_continues_every_seed_exactly(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    assert main(["train", *FLAGS, "--seeds", "1", "2", "--out", str(whole)]) == 0
    flags = [f if f != "120" else "80" for f in FLAGS]
    assert main(["train", *flags, "--seeds", "1", "2", "--out", str(parts)]) == 0
    # A process killed between the two seeds' checkpoints: seed 1 is one checkpoint ahead.
    (parts / "seed2" / "checkpoints" / "checkpoint-0000000080.pt").unlink()
    assert main(["train", "--resume", str(parts), "--steps", "120"]) == 0
    for seed in (1, 2):
        assert rows(parts / f"seed{seed}") == rows(whole / f"seed{seed}")
    assert (parts / "seed1" / "checkpoints" / "checkpoint-0000000080.pt.corrupt").exists()


def test_a_non_finite_seed_stops_the_process_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    env = idsrl_faults.QUALIFIED_ID
    kwargs = json.dumps({"fault": "nan_reward", "at": 90, "only_seed": 4})
    flags = [*FLAGS, "--env", env, "--env-kwargs", kwargs, "--seeds", "3", "4",
             "--out", str(tmp_path)]  # fmt: skip
    assert main(["train", *flags]) == 1
    err = capsys.readouterr().err
    assert "seed 4: non-finite reward at step 90" in err
    assert (tmp_path / "seed4" / "nonfinite.json").exists()
    assert not (tmp_path / "seed3" / "nonfinite.json").exists()
    for seed in (3, 4):
        assert [p.name for p in list_checkpoints(tmp_path / f"seed{seed}")] == [
            "checkpoint-0000000080.pt", "checkpoint-0000000040.pt"
        ]  # fmt: skip


def test_seeds_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", *FLAGS, "--seeds", "1", "1", "--out", str(tmp_path)]) == 2
    assert "seeds must be distinct" in capsys.readouterr().err
    assert main(["train", *FLAGS, "--seeds", "1", "--steps", "80", "--out", str(tmp_path)]) == 0
    assert main(["train", *FLAGS, "--seeds", "1", "--out", str(tmp_path)]) == 2
    assert "already holds a run" in capsys.readouterr().err
    # A config that fails to build (an unknown env) creates no run directory.
    fresh = tmp_path / "fresh"
    assert main(["train", *FLAGS, "--env", "NoSuchEnv-v0", "--seeds", "1", "2",
                 "--out", str(fresh)]) == 2  # fmt: skip
    assert not fresh.exists()
