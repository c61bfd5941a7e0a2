"""Stable-Baselines3's SAC as the reference of idsrl's sac: a run directory like idsrl's."""

from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("stable_baselines3", reason="the SB3 reference needs stable-baselines3")

from idsrl.algo.config import Config, resolve
from idsrl.core.provenance import code_record
from idsrl.envs import build_env
from idsrl.errors import ConfigError
from idsrl.experiments import sb3_reference
from idsrl.experiments.sb3_reference import SB3_ALGO, train_sb3_sac
from idsrl.training.evaluation import eval_start_seed, evaluate_policy
from idsrl.training.records import METRIC_FIELDS


def tiny(out: Path | None, **changes: Any) -> Config:
    values: dict[str, Any] = dict(
        algo="sac", env="Pendulum-v1", steps=300, learning_starts=100, eval_every=150,
        eval_episodes=1, hidden_sizes=(16,), batch_size=16, buffer_size=2_000, threads=1,
        progress=False, tensorboard=False, seed=3, out=out,
    )  # fmt: skip
    values.update(changes)
    return Config(**values)


@pytest.fixture
def models(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """The SB3 models the runs of a test build, in order."""
    built: list[Any] = []
    make = sb3_reference._stats_sac

    def recording(*args: Any) -> Any:
        built.append(make(*args))
        return built[-1]

    monkeypatch.setattr(sb3_reference, "_stats_sac", recording)
    return built


def read_rows(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with open(path) as handle:
        reader = csv.DictReader(handle)
        return list(reader.fieldnames or []), list(reader)


def test_run_directory_reads_like_an_idsrl_run(tmp_path: Path, models: list[Any]) -> None:
    config = tiny(tmp_path / "run")
    rows = train_sb3_sac(config)

    header, saved = read_rows(tmp_path / "run" / "metrics.csv")
    assert header == METRIC_FIELDS
    assert [int(r["step"]) for r in saved] == [150, 300]
    assert [list(r) for r in rows] == [METRIC_FIELDS] * 2
    for row, written in zip(rows, saved, strict=True):
        for name in METRIC_FIELDS:
            value = float(written[name])
            assert value == row[name] or (math.isnan(value) and math.isnan(row[name])), name
    # One gradient step per env step after learning_starts (the first after step 101).
    assert [r["critic_updates"] for r in rows] == [50, 150]
    assert all(r["utd"] == 1.0 and r["choice_steps"] == 0.0 for r in rows)
    assert [r["policy_steps"] for r in rows] == [50, 150]
    assert all(math.isfinite(r["alpha"]) and r["alpha_min"] == r["alpha"] for r in rows)
    assert all(math.isnan(r["q_mean"]) and math.isnan(r["policy_entropy"]) for r in rows)
    assert rows[1]["train_episodes"] == 1.0  # Pendulum's episodes are 200 steps
    assert rows[0]["wall_time"] < rows[1]["wall_time"]

    record = json.loads((tmp_path / "run" / "config.json").read_text())
    assert record["config"]["algo"] == SB3_ALGO == "sb3-sac"
    assert record["config"]["matmul_dtype"] == "float32"
    assert record["config"]["hidden_sizes"] == [16]
    args = record["sb3"]["args"]
    assert args["policy_kwargs"] == {"net_arch": [16], "n_critics": 2}
    assert (args["learning_rate"], args["ent_coef"], args["seed"]) == (3e-4, "auto_1.0", 3)
    assert set(record["sb3"]["versions"]) == {"stable_baselines3", "torch", "gymnasium"}
    assert record["sb3"]["differences"]
    assert record["env"]["env_id"] == "Pendulum-v1" and record["device"] == "cpu"
    assert record["code"] == code_record()

    # The row's evaluation is idsrl's evaluation of the model's deterministic policy.
    (model,) = models
    env = build_env(resolve(config))
    try:
        again = evaluate_policy(lambda obs: model.predict(obs, deterministic=True)[0], env,
                                config.eval_episodes, eval_start_seed(config.seed))  # fmt: skip
    finally:
        env.close()
    assert again == {k: v for k, v in rows[-1].items() if k.startswith("eval_")}


def test_evaluations_leave_training_as_it_is() -> None:
    # Rows at 100 (before any update), 200, 300, or only at 300: the same run.
    often = train_sb3_sac(tiny(None, eval_every=100))
    once = train_sb3_sac(tiny(None, eval_every=300))
    assert [r["step"] for r in often] == [100, 200, 300]
    first = often[0]
    assert (first["critic_updates"], first["utd"], first["policy_steps"]) == (0, 0, 0)
    assert math.isnan(first["alpha"]) and math.isnan(first["critic_loss"])
    # The same policy, episodes and temperature at step 300 (the losses are window means).
    same = [n for n in METRIC_FIELDS if n.startswith(("eval_", "train_")) or n == "alpha"]
    assert {n: often[-1][n] for n in same} == {n: once[-1][n] for n in same}
    assert sum(r["critic_updates"] for r in often) == once[-1]["critic_updates"] == 200


def test_sparse_task_logs_sparse_and_dense_returns() -> None:
    rows = train_sb3_sac(tiny(None, steps=450, sparse_threshold=-1.0))
    assert [r["step"] for r in rows] == [150, 300, 450]  # 450 is on the grid
    last = rows[-1]
    assert last["train_episodes"] == 2.0
    assert last["train_dense_return_mean"] < last["train_return_mean"]
    assert last["eval_dense_return_mean"] <= last["eval_return_mean"]


def test_existing_run_is_refused_unless_overwrite(tmp_path: Path) -> None:
    run = tmp_path / "run"
    (run / "tb").mkdir(parents=True)
    (run / "metrics.csv").write_text("old\n")
    (run / "notes.txt").write_text("mine\n")
    with pytest.raises(ConfigError, match="already holds a run; pass overwrite=True"):
        train_sb3_sac(tiny(run))
    assert (run / "metrics.csv").read_text() == "old\n"

    rows = train_sb3_sac(tiny(run, steps=120, eval_every=150, progress=True), overwrite=True)
    assert [r["step"] for r in rows] == [120]  # the end of the run, off the grid
    assert read_rows(run / "metrics.csv")[1][0]["step"] == "120"
    assert not (run / "tb").exists() and (run / "notes.txt").read_text() == "mine\n"


def test_only_the_sac_preset_is_matched(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="sac preset only; got algo 'ids'"):
        train_sb3_sac(tiny(tmp_path / "a", algo="ids"))
    with pytest.raises(ConfigError, match="cannot match num_members=2"):
        train_sb3_sac(tiny(tmp_path / "b", num_members=2))
    with pytest.raises(ConfigError, match="cannot match target_subset=1"):
        train_sb3_sac(tiny(tmp_path / "c", target_subset=1))
    with pytest.raises(ConfigError, match="one seed per run"):
        train_sb3_sac(tiny(tmp_path / "d", seeds=(0, 1)))
    assert not any(tmp_path.iterdir())  # nothing written


def test_missing_sb3_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)
    with pytest.raises(ConfigError) as caught:
        train_sb3_sac(tiny(None))
    assert str(caught.value) == (
        "the SB3 reference needs stable-baselines3: pip install 'idsrl[bench]'"
    )
