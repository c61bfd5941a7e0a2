"""Learning curves like the paper's Figure 1: mean and std across seeds, one line per group."""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from idsrl.errors import ConfigError


@dataclass
class PlotArgs:
    """Plot learning curves of one or more runs (mean ± std over the runs of each group)."""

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
    matmul_dtype' to compare precisions; a non-string value shows as 'field=value'
    (ids_eta=10), and a sparse run's label gets ' (sparse)'."""


@dataclass
class Curve:
    """The runs of one group at their common evaluation steps."""

    label: str
    steps: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    runs: int


def read_run(
    run_dir: Path, metric: str, group_by: tuple[str, ...] = ("algo",)
) -> tuple[str, str, np.ndarray, np.ndarray]:
    """``(group label, env id, steps, values)`` of one run directory; the label joins the
    run's ``group_by`` config fields."""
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
        config = json.loads(config_file.read_text())["config"]
        env = config["env"]
        unknown = [k for k in group_by if k not in config]
        if unknown:
            raise ConfigError(f"config.json of {run_dir} has no field {unknown[0]!r}")
        sparse = config.get("sparsity") or config.get("sparse_threshold") is not None
        label = " ".join(_label_part(k, config[k]) for k in group_by)
        label += " (sparse)" if sparse else ""
    steps = np.array([float(r["step"]) for r in rows])
    values = np.array([float(r[metric]) for r in rows])
    return label, env, steps, values


def _label_part(key: str, value: object) -> str:
    """A word of a group label: a string value names itself ('bfloat16'), anything else
    says which field it is ('ids_eta=10')."""
    if isinstance(value, str):
        return value
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    return f"{key}={value}"


def aggregate(runs: list[tuple[str, np.ndarray, np.ndarray]]) -> list[Curve]:
    """Group runs by label; mean and std (over runs) at the steps all runs of a group share."""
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
        curves.append(Curve(label, grid, table.mean(0), table.std(0), len(members)))
    return curves


def plot_curves(args: PlotArgs) -> list[Curve]:
    """Write the figure; returns the plotted curves."""
    if not args.runs:
        raise ConfigError("give at least one run directory")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise ConfigError("plotting needs matplotlib: pip install 'idsrl[plot]'") from exc
    loaded = [read_run(r, args.metric, tuple(args.group_by)) for r in args.runs]
    curves = aggregate([(label, steps, values) for label, _, steps, values in loaded])
    fig, ax = plt.subplots(figsize=(6, 4))
    for c in curves:
        ax.plot(c.steps, c.mean, label=f"{c.label} ({c.runs} run{'s' * (c.runs > 1)})")
        if c.runs > 1:
            ax.fill_between(c.steps, c.mean - c.std, c.mean + c.std, alpha=0.25)
    envs = sorted({env for _, env, _, _ in loaded})
    ax.set_title(args.title or ", ".join(envs))
    ax.set_xlabel("environment steps")
    ax.set_ylabel(args.metric)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    plt.close(fig)
    for c in curves:
        last = c.mean[-1] if len(c.mean) else math.nan
        print(f"{c.label}: {c.runs} run(s), final {args.metric} {last:.1f}")
    print(f"wrote {args.out}")
    return curves
