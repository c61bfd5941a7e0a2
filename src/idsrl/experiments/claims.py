"""The paper's claims (a)-(e), each answered in one sentence from a results tree: the statistic,
the difference of the means with its 95% bootstrap interval, and the seeds on each side.

The claims, as the study README numbers them (paper, section 5 and its hyperparameter notes):

- (a) IDS > SUNRISE > SAC on the dense tasks;
- (b) only IDS learns the sparse versions;
- (c) the dynamic update-to-data ratio helps (ids against ids-fixed);
- (d) performance improves with the ensemble size N and saturates at N = 8;
- (e) the bootstrap proportion beta = 1 is best.

Every comparison reads one statistic per run, the mean evaluation return over the last 20% of
its steps (:func:`late_return`; 80K-100K of a 100K run), and compares groups of runs (seeds) by
:func:`~idsrl.experiments.stats.bootstrap_mean_difference`. A comparison with fewer than
:data:`MIN_SEEDS` runs on a side is *not measured*. A claim is *supported* only when every
comparison it needs is measured and goes its way; *not supported* as soon as one measured
comparison does not (and *contradicted* where an interval lies wholly on the other side).

Claims (d) and (e) vary ids's N and beta on dense Hopper-v5 in their own grid (``idsrl sweep
--preset ablations``, 50K steps), whose default variant is the same ids as the study's 100K
runs: :func:`claims_text` reads them from their own trees (``ablations``), so that no
comparison mixes the two grids' lengths.
"""

from __future__ import annotations

import csv
import json
import statistics
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from idsrl.errors import ConfigError
from idsrl.experiments.stats import bootstrap_mean_difference
from idsrl.experiments.table_runs import find_runs, task_name
from idsrl.training.records import run_fields

MIN_SEEDS = 2
"""Runs a side below which a comparison is not measured (one run has no spread)."""

LATE_FROM = 0.8
"""The late window: evaluations at steps >= this fraction of the run's last step."""

FIGURE1_ENVS = ("Hopper-v5", "Walker2d-v5", "Ant-v5")
"""The tasks of the paper's Figure 1, each dense and sparse (:data:`SPARSITY`)."""

SPARSITY = 0.9
"""The sparsity of Figure 1's sparse tasks in this project's grid."""

AHEAD, BEHIND, NOISE, UNMEASURED = "ahead", "behind", "within noise", "not measured"


@dataclass(frozen=True)
class RunResult:
    """What the claims read of one run: its group and its statistics."""

    algo: str
    task: str
    num_members: int
    bootstrap_prob: float
    last_step: int
    first: float
    """The first evaluation's return (the end of the random warm-up)."""
    late: float
    """The mean evaluation return over steps >= LATE_FROM * last step (:func:`late_return`)."""
    precision: str = "float32"
    """The precision mode it ran (config.json's, :func:`idsrl.training.records.run_fields`)."""


def late_return(steps: list[int], returns: list[float], start: float = LATE_FROM) -> float:
    """Mean of the evaluation returns at steps ``>= start * steps[-1]``: over a run of 100K steps
    evaluated every 5K, the five evaluations of 80K-100K."""
    if not steps or len(steps) != len(returns):
        raise ValueError("need as many returns as steps, at least one")
    return statistics.fmean(
        r for s, r in zip(steps, returns, strict=True) if s >= start * steps[-1]
    )


def read_result(run: Path) -> RunResult:
    """A run directory's :class:`RunResult` (its config.json and metrics.csv)."""
    record = json.loads((run / "config.json").read_text())
    config = record["config"]
    with open(run / "metrics.csv") as handle:
        rows = [r for r in csv.DictReader(handle) if r.get("eval_return_mean") not in (None, "")]
    if not rows:
        raise ConfigError(f"{run / 'metrics.csv'} has no evaluation rows")
    steps = [int(float(r["step"])) for r in rows]
    returns = [float(r["eval_return_mean"]) for r in rows]
    return RunResult(
        algo=str(config["algo"]),
        task=task_name(config),
        num_members=int(config.get("num_members", 1)),
        bootstrap_prob=float(config.get("bootstrap_prob", 1.0)),
        last_step=steps[-1],
        first=returns[0],
        late=late_return(steps, returns),
        precision=str(run_fields(record)["precision_mode"]),
    )


@dataclass(frozen=True)
class Comparison:
    """``b - a`` of one statistic over two groups of runs, and which way it goes."""

    text: str
    """What is compared, e.g. 'ids − sunrise on dense Hopper-v5'."""
    n_a: int
    n_b: int
    diff: float | None = None
    low: float | None = None
    high: float | None = None
    expect: tuple[str, ...] = (AHEAD,)
    """The verdicts the claim needs of it."""
    paired: bool = False
    """A gain of one group of runs (``n_a == n_b``, the same runs) rather than two groups."""
    note: str = ""
    """Said after the verdict, e.g. that the two groups ran different precisions."""

    @property
    def verdict(self) -> str:
        if self.low is None or self.high is None:
            return UNMEASURED
        return AHEAD if self.low > 0 else BEHIND if self.high < 0 else NOISE

    @property
    def holds(self) -> bool:
        return self.verdict in self.expect

    def sentence(self) -> str:
        """``TEXT +D [+LOW, +HIGH] (SEEDS, VERDICT)``; the seeds of ``b`` first, as the text
        names it (``b − a``)."""
        seeds = f"{self.n_b} seeds" if self.paired else f"{self.n_b} and {self.n_a} seeds"
        if self.diff is None or self.low is None or self.high is None:
            return f"{self.text} not measured ({seeds})"
        note = f"; {self.note}" if self.note else ""
        return (f"{self.text} {self.diff:+.0f} [{self.low:+.0f}, {self.high:+.0f}] "
                f"({seeds}, {self.verdict}{note})")  # fmt: skip


def compare(text: str, a: list[RunResult], b: list[RunResult],
            expect: tuple[str, ...] = (AHEAD,)) -> Comparison:  # fmt: skip
    """``mean(b) - mean(a)`` of the runs' late returns with its 95% bootstrap interval, or not
    measured when a side has fewer than :data:`MIN_SEEDS` runs; runs of different lengths are
    refused."""
    same_length([*a, *b], text)
    if min(len(a), len(b)) < MIN_SEEDS:
        return Comparison(text, len(a), len(b), expect=expect)
    diff, low, high = bootstrap_mean_difference([r.late for r in a], [r.late for r in b])
    return Comparison(text, len(a), len(b), diff, low, high, expect, note=precision_note(a, b))


def precision_note(a: list[RunResult], b: list[RunResult]) -> str:
    """'' when every run of both groups ran one precision mode, else which ran which
    (``b``'s first, as the comparison's text names it)."""
    modes_a, modes_b = sorted({r.precision for r in a}), sorted({r.precision for r in b})
    if len({*modes_a, *modes_b}) < 2:
        return ""
    return f"precisions differ: {'/'.join(modes_b)} against {'/'.join(modes_a)}"


def same_length(runs: list[RunResult], text: str) -> None:
    """Raise :class:`ConfigError` when ``runs`` end at different steps."""
    lasts = sorted({r.last_step for r in runs})
    if len(lasts) > 1:
        raise ConfigError(f"{text}: the runs end at different steps {lasts}; compare runs of "
                          "one length")  # fmt: skip


def learned(text: str, runs: list[RunResult], expect: tuple[str, ...]) -> Comparison:
    """Late return minus first evaluation, paired per run: the bootstrap of the mean of the
    per-run differences (a group of one 0 on the other side)."""
    same_length(runs, text)
    gains = [r.late - r.first for r in runs]
    if len(gains) < MIN_SEEDS:
        return Comparison(text, len(gains), len(gains), expect=expect, paired=True)
    diff, low, high = bootstrap_mean_difference([0.0], gains)
    return Comparison(text, len(gains), len(gains), diff, low, high, expect, paired=True)


def claim_status(comparisons: list[Comparison]) -> str:
    """supported / supported so far / not supported / contradicted / not measured."""
    measured = [c for c in comparisons if c.verdict != UNMEASURED]
    if not measured:
        return "not measured"
    failed = [c for c in measured if not c.holds]
    part = (f" ({len(measured)} of {len(comparisons)} comparisons measured)"
            if len(measured) < len(comparisons) else "")  # fmt: skip
    if any(c.verdict in (AHEAD, BEHIND) and c.verdict not in c.expect for c in failed):
        return "contradicted" + part
    if failed:
        return "not supported" + part
    return "supported so far" + part if part else "supported"


Select = Callable[[RunResult], bool]


class Results:
    """The runs of one or more results trees, grouped for the claims."""

    def __init__(self, runs: Iterable[RunResult]) -> None:
        self.runs = list(runs)
        self.last_steps = sorted({r.last_step for r in self.runs})

    def select(self, algo: str, task: str, where: Select | None = None) -> list[RunResult]:
        """The runs of ``algo`` on ``task`` (and ``where``)."""
        return [r for r in self.runs
                if r.algo == algo and r.task == task and (where is None or where(r))]  # fmt: skip


def dense(env: str) -> str:
    return env


def sparse(env: str) -> str:
    return f"{env}-sparse{SPARSITY:g}"


def title(task: str) -> str:
    return f"sparse {task.split('-sparse')[0]}" if "-sparse" in task else f"dense {task}"


def claim_a(res: Results) -> list[Comparison]:
    out = []
    for env in FIGURE1_ENVS:
        t = dense(env)
        out.append(
            compare(f"ids − sunrise on {title(t)}", res.select("sunrise", t), res.select("ids", t))
        )
        out.append(
            compare(f"sunrise − sac on {title(t)}", res.select("sac", t), res.select("sunrise", t))
        )
    return out


def claim_b(res: Results) -> list[Comparison]:
    out = []
    for env in FIGURE1_ENVS:
        t = sparse(env)
        out.append(learned(f"ids's gain on {title(t)}", res.select("ids", t), (AHEAD,)))
        for algo in ("sac", "sunrise"):
            out.append(
                learned(f"{algo}'s gain on {title(t)}", res.select(algo, t), (NOISE, BEHIND))
            )
    return out


def claim_c(res: Results) -> list[Comparison]:
    tasks = [t for env in FIGURE1_ENVS for t in (dense(env), sparse(env))]
    return [
        compare(f"ids − ids-fixed on {title(t)}", res.select("ids-fixed", t), res.select("ids", t))
        for t in tasks
    ]


def _ids_hopper(res: Results, members: int, prob: float) -> list[RunResult]:
    return res.select("ids", "Hopper-v5",
                      lambda r: r.num_members == members and r.bootstrap_prob == prob)  # fmt: skip


def claim_d(res: Results) -> list[Comparison]:
    n4, n8, n16 = (_ids_hopper(res, n, 1.0) for n in (4, 8, 16))
    return [compare("N = 8 − N = 4", n4, n8),
            compare("N = 16 − N = 8", n8, n16, (NOISE, BEHIND))]  # fmt: skip


def claim_e(res: Results) -> list[Comparison]:
    one = _ids_hopper(res, 8, 1.0)
    return [compare(f"beta = 1 − beta = {b:g}", _ids_hopper(res, 8, b), one) for b in (0.5, 0.8)]


CLAIMS: dict[str, tuple[str, Callable[[Results], list[Comparison]]]] = {
    "a": ("IDS > SUNRISE > SAC on the dense tasks", claim_a),
    "b": ("only IDS learns the sparse tasks", claim_b),
    "c": ("the dynamic UTD helps (ids against ids-fixed, every task)", claim_c),
    "d": ("the return improves with N and saturates at N = 8 (ids, dense Hopper-v5)", claim_d),
    "e": ("beta = 1 is the best bootstrap proportion (ids, dense Hopper-v5)", claim_e),
}


def claims_text(paths: list[Path], ablations: list[Path] | None = None) -> str:
    """One Markdown bullet per claim: its status, then each comparison it needs. Claims (a)-(c)
    read the runs under ``paths``; (d) and (e) those under ``ablations`` when given (the
    ``ablations`` preset's grid), else ``paths`` too."""
    res = Results(read_result(run) for run in find_runs(paths))
    res_de = res if ablations is None else Results(read_result(r) for r in find_runs(ablations))
    lines = []
    for key, (claim, comparisons_of) in CLAIMS.items():
        comparisons = comparisons_of(res_de if key in ("d", "e") else res)
        status = claim_status(comparisons)
        measured = [c.sentence() for c in comparisons if c.verdict != UNMEASURED]
        missing = [c.text for c in comparisons if c.verdict == UNMEASURED]
        text = f"- **({key}) {claim}: {status}.**"
        if measured:
            text += " " + "; ".join(measured) + "."
        if missing:
            text += f" Not measured (under {MIN_SEEDS} seeds a side): " + ", ".join(missing) + "."
        lines.append(text)
    steps = f"{lengths(res.last_steps)} steps"
    if res_de is not res:
        steps += f"; (d) and (e): runs of {lengths(res_de.last_steps)} steps"
    lines += ["", f"Statistic: each run's mean evaluation return over its last "
              f"{100 - round(100 * LATE_FROM)}% of steps (runs of {steps}); b − a: the "
              "difference of the means over seeds and its 95% percentile bootstrap interval "
              "(10,000 resamples of the runs, seed 0); a gain: late return minus the run's "
              "first evaluation (after the random warm-up), paired per run; ahead / behind: "
              "the interval lies above / below 0."]  # fmt: skip
    return "\n".join(lines)


def lengths(last_steps: list[int]) -> str:
    """The run lengths in thousands of steps, e.g. '50K, 100K'."""
    return ", ".join(f"{s // 1000}K" for s in last_steps)
