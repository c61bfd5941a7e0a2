"""The run's records: one ``write(step, row)`` fanned out to every sink (Acme-style loggers).

A :class:`Sink` is one destination of the metrics rows: :class:`CsvSink` (``metrics.csv``),
:class:`SummarySink` (``summary.json``: solved or not), :class:`TensorBoardSink` (``tb/``) and
:class:`ProgressSink` (the progress bar). Each knows
how to continue a resumed run (:meth:`Sink.resume`): the CSV drops the rows a killed run
wrote after its last checkpoint, TensorBoard purges their events. :meth:`Records.open`
writes ``config.json`` and picks the sinks a config asks for; adding a sink (a JSON-lines
file, an experiment tracker) is a new subclass and one line there.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from idsrl.algo.acting_stats import COLUMNS
from idsrl.algo.config import Config, to_json_dict
from idsrl.core.io import atomic_write_bytes
from idsrl.core.precision import hardware_record, precision_mode
from idsrl.core.provenance import code_record
from idsrl.envs import env_record
from idsrl.envs.tasks import success_threshold
from idsrl.training.evaluation import solved_step

METRIC_FIELDS = [
    "step", "eval_return_mean", "eval_return_std", "eval_dense_return_mean",
    "eval_dense_return_std", "eval_length_mean", "train_return_mean",
    "train_dense_return_mean", "train_episodes", "visit_coverage",
    "wall_time", "env_steps_per_s", "utd", "target_var", "critic_loss", "actor_loss",
    "alpha_loss", "alpha", "q_mean", "q_std", "value_bound", "critic_updates", "actor_updates",
    "alpha_min", "alpha_max", *COLUMNS,
]  # fmt: skip
"""The columns of ``metrics.csv``, in order: the keys of every metrics row. A run resumed
from a checkpoint older than some columns gets NaN in them for its earlier rows."""

Row = Mapping[str, float]


class Sink:
    """One destination of the metrics rows; every method is a no-op unless overridden."""

    def resume(self, step: int, rows: Sequence[Row]) -> None:
        """Called once, before any write: the run continues after ``step`` (0: a new run)
        with ``rows`` as its rows so far. Anything this sink holds past ``step`` was written
        by a run that was killed after its last checkpoint, and must go."""

    def write(self, step: int, row: Row) -> None:
        """Record the metrics row of ``step``."""

    def advance(self, step: int) -> None:
        """The loop finished env step ``step`` (every step, so keep it cheap)."""

    def close(self) -> None:
        """Flush and release what the sink holds open."""


class CsvSink(Sink):
    """``metrics.csv``, rewritten whole (atomically, so never half a file) at every row."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.rows: list[Row] = []

    def resume(self, step: int, rows: Sequence[Row]) -> None:
        self.rows = list(rows)
        if step:  # drop any rows a killed run wrote after its last checkpoint
            self._rewrite()

    def write(self, step: int, row: Row) -> None:
        self.rows.append(row)
        self._rewrite()

    def _rewrite(self) -> None:
        text = io.StringIO()
        out = csv.DictWriter(text, fieldnames=METRIC_FIELDS)
        out.writeheader()
        for r in self.rows:
            out.writerow({k: (int(v) if k == "step" else v) for k, v in r.items()})
        atomic_write_bytes(self.path, text.getvalue().encode())


class TensorBoardSink(Sink):
    """One scalar per column (``step`` is the x axis), flushed at every row."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.writer: Any = None

    def resume(self, step: int, rows: Sequence[Row]) -> None:
        from torch.utils.tensorboard import SummaryWriter

        # purge_step drops the events, at steps >= purge_step, that a killed run wrote after
        # its last checkpoint. The checkpoint's own step keeps its row when that row is kept.
        purge = None
        if step:
            kept = bool(rows) and int(rows[-1]["step"]) == step
            purge = step + 1 if kept else step
        self.writer = SummaryWriter(str(self.folder), purge_step=purge)

    def write(self, step: int, row: Row) -> None:
        for name, value in row.items():
            if name != "step":
                self.writer.add_scalar(name, value, step)
        self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


class ProgressSink(Sink):
    """A tqdm bar over the run's steps, showing the last evaluation and UTD."""

    def __init__(self, total: int, desc: str) -> None:
        self.total, self.desc = total, desc
        self.bar: Any = None

    def resume(self, step: int, rows: Sequence[Row]) -> None:
        self.bar = tqdm(total=self.total, initial=step, unit="step", dynamic_ncols=True,
                        desc=self.desc)  # fmt: skip

    def advance(self, step: int) -> None:
        self.bar.update(step - self.bar.n)

    def write(self, step: int, row: Row) -> None:
        self.bar.set_postfix(eval=f"{row['eval_return_mean']:.1f}", utd=f"{row['utd']:.2f}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def write_config(run_dir: Path, config: Config, device: torch.device) -> None:
    """``config.json``: the resolved config, the env's record, library versions, and what
    really ran: the precision mode (``float32``, ``bf16-implicit`` or ``bf16-explicit``,
    :func:`idsrl.core.precision.precision_mode`), the device, the CPU model and its relevant flags
    (or the CUDA device's name and capability) and the torch thread count
    (:func:`idsrl.core.precision.hardware_record`), and the code: idsrl's version, its git
    commit and whether tracked files differed (:func:`idsrl.core.provenance.code_record`).

    A resumed run rewrites it; when the precision mode, the machine or the code changed since
    the last write, the earlier ones are kept under ``"earlier"`` (oldest first), each with the
    step the run had reached then, so a run that moved between machines or commits says so.
    """
    env = env_record(
        config.env,
        config.env_kwargs,
        config.sparse_threshold,
        config.sparsity,
        action_cost=config.action_cost,
        success_threshold=config.success_threshold,
    )
    ran = {
        "precision_mode": precision_mode(config.matmul_dtype, device),
        "hardware": hardware_record(device),
        "code": code_record(),
    }
    record: dict[str, Any] = {
        "config": to_json_dict(config),
        "env": env,
        "versions": {"torch": torch.__version__, "numpy": np.__version__},
        "device": str(device),
        **ran,
    }
    path = run_dir / "config.json"
    earlier: list[dict[str, Any]] = []
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError):
            old = {}
        earlier = list(old.get("earlier", []))
        before = {k: old.get(k) for k in ran}
        if "precision_mode" in old and before != ran:
            earlier.append({**before, "until_step": _last_step(run_dir)})
    if earlier:
        record["earlier"] = earlier
    atomic_write_bytes(path, json.dumps(record, indent=2).encode())


#: Fields of config.json's record, beside the config's own, that name a group in ``idsrl
#: table`` and ``idsrl plot`` (``--group-by precision_mode``, ``--group-by cpu``).
RECORD_FIELDS = ("precision_mode", "cpu", "torch_threads", "commit")


_FIELD_DEFAULTS: dict[str, Any] = {
    f.name: f.default for f in dataclasses.fields(Config) if f.default is not dataclasses.MISSING
}


def run_fields(record: Mapping[str, Any]) -> dict[str, Any]:
    """A config.json record as one flat mapping to group runs by: the config's fields, and
    :data:`RECORD_FIELDS` of what ran: ``precision_mode``, ``cpu`` (the CPU's model, or the
    CUDA device's name), ``torch_threads`` and ``commit`` (the code's git commit, 12 hex
    digits, ``+dirty`` after it where tracked files differed). Runs written before these were
    recorded say ``float32`` where their config does (nothing else could have run), else
    ``bf16-unrecorded``, and ``unrecorded`` for the machine and the commit. A config field
    the record lacks (an option added after the run) reads as its default: options are added
    off by default, so the default is what the run computed."""
    config = {**_FIELD_DEFAULTS, **record["config"]}
    hardware = record.get("hardware") or {}
    mode = record.get("precision_mode")
    if mode is None:
        mode = "float32" if config.get("matmul_dtype") == "float32" else "bf16-unrecorded"
    cuda = hardware.get("cuda") or {}
    cpu = cuda.get("name") or (hardware.get("cpu") or {}).get("model") or "unrecorded"
    threads = hardware.get("torch_threads", "unrecorded")
    code = record.get("code") or {}
    commit = str(code["git_commit"])[:12] if code.get("git_commit") else "unrecorded"
    if code.get("git_dirty"):
        commit += "+dirty"
    return {**config, "precision_mode": mode, "cpu": cpu, "torch_threads": threads,
            "commit": commit}  # fmt: skip


def _last_step(run_dir: Path) -> int:
    """The step of metrics.csv's last row (0 without one)."""
    try:
        with open(run_dir / "metrics.csv", newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError:
        return 0
    return int(float(rows[-1]["step"])) if rows else 0


class SummarySink(Sink):
    """``summary.json``, rewritten (atomically) at every row: the run's success threshold
    (``Config.success_threshold`` or the shipped one for its env, idsrl.envs.tasks), its
    ``solved_step`` (the first evaluation at or above it, null if none yet;
    :func:`idsrl.training.evaluation.solved_step`), the last evaluation's step and return, and the
    number of rows. ``idsrl table`` computes the same from metrics.csv, so runs without this
    file (made before it existed) are counted too."""

    def __init__(self, path: Path, threshold: float | None) -> None:
        self.path = path
        self.threshold = threshold
        self.rows: list[Row] = []

    def resume(self, step: int, rows: Sequence[Row]) -> None:
        self.rows = list(rows)
        if self.rows:
            self._rewrite()

    def write(self, step: int, row: Row) -> None:
        self.rows.append(row)
        self._rewrite()

    def _rewrite(self) -> None:
        last = self.rows[-1]
        summary = {
            "success_threshold": self.threshold,
            "solved_step": solved_step(self.rows, self.threshold),
            "last_step": int(last["step"]),
            "last_eval_return_mean": float(last["eval_return_mean"]),
            "evaluations": len(self.rows),
        }
        atomic_write_bytes(self.path, json.dumps(summary, indent=2).encode())


class Records:
    """The run's records: each metrics row goes to every sink, in order. A context manager
    that closes the sinks (last opened first)."""

    def __init__(self, sinks: Sequence[Sink]) -> None:
        self.sinks = list(sinks)

    @classmethod
    def open(
        cls,
        config: Config,
        run_dir: Path | None,
        device: torch.device,
        step: int,
        rows: Sequence[Row],
    ) -> Records:
        """The records of a run continuing after ``step`` (0: a new one) with ``rows``:
        ``config.json`` written, every sink the config asks for resumed. Without a run
        directory only the progress bar remains."""
        sinks: list[Sink] = []
        if run_dir is not None:
            write_config(run_dir, config, device)
            sinks.append(CsvSink(run_dir / "metrics.csv"))
            sinks.append(SummarySink(run_dir / "summary.json", success_threshold(config)))
            if config.tensorboard:
                sinks.append(TensorBoardSink(run_dir / "tb"))
        if config.progress:
            sinks.append(ProgressSink(config.steps, f"{config.algo} {config.env}"))
        records = cls([])
        try:
            for sink in sinks:
                sink.resume(step, rows)
                records.sinks.append(sink)
        except BaseException:
            records.close()
            raise
        return records

    def write(self, step: int, row: Row) -> None:
        for sink in self.sinks:
            sink.write(step, row)

    def advance(self, step: int) -> None:
        for sink in self.sinks:
            sink.advance(step)

    def close(self) -> None:
        for sink in reversed(self.sinks):
            sink.close()

    def __enter__(self) -> Records:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
