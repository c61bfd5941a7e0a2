"""End-to-end training on a cheap task, parametrised over every algorithm."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from idsrl import ALGOS, Agent, Config, train
from idsrl.agent import resume_config

# Wall-clock columns differ between any two runs; everything else must repeat exactly.
TIMING = {"wall_time", "env_steps_per_s"}
STEPS, STARTS = 300, 100


def tiny(algo: str, out: Path | None, **changes: object) -> Config:
    values: dict[str, object] = dict(
        algo=algo, env="Pendulum-v1", steps=STEPS, learning_starts=STARTS, eval_every=150,
        eval_episodes=1, hidden_sizes=(16,), batch_size=16, buffer_size=2_000, out=out,
        progress=False, tensorboard=False, seed=3,
    )  # fmt: skip
    values.update(changes)
    return Config(**values)  # type: ignore[arg-type]


def comparable(rows: list[dict[str, float]]) -> list[dict[str, float | None]]:
    # NaN (no finished training episode yet) compares unequal to itself: map it to None.
    return [
        {k: None if math.isnan(v) else v for k, v in r.items() if k not in TIMING} for r in rows
    ]


@pytest.fixture(scope="module", params=ALGOS)
def trained(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    algo = request.param
    out = tmp_path_factory.mktemp(algo) / "run"
    return algo, out, train(tiny(algo, out, tensorboard=True))


def test_training_reaches_updates_and_logs_finite_metrics(trained) -> None:
    algo, out, result = trained
    rows = result.metrics
    assert [int(r["step"]) for r in rows] == [150, 300]
    actor_updates = sum(r["actor_updates"] for r in rows)
    assert actor_updates == STEPS - STARTS + 1  # one actor update per env step from STARTS on
    critic_updates = sum(r["critic_updates"] for r in rows)
    expected_g = {"redq": 20}.get(algo, 1)
    if algo == "ids":
        assert actor_updates <= critic_updates <= 20 * actor_updates
    else:
        assert critic_updates == expected_g * actor_updates
    with open(out / "metrics.csv") as handle:
        written = list(csv.DictReader(handle))
    assert len(written) == 2
    for row in written:
        for key, value in row.items():
            if key == "train_return_mean" and float(row["train_episodes"]) == 0:
                assert value == "nan"  # no training episode has ended yet
                continue
            assert math.isfinite(float(value)), (key, value)
    saved = json.loads((out / "config.json").read_text())
    assert saved["config"]["algo"] == algo and saved["config"]["num_members"] >= 1
    assert saved["env"]["env_id"] == "Pendulum-v1"
    assert list((out / "tb").iterdir()), "no TensorBoard events written"
    assert list((out / "checkpoints").glob("checkpoint-*.pt"))


def test_save_load_gives_identical_actions(trained) -> None:
    _, out, result = trained
    loaded = Agent.load(out, device="cpu")
    rng = np.random.default_rng(0)
    for _ in range(5):
        obs = rng.normal(size=3).astype(np.float32)
        assert np.array_equal(loaded.act(obs), result.agent.act(obs))
    assert loaded.evaluate(episodes=1) == result.agent.evaluate(episodes=1)


def test_seeded_runs_are_identical(trained, tmp_path: Path) -> None:
    algo, _, result = trained
    again = train(tiny(algo, tmp_path / "again"))
    assert comparable(again.metrics) == comparable(result.metrics)


def test_resume_continues_the_run_exactly(trained, tmp_path: Path) -> None:
    algo, _, result = trained
    out = tmp_path / "resumed"
    # Stop mid-episode (Pendulum episodes are 200 steps) after updates began, then resume.
    first = train(tiny(algo, out, steps=250, eval_every=150))
    assert [int(r["step"]) for r in first.metrics] == [150, 250]
    resumed = train(resume_config(out, steps=STEPS, eval_every=150), resume=True)
    # The row at 250 is an end-of-run evaluation the uninterrupted run does not have.
    rows = [r for r in comparable(resumed.metrics) if r["step"] != 250]
    assert rows == comparable(result.metrics)


def test_different_seeds_differ(tmp_path: Path) -> None:
    a = train(tiny("sac", None, seed=1))
    b = train(tiny("sac", None, seed=2))
    assert comparable(a.metrics) != comparable(b.metrics)


def test_bfloat16_training_reaches_updates_and_resumes_exactly(tmp_path: Path) -> None:
    # Two hidden layers, so there is a hidden-to-hidden matmul to run in bfloat16.
    config = tiny("ids", tmp_path / "full", hidden_sizes=(16, 16), matmul_dtype="bfloat16")
    full = train(config)
    assert sum(r["actor_updates"] for r in full.metrics) == STEPS - STARTS + 1
    for row in full.metrics:
        assert math.isfinite(row["critic_loss"]) and math.isfinite(row["eval_return_mean"])
    out = tmp_path / "resumed"
    changes = dict(hidden_sizes=(16, 16), matmul_dtype="bfloat16")
    train(tiny("ids", out, steps=250, eval_every=150, **changes))
    resumed = train(resume_config(out, steps=STEPS, eval_every=150), resume=True)
    rows = [r for r in comparable(resumed.metrics) if r["step"] != 250]
    assert rows == comparable(full.metrics)
