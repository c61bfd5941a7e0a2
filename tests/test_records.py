"""What config.json records of the machine, read back as fields to group runs by."""

from __future__ import annotations

from idsrl.records import run_fields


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


def test_run_fields_of_a_run_from_before_the_record() -> None:
    """Earlier runs: a float32 config ran float32 (nothing else could); a bfloat16 one might
    have run either way (or float32, on an AVX512F-only CPU), so it says so."""
    old = {"config": {"algo": "sac", "matmul_dtype": "float32"}, "device": "cpu"}
    assert run_fields(old)["precision_mode"] == "float32"
    assert run_fields(old)["cpu"] == "unrecorded"
    old_bf16 = {"config": {"algo": "ids", "matmul_dtype": "bfloat16"}, "device": "cpu"}
    assert run_fields(old_bf16)["precision_mode"] == "bf16-unrecorded"
