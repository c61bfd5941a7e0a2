"""How long a sweep's unfinished runs should take, judged by its finished ones (the listing of
``idsrl sweep``, ``--dry-run`` included).

A run's estimate is the median final ``wall_time`` of the finished runs of its cell (same
path under OUT but for the seed: variant, task and algorithm), scaled to its steps; without
one, the median over the finished runs of its algorithm on any task, per step, times its
steps. Finished runs of the run's own precision (``matmul_dtype``) come first; where there
are none, those of another precision are used and the estimate says so. Within those, runs
that ran on this machine's CPU model and SIMD capability with the thread count the run will
get (config.json's ``hardware.cpu`` and ``torch_threads``) come first: an AVX2-only CPU can
take twice an AVX512 one's minutes, and one thread twice two's. Where none did, the others
are used and the estimate says so. Beside another load it can still be off by a factor of
two either way, so the listing names the CPUs it is judged by. A partial run is sized for
the steps after its checkpoint. A seed that trained packed with others (``--seeds``) carries
its process's time, which overstates a lone run.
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


def estimate(
    path: tuple[str, ...],
    steps: int,
    dtype: str,
    done: Sequence[Finished],
    here: tuple[str, int] | None = None,
) -> Estimate | None:
    """The expected minutes of the run at ``path`` (parts under OUT) of ``steps`` steps in
    precision ``dtype``, from the finished runs ``done``; None where no finished run has its
    algorithm. ``here``: this machine's CPU (:func:`cpu_name`) and the run's thread count,
    whose finished runs come first within a precision."""
    for same in (True, False):
        pool = [d for d in done if d.steps > 0 and (d.dtype == dtype) == same]
        for local in (True, False) if here is not None else (False,):
            kept = [d for d in pool if (d.cpu, d.threads) == here] if local else pool
            for basis, match in (("cell", lambda d: d.path[:-1] == path[:-1]),
                                 ("algo", lambda d: d.path[-2] == path[-2])):  # fmt: skip
                runs = [d for d in kept if match(d)]
                if runs:
                    per_step = statistics.median(d.minutes / d.steps for d in runs)
                    return Estimate(
                        per_step * steps,
                        basis,
                        len(runs),
                        other_dtype=not same,
                        elsewhere=here is not None and not local,
                    )
    return None


def describe(found: Estimate | None) -> str:
    """One listing column: '~47 min (cell, 3 runs)', or '? min (no finished run of its
    algorithm)'."""
    if found is None:
        return "? min (no finished run of its algorithm)"
    runs = _count(found.runs, "run")
    other = ", another precision" if found.other_dtype else ""
    other += ", none on this CPU and thread count" if found.elsewhere else ""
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
