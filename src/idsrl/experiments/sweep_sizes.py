"""How long a sweep's unfinished runs should take, judged by its finished ones (the listing of
``idsrl sweep``, ``--dry-run`` included).

A partial run that last trained on this machine's CPU with the thread count it will get is
sized by its own pace: the minutes a step of its last logged interval past ``learning_starts``
took, times the steps after its checkpoint (an ids run whose dynamic UTD is still rising takes
longer). Any other run's estimate is the median final ``wall_time`` of the finished runs of
its cell (same path under OUT but for the seed: variant, task and algorithm), scaled to its
steps; without one, the median over the finished runs of its algorithm on any task, per step,
times its steps. Finished runs of the run's own precision (``matmul_dtype``) come first; where
there are none, those of another precision are used and the estimate says so. Within those,
runs that ran on this machine's CPU model and SIMD capability with the thread count the run
will get (config.json's ``hardware.cpu`` and ``torch_threads``) come first: an AVX2-only CPU
can take twice an AVX512 one's minutes, and one thread twice two's. Where none did, the others
are used, the estimate says so, and it is scaled by how much slower (or faster) the run's own
setting (precision, CPU and threads) was than theirs on the cells that ran both ways: the
median over those cells of the ratio of their medians per step (:func:`transfer`). Beside
another load it can still be off by a factor of two either way, so the listing names the CPUs
it is judged by. A seed that trained packed with others (``--seeds``) carries its process's
time, which overstates a lone run.
"""

from __future__ import annotations

import heapq
import json
import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from idsrl.experiments.sweep_runs import last_row


@dataclass(frozen=True)
class Finished:
    """A finished run of the grid: where it sits under OUT, its steps and minutes, its CPU."""

    path: tuple[str, ...]
    """Its directory under OUT, as parts ([variant,] task, algo, seed<k>)."""
    steps: int
    minutes: float
    cpu: str
    """'model capability' from config.json's hardware record; 'unrecorded' without one."""
    dtype: str
    """Its config's ``matmul_dtype`` ('' where config.json lacks it)."""
    threads: int = 0
    """torch's intra-op threads it ran with (``hardware.torch_threads``; 0 unrecorded)."""


def read_finished(path: tuple[str, ...], run_dir: Path) -> Finished | None:
    """``run_dir``'s last metrics.csv row as a :class:`Finished` (None without a row that has
    a step and a wall_time)."""
    row = last_row(run_dir)
    if row is None:
        return None
    try:
        steps, seconds = int(float(row["step"])), float(row["wall_time"])
    except (KeyError, TypeError, ValueError):
        return None
    record = _record(run_dir / "config.json")
    return Finished(path, steps, seconds / 60.0, _cpu(record), _dtype(record), _threads(record))


def _record(config_json: Path) -> dict[str, object]:
    """A run's config.json ({} where it is missing or unreadable)."""
    try:
        record = json.loads(config_json.read_text())
    except (OSError, ValueError):
        return {}
    return record if isinstance(record, dict) else {}


def _cpu(record: dict[str, object]) -> str:
    """The CPU a run's config.json records, as 'model capability'."""
    hardware = record.get("hardware")
    cpu = hardware.get("cpu") if isinstance(hardware, dict) else None
    if not isinstance(cpu, dict) or "model" not in cpu:
        return "unrecorded"
    return cpu_name(cpu)


def cpu_name(cpu: dict[str, object]) -> str:
    """A CPU record (:func:`idsrl.core.precision.cpu_record`) as 'model capability'."""
    return f"{cpu['model']} {cpu.get('torch_capability', '')}".strip()


def _threads(record: dict[str, object]) -> int:
    """The ``torch_threads`` of a run's config.json hardware record (0 without one)."""
    hardware = record.get("hardware")
    threads = hardware.get("torch_threads") if isinstance(hardware, dict) else None
    return threads if isinstance(threads, int) else 0


def _dtype(record: dict[str, object]) -> str:
    """The ``matmul_dtype`` of a run's config.json ('' without one)."""
    config = record.get("config")
    return str(config.get("matmul_dtype", "")) if isinstance(config, dict) else ""


@dataclass(frozen=True)
class Estimate:
    """A run's expected minutes and what they rest on: 'cell' (the finished seeds of its own
    cell) or 'algo' (its algorithm's finished runs on other cells, per step)."""

    minutes: float
    basis: str
    runs: int
    """How many finished runs the median is over."""
    other_dtype: bool = False
    """Whether those runs ran another precision than the run to size."""
    elsewhere: bool = False
    """Whether none of them ran on this machine's CPU with the run's thread count (only
    where :func:`estimate` was told this machine's)."""
    scale: float = 1.0
    """The factor from those runs' setting to the run's own (:func:`transfer`), applied."""
    scale_cells: int = 0
    """How many cells ran both ways to give ``scale`` (0: none, unscaled)."""


def estimate(
    path: tuple[str, ...],
    steps: int,
    dtype: str,
    done: Sequence[Finished],
    here: tuple[str, int] | None = None,
    own: float | None = None,
) -> Estimate | None:
    """The expected minutes of the run at ``path`` (parts under OUT) of ``steps`` steps in
    precision ``dtype``, from the finished runs ``done``; None where no finished run has its
    algorithm. ``here``: this machine's CPU (:func:`cpu_name`) and the run's thread count,
    whose finished runs come first within a precision. ``own``: a partial run's own minutes
    a step on this machine (:func:`read_pace`), which comes before all of them."""
    if own is not None:
        return Estimate(own * steps, "own pace", 1)
    for same in (True, False):
        pool = [d for d in done if d.steps > 0 and (d.dtype == dtype) == same]
        for local in (True, False) if here is not None else (False,):
            kept = [d for d in pool if (d.cpu, d.threads) == here] if local else pool
            for basis, match in (("cell", lambda d: d.path[:-1] == path[:-1]),
                                 ("algo", lambda d: d.path[-2] == path[-2])):  # fmt: skip
                runs = [d for d in kept if match(d)]
                if runs:
                    per_step = statistics.median(d.minutes / d.steps for d in runs)
                    elsewhere = here is not None and not local
                    scale, cells = (1.0, 0)
                    if elsewhere or not same:
                        scale, cells = transfer(runs, dtype, here, done)
                    return Estimate(
                        per_step * steps * scale,
                        basis,
                        len(runs),
                        other_dtype=not same,
                        elsewhere=elsewhere,
                        scale=scale,
                        scale_cells=cells,
                    )
    return None


def transfer(
    runs: Sequence[Finished],
    dtype: str,
    here: tuple[str, int] | None,
    done: Sequence[Finished],
) -> tuple[float, int]:
    """How many times the minutes a step of ``runs`` a run in precision ``dtype`` on ``here``
    (CPU and threads; any machine where None) should take, with the number of cells it rests
    on: over the cells of ``done`` that have finished runs both in that setting and in one of
    ``runs``' settings (precision, CPU, threads), the median of the ratio of the two medians
    per step. (1.0, 0) where no cell ran both ways."""

    def target(d: Finished) -> bool:
        return d.dtype == dtype and (here is None or (d.cpu, d.threads) == here)

    sources = {(d.dtype, d.cpu, d.threads) for d in runs}
    ratios = []
    for cell in sorted({d.path[:-1] for d in done}):
        ran = [d for d in done if d.path[:-1] == cell and d.steps > 0]
        mine = [d.minutes / d.steps for d in ran if target(d)]
        theirs = [d.minutes / d.steps for d in ran
                  if not target(d) and (d.dtype, d.cpu, d.threads) in sources]  # fmt: skip
        if mine and theirs:
            ratios.append(statistics.median(mine) / statistics.median(theirs))
    return (statistics.median(ratios), len(ratios)) if ratios else (1.0, 0)


def read_pace(run_dir: Path, here: tuple[str, int] | None) -> float | None:
    """A partial run's own minutes a step: its metrics.csv's last interval (the last two
    rows), where that interval starts at or past its ``learning_starts`` and its config.json
    records this machine (``here``: CPU and threads); None otherwise."""
    import csv

    record = _record(run_dir / "config.json")
    if here is None or (_cpu(record), _threads(record)) != here:
        return None
    config = record.get("config")
    starts = config.get("learning_starts", 0) if isinstance(config, dict) else 0
    try:
        with open(run_dir / "metrics.csv") as handle:
            rows = list(csv.DictReader(handle))[-2:]
        (s0, w0), (s1, w1) = ((float(r["step"]), float(r["wall_time"])) for r in rows)
    except (OSError, KeyError, TypeError, ValueError):  # no file, too few rows, no columns
        return None
    if s0 < float(starts) or s1 <= s0 or w1 <= w0:
        return None
    return (w1 - w0) / 60.0 / (s1 - s0)


def describe(found: Estimate | None) -> str:
    """One listing column: '~47 min (cell, 3 runs)', '~129 min (own pace)', '~105 min (algo,
    6 runs, another precision, x1.35 from 4 cells run both ways)', or '? min (no finished
    run of its algorithm)'."""
    if found is None:
        return "? min (no finished run of its algorithm)"
    if found.basis == "own pace":
        return f"~{found.minutes:.0f} min (own pace)"
    runs = _count(found.runs, "run")
    other = ", another precision" if found.other_dtype else ""
    other += ", none on this CPU and thread count" if found.elsewhere else ""
    if found.scale_cells:
        other += f", x{found.scale:.2f} from {_count(found.scale_cells, 'cell')} run both ways"
    return f"~{found.minutes:.0f} min ({found.basis}, {runs}{other})"


def pool_minutes(minutes: Sequence[float], workers: int) -> float:
    """The wall-clock minutes of runs of ``minutes`` each on ``workers`` workers, handed out
    in listing order, each to the first worker that is free (as the sweep's pool does): the
    last one's end. Never less than the longest run, nor than the total over the workers."""
    free = [0.0] * max(1, workers)
    for each in minutes:
        start = heapq.heappop(free)
        heapq.heappush(free, start + each)
    return max(free)


def summary(
    estimates: Sequence[Estimate | None],
    done: Sequence[Finished],
    workers: int,
    here: tuple[str, int] | None = None,
) -> str:
    """The listing's last line: the unfinished runs' total, their wall clock on ``workers``
    (:func:`pool_minutes`), the CPUs of the finished runs it is judged by, and this
    machine's (``here``: CPU and threads a run, where given)."""
    known = [e.minutes for e in estimates if e is not None]
    if not estimates:
        return "nothing left to train"
    if not known:
        return f"{len(estimates)} left; no finished run of their algorithms to size them by"
    hours = sum(known) / 60.0
    cpus = ", ".join(sorted({d.cpu for d in done}))
    if here is not None:
        cpus += f"; this machine: {here[0]}, {_count(here[1], 'thread')} a run"
    text = (
        f"{_count(len(known), 'run')} left ~{hours:.1f} h of training in all, "
        f"~{pool_minutes(known, workers) / 60.0:.1f} h on {_count(workers, 'worker')}, "
        "at the pace of "
        f"{_count(len(done), 'finished run')} (CPUs: {cpus})"
    )
    missing = len(estimates) - len(known)
    return text + (f"; {missing} more with nothing to size them by" if missing else "")


def _count(n: int, noun: str) -> str:
    """'1 run', '2 runs'."""
    return f"{n} {noun}{'s' * (n != 1)}"
