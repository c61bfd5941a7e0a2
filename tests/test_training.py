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
from idsrl.algo.acting_stats import CHOICE_FIELDS
from idsrl.algo.config import resolve
from idsrl.errors import ConfigError
from idsrl.training import trainer
from idsrl.training.checkpoint import list_checkpoints, read_checkpoint, save_checkpoint
from idsrl.training.evaluation import HostStats, eval_start_seed, metrics_row
from idsrl.training.records import METRIC_FIELDS

# Wall-clock columns differ between any two runs; everything else must repeat exactly.
TIMING = {"wall_time", "env_steps_per_s"}
STEPS, STARTS = 300, 100
# The acting diagnostics that do not apply to an algorithm's preset: NaN in every row.
IDS_ONLY = {"ids_delta2", "ids_delta2_all", "ids_info", "ids_info_all"}
NOT_APPLYING = {
    "ids": {"ids_scale", "pick_uniform_share"},  # --ids-scale none, no uniform candidates
    "ids-fixed": {"ids_scale", "pick_uniform_share"},
    "sac": {"member_spread", *CHOICE_FIELDS},  # N = 1, no candidates to choose from
    "sac-pink": {"member_spread", *CHOICE_FIELDS},
    "redq": {"member_spread", *CHOICE_FIELDS},
    "sunrise": {*IDS_ONLY, "ids_scale", "pick_uniform_share"},
}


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
    # Every env step from STARTS on acts with the policy but the first (a uniform action).
    assert sum(r["policy_steps"] for r in rows) == STEPS - STARTS
    choices = STEPS - STARTS if algo in ("ids", "ids-fixed", "sunrise") else 0
    assert sum(r["choice_steps"] for r in rows) == choices
    with open(out / "metrics.csv") as handle:
        written = list(csv.DictReader(handle))
    assert len(written) == 2 and list(written[0]) == METRIC_FIELDS
    # Pendulum's box (cos, sin, angular velocity) has a grid: the stored observations fill
    # more of it as the run goes on, and never all of it in 300 steps.
    coverage = [r["visit_coverage"] for r in rows]
    assert 0.0 < coverage[0] <= coverage[1] < 1.0
    # Pendulum's rewards are <= 0, so is max r / (1 - gamma); more stored steps only raise
    # the largest reward seen.
    bounds = [r["value_bound"] for r in rows]
    assert bounds[0] <= bounds[1] <= 0.0 and math.isfinite(bounds[0])
    for row in written:
        for key, value in row.items():
            if key.startswith("train_") and key != "train_episodes":
                if float(row["train_episodes"]) == 0:
                    assert value == "nan"  # no training episode has ended yet
                    continue
                if key == "train_dense_return_mean":  # a dense task: the same returns
                    assert value == row["train_return_mean"]
            if key in NOT_APPLYING[algo]:
                assert value == "nan", (key, value)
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
    # bfloat16 really ran (implicit where oneDNN rounds, explicit casts elsewhere): the
    # config records it, and the same run in float32 computes other numbers.
    saved = json.loads((tmp_path / "full" / "config.json").read_text())
    assert saved["precision_mode"] in ("bf16-implicit", "bf16-explicit")
    f32 = train(tiny("ids", None, hidden_sizes=(16, 16), matmul_dtype="float32"))
    assert comparable(f32.metrics) != comparable(full.metrics)
    out = tmp_path / "resumed"
    changes = dict(hidden_sizes=(16, 16), matmul_dtype="bfloat16")
    train(tiny("ids", out, steps=250, eval_every=150, **changes))
    resumed = train(resume_config(out, steps=STEPS, eval_every=150), resume=True)
    rows = [r for r in comparable(resumed.metrics) if r["step"] != 250]
    assert rows == comparable(full.metrics)


def test_scale_free_ids_resumes_exactly(tmp_path: Path) -> None:
    full = train(tiny("ids", None, ids_scale="sigma"))
    assert all(math.isfinite(r["ids_scale"]) and r["ids_scale"] > 0 for r in full.metrics)
    out = tmp_path / "resumed"
    train(tiny("ids", out, steps=250, ids_scale="sigma"))
    resumed = train(resume_config(out, steps=STEPS), resume=True)
    rows = [r for r in comparable(resumed.metrics) if r["step"] != 250]
    assert rows == comparable(full.metrics)
    assert comparable(full.metrics) != comparable(train(tiny("ids", None)).metrics)


def test_a_run_from_before_the_diagnostics_resumes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A run directory of the old code (no acting diagnostics in its checkpoint, old
    metrics.csv header) resumes; metrics.csv gets every column, NaN in the old rows."""
    monkeypatch.setattr(trainer, "DRAIN_EVERY", 100)  # host sums in the checkpoint (at 200)
    out = tmp_path / "old"
    first = train(tiny("ids", out, steps=250))
    old_fields = [f for f in METRIC_FIELDS if f != "train_dense_return_mean"][:20]
    new = set(METRIC_FIELDS) - set(old_fields)
    path = list_checkpoints(out)[0]
    state = read_checkpoint(path)
    del state["learner"]["acting_stats"], state["learner"]["running_scale"]
    del state["train_dense_returns"], state["episode"].dense_ret  # as pickled by the old code
    state["metrics"] = [{k: v for k, v in r.items() if k not in new} for r in state["metrics"]]
    state["host_stats"] = {k: v for k, v in state["host_stats"].items() if k not in new}
    save_checkpoint(out, int(state["step"]), state)
    with open(out / "metrics.csv", "w", newline="") as handle:
        old = csv.DictWriter(handle, fieldnames=old_fields, extrasaction="ignore")
        old.writeheader()
        old.writerows(first.metrics)
    resumed = train(resume_config(out, steps=STEPS), resume=True)
    with open(out / "metrics.csv") as handle:
        written = list(csv.DictReader(handle))
    assert list(written[0]) == METRIC_FIELDS
    assert [int(float(r["step"])) for r in written] == [150, 300]
    assert all(written[0][name] == "nan" for name in new)
    assert float(written[0]["eval_return_mean"]) == first.metrics[0]["eval_return_mean"]
    # The resumed window: the diagnostics of the steps after the checkpoint only, and no
    # temperature range (its sums lack the steps before the checkpoint).
    last = resumed.metrics[-1]
    assert last["policy_steps"] == STEPS - 250 and math.isfinite(last["pick_lcb_share"])
    assert math.isnan(last["alpha_min"]) and math.isfinite(last["alpha"])
    # The episode under way at the checkpoint lost its dense rewards before it: NaN, not a
    # partial sum (Pendulum's first episode ends at step 200, before the checkpoint at 250).
    assert math.isnan(last["train_dense_return_mean"])


def test_each_seed_evaluates_on_its_own_fixed_start_states() -> None:
    # eval_start_seed(seed) + i: seed 0 as before (10_000), seed 1 1,000 further on.
    assert [eval_start_seed(s) for s in (0, 1, 2)] == [10_000, 11_000, 12_000]
    ten = [set(range(eval_start_seed(s), eval_start_seed(s) + 10)) for s in (0, 1, 2)]
    assert not (ten[0] & ten[1]) and not (ten[1] & ten[2])
    with pytest.raises(ConfigError, match="eval_episodes must be <= 1000"):
        resolve(tiny("sac", None, eval_episodes=1001))


def test_the_trainer_evaluates_where_agent_evaluate_does(trained) -> None:
    # The last row was evaluated on the run's start states, the default of Agent.evaluate;
    # another start seed gives another return (Pendulum's start states differ).
    _, _, result = trained
    last = result.metrics[-1]
    default = result.agent.evaluate(episodes=1)
    assert default["eval_return_mean"] == last["eval_return_mean"]
    assert result.agent.evaluate(episodes=1, seed=10_003)["eval_return_mean"] != pytest.approx(
        last["eval_return_mean"]
    )


def test_training_returns_are_the_last_100_episodes_and_dense_on_sparse_tasks() -> None:
    returns = [float(i) for i in range(150)]
    dense = [2.0 * i for i in range(150)]
    row = metrics_row(10, {}, returns, dense, 1.0, 1.0, HostStats())
    assert row["train_return_mean"] == np.mean(returns[50:]) == 99.5
    assert row["train_dense_return_mean"] == 199.0 and row["train_episodes"] == 150
    few = metrics_row(10, {}, returns[:3], dense[:3], 1.0, 1.0, HostStats())
    assert few["train_return_mean"] == 1.0 and few["train_dense_return_mean"] == 2.0
    none = metrics_row(10, {}, [], [], 1.0, 1.0, HostStats())
    assert math.isnan(none["train_return_mean"]) and math.isnan(none["train_dense_return_mean"])


def test_a_sparse_run_logs_its_dense_training_return() -> None:
    # Pendulum's rewards are <= 0: with tau = -1 most steps are zeroed, so the sparse and the
    # dense training returns of its 200-step episodes differ; the dense one is Pendulum's own.
    run = train(tiny("sac", None, steps=450, eval_every=450, sparse_threshold=-1.0))
    row = run.metrics[-1]
    assert row["train_episodes"] == 2
    assert row["train_dense_return_mean"] < row["train_return_mean"] <= 0
    assert row["eval_dense_return_mean"] <= row["eval_return_mean"]
