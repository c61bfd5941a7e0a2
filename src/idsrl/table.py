"""Markdown tables of learning results: ``idsrl table RUNS...``.

The table has one row per group of runs (by default per algorithm; ``group_by`` names the
config.json fields whose values name a row, as in :mod:`idsrl.plot`) and one group of columns
per task. A task is the env id, with ``-sparse<s>`` appended when the run's ``sparsity`` is set
and non-zero, or ``-sparse`` when only ``sparse_threshold`` is set: the names the sweep gives
its directories (``Hopper-v5``, ``Hopper-v5-sparse0.9``). Dense tasks come first, then sparse
ones, each sorted by name.

Within a task, a column per reported evaluation step (``Hopper-v5 @50K``) and, unless
``auc=False``, an ``AUC`` column. A cell is ``mean ± std (n=k)`` of the metric over the ``k``
runs (seeds) of that row and task that have that step in their metrics.csv; std is the
population std (ddof=0, as the plots use) and both are rounded to one decimal. A row with no
run of a task at a step shows ``—``. By default the reported steps of a task are every
multiple of 50,000 that some run of the task logged, plus each row's last common step (the
last step all of its runs logged). Runs of one row and task may differ in length; each step
cell then averages only the runs that reached it, so ``n`` varies, and a footnote says so.

The AUC of one run is the trapezoid-rule mean of its curve: the integral of the metric over
its evaluation steps, from its first to its last, divided by that span, i.e. the average
return over training (a run with a single evaluation has that value). An AUC cell is
``mean ± std (n=k)`` of that over the runs. Rows whose metric is NaN (a column added after
the run was written) count as missing.

Example (three ids and two sac seeds on dense Hopper, ``--steps 50000``); a blank line
parts the footnotes, which Markdown would otherwise join into one paragraph::

    | algo | Hopper-v5 @50K | Hopper-v5 AUC |
    |---|---:|---:|
    | ids | 110.0 ± 8.2 (n=3) | 135.0 ± 8.2 (n=3) |
    | sac | 52.5 ± 2.5 (n=2) | 65.0 ± 2.5 (n=2) |

    Cells: mean ± std (n=runs) of eval_return_mean over the runs of each row and task; std is
    the population std (ddof=0).

    AUC: mean of the curve over training (trapezoid rule), each run from its first to its last
    evaluation step, then mean ± std over the runs.

(each footnote is one line, wrapped here).
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tyro

from idsrl.errors import ConfigError
from idsrl.io import atomic_write_bytes
from idsrl.plot import _label_part, read_run

#: The default reported steps are the multiples of this many environment steps.
DEFAULT_EVERY = 50_000

MISSING = "—"


@dataclass
class TableArgs:
    """Print a Markdown table of mean ± std (n) of a metric, one row per group of runs and
    one column group per task (env id, with -sparse<s> for sparse runs)."""

    runs: tyro.conf.Positional[list[Path]] = field(default_factory=list)
    """Run directories (metrics.csv and config.json); any other folder: every run below it."""
    steps: tuple[int, ...] = ()
    """Steps to report (default: the logged multiples of 50000, each row's last common step)."""
    metric: str = "eval_return_mean"
    """metrics.csv column to report (e.g. eval_dense_return_mean)."""
    group_by: tuple[str, ...] = ("algo",)
    """config.json fields naming a row, e.g. 'algo ids_eta' (non-strings show as 'ids_eta=10')."""
    auc: bool = True
    """Add an AUC column per task: each run's mean over training (trapezoid rule), averaged."""
    out: Path | None = None
    """Also write the Markdown to this file (atomically)."""


@dataclass
class _Run:
    """One run directory, read: its row key and label, task, and metric per step."""

    path: Path
    key: tuple[object, ...]
    label: str
    task: str
    sparse: bool
    curve: dict[int, float]


def task_name(config: dict[str, object]) -> str:
    """The task of a run config: ``env``, ``env-sparse<s>`` or ``env-sparse``."""
    env = str(config["env"])
    sparsity = config.get("sparsity")
    if isinstance(sparsity, (int, float)) and sparsity:
        return f"{env}-sparse{sparsity:g}"
    if config.get("sparse_threshold") is not None:
        return f"{env}-sparse"
    return env


def format_step(step: int) -> str:
    """A step as a column header: 50K, 100K, 1.5M; the plain integer when not a multiple of
    1000."""
    if step == 0 or step % 1000:
        return str(step)
    if step >= 1_000_000 and step % 10_000 == 0:
        return f"{step / 1_000_000:.2f}".rstrip("0").rstrip(".") + "M"
    return f"{step // 1000}K"


def curve_auc(steps: np.ndarray, values: np.ndarray) -> float:
    """Trapezoid-rule mean of a curve over ``[steps[0], steps[-1]]`` (its integral divided
    by the span); a curve of one point has that point's value."""
    if len(steps) == 1:
        return float(values[0])
    area = float(np.sum((values[1:] + values[:-1]) / 2 * np.diff(steps)))
    return area / float(steps[-1] - steps[0])


def find_runs(paths: list[Path]) -> list[Path]:
    """The run directories of ``paths``: each path that is a run (metrics.csv and config.json)
    or, for any other directory, every run directory below it; in order, without repeats."""
    if not paths:
        raise ConfigError("give at least one run directory")
    found: list[Path] = []
    seen: set[Path] = set()
    for path in paths:
        path = Path(path)
        if not path.exists():
            raise ConfigError(f"{path} does not exist")
        if _is_run(path):
            members = [path]
        elif path.is_dir():
            members = sorted(m.parent for m in path.rglob("metrics.csv") if _is_run(m.parent))
        else:
            members = []
        if not members:
            raise ConfigError(f"no run directories (metrics.csv and config.json) in {path}")
        for member in members:
            if member.resolve() not in seen:
                seen.add(member.resolve())
                found.append(member)
    return found


def _is_run(path: Path) -> bool:
    return (path / "metrics.csv").is_file() and (path / "config.json").is_file()


def _read(path: Path, metric: str, group_by: tuple[str, ...]) -> _Run:
    try:
        config = json.loads((path / "config.json").read_text())["config"]
    except (ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"{path / 'config.json'} is not an idsrl run config ({exc})") from None
    if not isinstance(config, dict) or "env" not in config:
        raise ConfigError(f"{path / 'config.json'} is not an idsrl run config (no env)")
    unknown = [k for k in group_by if k not in config]
    if unknown:
        raise ConfigError(f"unknown group_by field {unknown[0]!r}: not in {path / 'config.json'}")
    try:
        _, _, steps, values = read_run(path, metric, group_by)
    except ConfigError:
        raise
    except (ValueError, KeyError) as exc:
        raise ConfigError(f"cannot read {metric!r} from {path / 'metrics.csv'} ({exc})") from None
    curve = {int(s): float(v) for s, v in zip(steps, values, strict=True) if math.isfinite(v)}
    task = task_name(config)
    key = tuple(_sort_key(config[k]) for k in group_by)
    label = " ".join(_label_part(k, config[k]) for k in group_by)
    return _Run(path, key, label, task, task != config["env"], curve)


def _sort_key(value: object) -> object:
    # Rows sort numbers by value (ids_eta=2 before ids_eta=10), then anything else by text.
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return (0, float(value), "")
    return (1, 0.0, str(value))


def _cell(values: list[float]) -> str:
    if not values:
        return MISSING
    mean = round(float(np.mean(values)), 1) + 0.0  # + 0.0: no "-0.0"
    std = round(float(np.std(values)), 1) + 0.0
    return f"{mean:.1f} ± {std:.1f} (n={len(values)})"


def _task_steps(groups: dict[str, list[_Run]]) -> list[int]:
    """Default steps of one task: logged multiples of DEFAULT_EVERY, each group's last common
    step."""
    chosen: set[int] = set()
    for members in groups.values():
        for run in members:
            chosen |= {s for s in run.curve if s > 0 and s % DEFAULT_EVERY == 0}
        common = set.intersection(*(set(run.curve) for run in members))
        if common:
            chosen.add(max(common))
    return sorted(chosen)


def build_table(args: TableArgs) -> str:
    """The Markdown table (with its footnotes, ending in a newline) of ``args.runs``."""
    runs = [_read(p, args.metric, tuple(args.group_by)) for p in find_runs(list(args.runs))]
    requested = sorted(set(args.steps))
    for step in requested:
        if not any(step in run.curve for run in runs):
            raise ConfigError(
                f"no run has step {step} ({args.metric} in metrics.csv); drop it from --steps"
            )
    labels: dict[str, tuple[object, ...]] = {}
    for run in runs:
        labels.setdefault(run.label, run.key)
    rows = sorted(labels, key=lambda label: (labels[label], label))
    by_task: dict[str, dict[str, list[_Run]]] = defaultdict(lambda: defaultdict(list))
    sparse: dict[str, bool] = {}
    for run in runs:
        by_task[run.task][run.label].append(run)
        sparse[run.task] = run.sparse
    tasks = sorted(by_task, key=lambda task: (sparse[task], task))

    header = [" ".join(args.group_by) or "group"]
    columns: list[list[str]] = [[_escape(label)] for label in rows]
    uneven: list[str] = []
    for task in tasks:
        groups = by_task[task]
        steps = requested or _task_steps(groups)
        header += [f"{task} @{format_step(s)}" for s in steps]
        if args.auc:
            header.append(f"{task} AUC")
        for row, label in zip(columns, rows, strict=True):
            members = groups.get(label, [])
            cells = [[run.curve[s] for run in members if s in run.curve] for s in steps]
            row += [_cell(values) for values in cells]
            if any(0 < len(values) < len(members) for values in cells):
                uneven.append(f"{label} on {task}")
            if args.auc:
                row.append(_cell([_run_auc(run) for run in members if run.curve]))

    table = [
        "| " + " | ".join(header) + " |",
        "|---" + "|---:" * (len(header) - 1) + "|",
        *("| " + " | ".join(row) + " |" for row in columns),
    ]
    notes = [
        f"Cells: mean ± std (n=runs) of {args.metric} over the runs of each row and task; "
        "std is the population std (ddof=0)."
    ]
    if args.auc:
        notes.append(
            "AUC: mean of the curve over training (trapezoid rule), each run from its first to "
            "its last evaluation step, then mean ± std over the runs."
        )
    if uneven:
        notes.append(
            f"n varies: runs differ in length ({', '.join(uneven)}); each step cell averages "
            "the runs that reached that step."
        )
    # A blank line between footnotes: Markdown would join adjacent lines into one paragraph.
    return "\n".join(table) + "\n\n" + "\n\n".join(notes) + "\n"


def _run_auc(run: _Run) -> float:
    steps = sorted(run.curve)
    return curve_auc(
        np.array(steps, dtype=float), np.array([run.curve[s] for s in steps], dtype=float)
    )


def _escape(text: str) -> str:
    return text.replace("|", "\\|")


def run_table(args: TableArgs) -> str:
    """Print the table of ``args`` (and write it to ``args.out`` when given); returns it."""
    text = build_table(args)
    print(text, end="")
    if args.out is not None:
        atomic_write_bytes(args.out, text.encode())
    return text
