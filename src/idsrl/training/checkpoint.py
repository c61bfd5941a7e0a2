"""Checkpoint files: checksummed, written atomically, the last two kept; and policy files.

A checkpoint is ``MAGIC + sha256(payload) + payload`` where the payload is a ``torch.save``
of a dict. A truncated or corrupted file fails the checksum and is reported, never
half-loaded.

A policy file (``Agent.save``) is ``POLICY_MAGIC + version (uint32, little-endian) +
sha256(payload) + payload``: the networks and config an agent acts with, no replay, no
optimizer state. Its payload holds only tensors and plain values, and is read with
``torch.load(weights_only=True)`` (no arbitrary unpickling of a file someone sent you).
"""

from __future__ import annotations

import hashlib
import io
import pickle
import re
import struct
import types
import warnings
from pathlib import Path
from typing import Any

import torch

from idsrl.core.io import atomic_write_bytes
from idsrl.errors import CheckpointError

#: Modules of the classes that checkpoints pickle (the training episode,
#: :class:`idsrl.training.runstate.EpisodeState`), under the names of the code that wrote them:
#: before the package was laid out in layers (issue 26) they were top-level modules.
MOVED_MODULES = {
    "idsrl.runstate": "idsrl.training.runstate",
    "idsrl.trainer": "idsrl.training.trainer",
}


class _Unpickler(pickle.Unpickler):
    """Unpickles classes of the moved modules from where they live now."""

    def find_class(self, module: str, name: str) -> Any:
        return super().find_class(MOVED_MODULES.get(module, module), name)


#: What ``torch.load`` takes as its ``pickle_module``: pickle, with :class:`_Unpickler`.
_PICKLE = types.SimpleNamespace(Unpickler=_Unpickler, load=pickle.load, __name__="pickle")

MAGIC = b"IDSRLCK1"
FORMAT_VERSION = 1
KEEP = 2
POLICY_MAGIC = b"IDSRLPOL"
POLICY_FORMAT_VERSION = 1
_NAME = re.compile(r"^checkpoint-(\d+)\.pt$")


def checkpoint_path(run_dir: Path, step: int) -> Path:
    """Where the checkpoint of ``step`` lives in a run directory."""
    return Path(run_dir) / "checkpoints" / f"checkpoint-{step:010d}.pt"


def list_checkpoints(run_dir: Path) -> list[Path]:
    """The run's checkpoint files, newest first."""
    folder = Path(run_dir) / "checkpoints"
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := _NAME.match(p.name))]
    return [p for _, p in sorted(found, reverse=True)]


def save_checkpoint(run_dir: Path, step: int, state: dict[str, Any]) -> Path:
    """Write ``state`` as the checkpoint of ``step``; delete all but the newest ``KEEP``."""
    buffer = io.BytesIO()
    torch.save({"format_version": FORMAT_VERSION, **state}, buffer)
    payload = buffer.getvalue()
    path = checkpoint_path(run_dir, step)
    atomic_write_bytes(path, MAGIC + hashlib.sha256(payload).digest() + payload)
    for old in list_checkpoints(run_dir)[KEEP:]:
        old.unlink(missing_ok=True)
    return path


def read_checkpoint(path: Path) -> dict[str, Any]:
    """Load one checkpoint file, verifying its header and checksum."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise CheckpointError(f"cannot read checkpoint {path}: {exc}") from exc
    head = len(MAGIC) + 32
    if len(data) < head or not data.startswith(MAGIC):
        raise CheckpointError(f"{path} is not an idsrl checkpoint (bad header or truncated)")
    digest, payload = data[len(MAGIC) : head], data[head:]
    if hashlib.sha256(payload).digest() != digest:
        raise CheckpointError(f"{path} is corrupt or truncated (checksum mismatch)")
    try:
        state = torch.load(io.BytesIO(payload), map_location="cpu", weights_only=False,
                           pickle_module=_PICKLE)  # fmt: skip
    except Exception as exc:  # a valid checksum over an unreadable payload
        raise CheckpointError(f"cannot unpickle checkpoint {path}: {exc}") from exc
    if not isinstance(state, dict) or state.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path} has an unsupported checkpoint format")
    return state


def load_latest(run_dir: Path) -> tuple[dict[str, Any], Path]:
    """The newest readable checkpoint of a run, falling back (with a warning) past bad ones.

    The warning names the skipped file(s), why each was skipped, and the file used instead.
    """
    candidates = list_checkpoints(run_dir)
    if not candidates:
        raise CheckpointError(f"no checkpoint in {Path(run_dir) / 'checkpoints'}")
    errors: list[str] = []
    for path in candidates:
        try:
            state = read_checkpoint(path)
        except CheckpointError as exc:
            errors.append(str(exc))
            continue
        if errors:
            # stacklevel=1: the same fallback, reached by several loads of one resume, is
            # reported once (the warning registry keys on message and location).
            warnings.warn(
                f"skipped unreadable checkpoint(s) ({'; '.join(errors)}); falling back to the "
                f"previous checkpoint {path}",
                CheckpointFallbackWarning,
                stacklevel=1,
            )
        return state, path
    raise CheckpointError("no readable checkpoint: " + "; ".join(errors))


class CheckpointFallbackWarning(UserWarning):
    """A checkpoint was unreadable and an older one was used."""


def quarantine_newer(run_dir: Path, used: Path) -> list[Path]:
    """Before a resume from ``used``: rename every newer (hence unreadable) checkpoint to
    ``*.pt.corrupt`` and delete temporary files a killed writer left behind.

    Renamed files no longer count among the ``KEEP`` newest, so a bad file cannot displace a
    good one; they are kept for inspection. Returns the renamed paths.
    """
    folder = Path(run_dir) / "checkpoints"
    moved: list[Path] = []
    for path in list_checkpoints(run_dir):
        if path == used:
            break
        target = path.with_name(path.name + ".corrupt")
        path.replace(target)
        moved.append(target)
    for tmp in folder.glob(".checkpoint-*.tmp"):
        tmp.unlink(missing_ok=True)
    return moved


def file_kind(path: Path) -> str:
    """``"checkpoint"``, ``"policy"`` or ``"other"``, by the file's first bytes."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(len(MAGIC))
    except OSError as exc:
        raise CheckpointError(f"cannot read {path}: {exc}") from exc
    return {MAGIC: "checkpoint", POLICY_MAGIC: "policy"}.get(head, "other")


def save_policy(path: Path, state: dict[str, Any]) -> None:
    """Write ``state`` (tensors and plain values only) as a policy file, atomically."""
    buffer = io.BytesIO()
    torch.save({"format_version": POLICY_FORMAT_VERSION, **state}, buffer)
    payload = buffer.getvalue()
    version = struct.pack("<I", POLICY_FORMAT_VERSION)
    atomic_write_bytes(path, POLICY_MAGIC + version + hashlib.sha256(payload).digest() + payload)


def read_policy(path: Path) -> dict[str, Any]:
    """Load a policy file, verifying its header, format version and checksum; anything else
    is a one-line :class:`CheckpointError` saying what the file is instead."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise CheckpointError(f"cannot read policy file {path}: {exc}") from exc
    if not data.startswith(POLICY_MAGIC):
        raise CheckpointError(f"{path} is not an idsrl policy file ({_describe(data)})")
    head = len(POLICY_MAGIC) + 4 + 32
    if len(data) < head:
        raise CheckpointError(f"{path} is a truncated idsrl policy file ({len(data)} bytes)")
    (version,) = struct.unpack("<I", data[len(POLICY_MAGIC) : len(POLICY_MAGIC) + 4])
    if version != POLICY_FORMAT_VERSION:
        raise CheckpointError(
            f"{path} is an idsrl policy file of format version {version}; this idsrl reads "
            f"version {POLICY_FORMAT_VERSION} (written by a different idsrl version?)"
        )
    digest, payload = data[head - 32 : head], data[head:]
    if hashlib.sha256(payload).digest() != digest:
        raise CheckpointError(f"{path} is a corrupt or truncated policy file (checksum mismatch)")
    try:
        state = torch.load(io.BytesIO(payload), map_location="cpu", weights_only=True)
    except Exception as exc:  # a valid checksum over a payload that is not plain tensors
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"cannot read policy file {path}: {first}") from exc
    if not isinstance(state, dict) or state.get("format_version") != version:
        raise CheckpointError(f"{path}: the payload of the policy file is not a version-"
                              f"{version} policy")  # fmt: skip
    return state


def describe_head(path: Path) -> str:
    """What a file looks like by its first bytes, for an error message (``"it is empty"``,
    ``"it starts with b'...'"``, ...)."""
    try:
        with open(path, "rb") as handle:
            return _describe(handle.read(16))
    except OSError as exc:
        return f"unreadable: {exc}"


def _describe(data: bytes) -> str:
    """What a file that is not a policy file looks like, for an error message."""
    if not data:
        return "it is empty"
    if data.startswith(MAGIC):
        return "it is an idsrl checkpoint"
    if data.startswith(b"PK\x03\x04"):
        return "it is a zip archive, e.g. a plain torch.save or a Stable-Baselines3 model"
    return f"it starts with {data[:8]!r}"
