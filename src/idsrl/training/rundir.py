"""Run directories: where each run of a training process writes, and what may be there.

A lone run (``--seed k --out OUT``) writes in ``OUT/``; a ``--seeds`` process writes run ``k``
in ``OUT/seed<k>/``, laid out as a lone run's (:func:`run_configs`). Before training starts,
:func:`check_run_dirs` refuses directories that cannot be used (a file in the way, a run
that would be overwritten without ``--overwrite``, a resume of something else) and, on
resume, reads the checkpoints to continue from (:func:`common_checkpoints`);
:func:`clear_run` deletes exactly what a run writes (:data:`RUN_FILES`). A ``--resume DIR``
finds its config here too (:func:`resume_config`, :func:`resume_seeds_config`).
"""

from __future__ import annotations

import dataclasses
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from idsrl.algo.config import RESUMABLE_FIELDS, Config, from_json_dict, resolve
from idsrl.errors import CheckpointError, ConfigError
from idsrl.training.checkpoint import (
    checkpoint_path,
    list_checkpoints,
    load_latest,
    read_checkpoint,
)

#: What a run writes in its directory (``--overwrite`` deletes exactly these).
RUN_FILES = ("checkpoints", "tb", "metrics.csv", "config.json", "nonfinite.json")

#: A checkpoint read for a resume, and the file it came from.
Loaded = tuple[dict[str, Any], Path]


def run_configs(config: Config) -> list[Config]:
    """The config of every run ``config`` trains: itself for a lone run; for
    ``config.seeds``, each seed's lone-run config, with its own ``seed``, ``out`` =
    ``OUT/seed<k>`` and no ``seeds`` (what its config.json records)."""
    if config.seeds is None:
        return [config]
    root = None if config.out is None else Path(config.out)
    return [
        dataclasses.replace(
            config, seed=s, seeds=None, out=None if root is None else root / f"seed{s}"
        )
        for s in config.seeds
    ]


def check_run_dirs(
    dirs: Sequence[Path | None], configs: Sequence[Config], *, resume: bool, overwrite: bool
) -> list[Loaded] | None:
    """Refuse run directories that cannot be used; on ``resume``, the checkpoint each run
    continues from (all of one step), each checked to be of the same run as its config."""
    for d in dirs:
        if d is not None and d.exists() and not d.is_dir():
            raise ConfigError(f"the run directory {d} exists and is not a directory")
    if not resume:
        for d in dirs:
            if d is not None and has_run(d) and not overwrite:
                raise ConfigError(f"{d} already holds a run; pass --resume to continue it or "
                                  "--overwrite to replace it")  # fmt: skip
        return None
    for d in dirs:
        if d is not None:
            check_resumable(d)
    loaded = common_checkpoints(dirs)
    for (state, _), config in zip(loaded, configs, strict=True):
        check_same_run(resolve(from_json_dict(state["config"])), config)
    return loaded


def has_run(run_dir: Path) -> bool:
    """Whether ``run_dir`` holds anything a run writes."""
    return any((run_dir / name).exists() for name in RUN_FILES)


def check_resumable(run_dir: Path) -> None:
    """Refuse, in one line, a directory that has no checkpoint to resume from."""
    if not (run_dir / "checkpoints").is_dir():
        hint = (
            " (the run stopped before its first checkpoint; start it again with --overwrite)"
            if has_run(run_dir)
            else ""
        )
        raise ConfigError(f"nothing to resume in {run_dir}: it has no checkpoints/{hint}")


def clear_run(run_dir: Path) -> None:
    """Delete what a run wrote in ``run_dir`` (:data:`RUN_FILES`), nothing else."""
    for name in RUN_FILES:
        path = run_dir / name
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)


def check_same_run(saved: Config, new: Config) -> None:
    """Refuse a resume whose config differs from the saved run's beyond
    :data:`RESUMABLE_FIELDS` (``auto`` precision keeps the saved one)."""
    a, b = dataclasses.asdict(saved), dataclasses.asdict(new)
    if b["matmul_dtype"] == "auto":  # auto on resume: keep the run's precision
        b["matmul_dtype"] = a["matmul_dtype"]
    changed = sorted(k for k in a if a[k] != b[k] and k not in RESUMABLE_FIELDS)
    if changed:
        details = ", ".join(f"{k}: {a[k]!r} -> {b[k]!r}" for k in changed)
        raise ConfigError(f"the resumed config differs from the saved run in {details}")


def common_checkpoints(dirs: Sequence[Path | None]) -> list[Loaded]:
    """The checkpoint to resume each run from: for one run its newest readable one
    (:func:`load_latest`, which warns past unreadable ones); for several, the newest step
    every run has a readable checkpoint of (a process killed between two seeds' writes left
    some seeds one checkpoint ahead)."""
    if any(d is None for d in dirs):
        raise ConfigError("resuming needs the run directory (--out or --resume DIR)")
    paths = [d for d in dirs if d is not None]
    if len(paths) == 1:
        return [load_latest(paths[0])]
    steps: set[int] | None = None
    for d in paths:
        mine = {int(p.stem.split("-")[1]) for p in list_checkpoints(d)}
        steps = mine if steps is None else steps & mine
    errors = []
    for step in sorted(steps or (), reverse=True):
        try:
            return [(read_checkpoint(checkpoint_path(d, step)), checkpoint_path(d, step))
                    for d in paths]  # fmt: skip
        except CheckpointError as exc:
            errors.append(str(exc))
    raise CheckpointError("no step with a readable checkpoint of every seed"
                          + (": " + "; ".join(errors) if errors else ""))  # fmt: skip


def seed_dirs(root: Path) -> dict[int, Path]:
    """The ``seed<k>`` run directories under ``root`` that hold checkpoints, by seed."""
    found = {}
    for d in root.glob("seed*"):
        if d.name[4:].isdigit() and (d / "checkpoints").is_dir():
            found[int(d.name[4:])] = d
    return dict(sorted(found.items()))


def is_seeds_root(root: Path) -> bool:
    """Whether ``root`` is the ``--out`` of a ``--seeds`` process (seed<k>/ run directories
    with checkpoints, none of its own)."""
    return not (root / "checkpoints").is_dir() and bool(seed_dirs(root))


def resume_config(run_dir: str | Path, **changes: Any) -> Config:
    """The saved config of a run, with ``changes`` (e.g. ``steps=...``) applied."""
    check_resumable(Path(run_dir))
    state = load_latest(Path(run_dir))[0]
    config = from_json_dict(state["config"])
    return dataclasses.replace(config, out=Path(run_dir), **changes)


def resume_seeds_config(root: Path) -> Config:
    """The config of the ``--seeds`` process whose runs are in ``root``: the first seed's
    saved config, with every seed found."""
    dirs = seed_dirs(root)
    first = resume_config(next(iter(dirs.values())))
    return dataclasses.replace(first, seeds=tuple(dirs), out=root)
