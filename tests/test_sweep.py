"""Sweeps: the grid, the process pool, skipping finished runs, resuming partial ones."""

from __future__ import annotations

import csv
import importlib.util
import json
from pathlib import Path

import pytest

from idsrl.cli import main
from idsrl.errors import ConfigError
from idsrl.sweep import SweepArgs, expand, run_state

OVERRIDES = (
    '{"learning_starts": 40, "eval_every": 40, "eval_episodes": 1, "hidden_sizes": [8], '
    '"batch_size": 8, "buffer_size": 400, "num_members": 2, "tensorboard": false}'
)


def test_grid_expands_to_one_run_per_cell(tmp_path: Path) -> None:
    args = SweepArgs(out=tmp_path, preset="figure1")
    configs = expand(args)
    assert len(configs) == 4 * 3 * 2 * 4
    sparse = [c for c in configs if c.sparsity == 0.9]
    assert len(sparse) == 48 and all("sparse0.9" in str(c.out) for c in sparse)
    assert len({c.out for c in configs}) == len(configs)
    with pytest.raises(ConfigError, match="bogus"):
        expand(SweepArgs(out=tmp_path, overrides={"bogus": 1}))


def test_process_pool_sweep_trains_skips_and_resumes(tmp_path: Path) -> None:
    flags = [
        "sweep",
        "--out",
        str(tmp_path),
        "--envs",
        "Pendulum-v1",
        "--algos",
        "ids",
        "sac",
        "--seeds",
        "0",
        "1",
        "--steps",
        "80",
        "--workers",
        "2",
        "--overrides",
        OVERRIDES,
    ]
    assert main(flags) == 0
    configs = expand(
        SweepArgs(
            out=tmp_path,
            envs=["Pendulum-v1"],
            algos=["ids", "sac"],
            seeds=[0, 1],
            steps=80,
            overrides=json.loads(OVERRIDES),
        )
    )
    assert all(run_state(c) == "done" for c in configs)
    for c in configs:
        assert c.out is not None
        with open(Path(c.out) / "metrics.csv") as handle:
            assert [int(r["step"]) for r in csv.DictReader(handle)] == [40, 80]
    assert (tmp_path / "Pendulum-v1" / "curves.png").is_file()
    # A longer goal resumes every run from its checkpoint instead of starting over.
    assert main([*flags[:-4], "--steps", "120", "--workers", "1", "--overrides", OVERRIDES]) == 0
    with open(tmp_path / "Pendulum-v1" / "ids" / "seed0" / "metrics.csv") as handle:
        assert [int(r["step"]) for r in csv.DictReader(handle)] == [40, 80, 120]


@pytest.mark.skipif(importlib.util.find_spec("ray") is not None, reason="ray is installed")
def test_ray_backend_without_ray_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(
        [
            "sweep",
            "--out",
            str(tmp_path),
            "--envs",
            "Pendulum-v1",
            "--seeds",
            "0",
            "--steps",
            "80",
            "--backend",
            "ray",
            "--overrides",
            OVERRIDES,
        ]
    )
    assert code == 2 and "pip install" in capsys.readouterr().err
