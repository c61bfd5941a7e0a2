"""The runs of a sweep (:mod:`idsrl.experiments.sweep`), one by one: which are external
references (:data:`EXTERNAL_ALGOS`, trained by :mod:`idsrl.experiments.sb3_reference`), the
state of each on disk (done, partial or new), training or resuming one in a worker process
(:func:`run_one`) and keeping its results (``--results``), packing the seeds of a grid cell
into one process's job, and the local process pool that runs the jobs (passing SIGTERM on to its
workers)."""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing
import signal
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

from idsrl.algo.config import Config, from_json_dict
from idsrl.errors import TrainingInterrupted

#: Grid algorithms that are not idsrl presets: the external reference runs, each with the
#: idsrl preset whose settings it matches. Such a run lives in OUT/<task>/<name>/seed<k> and
#: its config.json says ``"algo": "<name>"``.
EXTERNAL_ALGOS = {"sb3-sac": "sac"}


def external_algo(config: Config) -> str | None:
    """The external reference a run of the grid is (``sb3-sac``), from its directory name
    OUT/<task>/<algo>/seed<k>; None for an idsrl run."""
    assert config.out is not None
    name = Path(config.out).parent.name
    return name if name in EXTERNAL_ALGOS else None


def run_state(config: Config, kept: Path | None = None) -> str:
    """'done', 'partial' (has a checkpoint short of the goal) or 'new'. A run whose
    metrics.csv reaches ``steps`` is done even without checkpoints (a finished run kept as
    config.json and metrics.csv only, as the results tree in git keeps it), so it is never
    trained over; so is a run whose copy ``kept`` (its directory in ``--results``) is
    finished. An external reference run (``sb3-sac``) has no checkpoints: unfinished, it is
    new (it starts over)."""
    from idsrl.training.checkpoint import list_checkpoints

    assert config.out is not None
    if kept is not None and _logged_step(kept) >= config.steps:
        return "done"
    if external_algo(config) is not None:
        return "done" if _logged_step(Path(config.out)) >= config.steps else "new"
    if not list_checkpoints(config.out):
        return "done" if _logged_step(Path(config.out)) >= config.steps else "new"
    return "done" if checkpoint_step(config) >= config.steps else "partial"


def checkpoint_step(config: Config) -> int:
    """The step of ``config``'s latest checkpoint, where a resumed run starts (0 without
    one)."""
    from idsrl.training.checkpoint import list_checkpoints

    assert config.out is not None
    found = list_checkpoints(config.out)
    return int(found[0].stem.split("-")[1]) if found else 0


def last_row(run_dir: Path) -> dict[str, str] | None:
    """The last row of ``run_dir``'s metrics.csv (None without a file or a row)."""
    import csv

    metrics = run_dir / "metrics.csv"
    if not metrics.is_file():
        return None
    with open(metrics) as handle:
        rows = list(csv.DictReader(handle))
    return rows[-1] if rows else None


def _logged_step(run_dir: Path) -> int:
    """The step of the last row of ``run_dir``'s metrics.csv (0 without one)."""
    row = last_row(run_dir)
    try:
        return int(float(row["step"])) if row else 0
    except (KeyError, ValueError):
        return 0


def run_one(
    values: dict[str, Any], threads: int, keep: dict[str, str] | None = None
) -> dict[str, Any]:
    """Train (or resume) one run, or with ``seeds`` the seeds of one cell in one process
    (``out`` is then the cell's directory); module-level so a process pool or Ray can call
    it. ``keep`` maps a run directory to the directory its config.json and metrics.csv are
    copied to once it is finished (``--results``)."""
    import torch

    from idsrl.agent import train

    if threads > 0:
        torch.set_num_threads(threads)
    config = from_json_dict(values)
    keep = keep or {}
    if config.seeds is not None:
        from idsrl.agent import train_seeds
        from idsrl.training.rundir import run_configs

        per_seed = run_configs(config)
        states = {run_state(c) for c in per_seed}
        assert len(states) == 1, states  # packed by pack_jobs: all new or all partial
        results = train_seeds(config, resume=states == {"partial"}, overwrite=states == {"new"})
        for c in per_seed:
            keep_results(Path(str(c.out)), keep.get(str(c.out)))
        finals = [r.metrics[-1]["eval_return_mean"] if r.metrics else None for r in results]
        return {"out": values["out"], "state": f"trained {len(results)} seeds", "final": finals}
    state = run_state(config)
    if state == "done":
        return {"out": values["out"], "state": "skipped"}
    if external_algo(config) is not None:
        from idsrl.experiments.sb3_reference import train_sb3_sac

        metrics = train_sb3_sac(config, overwrite=True)
    else:
        metrics = train(config, resume=state == "partial", overwrite=state == "new").metrics
    keep_results(Path(str(config.out)), keep.get(str(config.out)))
    last = metrics[-1] if metrics else {}
    return {"out": values["out"], "state": "trained", "final": last.get("eval_return_mean")}


#: What ``--results`` keeps of a finished run (never checkpoints or TensorBoard events).
KEPT_FILES = ("config.json", "metrics.csv")


def keep_results(run_dir: Path, target: str | None) -> None:
    """Copy a finished run's config.json and metrics.csv into ``target`` (atomically, so a
    copy is never half a file); no-op without a target."""
    if target is None:
        return
    from idsrl.core.io import atomic_write_bytes

    for name in KEPT_FILES:
        atomic_write_bytes(Path(target) / name, (run_dir / name).read_bytes())


def pack_jobs(configs: list[Config], states: list[str], per_process: int) -> list[Config]:
    """The jobs of the unfinished runs: with ``per_process`` > 1, the new runs of one grid
    cell in groups of up to that many seeds (one ``--seeds`` process each), and likewise its
    partial ones; every other run alone. Seed-by-seed order is kept for lone runs."""
    todo = [(c, s) for c, s in zip(configs, states, strict=True) if s != "done"]
    if per_process <= 1:
        return [c for c, _ in todo]
    from idsrl.training.checkpoint import list_checkpoints

    cells: dict[tuple[Path, str], list[Config]] = {}
    for c, state in todo:
        assert c.out is not None
        if external_algo(c) is not None:  # an external reference trains alone
            cells.setdefault((Path(c.out), state), []).append(c)
            continue
        if state == "partial":  # resumed together only from the same step
            state = list_checkpoints(c.out)[0].name
        cells.setdefault((Path(c.out).parent, state), []).append(c)
    jobs = []
    for (cell, _), runs in cells.items():
        for start in range(0, len(runs), per_process):
            group = runs[start : start + per_process]
            if len(group) == 1:
                jobs.append(group[0])
            else:
                seeds = tuple(c.seed for c in group)
                jobs.append(dataclasses.replace(group[0], seeds=seeds, out=cell))
    return jobs


def run_pool(
    jobs: list[dict[str, Any]],
    workers: int,
    threads: int,
    report: Callable[[Any], None],
    keep: dict[str, str],
) -> None:
    """Run ``jobs`` (configs as JSON) with :func:`run_one` on a pool of ``workers`` local
    processes of ``threads`` torch threads each, passing each result to ``report``."""
    # spawn, not fork: a forked child of a process that already ran torch can deadlock in
    # its thread pool.
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        pending: set[Future[dict[str, Any]]] = {
            pool.submit(run_one, j, threads, keep) for j in jobs
        }
        with _sigterm_to_workers():
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    report(future.result())


@contextlib.contextmanager
def _sigterm_to_workers() -> Iterator[None]:
    """While entered, SIGTERM to the sweep is passed on to its worker processes, and the sweep
    stops once they have exited (the pool's shutdown waits for them).

    A training worker then finishes its step, checkpoints and stops, as on Ctrl-C (which the
    terminal sends to the workers itself). Without this, a sweep killed by SIGTERM (``kill``,
    ``timeout``, a batch scheduler) left its workers training as orphans, and the next sweep
    would train the same run directories beside them."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: object) -> None:
        for child in multiprocessing.active_children():
            child.terminate()  # SIGTERM
        signal.signal(signum, previous)  # a second SIGTERM stops the sweep at once
        raise TrainingInterrupted(
            "sweep stopped by SIGTERM: its runs in progress checkpointed and stopped; run the "
            "same sweep command again to resume them",
            signum=signum, step=0,
        )  # fmt: skip

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
