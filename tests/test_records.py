"""What config.json records of the machine, read back as fields to group runs by."""

from __future__ import annotations

from pathlib import Path

from idsrl.training.records import run_fields


def test_run_fields_of_a_recorded_run() -> None:
    record = {
        "config": {"algo": "ids", "matmul_dtype": "bfloat16"},
        "precision_mode": "bf16-explicit",
        "hardware": {"device": "cpu", "cpu": {"model": "AMD EPYC", "flags": ["avx2"]},
                     "torch_threads": 1},
    }  # fmt: skip
    fields = run_fields(record)
    assert fields["algo"] == "ids" and fields["matmul_dtype"] == "bfloat16"
    assert (fields["precision_mode"], fields["cpu"], fields["torch_threads"]) == (
        "bf16-explicit", "AMD EPYC", 1,
    )  # fmt: skip
    cuda = dict(record, hardware={"device": "cuda:0", "cpu": {"model": "Xeon"},
                                  "cuda": {"name": "NVIDIA H100", "capability": "9.0"},
                                  "torch_threads": 16})  # fmt: skip
    assert run_fields(cuda)["cpu"] == "NVIDIA H100"
    assert fields["commit"] == "unrecorded"
    sha = "0123456789abcdef0123456789abcdef01234567"
    clean = dict(record, code={"idsrl": "0.1.0", "git_commit": sha, "git_dirty": False})
    assert run_fields(clean)["commit"] == "0123456789ab"
    dirty = dict(record, code={"idsrl": "0.1.0", "git_commit": sha, "git_dirty": True})
    assert run_fields(dirty)["commit"] == "0123456789ab+dirty"


def test_run_fields_of_a_run_from_before_the_record() -> None:
    """Earlier runs: a float32 config ran float32 (nothing else could); a bfloat16 one might
    have run either way (or float32, on an AVX512F-only CPU), so it says so."""
    old = {"config": {"algo": "sac", "matmul_dtype": "float32"}, "device": "cpu"}
    assert run_fields(old)["precision_mode"] == "float32"
    assert run_fields(old)["cpu"] == "unrecorded"
    old_bf16 = {"config": {"algo": "ids", "matmul_dtype": "bfloat16"}, "device": "cpu"}
    assert run_fields(old_bf16)["precision_mode"] == "bf16-unrecorded"


def test_an_option_added_after_the_run_reads_as_its_default() -> None:
    old = {"config": {"algo": "ids", "matmul_dtype": "float32"}, "device": "cpu"}
    assert run_fields(old)["critic_prior_scale"] == 0.0
    assert run_fields(old)["actor_optimism"] == 0.0
    assert run_fields(old)["backup_optimism"] == 0.0
    newer = {"config": {"algo": "ids", "critic_prior_scale": 3.0}}
    assert run_fields(newer)["critic_prior_scale"] == 3.0


def test_solved_step_is_the_first_evaluation_at_or_above_the_threshold() -> None:
    import math

    from idsrl.training.evaluation import solved_step

    rows = [{"step": 5000.0, "eval_return_mean": 89.9}, {"step": 7500.0,
            "eval_return_mean": math.nan}, {"step": 10_000.0, "eval_return_mean": 90.0},
            {"step": 12_500.0, "eval_return_mean": 95.0}]  # fmt: skip
    assert solved_step(rows, 90.0) == 10_000
    assert solved_step(rows, 96.0) is None
    assert solved_step(rows, None) is None
    assert solved_step(rows, float("-inf")) == 5000  # NaN never counts, -inf is reached


def test_the_summary_file_follows_the_rows_and_a_resume(tmp_path: Path) -> None:
    import json

    from idsrl.training.records import SummarySink

    sink = SummarySink(tmp_path / "summary.json", 90.0)
    sink.resume(0, [])
    assert not (tmp_path / "summary.json").exists()
    sink.write(5000, {"step": 5000.0, "eval_return_mean": 10.0})
    first = json.loads((tmp_path / "summary.json").read_text())
    assert first == {"success_threshold": 90.0, "solved_step": None, "last_step": 5000,
                     "last_eval_return_mean": 10.0, "evaluations": 1}  # fmt: skip
    sink.write(10_000, {"step": 10_000.0, "eval_return_mean": 92.5})
    again = SummarySink(tmp_path / "summary.json", 90.0)
    again.resume(10_000, sink.rows)
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["solved_step"] == 10_000 and saved["evaluations"] == 2


def test_solved_step_reads_the_envs_own_return_where_there_is_one() -> None:
    """With --action-cost (or a sparse reward) the trained return differs from the env's
    own, in which the thresholds are stated: the dense column decides."""
    from idsrl.training.evaluation import solved_step

    rows = [{"step": 5000.0, "eval_return_mean": 40.0, "eval_dense_return_mean": 95.0}]
    assert solved_step(rows, 90.0) == 5000
    rows = [{"step": 5000.0, "eval_return_mean": 95.0, "eval_dense_return_mean": 40.0}]
    assert solved_step(rows, 90.0) is None
