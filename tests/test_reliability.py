"""Reliability: exact resume after SIGKILL, signals, corrupt checkpoints, the non-finite guard
and clean errors for hostile input (docs/reliability.md)."""

from __future__ import annotations

import csv
import json
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import idsrl
import idsrl_faults
from idsrl import Config, train
from idsrl.agent import resume_config
from idsrl.algo.learner import EnsembleLearner
from idsrl.cli import main
from idsrl.errors import CheckpointError, IdsrlError, NonFiniteError, TrainingInterrupted
from idsrl.training.checkpoint import (
    CheckpointFallbackWarning,
    checkpoint_path,
    list_checkpoints,
    load_latest,
    read_checkpoint,
)
from idsrl.training.guards import NONFINITE_REPORT
from idsrl.training.records import METRIC_FIELDS
from idsrl.training.trainer import Trainer

TIMING = {"wall_time", "env_steps_per_s"}
SRC = Path(idsrl.__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent

# One small IDS run (N=2) on the fault env, unarmed: plain Pendulum-v1. Evaluations every 100
# steps and checkpoints every 60, so a crash usually leaves metrics rows newer than the last
# checkpoint, and checkpoints fall mid-episode (episodes are 200 steps).
SIGNAL_AT = 100  # mid-episode, and an evaluation step: its row must survive the resume
BASE: dict[str, Any] = dict(
    algo="ids", env=idsrl_faults.QUALIFIED_ID, steps=300, learning_starts=100, eval_every=100,
    eval_episodes=1, hidden_sizes=(16,), batch_size=16, buffer_size=2_000, num_members=2,
    max_critic_updates=4, checkpoint_every=60, progress=False, tensorboard=False, seed=3,
    env_kwargs={"fault": "signal", "at": SIGNAL_AT},
)  # fmt: skip


def cfg(out: Path | None, **changes: Any) -> Config:
    return Config(**{**BASE, "out": out, **changes})


def flags(config: Config) -> list[str]:
    """The CLI flags of the BASE-derived ``config``."""
    out = [
        "--algo", config.algo, "--env", config.env, "--env-kwargs", json.dumps(config.env_kwargs),
        "--hidden-sizes", *map(str, config.hidden_sizes), "--no-progress", "--seed",
        str(config.seed),
    ]  # fmt: skip
    names = ("steps", "learning_starts", "eval_every", "eval_episodes", "batch_size",
             "buffer_size", "num_members", "max_critic_updates", "checkpoint_every")  # fmt: skip
    for name in names:
        out += ["--" + name.replace("_", "-"), str(getattr(config, name))]
    out.append("--tensorboard" if config.tensorboard else "--no-tensorboard")
    return out + ([] if config.out is None else ["--out", str(config.out)])


def comparable(rows: list[dict[str, Any]]) -> list[dict[str, float | None]]:
    def value(v: Any) -> float | None:
        f = float(v)
        return None if math.isnan(f) else f

    return [{k: value(v) for k, v in r.items() if k not in TIMING} for r in rows]


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path) as handle:
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module", autouse=True)
def _one_thread() -> Iterator[None]:
    # Subprocesses run with OMP_NUM_THREADS=1; the in-process runs they are compared with must
    # use the same thread count to be bit-identical. (One thread is also much faster for these
    # tiny networks on a busy machine.)
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@pytest.fixture(scope="module")
def reference() -> list[dict[str, float]]:
    """The uninterrupted run."""
    return train(cfg(None)).metrics


@pytest.fixture(autouse=True)
def _disarm() -> Iterator[None]:
    yield
    idsrl_faults.ARMED.clear()  # never leave a signal pending for a later test


# --- signals -------------------------------------------------------------------------------


class _Crash(Exception):
    pass


def test_sigint_checkpoints_and_resume_continues_exactly(
    tmp_path: Path,
    reference: list[dict[str, float]],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    out = tmp_path / "run"
    idsrl_faults.ARMED[:] = [int(signal.SIGINT)]
    handler = signal.getsignal(signal.SIGINT)
    assert main(["train", *flags(cfg(out, tensorboard=True))]) == 130
    err = capsys.readouterr().err
    assert f"stopped by SIGINT at step {SIGNAL_AT}/300" in err
    assert f"Resume with: idsrl train --resume {out}" in err and "Traceback" not in err
    assert list_checkpoints(out)[0].name == f"checkpoint-{SIGNAL_AT:010d}.pt"
    # The previous handlers are back once train() returns.
    assert signal.getsignal(signal.SIGINT) is handler
    # A stale row after the checkpoint (as a killed run may leave) is dropped as soon as the
    # resumed run starts: here it crashes at its first update, before any evaluation.
    with open(out / "metrics.csv", "a") as handle:
        handle.write("200" + ",0" * (len(METRIC_FIELDS) - 1) + "\n")

    def crash(*args: object) -> None:
        raise _Crash

    with monkeypatch.context() as patch:
        patch.setattr(EnsembleLearner, "update", crash)
        with pytest.raises(_Crash):
            train(resume_config(out), resume=True)
    assert [int(r["step"]) for r in read_csv(out / "metrics.csv")] == [100]
    assert main(["train", "--resume", str(out)]) == 0
    assert comparable(read_csv(out / "metrics.csv")) == comparable(reference)
    # TensorBoard: the row at the checkpoint's step is kept (purge_step is one past it), the
    # rows after it are written once.
    steps = _tb_steps(out)
    assert [s for s, _ in steps] == [100, 200, 300]
    assert [v for _, v in steps] == pytest.approx([r["eval_return_mean"] for r in reference])


def test_a_stop_between_evaluations_keeps_the_training_time_since_the_last_row(
    tmp_path: Path, reference: list[dict[str, float]]
) -> None:
    """Stopped at step 150, half-way between the rows of 100 and 200: its checkpoint's
    elapsed counts the 50 steps after the row (and the periodic one at 120 the 20), so the
    resumed run's wall_time adds both parts and its rate at 200 is over both."""
    out = tmp_path / "run"
    idsrl_faults.ARMED[:] = [int(signal.SIGTERM)]
    config = cfg(out, env_kwargs={"fault": "signal", "at": 150})
    with pytest.raises(TrainingInterrupted):
        train(config)
    row_100 = float(read_csv(out / "metrics.csv")[-1]["wall_time"])
    at_120 = read_checkpoint(checkpoint_path(out, 120))["elapsed"]
    at_150 = read_checkpoint(checkpoint_path(out, 150))["elapsed"]
    assert row_100 < at_120 < at_150
    train(resume_config(out), resume=True)
    rows = read_csv(out / "metrics.csv")
    assert comparable(rows) == comparable(reference)
    wall = [float(r["wall_time"]) for r in rows]
    assert wall[0] == row_100 and wall[1] > at_150
    assert float(rows[1]["env_steps_per_s"]) == pytest.approx(100 / (wall[1] - wall[0]))


def test_sigterm_without_run_dir_and_exit_code() -> None:
    idsrl_faults.ARMED[:] = [int(signal.SIGTERM)]
    with pytest.raises(TrainingInterrupted, match="nothing was saved") as info:
        train(cfg(None, learning_starts=10, steps=30, env_kwargs={"fault": "signal", "at": 20}))
    assert info.value.exit_code == 143 and info.value.step == 20


def _tb_steps(out: Path, tag: str = "eval_return_mean") -> list[tuple[int, float]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(out / "tb"))
    events.Reload()
    return [(e.step, e.value) for e in events.Scalars(tag)]


# --- checkpoints ---------------------------------------------------------------------------


def _corrupt(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif how == "random_payload":  # header intact, payload replaced: checksum mismatch
        rng = np.random.default_rng(0)
        path.write_bytes(data[:40] + rng.bytes(len(data) - 40))
    elif how == "random_file":
        path.write_bytes(np.random.default_rng(1).bytes(len(data)))
    else:
        path.write_bytes(b"")


@pytest.mark.parametrize("how", ["truncated", "random_payload", "random_file", "empty"])
def test_corrupt_checkpoint_falls_back_to_the_previous_one(tmp_path: Path, how: str) -> None:
    out = tmp_path / "run"
    trainer = Trainer(cfg(out))
    trainer.save_checkpoints()
    trainer.runs[0].step = 5  # only the file name and step differ; enough to test the fallback
    trainer.save_checkpoints()
    older, newer = sorted(list_checkpoints(out))
    _corrupt(newer, how)
    with pytest.raises(CheckpointError):
        read_checkpoint(newer)
    with pytest.warns(CheckpointFallbackWarning) as caught:
        _, used = load_latest(out)
    assert used == older
    message = str(caught[0].message)
    assert str(newer) in message and str(older) in message


@pytest.mark.parametrize(
    ("module", "name"),
    [("idsrl.trainer", "_EpisodeState"), ("idsrl.runstate", "EpisodeState")],
)
def test_checkpoints_that_pickled_the_episode_under_an_old_module_still_load(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, module: str, name: str
) -> None:
    """Checkpoints written before the run state had its own module (``idsrl.trainer``) and
    before the package was laid out in layers (``idsrl.runstate``) pickled the episode under
    those names; they load (idsrl.training.checkpoint.MOVED_MODULES)."""
    import sys
    import types

    from idsrl.training.runstate import EpisodeState

    out = tmp_path / "run"
    trainer = Trainer(cfg(out))
    for _ in range(7):  # mid-episode: the resume replays these actions
        trainer.env_step()
    # Save as the old code did: pickle checks the class under its name, so the old module
    # exists while saving, and is gone again before the resume.
    old = types.ModuleType(module)
    setattr(old, name, EpisodeState)
    monkeypatch.setitem(sys.modules, module, old)
    EpisodeState.__module__, EpisodeState.__qualname__ = module, name
    try:
        (path,) = trainer.save_checkpoints()
    finally:
        EpisodeState.__module__, EpisodeState.__qualname__ = (
            "idsrl.training.runstate",
            "EpisodeState",
        )
        monkeypatch.undo()
    assert module not in sys.modules
    assert module.encode() in path.read_bytes()
    resumed = Trainer(cfg(out), resume=True)
    assert resumed.step == 7 and isinstance(resumed.runs[0].episode, EpisodeState)
    assert np.array_equal(resumed.runs[0].obs, trainer.runs[0].obs)


def test_resume_after_a_corrupt_newest_checkpoint_is_still_exact(
    tmp_path: Path, reference: list[dict[str, float]], capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    train(cfg(out, steps=250))  # checkpoints at 240 and 250 (the end)
    newest = list_checkpoints(out)[0]
    _corrupt(newest, "truncated")
    with pytest.warns(CheckpointFallbackWarning, match="checkpoint-0000000240"):
        resumed = train(resume_config(out, steps=300), resume=True)
    assert comparable(resumed.metrics) == comparable(reference)
    # The bad file was moved aside so it cannot displace a good one among the two kept.
    assert newest.with_name(newest.name + ".corrupt").exists()
    assert [p.name for p in list_checkpoints(out)] == [
        "checkpoint-0000000300.pt", "checkpoint-0000000240.pt",
    ]  # fmt: skip
    # With every checkpoint unreadable, the CLI says so cleanly.
    for path in list_checkpoints(out):
        _corrupt(path, "random_file")
    assert main(["train", "--resume", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no readable checkpoint" in err and "Traceback" not in err


# --- the non-finite guard ------------------------------------------------------------------


def _report(out: Path) -> dict[str, Any]:
    report: dict[str, Any] = json.loads((out / NONFINITE_REPORT).read_text())
    return report


def _all_checkpoints_finite(out: Path) -> None:
    for path in list_checkpoints(out):
        state = read_checkpoint(path)
        for module in ("actor", "critic", "target_critic"):
            for tensor in state["learner"][module].values():
                assert torch.isfinite(tensor).all(), path


@pytest.mark.parametrize(("fault", "at"), [("nan_obs", 130), ("nan_reward", 50)])
def test_nan_from_the_env_stops_the_run(
    tmp_path: Path, fault: str, at: int, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    config = cfg(out, env_kwargs={"fault": fault, "at": at})
    assert main(["train", *flags(config)]) == 1
    err = capsys.readouterr().err
    quantity = {"nan_obs": "observation", "nan_reward": "reward"}[fault]
    assert f"non-finite {quantity} at step {at}" in err and "Traceback" not in err
    kept = [c for c in (120, 60) if c < at]
    if kept:
        assert f"checkpoint-{kept[0]:010d}.pt, is untouched" in err
    else:
        assert "no checkpoint was written" in err
    report = _report(out)
    assert report["quantity"] == quantity and report["step"] == at
    assert report["transition"]["next_obs" if fault == "nan_obs" else "reward"]["nan"] >= 1
    assert "parameters" in report and report["replay"]["size"] == at - 1
    assert [_step(p) for p in list_checkpoints(out)] == kept
    rows = read_csv(out / "metrics.csv") if (out / "metrics.csv").exists() else []
    assert [int(r["step"]) for r in rows] == [s for s in (100,) if s < at]


def _step(path: Path) -> int:
    return int(path.stem.split("-")[1])


def test_overflowing_critics_stop_the_run_at_the_first_bad_update(tmp_path: Path) -> None:
    # Finite but huge rewards from step 110 on: the critic loss overflows to inf.
    out = tmp_path / "run"
    with pytest.raises(NonFiniteError) as info:
        train(cfg(out, env_kwargs={"fault": "huge_reward", "at": 110}))
    report = _report(out)
    assert report["quantity"] in {"critic_loss", "actor_loss", "q_mean", "q_std", "target_var"}
    assert 110 <= report["step"] <= report["detected_at_step"]
    assert f"non-finite {report['quantity']} at step {report['step']}" in str(info.value)
    assert report["replay"]["reward"]["max"] >= 1e29 and "probe_batch" in report
    assert report["learner_stats"][report["quantity"]] in ("nan", "inf", "-inf")
    assert all(_step(p) < report["step"] for p in list_checkpoints(out))
    _all_checkpoints_finite(out)


def test_no_checkpoint_is_written_from_non_finite_parameters(tmp_path: Path) -> None:
    out = tmp_path / "run"
    trainer = Trainer(cfg(out))
    trainer.save_checkpoints()
    good = list_checkpoints(out)[0].read_bytes()
    with torch.no_grad():
        next(trainer.learner.critic.parameters()).view(-1)[0] = float("inf")
    trainer.runs[0].step = 7
    with pytest.raises(NonFiniteError, match=r"non-finite parameter critic\.\S+ at step 7"):
        trainer.save_checkpoints()
    assert [p.name for p in list_checkpoints(out)] == ["checkpoint-0000000000.pt"]
    assert list_checkpoints(out)[0].read_bytes() == good
    assert _report(out)["parameters"]
    # Anything non-finite among the parameters is named: NaN in the temperature too.
    with torch.no_grad():
        trainer.learner.log_alpha.fill_(float("nan"))
    with pytest.raises(NonFiniteError, match="log_alpha"):
        trainer.check_finite()


# --- SIGKILL at random points, then resume: the same run as never interrupted --------------


def _launch(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(SRC), str(TESTS)]),
               OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")  # fmt: skip
    handle = open(log, "wb")  # noqa: SIM115 (closed with the process below)
    proc = subprocess.Popen([sys.executable, "-m", "idsrl.cli", "train", *args], env=env,
                            stdout=handle, stderr=subprocess.STDOUT)  # fmt: skip
    handle.close()
    return proc


def _newest_step(out: Path) -> int:
    found = list_checkpoints(out)
    return _step(found[0]) if found else -1


def _stop_after_progress(
    proc: subprocess.Popen[bytes], out: Path, after: int, delay: float, signum: int
) -> int | None:
    """Wait for a checkpoint newer than ``after``, wait ``delay`` s more, send ``signum``.
    Returns the exit code, or None when the run ended before the signal."""
    deadline = time.monotonic() + 240
    while _newest_step(out) <= after and proc.poll() is None:
        assert time.monotonic() < deadline, "the run made no progress"
        time.sleep(0.05)
    time.sleep(delay)
    if proc.poll() is not None:
        return None
    proc.send_signal(signum)
    return proc.wait(timeout=120)


@pytest.mark.parametrize("seed", [0, 1])
def test_sigkill_at_random_points_then_resume_is_exact(tmp_path: Path, seed: int) -> None:
    rng = random.Random(seed)
    out = tmp_path / "run"
    config = cfg(out, steps=500, tensorboard=True, env_kwargs={"fault": "none"})
    interruptions = []
    proc = _launch(flags(config), tmp_path / "log0")
    # Two SIGKILLs, each at a random time after some progress, then a SIGTERM.
    plan = [(signal.SIGKILL, 1.5), (signal.SIGKILL, 1.5), (signal.SIGTERM, 0.5)]
    for i, (signum, spread) in enumerate(plan):
        after = _newest_step(out)
        code = _stop_after_progress(proc, out, after, rng.uniform(0, spread), signum)
        rows = read_csv(out / "metrics.csv") if (out / "metrics.csv").exists() else []
        interruptions.append((signum.name, code, _newest_step(out), len(rows)))
        if code is None:
            break  # the run finished first; what it wrote is checked all the same
        if code in (0, -signum) and _newest_step(out) == 500:
            # The signal landed after the last step (exit 0: the loop was done) or after the
            # handler was gone (killed by it): the run is complete, as if it finished first.
            proc = None
            break
        if signum == signal.SIGTERM:
            log = (tmp_path / f"log{i}").read_text()
            assert code == 143, log
            assert f"Resume with: idsrl train --resume {out}" in log, log
        else:
            assert code == -signal.SIGKILL
        proc = _launch(["--resume", str(out)], tmp_path / f"log{i + 1}")
    if proc is not None:
        if proc.poll() is None:
            proc.wait(timeout=240)
        assert proc.returncode == 0, (tmp_path / f"log{len(interruptions)}").read_text()
    print("interruptions (signal, exit code, newest checkpoint, metrics rows):", interruptions)
    expected = comparable(train(cfg(None, steps=500, env_kwargs={"fault": "none"})).metrics)
    assert comparable(read_csv(out / "metrics.csv")) == expected, interruptions
    # TensorBoard: one event per evaluation step, none lost or duplicated, same values.
    steps = _tb_steps(out)
    assert [s for s, _ in steps] == [100, 200, 300, 400, 500], interruptions
    assert [v for _, v in steps] == pytest.approx([r["eval_return_mean"] for r in expected])


# --- hostile input -------------------------------------------------------------------------

_INVALID: dict[str, st.SearchStrategy[Any]] = {
    "num_members": st.integers(max_value=0),
    "candidates_per_actor": st.integers(max_value=0),
    "target_subset": st.integers(min_value=3, max_value=10**6),  # N=2, 1 critic each
    "ids_lambda": st.floats(max_value=-1e-9) | st.just(math.nan) | st.just(math.inf),
    "ids_eta": st.floats(max_value=-1e-9) | st.just(math.nan),
    "sparsity": st.floats(min_value=1.0) | st.floats(max_value=0.0) | st.just(math.nan),
    "learning_starts": st.integers(min_value=300),
    "steps": st.integers(max_value=0) | st.sampled_from(["100", 1.5, None]),
    "gamma": st.floats(min_value=1.0) | st.floats(max_value=-1e-9),
    "tau": st.floats(max_value=0.0) | st.floats(min_value=1.0001),
    "batch_size": st.integers(max_value=0),
    "buffer_size": st.integers(max_value=15) | st.just(10**13),
    "hidden_sizes": st.lists(st.integers(max_value=0), min_size=1, max_size=3).map(tuple)
    | st.just((10**6, 10**6)),
    "seed": st.integers(max_value=-1) | st.just(2**64),
    "actor_lr": st.floats(max_value=0.0) | st.just(math.inf),
    "eval_every": st.integers(max_value=0),
    "eval_episodes": st.integers(max_value=0),
    "checkpoint_every": st.integers(max_value=-1),
    "algo": st.text(max_size=8).filter(lambda s: s not in idsrl.ALGOS),
    "env": st.sampled_from(["Hoper-v5", "CartPole-v1", "", "Zzzz-v9", "idsrl_nope:X-v0"]),
    "env_kwargs": st.sampled_from([{"bogus": 1}, {"render_mode": "human"}]),
    "device": st.sampled_from(["tpu", "cuda:99", "meta", "", "cpu:x"]),
    "progress": st.sampled_from(["yes", 1, None]),
    "utd": st.sampled_from(["sometimes", 3]),
}


@st.composite
def invalid_changes(draw: st.DrawFn) -> dict[str, Any]:
    names = draw(st.lists(st.sampled_from(sorted(_INVALID)), min_size=1, max_size=3,
                          unique=True))  # fmt: skip
    return {name: draw(_INVALID[name]) for name in names}


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(invalid_changes())
def test_random_invalid_configs_get_a_clean_error(changes: dict[str, Any]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        config = Config(**{**BASE, "env_kwargs": {}, "out": out, **changes})
        try:
            train(config)
        except IdsrlError as exc:
            assert str(exc)
        else:
            raise AssertionError(f"no error for {changes}")
        assert not out.exists(), "a refused config left a run directory behind"


@settings(max_examples=25, deadline=None)
@given(invalid_changes())
def test_random_invalid_config_files_get_a_clean_cli_error(changes: dict[str, Any]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        out, path = Path(tmp) / "run", Path(tmp) / "config.json"
        values = {**BASE, "env_kwargs": {}, "out": str(out), **changes}
        path.write_text(json.dumps(values))
        code = main(["train", "--config", str(path)])
        assert code == 2, changes
        assert not out.exists()


def test_config_file_values_are_defaults_that_flags_override(tmp_path: Path) -> None:
    path, out = tmp_path / "config.json", tmp_path / "run"
    values = {**BASE, "env": "Pendulum-v1", "env_kwargs": {}, "steps": 40, "learning_starts": 20,
              "eval_every": 40, "algo": "sac", "num_members": 1}  # fmt: skip
    path.write_text(json.dumps(values))
    assert main(["train", "--config", str(path), "--out", str(out), "--seed", "9"]) == 0
    saved = json.loads((out / "config.json").read_text())["config"]
    assert saved["algo"] == "sac" and saved["steps"] == 40 and saved["seed"] == 9
    assert saved["hidden_sizes"] == [16]
    # A run's own config.json is a config file too (a repeat of the run, here elsewhere).
    again = tmp_path / "again"
    assert main(["train", "--config", str(out / "config.json"), "--out", str(again)]) == 0
    assert read_csv(again / "metrics.csv")[0]["eval_return_mean"] != ""


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--config", "/nonexistent.json"], "cannot read config file"),
        (["--config", "{path}", "--resume", "{out}"], "not both"),
    ],
)
def test_config_file_errors(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "c.json"
    path.write_text("{}")
    args = [a.format(path=path, out=tmp_path / "run") for a in args]
    assert main(["train", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


@pytest.mark.parametrize(
    "args", [["--steps", "abc"], ["--gamma", "x"], ["--env-kwargs", "{bad"], ["--algo", "dqn"]]
)
def test_parse_errors_exit_2_without_traceback(
    args: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as info:
        main(["train", *args])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert args[0] in err and "Traceback" not in err


def test_a_run_dir_in_use_is_refused(tmp_path: Path) -> None:
    import fcntl

    out = tmp_path / "run"
    out.mkdir()
    with open(out / ".lock", "a+") as handle:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)  # another "process"
        with pytest.raises(IdsrlError, match="another idsrl process"):
            train(cfg(out))
    assert sorted(p.name for p in out.iterdir()) == [".lock"]


def test_run_dir_refusals_leave_the_existing_run_alone(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "config.json").write_text("{}")
    (out / "metrics.csv").write_text("step\n1\n")
    base = flags(cfg(out, env="Pendulum-v1", env_kwargs={}))
    # --overwrite with a config that fails only when the env is built: nothing deleted.
    assert main(["train", *base, "--overwrite", "--env", "Hoper-v5"]) == 2
    assert (out / "metrics.csv").read_text() == "step\n1\n"
    assert main(["train", *base]) == 2
    assert "already holds a run" in capsys.readouterr().err
    # A run that stopped before its first checkpoint: resume says how to start again.
    assert main(["train", "--resume", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    afile = tmp_path / "file"
    afile.write_text("x")
    assert main(["train", *base, "--out", str(afile)]) == 2
    assert "not a directory" in capsys.readouterr().err


def test_atomic_writes_get_the_usual_file_mode(tmp_path: Path) -> None:
    from idsrl.core.io import atomic_write_bytes

    path = tmp_path / "metrics.csv"
    atomic_write_bytes(path, b"step\n")
    mask = os.umask(0)
    os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask
    assert path.read_bytes() == b"step\n"
