"""Markdown tables of learning results: ``idsrl table RUNS...``.

Every table has one group of columns per task. A task is the env id, with ``-sparse<s>``
appended when the run's ``sparsity`` is set and non-zero, or ``-tau<threshold>`` when only
``sparse_threshold`` is set (``Hopper-v5``, ``Hopper-v5-sparse0.9``, ``Hopper-v5-tau2.096``):
the names the sweep gives its directories, for the tasks a sweep runs. Dense tasks come
first, then sparse ones, each sorted by name. Rows are groups of runs (by default per
algorithm; ``group_by`` names the config.json fields whose values name a row, as in
:mod:`idsrl.experiments.plot`), or single runs with ``layout="runs"``.

**The spread convention.** Every ``±`` of the project's tables and plots is the sample
standard deviation over the runs (seeds), ddof = 1; a cell of one run shows its value
alone (one value has no sample std).

Three layouts:

``steps`` (the default): within a task, a column per reported evaluation step
(``Hopper-v5 @50K``) and, unless ``auc=False``, an ``AUC`` column. A cell is
``mean ± std (n=k)`` of the metric over the ``k`` runs (seeds) of that row and task that have
that step in their metrics.csv, both rounded to ``digits`` decimals. A row with no run of a
task at a step shows ``—``. By default the reported steps of a task are every multiple of
50,000 that some run of the task logged, plus each row's last common step (the last step all
of its runs logged). Runs of one row and task may differ in length; each step cell then
averages only the runs that reached it, so ``n`` varies, and a footnote says so.

``final``: one column per task (``dense Hopper-v5``, ``sparse Hopper-v5 (0.9)``), each cell
the final value of the metric (each run's last evaluation) as ``mean ± std (v0, v1, ...)``,
the runs' own values in seed order in brackets.

``runs``: one row per run (its group, its seed, and its task when there are several), one
column per evaluation step, each cell the run's value (``also``: a second metric in
brackets, e.g. the dense return beside a sparse one).

The AUC of one run is the trapezoid-rule mean of its curve: the integral of the metric over
its evaluation steps, from its first to its last, divided by that span, i.e. the average
return over training (a run with a single evaluation has that value). An AUC cell is
``mean ± std (n=k)`` of that over the runs. Rows whose metric is NaN (a column added after
the run was written) count as missing.

Example (three ids and two sac seeds on dense Hopper, ``--steps 50000``); a blank line
parts the footnotes, which Markdown would otherwise join into one paragraph::

    | algo | Hopper-v5 @50K | Hopper-v5 AUC |
    |---|---:|---:|
    | ids | 110.0 ± 10.0 (n=3) | 135.0 ± 10.0 (n=3) |
    | sac | 52.5 ± 3.5 (n=2) | 65.0 ± 3.5 (n=2) |

    Cells: mean ± std (n=runs) of eval_return_mean over the runs of each row and task; std
    is the sample std over the runs (ddof = 1), and a cell of one run shows its value alone.

    AUC: mean of the curve over training (trapezoid rule), each run from its first to its last
    evaluation step, then mean ± std over the runs.

(each footnote is one line, wrapped here).
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import tyro

from idsrl.core.io import atomic_write_bytes
from idsrl.errors import ConfigError
from idsrl.experiments.table_format import (
    MISSING,
    count_cell,
    curve_auc,
    escape,
    final_cell,
    format_number,
    format_step,
    is_return_metric,
    rename_pairs,
    solved_cell,
)
from idsrl.experiments.table_runs import TableRun, find_runs, read_table_run, seed_key

#: The default reported steps are the multiples of this many environment steps.
DEFAULT_EVERY = 50_000


#: The footnote every table with a ± carries (the one spread convention of the project).
SPREAD_NOTE = (
    "std is the sample std over the runs (ddof = 1), and a cell of one run shows its value alone"
)


@dataclass
class TableArgs:
    """Print a Markdown table of a metric of runs, one column group per task (env id, with
    -sparse<s> for sparse runs): mean ± std (n) per group of runs at chosen steps (the
    default layout), the final value per group (--layout final) or every run's curve
    (--layout runs). ± is the sample std over the runs (seeds), ddof = 1."""

    runs: tyro.conf.Positional[list[Path]] = field(default_factory=list)
    """Run directories (metrics.csv and config.json); any other folder: every run below it."""
    layout: Literal["steps", "final", "runs"] = "steps"
    """'steps': mean ± std (n) per group at each reported step, and the AUC; 'final': per
    group and task the final value, mean ± std and each run's value in seed order; 'runs':
    one row per run, one column per evaluation step."""
    steps: tuple[int, ...] = ()
    """Steps to report (default: the logged multiples of 50000, each row's last common step;
    with --layout runs, every logged step). Not for --layout final."""
    metric: str = "eval_return_mean"
    """metrics.csv column to report (e.g. eval_dense_return_mean)."""
    divide_by: float = 1.0
    """Divide every value of the metric by this before printing (e.g. 60 with --metric
    wall_time: minutes); the footnote says so."""
    also: str | None = None
    """--layout runs: a second metrics.csv column shown in brackets after each value (e.g.
    eval_dense_return_mean beside a sparse run's return)."""
    group_by: tuple[str, ...] = ("algo",)
    """config.json fields naming a row, e.g. 'algo ids_eta' (non-strings show as 'ids_eta=10'),
    or what ran: 'algo precision_mode', 'algo cpu', 'algo commit'
    (idsrl.training.records.RECORD_FIELDS)."""
    auc: bool = True
    """Add an AUC column per task (--layout steps): each run's mean over training (trapezoid
    rule), averaged."""
    digits: int = 1
    """Decimals of every number in the cells."""
    rename: tuple[str, ...] = ()
    """OLD NEW pairs: show the row label or task OLD as NEW (e.g. 'sb3-sac' 'SB3 SAC')."""
    notes: bool = True
    """Print the footnotes that say what the cells are."""
    out: Path | None = None
    """Also write the Markdown to this file (atomically)."""


def _task_steps(groups: dict[str, list[TableRun]]) -> list[int]:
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
    if args.digits < 0:
        raise ConfigError(f"--digits must be >= 0, got {args.digits}")
    if args.also is not None and args.layout != "runs":
        raise ConfigError("--also is for --layout runs")
    if args.steps and args.layout == "final":
        raise ConfigError("--layout final reports each run's last evaluation: drop --steps")
    if not (math.isfinite(args.divide_by) and args.divide_by > 0):
        raise ConfigError(f"--divide-by must be a positive number, got {args.divide_by}")
    group_by = tuple(args.group_by)
    runs = [read_table_run(p, args.metric, group_by, args.also) for p in find_runs(list(args.runs))]
    if args.divide_by != 1.0:
        for run in runs:
            run.curve = {step: value / args.divide_by for step, value in run.curve.items()}
    requested = sorted(set(args.steps))
    for step in requested:
        if not any(step in run.curve for run in runs):
            raise ConfigError(
                f"no run has step {step} ({args.metric} in metrics.csv); drop it from --steps"
            )
    renames = rename_pairs(tuple(args.rename))
    names = {run.label for run in runs} | {run.task for run in runs} | {r.title for r in runs}
    unknown = [old for old in renames if old not in names]
    if unknown:
        raise ConfigError(
            f"--rename {unknown[0]!r}: no row or task of that name (rows: "
            f"{', '.join(sorted({run.label for run in runs}))}; tasks: "
            f"{', '.join(sorted({run.task for run in runs}))})"
        )
    layout = _runs_layout if args.layout == "runs" else _group_layout
    header, label_columns, columns, notes = layout(args, runs, requested, renames)
    table = [
        "| " + " | ".join(header) + " |",
        "|" + "---|" * label_columns + "---:|" * (len(header) - label_columns),
        *("| " + " | ".join(row) + " |" for row in columns),
    ]
    if not args.notes:
        return "\n".join(table) + "\n"
    # A blank line between footnotes: Markdown would join adjacent lines into one paragraph.
    return "\n".join(table) + "\n\n" + "\n\n".join(notes) + "\n"


def _metric_name(args: TableArgs) -> str:
    """The metric as the footnotes name it: ``wall_time / 60`` under ``--divide-by 60``."""
    return args.metric if args.divide_by == 1.0 else f"{args.metric} / {args.divide_by:g}"


def _tasks(runs: list[TableRun]) -> list[str]:
    sparse = {run.task: run.sparse for run in runs}
    return sorted(sparse, key=lambda task: (sparse[task], task))


#: A layout: the header, how many of its first columns are labels (left-aligned; the others
#: hold numbers), the rows and the footnotes.
_Layout = tuple[list[str], int, list[list[str]], list[str]]


def _group_layout(
    args: TableArgs, runs: list[TableRun], requested: list[int], renames: dict[str, str]
) -> _Layout:
    """Rows per group: ``steps`` (mean ± std (n) per step, AUC) or ``final``."""
    labels: dict[str, tuple[object, ...]] = {}
    for run in runs:
        labels.setdefault(run.label, run.key)
    rows = sorted(labels, key=lambda label: (labels[label], label))
    by_task: dict[str, dict[str, list[TableRun]]] = defaultdict(lambda: defaultdict(list))
    titles: dict[str, str] = {}
    for run in runs:
        by_task[run.task][run.label].append(run)
        titles[run.task] = run.title
    tasks = _tasks(runs)

    header = [" ".join(args.group_by) or "group"]
    columns: list[list[str]] = [[escape(renames.get(label, label))] for label in rows]
    if args.layout == "final":
        final_steps: set[int] = set()
        thresholds: set[str] = set()
        for task in tasks:
            title = renames.get(titles[task], titles[task])
            head, cells, steps, found = _final_columns(args, by_task[task], rows, title)
            header += head
            for row, more in zip(columns, cells, strict=True):
                row += more
            final_steps |= steps
            thresholds |= found
        return header, 1, columns, _final_notes(args, final_steps, thresholds)
    uneven: list[str] = []
    for task in tasks:
        name = renames.get(task, task)
        head, cells, short = _step_columns(args, task, by_task[task], rows, requested, name)
        header += head
        for row, more in zip(columns, cells, strict=True):
            row += more
        uneven += short
    return header, 1, columns, _step_notes(args, uneven)


def _final_columns(
    args: TableArgs, groups: dict[str, list[TableRun]], rows: list[str], title: str
) -> tuple[list[str], list[list[str]], set[int], set[str]]:
    """One task's ``final`` columns (``title``: the task's column name): their header, each
    row's cells, the steps of the final values and the task's success thresholds."""
    header = [escape(title)]
    cells: list[list[str]] = []
    final_steps: set[int] = set()
    for label in rows:
        members = sorted(groups.get(label, []), key=lambda run: seed_key(run.seed))
        finals = [run.curve[max(run.curve)] for run in members if run.curve]
        final_steps |= {max(run.curve) for run in members if run.curve}
        cells.append([final_cell(finals, args.digits)])
    thresholds = {
        f"{format_number(run.threshold, 0)} on {title}"
        for label in rows for run in groups.get(label, [])
        if run.threshold is not None and is_return_metric(args.metric)
    }  # fmt: skip
    if thresholds:
        header.append(f"{escape(title)} solved")
        for row, label in zip(cells, rows, strict=True):
            members = groups.get(label, [])
            last = max((max(run.curve) for run in members if run.curve), default=0)
            row.append(solved_cell([run.solved for run in members], last))
    return header, cells, final_steps, thresholds


def _final_notes(args: TableArgs, final_steps: set[int], thresholds: set[str]) -> list[str]:
    """The footnotes of ``--layout final``."""
    at = (
        f"at step {format_step(min(final_steps))}"
        if len(final_steps) == 1
        else "at steps " + ", ".join(format_step(s) for s in sorted(final_steps))
    )
    notes = [
        f"Cells: each run's final {_metric_name(args)} (its last evaluation, {at}), mean ± std "
        "over the runs of each row and task, then each run's value in seed order; "
        f"{SPREAD_NOTE}."
    ]
    if thresholds:
        notes.append(
            "Solved: runs whose greedy evaluation return (the env's own, "
            "eval_dense_return_mean: before sparsification and action cost) reached the "
            f"task's success threshold ({', '.join(sorted(thresholds))}) at some "
            "evaluation, of the runs of the cell; median: the median first such step, an "
            "unsolved run counting as never."
        )
    return notes


def _step_columns(
    args: TableArgs,
    task: str,
    groups: dict[str, list[TableRun]],
    rows: list[str],
    requested: list[int],
    name: str,
) -> tuple[list[str], list[list[str]], list[str]]:
    """One task's ``steps`` columns (``name``: the task as its columns show it): their
    header, each row's cells, and the rows whose runs differ in length."""
    steps = requested or _task_steps(groups)
    header = [f"{escape(name)} @{format_step(s)}" for s in steps]
    if args.auc:
        header.append(f"{escape(name)} AUC")
    cells: list[list[str]] = []
    uneven: list[str] = []
    for label in rows:
        members = groups.get(label, [])
        values_at = [[run.curve[s] for run in members if s in run.curve] for s in steps]
        row = [count_cell(values, args.digits) for values in values_at]
        if any(0 < len(values) < len(members) for values in values_at):
            uneven.append(f"{label} on {task}")
        if args.auc:
            row.append(count_cell([_run_auc(run) for run in members if run.curve], args.digits))
        cells.append(row)
    return header, cells, uneven


def _step_notes(args: TableArgs, uneven: list[str]) -> list[str]:
    """The footnotes of ``--layout steps``."""
    notes = [
        f"Cells: mean ± std (n=runs) of {_metric_name(args)} over the runs of each row and task; "
        f"{SPREAD_NOTE}."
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
    return notes


def _runs_layout(
    args: TableArgs, runs: list[TableRun], requested: list[int], renames: dict[str, str]
) -> _Layout:
    """One row per run: its task (when several), group and seed, then its value per step."""
    tasks = _tasks(runs)
    order = {task: i for i, task in enumerate(tasks)}
    ordered = sorted(runs, key=lambda r: (order[r.task], r.key, r.label, seed_key(r.seed)))
    steps = requested or sorted({s for run in runs for s in run.curve})
    labels = ["task"] if len(tasks) > 1 else []
    labels += [" ".join(args.group_by) or "group", "seed"]
    header = labels + [format_step(s) for s in steps]
    columns: list[list[str]] = []
    for run in ordered:
        row = [escape(renames.get(run.task, run.task))] if len(tasks) > 1 else []
        row += [escape(renames.get(run.label, run.label)), escape(run.seed)]
        for step in steps:
            if step not in run.curve:
                row.append(MISSING)
                continue
            cell = format_number(run.curve[step], args.digits)
            if args.also is not None:
                extra = run.also.get(step)
                shown = MISSING if extra is None else format_number(extra, args.digits)
                cell += f" ({shown})"
            row.append(cell)
        columns.append(row)
    also = f" ({args.also} in brackets)" if args.also is not None else ""
    where = "" if len(tasks) > 1 else f" on {tasks[0]}"
    notes = [f"Cells: each run's {_metric_name(args)}{also}{where} at each evaluation step."]
    return header, len(labels), columns, notes


def _run_auc(run: TableRun) -> float:
    steps = sorted(run.curve)
    return curve_auc(
        np.array(steps, dtype=float), np.array([run.curve[s] for s in steps], dtype=float)
    )


def run_table(args: TableArgs) -> str:
    """Print the table of ``args`` (and write it to ``args.out`` when given); returns it."""
    text = build_table(args)
    print(text, end="")
    if args.out is not None:
        atomic_write_bytes(args.out, text.encode())
    return text
