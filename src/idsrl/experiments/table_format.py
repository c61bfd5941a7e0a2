"""The numbers and cells of :mod:`idsrl.experiments.table`: steps as column headers, numbers
rounded to the table's decimals, ``mean ± std`` (the project's one spread convention: the sample
standard deviation over the runs, ddof = 1), the cells built from them, and the trapezoid-rule
mean of a curve that the AUC columns report, and the solved column's cells."""

from __future__ import annotations

import math

import numpy as np

from idsrl.errors import ConfigError

MISSING = "—"


def format_step(step: int) -> str:
    """A step as a column header: 50K, 100K, 1.5M; the plain integer when not a multiple of
    1000."""
    if step == 0 or step % 1000:
        return str(step)
    if step >= 1_000_000 and step % 10_000 == 0:
        return f"{step / 1_000_000:.2f}".rstrip("0").rstrip(".") + "M"
    return f"{step // 1000}K"


def sample_std(values: list[float]) -> float:
    """The sample standard deviation (ddof = 1) of two or more values: the project's one
    spread convention."""
    if len(values) < 2:
        raise ValueError("the sample std needs at least two values")
    return float(np.std(np.asarray(values, dtype=float), ddof=1))


def format_number(value: float, digits: int) -> str:
    """``value`` rounded to ``digits`` decimals, without a ``-0``."""
    rounded = round(float(value), digits) + 0.0  # + 0.0: no "-0.0"
    return f"{rounded:.{max(digits, 0)}f}"


def mean_std(values: list[float], digits: int) -> str:
    """``mean ± std`` (sample std, ddof = 1) of two or more values, or the one value."""
    mean = format_number(float(np.mean(values)), digits)
    if len(values) == 1:
        return mean
    return f"{mean} ± {format_number(sample_std(values), digits)}"


def curve_auc(steps: np.ndarray, values: np.ndarray) -> float:
    """Trapezoid-rule mean of a curve over ``[steps[0], steps[-1]]`` (its integral divided
    by the span); a curve of one point has that point's value."""
    if len(steps) == 1:
        return float(values[0])
    area = float(np.sum((values[1:] + values[:-1]) / 2 * np.diff(steps)))
    return area / float(steps[-1] - steps[0])


def count_cell(values: list[float], digits: int = 1) -> str:
    """``mean ± std (n=k)`` of the values of a cell, or :data:`MISSING` without any."""
    if not values:
        return MISSING
    return f"{mean_std(values, digits)} (n={len(values)})"


def final_cell(values: list[float], digits: int) -> str:
    """``mean ± std (v0, v1, ...)`` of a cell's final values, ``v (n=1)`` of one, or
    :data:`MISSING` without any."""
    if not values:
        return MISSING
    if len(values) == 1:
        return f"{format_number(values[0], digits)} (n=1)"
    each = ", ".join(format_number(v, digits) for v in values)
    return f"{mean_std(values, digits)} ({each})"


def escape(text: str) -> str:
    """``text`` with its ``|`` escaped, to sit in a Markdown table cell."""
    return text.replace("|", "\\|")


def rename_pairs(pairs: tuple[str, ...]) -> dict[str, str]:
    """``--rename OLD NEW ...`` of ``idsrl table`` and ``idsrl plot`` as a mapping."""
    if len(pairs) % 2:
        raise ConfigError(f"--rename takes OLD NEW pairs; got {len(pairs)} words")
    return dict(zip(pairs[::2], pairs[1::2], strict=True))


def action_cost(config: dict[str, object]) -> float:
    """A run config's ``--action-cost`` (0 for none, and for runs from before the option)."""
    cost = config.get("action_cost")
    return float(cost) if isinstance(cost, (int, float)) else 0.0


def cost_title(config: dict[str, object]) -> str:
    """``, action cost c`` for a run with an action cost (a task of its own), else ``''``."""
    return f", action cost {action_cost(config):g}" if action_cost(config) else ""


def solved_cell(solved: list[int | None], last: int) -> str:
    """'k/n, median S' over the runs of a cell (each run's first solved step, None if never):
    S is the median first solved step, an unsolved run counting as never (so '> ``last``',
    the cell's last logged step, when fewer than half solved); MISSING for no runs."""
    if not solved:
        return MISSING
    k, n = sum(step is not None for step in solved), len(solved)
    if k == 0:
        return f"0/{n}"
    steps = sorted(math.inf if step is None else float(step) for step in solved)
    middle = (steps[(n - 1) // 2] + steps[n // 2]) / 2
    if math.isinf(middle):
        return f"{k}/{n}, median > {format_step(last)}"
    return f"{k}/{n}, median {format_step(int(middle))}"


def is_return_metric(metric: str) -> bool:
    """Whether ``metric`` is a return, beside which the solved column belongs (not, say,
    wall_time or utd)."""
    return "return" in metric
