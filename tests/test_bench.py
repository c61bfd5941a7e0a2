"""The benchmark: analytic FLOP counts against a hand count and torch's counter; a smoke run."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from idsrl.algo import acting
from idsrl.algo.config import ALGOS, Config, resolve
from idsrl.algo.learner import EnsembleLearner
from idsrl.core.buffer import Batch
from idsrl.experiments.bench import BenchArgs, matmul_free_ceiling, seed_cost_fit, step_split
from idsrl.experiments.bench_run import run_bench
from idsrl.experiments.flops import (
    Shapes,
    acting_flops,
    actor_update_flops,
    critic_update_flops,
    env_step_flops,
    mlp_backward_flops,
    mlp_forward_flops,
)

# obs 2, act 2, one hidden layer of 4: actor [2, 4, 4], critic [4, 4, 1].
TINY = Shapes(obs_dim=2, act_dim=2, hidden=(4,), batch=3, members=2, critics_per_member=1,
              target_subset=2, actor_q="own", explore="ids")  # fmt: skip


def test_mlp_flops_by_hand() -> None:
    # actor row: 2*(2*4) + 2*(4*4) = 48; critic row: 2*(4*4) + 2*(4*1) = 40
    assert mlp_forward_flops([2, 4, 4], 1) == 48
    assert mlp_forward_flops([4, 4, 1], 6) == 240
    # weight grads of both layers (240) + input grad of the second only (6 * 2*4*1 = 48)
    assert mlp_backward_flops([4, 4, 1], 6, weight_grads=True, input_grad=False) == 288
    # input grads of both layers, no weight grads
    assert mlp_backward_flops([4, 4, 1], 6, weight_grads=False, input_grad=True) == 240


def test_update_and_acting_flops_by_hand() -> None:
    # critic update, B=3, N=2, E=2, |M|=2: actor at s' 6 rows * 48 = 288; target 2*2*3 = 12
    # rows * 40 = 480; online forward 6 rows * 40 = 240, backward 240 + 48 = 288.
    assert critic_update_flops(TINY) == 288 + 480 + 240 + 288
    # actor update: actor forward 288, backward 288 + 6 * 2*4*4 = 480; own critics at the
    # actions 6 rows: forward 240, input-grad backward 240.
    assert actor_update_flops(TINY) == 288 + 480 + 240 + 240
    # mean of all critics at all members' actions: 12 rows.
    mean = Shapes(**{**TINY.__dict__, "actor_q": "mean"})
    assert actor_update_flops(mean) == 288 + 480 + 480 + 480
    # optimistic actors need every critic at every member's actions too.
    optimistic = Shapes(**{**TINY.__dict__, "actor_optimism": 1.0})
    assert actor_update_flops(optimistic) == 288 + 480 + 480 + 480
    # the optimistic backup adds every target critic at one next action: 6 rows * 40.
    backup = Shapes(**{**TINY.__dict__, "backup_optimism": 1.0})
    assert critic_update_flops(backup) == critic_update_flops(TINY) + 240
    # acting: 2 actors * 48 + 2 critics at K = 2 candidates * 40.
    assert acting_flops(TINY) == 96 + 160
    assert acting_flops(Shapes(**{**TINY.__dict__, "explore": "sample"})) == 96
    # 3 uniform candidates: the 2 critics judge 2 + 3 candidates.
    assert acting_flops(Shapes(**{**TINY.__dict__, "uniform_candidates": 3})) == 96 + 400
    assert env_step_flops(TINY, 1.5) == pytest.approx(1.5 * 1296 + 1248 + 256)


@pytest.mark.parametrize("algo", ["ids", "sac", "redq", "sunrise"])
def test_flops_match_torch_flop_counter(algo: str) -> None:
    config = resolve(Config(algo=algo, hidden_sizes=(4,), batch_size=3,  # type: ignore[arg-type]
                            learning_starts=0, steps=10, buffer_size=10))  # fmt: skip
    learner = EnsembleLearner(config, 2, 2, torch.device("cpu"))
    g = torch.Generator().manual_seed(0)
    batch = Batch(torch.randn(3, 2, generator=g), torch.rand(3, 2, generator=g),
                  torch.randn(3, generator=g), torch.randn(3, 2, generator=g), torch.zeros(3),
                  torch.ones(learner.n, 3))  # fmt: skip
    shapes = Shapes.of(config, 2, 2)
    cases = [
        (lambda: learner.update_critic(batch), critic_update_flops(shapes)),
        (lambda: learner.update_actor(batch), actor_update_flops(shapes)),
        (lambda: acting.explore_action(learner, batch.obs[0]), acting_flops(shapes)),
    ]

    # A 1-wide output layer's input gradient is the broadcast product g * w^T (nets.py), the
    # K = 1 matmul it replaces: count it as that matmul, 2 FLOPs per multiply-add.
    def outer(a: Any, b: Any = None, *_: Any, out_shape: Any = None, **__: Any) -> int:
        is_outer = isinstance(b, torch.Size) and len(a) == len(b) == 3 and a[-1] == b[-2] == 1
        return 2 * math.prod(out_shape) if is_outer else 0

    for run, expected in cases:
        with FlopCounterMode(display=False, custom_mapping={torch.ops.aten.mul: outer}) as c:
            run()
        assert c.get_total_flops() == expected


def test_bench_smoke(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "bench.json"
    args = BenchArgs(env="Pendulum-v1", fill=40, warmup=1, steps=3, hidden_sizes=(8,),
                     batch_size=8, device="cpu", sb3=False, json=out)  # fmt: skip
    run_bench(args)
    assert "steps/s" in capsys.readouterr().out
    results = json.loads(out.read_text())["results"]
    # sac-pink is left out of the default list: it benches as sac (the same networks and
    # updates; only the numbers of its behaviour noise differ).
    assert sorted(results) == sorted(a for a in ALGOS if a != "sac-pink")
    for row in results.values():
        for key in ("steps_per_s", "flops_per_step", "achieved_gflops", "matmul_gflops",
                    "fraction_of_matmul", "utd", "matmul_s_per_step"):  # fmt: skip
            assert row[key] > 0, (row["algo"], key)
        step = 1.0 / row["steps_per_s"]
        assert row["matmul_s_per_step"] + row["other_s_per_step"] == pytest.approx(step)
        assert row["matmul_s_per_step"] == pytest.approx(
            row["flops_per_step"] / (row["matmul_gflops"] * 1e9)
        )


def test_bench_subcommand(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from idsrl.cli import main

    out = tmp_path / "bench.json"
    argv = ["bench", "--algos", "sac", "--env", "Pendulum-v1", "--fill", "20", "--warmup", "0",
            "--steps", "2", "--hidden-sizes", "8", "--batch-size", "8", "--device", "cpu",
            "--no-sb3", "--json", str(out)]  # fmt: skip
    assert main(argv) == 0
    assert "sac" in capsys.readouterr().out
    assert list(json.loads(out.read_text())["results"]) == ["sac"]


def test_replay_nbytes_is_the_analytic_count() -> None:
    from idsrl.core.buffer import ReplayBuffer

    # Ant-v5 sizes (obs 105, act 8), N=8: 4 * (2*105 + 8 + 3 + 8) = 916 bytes per transition.
    buf = ReplayBuffer(1_000, 105, 8, 8, 1.0, torch.device("cpu"), 0)
    assert buf.nbytes() == 1_000 * 916


def test_threads_config_sets_torch_threads() -> None:
    from idsrl.training.trainer import Trainer

    before = torch.get_num_threads()
    try:
        Trainer(Config(algo="sac", env="Pendulum-v1", steps=10, learning_starts=0,
                       hidden_sizes=(8,), batch_size=8, buffer_size=16, threads=1))  # fmt: skip
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


class FakeSB3Timer:
    """Stands in for SB3 (not installed in CI): a fixed rate, and a record of its blocks."""

    def __init__(self, args: BenchArgs) -> None:
        self.blocks: list[int] = []

    def run(self, steps: int) -> float:
        self.blocks.append(steps)
        return 10.0

    def row(self) -> dict[str, object]:
        return {"algo": "sb3-sac", "steps_per_s": 10.0, "block_steps_per_s": [10.0]}


def test_sac_and_sb3_alternate_in_rounds(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from idsrl.experiments import bench_sb3

    monkeypatch.setattr(bench_sb3, "SB3Timer", FakeSB3Timer)
    monkeypatch.setattr(bench_sb3, "sb3_available", lambda: True)
    args = BenchArgs(algos=("sac",), env="Pendulum-v1", fill=20, warmup=0, steps=2, rounds=3,
                     hidden_sizes=(8,), batch_size=8, device="cpu")  # fmt: skip
    result = run_bench(args)
    sac, peer = result["results"]["sac"], result["sb3_sac"]
    assert sac["steps"] == 6 and len(sac["block_steps_per_s"]) == 3
    ratios = [rate / 10.0 for rate in sac["block_steps_per_s"]]
    assert peer["round_ratios"] == pytest.approx(ratios)
    assert peer["idsrl_sac_ratio"] == pytest.approx(sorted(ratios)[1])  # the median of 3
    assert "median of 3 alternating rounds" in capsys.readouterr().out


@pytest.mark.parametrize(("field", "value"), [("steps", 0), ("rounds", 0), ("fill", -1)])
def test_bench_rejects_bad_counts(field: str, value: int) -> None:
    from idsrl.errors import ConfigError

    args = dataclasses.replace(BenchArgs(env="Pendulum-v1", sb3=False), **{field: value})  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=field):
        run_bench(args)


def test_bench_overrides_reach_the_benchmarked_config() -> None:
    from idsrl.errors import ConfigError
    from idsrl.experiments.bench import bench_config

    args = BenchArgs(env="Pendulum-v1", sb3=False, overrides={"utd_variance_scale": 1e-6})
    assert bench_config(args, "ids").utd_variance_scale == 1e-6
    assert bench_config(BenchArgs(env="Pendulum-v1"), "ids").utd_variance_scale == 1.0
    with pytest.raises(ConfigError, match="unknown config key"):
        bench_config(dataclasses.replace(args, overrides={"bogus": 1}), "ids")


def test_a_busy_cpu_with_several_threads_warns(monkeypatch: pytest.MonkeyPatch) -> None:
    from idsrl.training.resources import SharedCPUWarning, warn_if_cpu_shared

    config = resolve(Config(env="Pendulum-v1"))
    cpu = torch.device("cpu")
    monkeypatch.setattr("os.cpu_count", lambda: 2)
    monkeypatch.setattr(torch, "get_num_threads", lambda: 2)
    monkeypatch.setattr("idsrl.training.resources.runnable_others", lambda: 1)
    for load in (3.6, 1.0):  # 1.0: one other busy process leaves one core for two threads
        monkeypatch.setattr("os.getloadavg", lambda load=load: (load, 3.0, 2.0))
        with pytest.warns(SharedCPUWarning, match="--threads 1"):
            warn_if_cpu_shared(config, cpu)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warn_if_cpu_shared(dataclasses.replace(config, threads=1), cpu)  # asked for threads
        monkeypatch.setattr("os.getloadavg", lambda: (0.4, 0.5, 0.5))
        warn_if_cpu_shared(config, cpu)  # a quiet machine
        # a load average left behind by work that has ended (pip, say): nothing runs now
        monkeypatch.setattr("os.getloadavg", lambda: (1.0, 0.5, 0.5))
        monkeypatch.setattr("idsrl.training.resources.runnable_others", lambda: 0)
        warn_if_cpu_shared(config, cpu)
    monkeypatch.setattr("idsrl.training.resources.runnable_others", lambda: None)  # not Linux
    with pytest.warns(SharedCPUWarning):
        warn_if_cpu_shared(config, cpu)


def test_runnable_others_reads_the_fourth_field_of_proc_loadavg(tmp_path: Path) -> None:
    from idsrl.training.resources import runnable_others

    loadavg = tmp_path / "loadavg"
    loadavg.write_text("0.71 1.02 1.40 3/118 12630\n")
    assert runnable_others(str(loadavg)) == 2  # the reader itself is one of the 3
    loadavg.write_text("0.71 1.02\n")
    assert runnable_others(str(loadavg)) is None
    assert runnable_others(str(tmp_path / "missing")) is None


def test_bench_alternates_precisions_and_prints_their_ratio(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "bench.json"
    args = BenchArgs(algos=("sac",), env="Pendulum-v1", fill=20, warmup=0, steps=2, rounds=3,
                     hidden_sizes=(8, 8), batch_size=8, device="cpu", sb3=False, json=out,
                     matmul_dtype=("float32", "bfloat16"))  # fmt: skip
    run_bench(args)
    results = json.loads(out.read_text())["results"]
    assert sorted(results) == ["sac/bfloat16", "sac/float32"]
    first, second = results["sac/float32"], results["sac/bfloat16"]
    assert first["steps"] == second["steps"] == 6  # 3 alternating rounds of 2 steps each
    ratios = [b / a for a, b in zip(first["block_steps_per_s"], second["block_steps_per_s"],
                                    strict=True)]  # fmt: skip
    assert second["round_ratios"] == pytest.approx(ratios)
    assert second["ratio_to_first"] == pytest.approx(sorted(ratios)[1])
    assert "ratio_to_first" not in first
    assert "sac bfloat16 / float32 steps/s" in capsys.readouterr().out


def test_bench_seeds_times_a_batched_process_against_lone_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "bench.json"
    args = BenchArgs(algos=("ids",), env="Pendulum-v1", fill=40, warmup=1, steps=2, rounds=2,
                     hidden_sizes=(8,), batch_size=8, device="cpu", sb3=False, json=out,
                     seeds=3)  # fmt: skip
    run_bench(args)
    assert "3 seeds in one process" in capsys.readouterr().out
    (row,) = json.loads(out.read_text())["seeds"]
    assert row["algo"] == "ids" and row["seeds"] == 3 and len(row["round_ratios"]) == 2
    assert row["batched_steps_per_s"] > 0 and row["lone_steps_per_s"] > 0 and row["ratio"] > 0
    # the fitted line passes through the lone step (1 seed) and the batched one (3 seeds)
    assert row["shared_s"] + row["per_seed_s"] == pytest.approx(row["lone_step_s"])
    assert row["shared_s"] + 3 * row["per_seed_s"] == pytest.approx(row["batched_step_s"])


def test_step_split_is_the_counted_flops_at_the_probe_rate_and_the_rest() -> None:
    # 3.1 GFLOP at 250 GFLOP/s: 12.4 ms of matmuls in a 23.8 ms step, 11.4 ms of the rest.
    matmul, other = step_split(0.0238, 3.1e9, 250e9)
    assert matmul == pytest.approx(0.0124) and other == pytest.approx(0.0114)


def test_the_matmul_free_ceiling_is_the_slow_step_over_the_fast_steps_rest() -> None:
    # float32 step 23.8 ms; the bfloat16 step keeps 11.1 ms outside its products: with free
    # products it takes 11.1 ms, so the ratio never exceeds 23.8 / 11.1 = 2.144.
    assert matmul_free_ceiling(0.0238, 0.0111) == pytest.approx(2.1441, abs=1e-4)
    assert matmul_free_ceiling(0.0238, 0.0) == math.inf


def test_seed_cost_fit_by_hand() -> None:
    from idsrl.errors import ConfigError

    # lone step 16.7 ms, 4 seeds batched 56.5 ms: per seed (56.5 - 16.7) / 3 = 13.267 ms,
    # shared 16.7 - 13.267 = 3.433 ms; ceiling 16.7 / 13.267 = 1.259x.
    shared, per_seed = seed_cost_fit(0.0167, 0.0565, 4)
    assert per_seed == pytest.approx(0.013267, abs=1e-6)
    assert shared == pytest.approx(0.003433, abs=1e-6)
    assert 0.0167 / per_seed == pytest.approx(1.2588, abs=1e-4)
    with pytest.raises(ConfigError, match="at least 2 seeds"):
        seed_cost_fit(0.0167, 0.0167, 1)
