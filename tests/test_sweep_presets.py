"""Sweep grids beyond the plain product: arms (named algorithms), per-stage overrides and task
directories, and the presets of the committed studies, which must reproduce their runs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from idsrl.algo.config import Config, resolve, to_json_dict
from idsrl.cli import main
from idsrl.errors import ConfigError
from idsrl.experiments.sweep import SweepArgs, expand
from idsrl.experiments.sweep_runs import EXTERNAL_ALGOS

DOCS = Path(__file__).resolve().parents[1] / "docs" / "results"
RESULTS = DOCS / "exploration"
#: Fields that say where and how a run was launched, not what it computes.
LAUNCH = {"out", "progress", "threads", "seeds"}


def by_path(configs: list[Config], root: Path) -> dict[str, Config]:
    return {Path(str(c.out)).relative_to(root).as_posix(): c for c in configs}


#: A preset, its committed results tree, the pattern of its run directories there, the
#: fewest runs the tree holds, and whether every run there is one of the preset's. The
#: sensitivity tree also holds cells run by hand outside the preset's grid (eta10-k4, ...):
#: only those of the grid are compared there. The first cells of the study and of the
#: sensitivity study ran bfloat16 before their presets pinned float32 (their READMEs say
#: which): their precision is not compared.
COMMITTED = [
    ("exploration", "exploration", "*/*/seed*/config.json", 25, True),
    ("study", "study", "*/*/seed*/config.json", 20, True),
    ("sensitivity-eta", "sensitivity", "*/*/*/seed*/config.json", 8, False),
    ("ablations", "ablations", "*/*/*/seed*/config.json", 1, True),
]
UNPINNED = {"study": {"matmul_dtype"}, "sensitivity-eta": {"matmul_dtype"}}


@pytest.mark.parametrize(("preset", "tree", "pattern", "least", "every"), COMMITTED)
def test_a_preset_is_its_committed_study(
    tmp_path: Path, preset: str, tree: str, pattern: str, least: int, every: bool
) -> None:
    """Every committed run of a preset's results tree is a run of the preset with the very
    settings it ran with (so a changed algorithm preset changes no study that is under
    way); a field its config.json lacks (added later) is off in the preset."""
    grid = by_path(expand(SweepArgs(preset=preset, out=tmp_path)), tmp_path)  # type: ignore[arg-type]
    root = DOCS / tree
    committed = [p for p in sorted(root.glob(pattern))
                 if every or p.parent.relative_to(root).as_posix() in grid]  # fmt: skip
    assert len(committed) >= least
    for path in committed:
        record = json.loads(path.read_text())["config"]
        record["algo"] = EXTERNAL_ALGOS.get(record["algo"], record["algo"])  # sb3-sac: sac's
        name = path.parent.relative_to(root).as_posix()
        assert name in grid, f"{name} is not a run of the {preset} preset"
        mine = to_json_dict(grid[name])
        then = to_json_dict(resolve(Config(algo=record["algo"])))  # its preset's defaults
        for key, value in mine.items():
            if key not in LAUNCH | UNPINNED.get(preset, set()):
                assert record.get(key, then[key]) == value, (name, key)


def test_the_exploration_preset_has_its_stages_in_order(tmp_path: Path) -> None:
    configs = expand(SweepArgs(preset="exploration", out=tmp_path))
    names = list(by_path(configs, tmp_path))
    assert len(configs) == 3 * 5 + 3 * 5 + 3 * 3 + 3 * 3 + 5
    assert names[:3] == [f"MountainCarContinuous-v0/{a}/seed0" for a in ("ids", "sac", "sac-pink")]
    remedies = {"ids-apart", "ids-apart-twin", "ids-apart-prior3"}
    assert {n.split("/")[1] for n in names[15:30]} == remedies
    # The rule's second half: ids and the members-apart remedies on dense Hopper-v5, 50K.
    hopper = configs[30:39]
    assert {n.rsplit("/", 1)[0] for n in names[30:39]} == {
        "Hopper-v5/ids",
        "Hopper-v5/ids-apart",
        "Hopper-v5/ids-apart-twin",
    }
    assert {(c.env, c.sparsity, c.steps, c.eval_every, c.eval_episodes, c.matmul_dtype)
            for c in hopper} == {("Hopper-v5", None, 50_000, 5000, 10, "float32")}  # fmt: skip
    assert {n.split("/")[0] for n in names[39:48]} == {"cartpole-swingup_sparse-cost0.1"}
    cartpole = configs[39:48]
    assert {(c.env, c.action_cost, c.steps, c.eval_every) for c in cartpole} == {
        ("dm_control/cartpole-swingup_sparse-v0", 0.1, 100_000, 10_000)
    }
    prior = [c for c in configs if "ids-apart-prior3" in str(c.out)]
    assert {(c.algo, c.target_pool, c.target_subset, c.bootstrap_prob, c.critic_prior_scale)
            for c in prior} == {("ids", "own", 1, 0.5, 3.0)}  # fmt: skip
    twin = [c for c in configs if "ids-apart-twin" in str(c.out)]
    settings = {(c.target_pool, c.critics_per_member, c.target_subset, c.bootstrap_prob,
                 c.critic_prior_scale) for c in twin}  # fmt: skip
    assert len(twin) == 8 + 5 and settings == {("own", 2, 2, 0.5, 0.0)}
    # The optimistic backup over the twin-min: five MountainCar seeds, last.
    assert {n.rsplit("/", 1)[0] for n in names[48:]} == {
        "MountainCarContinuous-v0/ids-apart-twin-backup10-cap1"
    }
    assert {(c.backup_optimism, c.backup_optimism_cap) for c in configs[48:]} == {(10.0, 1.0)}
    assert {c.backup_optimism for c in configs[:48]} == {0.0}
    # The arms change ids only where they say: the other fields are the ids preset's.
    assert {c.target_pool for c in configs if c.algo == "ids" and "apart" not in str(c.out)} == {
        "ensemble"
    }


def test_arms_on_the_command_line_and_the_order_of_settings(tmp_path: Path) -> None:
    arms = {"ids-k2": {"algo": "ids", "candidates_per_actor": 2, "eval_episodes": 3}}
    configs = expand(SweepArgs(out=tmp_path, algos=["ids", "ids-k2"], seeds=[0], arms=arms,
                               overrides={"eval_episodes": 7}))  # fmt: skip
    plain, arm = configs
    assert Path(str(arm.out)).relative_to(tmp_path).as_posix() == "Hopper-v5/ids-k2/seed0"
    assert (plain.algo, plain.candidates_per_actor, plain.eval_episodes) == ("ids", 1, 7)
    assert (arm.algo, arm.candidates_per_actor, arm.eval_episodes) == ("ids", 2, 3)
    # The command line wins over a preset's stage overrides.
    (first, *_) = expand(SweepArgs(preset="exploration", out=tmp_path,
                                   overrides={"eval_every": 5000}))  # fmt: skip
    assert (first.eval_every, first.eval_episodes) == (5000, 5)


def test_the_sweep_command_takes_arms_as_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    arms = '{"sac-big": {"algo": "sac", "batch_size": 512}}'
    main(["sweep", "--out", str(tmp_path), "--algos", "sac-big", "--seeds", "0", "--arms", arms,
          "--dry-run"])  # fmt: skip
    assert f"new      {tmp_path}/Hopper-v5/sac-big/seed0" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("arms", "message"),
    [
        ({"x": {"batch_size": 8}}, "arm 'x' must name the idsrl preset"),
        ({"x": {"algo": "sb3-sac"}}, "arm 'x' must name the idsrl preset"),
        ({"x": {"algo": "ids", "ids_etta": 1}}, "unknown config key.*in arm 'x': ids_etta"),
        ({"a/b": {"algo": "ids"}}, "plain directory names"),
        ({"x": 3}, "arm 'x' must map config fields"),
        ({"sac": {"algo": "sac", "batch_size": 8}}, "arm 'sac' would hide the algorithm"),
    ],
)
def test_a_bad_arm_is_a_clear_error(tmp_path: Path, arms: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        expand(SweepArgs(out=tmp_path, algos=[*arms], arms=arms))  # type: ignore[arg-type]


def test_two_runs_in_one_directory_are_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from idsrl.experiments import sweep_presets

    grid = dict(algos=["sac"], envs=["Hopper-v5", "Walker2d-v5"], task="both", seeds=[0])
    monkeypatch.setitem(sweep_presets.PRESETS, "exploration",
                        dict(sparsities=[0.0], overrides={"matmul_dtype": "float32"},
                             stages=[grid]))  # fmt: skip
    with pytest.raises(ConfigError, match=r"several runs in one directory: .*both/sac/seed0"):
        expand(SweepArgs(preset="exploration", out=tmp_path))
