"""The named grids of ``idsrl sweep --preset`` (:mod:`idsrl.experiments.sweep`): the paper's
Figure 1, the IDS sensitivity study's first stage, the learning study in stages, and the
ablations of the paper's claims (d) and (e). Each preset's values replace the sweep's algos,
envs, sparsities, seeds and steps; its overrides and variants apply under the command line's."""

from __future__ import annotations

from typing import Any

#: Evaluation schedule of the studies' 50K-step runs (no TensorBoard: only metrics.csv and
#: config.json are kept).
_STUDY_50K = {
    "eval_every": 5000,
    "eval_episodes": 10,
    "checkpoint_every": 10000,
    "tensorboard": False,
}

#: Evaluation schedule of the learning study's 100K-step runs.
_STUDY_100K = dict(_STUDY_50K, eval_every=5000)

PRESETS: dict[str, dict[str, Any]] = {
    "figure1": dict(
        algos=["ids", "ids-fixed", "sac", "sunrise"],
        envs=["Hopper-v5", "Walker2d-v5", "Ant-v5"],
        sparsities=[0.0, 0.9],
        seeds=[0, 1, 2, 3],
        steps=300_000,
        # One precision for the whole figure, the same on every machine (bfloat16 on a GPU:
        # --overrides '{"matmul_dtype": "bfloat16"}').
        overrides={"matmul_dtype": "float32"},
    ),
    "sensitivity-eta": dict(
        algos=["ids"],
        envs=["Hopper-v5"],
        sparsities=[0.9],
        seeds=[0, 1],
        steps=50_000,
        # One precision for every cell; float32 runs at full speed on every machine (the
        # committed cells of docs/results/sensitivity ran bf16-implicit on an AMX CPU).
        overrides=dict(_STUDY_50K, matmul_dtype="float32"),
        variants={f"eta{eta:g}": {"ids_eta": eta} for eta in (0.0, 1.0, 10.0, 100.0)},
    ),
    "study": dict(
        seeds=[0, 1, 2],
        steps=100_000,
        # One precision for every algorithm of the comparison: float32, which SB3 computes
        # in, which means the same on every machine, and which runs at full speed on every
        # CPU (bfloat16 is ~35x slower than float32 without bfloat16 units). Stage 1's ids
        # cells ran bf16-implicit before this pin (docs/results/study/README.md).
        overrides=dict(_STUDY_100K, matmul_dtype="float32"),
        stages=[
            dict(algos=["ids", "sac"], envs=["Hopper-v5"], sparsities=[0.0, 0.9]),
            dict(algos=["sb3-sac"], envs=["Hopper-v5"], sparsities=[0.0]),
            dict(algos=["sunrise", "ids-fixed"], envs=["Hopper-v5"], sparsities=[0.0, 0.9]),
            dict(algos=["ids", "sac"], envs=["Walker2d-v5"], sparsities=[0.9]),
            # The rest of the paper's Figure 1 (issue 27): dense Walker2d and Ant ...
            dict(algos=["ids", "sac", "sunrise"], envs=["Walker2d-v5", "Ant-v5"], sparsities=[0.0]),
            # ... the dynamic UTD there (ids-fixed) and sunrise on sparse Walker2d ...
            dict(algos=["ids-fixed"], envs=["Walker2d-v5", "Ant-v5"], sparsities=[0.0]),
            dict(algos=["sunrise"], envs=["Walker2d-v5"], sparsities=[0.9]),
            # ... and sparse Ant, every algorithm.
            dict(algos=["ids", "sac", "sunrise", "ids-fixed"], envs=["Ant-v5"], sparsities=[0.9]),
        ],
    ),
    "ablations": dict(
        algos=["ids"],
        envs=["Hopper-v5"],
        sparsities=[0.0],
        seeds=[0, 1, 2],
        steps=50_000,
        overrides=dict(_STUDY_50K, matmul_dtype="float32"),
        # The paper's claims (d), ensemble size, and (e), bootstrap proportion, around the
        # ids preset's N = 8 and beta = 1 ('default').
        variants={
            "default": {},
            **{f"N{n}": {"num_members": n} for n in (4, 16)},
            **{f"beta{b:g}": {"bootstrap_prob": b} for b in (0.5, 0.8)},
        },
    ),
}
