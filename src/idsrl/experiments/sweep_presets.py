"""The named grids of ``idsrl sweep --preset`` (:mod:`idsrl.experiments.sweep`): the paper's
Figure 1, the IDS sensitivity study's first stage, the learning study in stages, the
ablations of the paper's claims (d) and (e), and the exploration study in stages. Each
preset's values replace the sweep's algos, envs, sparsities, seeds and steps; a stage's
values replace the preset's, and a stage may name its task directory (``task``) and add
overrides; the preset's overrides, arms and variants apply under the command line's."""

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

#: The exploration study's evaluation schedules (docs/results/exploration/README.md):
#: MountainCarContinuous-v0 at 50K steps, and the cartpole swing-up with its action cost at
#: 100K (issue 25's stages 1 and 2).
_MOUNTAINCAR = {"eval_every": 2500, "eval_episodes": 5, "checkpoint_every": 10000}
_CARTPOLE_COST = {
    "eval_every": 10000,
    "eval_episodes": 5,
    "checkpoint_every": 20000,
    "action_cost": 0.1,
}

#: The remedies of issue 25 as arms of ids: the members kept apart by data and by target;
#: the same with randomized prior functions of scale 3 on every critic; and the same with
#: two critics per member and a twin-min in each member's own target (one critic per member
#: takes no min, and its critics ran away on dense Hopper-v5).
_APART = {"algo": "ids", "bootstrap_prob": 0.5, "target_pool": "own", "target_subset": 1}
_APART_TWIN = dict(_APART, critics_per_member=2, target_subset=2)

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
    "exploration": dict(
        sparsities=[0.0],
        overrides={"matmul_dtype": "float32", "tensorboard": False},
        arms={
            "ids-apart": _APART,
            "ids-apart-prior3": dict(_APART, critic_prior_scale=3.0),
            "ids-apart-twin": _APART_TWIN,
            "ids-apart-twin-backup10-cap1": dict(
                _APART_TWIN, backup_optimism=10.0, backup_optimism_cap=1.0
            ),
        },
        stages=[
            # Stage 1: where white-noise exploration fails, with the correlated-noise control.
            dict(
                algos=["ids", "sac", "sac-pink"],
                envs=["MountainCarContinuous-v0"],
                seeds=[0, 1, 2, 3, 4],
                steps=50_000,
                overrides=_MOUNTAINCAR,
            ),
            # The remedies of step 5, measured as the rule asks (5 seeds).
            dict(
                algos=["ids-apart", "ids-apart-twin", "ids-apart-prior3"],
                envs=["MountainCarContinuous-v0"],
                seeds=[0, 1, 2, 3, 4],
                steps=50_000,
                overrides=_MOUNTAINCAR,
            ),
            # The rule's second half: a remedy that solves more seeds than ids may become
            # the default only if it does no worse on dense Hopper-v5 (3 seeds, 50K,
            # scripts/learning_check.py), both arms run here at the same precision.
            dict(
                algos=["ids", "ids-apart", "ids-apart-twin"],
                envs=["Hopper-v5"],
                seeds=[0, 1, 2],
                steps=50_000,
                overrides=_STUDY_50K,
            ),
            # Stage 2: the sparse cartpole swing-up under an action cost.
            dict(
                algos=["ids", "sac", "sac-pink"],
                envs=["dm_control/cartpole-swingup_sparse-v0"],
                task="cartpole-swingup_sparse-cost0.1",
                seeds=[0, 1, 2],
                steps=100_000,
                overrides=_CARTPOLE_COST,
            ),
            # The optimistic backup over the twin-min arm, its bonus capped, which the probes
            # of session 22 point to (docs/results/exploration-probes/: uncapped, BETA_B 10
            # diverged; capped at 1 it did not), measured as the rule asks.
            dict(
                algos=["ids-apart-twin-backup10-cap1"],
                envs=["MountainCarContinuous-v0"],
                seeds=[0, 1, 2, 3, 4],
                steps=50_000,
                overrides=_MOUNTAINCAR,
            ),
            # Its seeds 0-1 solved by 15K and lost the flag at 27.5K, their values at the
            # bonus's ceiling gamma * cap / (1 - gamma) (docs/results/exploration/): not a
            # default as it stands, so no Hopper stage for it.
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
