"""Learning curves like the paper's Figure 1: mean and std across seeds, one line per group.

The band is ±1 sample standard deviation over the runs of a group (ddof = 1, as every table
of the project: :mod:`idsrl.experiments.table`); a group of one run has no band.

Runs of one task share one panel. Runs of several tasks get the Figure 1 layout
(``--layout auto`` or ``grid``): one column per environment, in the order the runs name them,
the dense task's panel above the sparse one's, one colour per group in every panel and one
legend for the figure.
"""

from __future__ import annotations

import csv
import json
import math
import textwrap
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from idsrl.errors import ConfigError
from idsrl.experiments.table_format import cost_title, rename_pairs
from idsrl.training.records import run_fields


@dataclass
class PlotArgs:
    """Plot learning curves of one or more runs: the mean over the runs of each group and a
    ±1 std band (the sample std over the runs, ddof = 1)."""

    runs: list[Path] = field(default_factory=list)
    """Run directories (each with metrics.csv and config.json)."""
    out: Path = Path("curves.png")
    """Image to write (PNG, PDF or SVG by extension)."""
    metric: str = "eval_return_mean"
    """metrics.csv column on the y axis (e.g. eval_dense_return_mean, utd)."""
    title: str | None = None
    """Figure title (default: the env id)."""
    group_by: tuple[str, ...] = ("algo",)
    """config.json fields whose values name a group (one line each), e.g. 'algo
    precision_mode' to compare precisions as they ran (float32, bf16-implicit,
    bf16-explicit), or 'algo cpu' to compare machines; beside the config's own fields:
    precision_mode, cpu, torch_threads and commit (idsrl.training.records.RECORD_FIELDS). A
    non-string value shows as 'field=value' (ids_eta=10), and a sparse run's label gets
    ' (sparse)' in a single panel."""
    rename: tuple[str, ...] = ()
    """OLD NEW pairs: show the group label OLD as NEW in the legend (as idsrl table's)."""
    layout: Literal["auto", "single", "grid"] = "auto"
    """'grid': the Figure 1 layout, one column per env with the dense panel above the sparse
    one; 'single': every curve in one panel; 'auto': grid when the runs span several tasks."""


@dataclass
class Curve:
    """The runs of one group at their common evaluation steps."""

    label: str
    steps: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    runs: int
    task: str = ""
    """The panel's task (env id, with -sparse<s>) in the grid layout; empty in one panel."""


def read_run(
    run_dir: Path,
    metric: str,
    group_by: tuple[str, ...] = ("algo",),
    mark_sparse: bool = True,
) -> tuple[str, str, np.ndarray, np.ndarray]:
    """``(group label, env id, steps, values)`` of one run directory; the label joins the
    run's ``group_by`` config fields, with ' (sparse)' for a sparse run if ``mark_sparse``."""
    metrics = Path(run_dir) / "metrics.csv"
    if not metrics.is_file():
        raise ConfigError(f"{run_dir} has no metrics.csv")
    with open(metrics) as handle:
        rows = list(csv.DictReader(handle))
    if rows and metric not in rows[0]:
        raise ConfigError(f"metrics.csv of {run_dir} has no column {metric!r}")
    label, env = Path(run_dir).name, "?"
    config_file = Path(run_dir) / "config.json"
    if config_file.is_file():
        config = run_fields(json.loads(config_file.read_text()))
        env = config["env"]
        unknown = [k for k in group_by if k not in config]
        if unknown:
            raise ConfigError(f"config.json of {run_dir} has no field {unknown[0]!r}")
        sparse = config.get("sparsity") or config.get("sparse_threshold") is not None
        label = " ".join(label_part(k, config[k]) for k in group_by)
        label += " (sparse)" if sparse and mark_sparse else ""
    steps = np.array([float(r["step"]) for r in rows])
    values = np.array([float(r[metric]) for r in rows])
    return label, env, steps, values


#: Fields whose values name themselves in a group label ('ids', 'Hopper-v5', 'bfloat16').
SELF_NAMING_FIELDS = ("algo", "env", "matmul_dtype", "precision_mode", "cpu")


#: Labels longer than this put the single-panel legend below the axes instead of on them.
LEGEND_INSIDE_CHARS = 32


def label_part(key: str, value: object) -> str:
    """A word of a group label: the values of :data:`SELF_NAMING_FIELDS` name themselves
    ('bfloat16'), any other says which field it is ('ids_eta=10', 'ids_scale=none')."""
    if key in SELF_NAMING_FIELDS and isinstance(value, str):
        return value
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    return f"{key}={value}"


def run_task(run_dir: Path) -> tuple[str, str]:
    """``(env id, sparsity)`` of a run from its config.json: sparsity '' for a dense run,
    the fraction as written ('0.9') for a shipped sparse task, 'tau=<threshold>' for an
    explicit threshold; ``('?', '')`` without a config.json."""
    config_file = Path(run_dir) / "config.json"
    if not config_file.is_file():
        return "?", ""
    config = json.loads(config_file.read_text())["config"]
    env = str(config["env"]) + cost_title(config)  # an action cost makes a task of its own
    if config.get("sparsity"):
        return env, f"{config['sparsity']:g}"
    if config.get("sparse_threshold") is not None:
        return env, f"tau={config['sparse_threshold']:g}"
    return env, ""


def task_title(env: str, sparsity: str) -> str:
    """A panel's title: 'Hopper-v5', 'Hopper-v5, sparse 0.9'."""
    return env if not sparsity else f"{env}, sparse {sparsity}"


def aggregate(runs: list[tuple[str, np.ndarray, np.ndarray]]) -> list[Curve]:
    """Group runs by label; mean and sample std (ddof = 1; 0 for a group of one run) over
    the runs, at the steps all runs of a group share."""
    groups: dict[str, list[tuple[np.ndarray, np.ndarray]]] = defaultdict(list)
    for label, steps, values in runs:
        groups[label].append((steps, values))
    curves = []
    for label, members in groups.items():
        common = set(members[0][0].tolist())
        for steps, _ in members[1:]:
            common &= set(steps.tolist())
        grid = np.array(sorted(common))
        table = np.array(
            [[values[steps.tolist().index(s)] for s in grid] for steps, values in members]
        )
        std = table.std(0, ddof=1) if len(members) > 1 else np.zeros(len(grid))
        curves.append(Curve(label, grid, table.mean(0), std, len(members)))
    return curves


def plot_curves(args: PlotArgs) -> list[Curve]:
    """Write the figure; returns the plotted curves (in the grid layout each with its
    ``task``)."""
    if not args.runs:
        raise ConfigError("give at least one run directory")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise ConfigError("plotting needs matplotlib: pip install 'idsrl[plot]'") from exc
    tasks = [run_task(r) for r in args.runs]
    grid = args.layout == "grid" or (args.layout == "auto" and len(set(tasks)) > 1)
    loaded = [read_run(r, args.metric, tuple(args.group_by), mark_sparse=not grid)
              for r in args.runs]  # fmt: skip
    renames = rename_pairs(tuple(args.rename))
    unknown = sorted(set(renames) - {label for label, _, _, _ in loaded})
    if unknown:
        labels = ", ".join(sorted({label for label, _, _, _ in loaded}))
        raise ConfigError(f"--rename {unknown[0]!r}: no group of that name (groups: {labels})")
    loaded = [(renames.get(label, label), env, steps, values)
              for label, env, steps, values in loaded]  # fmt: skip
    if grid:
        curves, fig = _plot_grid(plt, args, tasks, loaded)
    else:
        curves = aggregate([(label, steps, values) for label, _, steps, values in loaded])
        fig, ax = plt.subplots(figsize=(6, 4))
        for c in curves:
            _draw(ax, c, None)
        envs = sorted({env for _, env, _, _ in loaded})
        ax.set_title(textwrap.fill(args.title or ", ".join(envs), 60, break_on_hyphens=False))
        ax.set_xlabel("environment steps")
        ax.set_ylabel(args.metric)
        if max((len(c.label) for c in curves), default=0) > LEGEND_INSIDE_CHARS:
            # long labels (several group-by fields) would cover the curves: below the axes
            ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), frameon=False)
        else:
            ax.legend()
        fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120, bbox_inches="tight")  # nothing outside the axes is cut
    plt.close(fig)
    for c in curves:
        last = c.mean[-1] if len(c.mean) else math.nan
        where = f"{c.task}: " if c.task else ""
        print(f"{where}{c.label}: {c.runs} run(s), final {args.metric} {last:.1f}")
    print(f"wrote {args.out}")
    return curves


def _runs(n: int) -> str:
    """'1 run', '3 runs'."""
    return f"{n} run{'s' * (n > 1)}"


def _draw(ax: Any, curve: Curve, color: Any) -> None:
    """One group's mean line and, over several runs, its ±1 std band."""
    (line,) = ax.plot(curve.steps, curve.mean, label=f"{curve.label} ({_runs(curve.runs)})",
                      color=color)  # fmt: skip
    if curve.runs > 1:
        ax.fill_between(curve.steps, curve.mean - curve.std, curve.mean + curve.std,
                        alpha=0.25, color=line.get_color())  # fmt: skip
    ax.grid(alpha=0.3)


def grid_legend_label(label: str, curves: list[Curve]) -> str:
    """A group's entry in the grid's one legend, with its runs per panel: 'ids (3 runs)', or
    'ids (1-3 runs per panel)' when panels hold different numbers of its runs."""
    counts = sorted({c.runs for c in curves if c.label == label})
    if len(counts) == 1:
        return f"{label} ({_runs(counts[0])})"
    return f"{label} ({counts[0]}-{counts[-1]} runs per panel)"


def _plot_grid(
    plt: Any,
    args: PlotArgs,
    tasks: list[tuple[str, str]],
    loaded: list[tuple[str, str, np.ndarray, np.ndarray]],
) -> tuple[list[Curve], Any]:
    """The Figure 1 layout: columns by env (first-named first), the dense row above the
    sparse rows; a group keeps its colour in every panel; one legend below the panels."""
    envs = list(dict.fromkeys(env for env, _ in tasks))
    levels = sorted({level for _, level in tasks}, key=lambda lv: (lv != "", lv))
    labels = list(dict.fromkeys(label for label, _, _, _ in loaded))
    palette = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    colors = {label: palette[i % len(palette)] for i, label in enumerate(labels)}
    fig, axes = plt.subplots(len(levels), len(envs), figsize=(4.2 * len(envs),
                             3.3 * len(levels) + 0.6), squeeze=False)  # fmt: skip
    curves: list[Curve] = []
    for row, level in enumerate(levels):
        for col, env in enumerate(envs):
            ax = axes[row][col]
            runs = [(label, steps, values)
                    for (label, _, steps, values), task in zip(loaded, tasks, strict=True)
                    if task == (env, level)]  # fmt: skip
            if not runs:
                ax.set_axis_off()
                continue
            for c in aggregate(runs):
                c.task = env if not level else f"{env}-sparse{level}"
                _draw(ax, c, colors[c.label])
                curves.append(c)
            ax.set_title(task_title(env, level), fontsize=10)
            if row == len(levels) - 1:
                ax.set_xlabel("environment steps")
            if col == 0:
                ax.set_ylabel(args.metric)
    handles = [plt.Line2D([], [], color=colors[label], label=grid_legend_label(label, curves))
               for label in labels]  # fmt: skip
    fig.legend(handles=handles, loc="lower center", ncol=min(len(labels), 6), frameon=False)
    if args.title:
        fig.suptitle(args.title)
    fig.tight_layout(rect=(0, 0.6 / (3.3 * len(levels) + 0.6) + 0.02, 1, 1))
    return curves, fig
