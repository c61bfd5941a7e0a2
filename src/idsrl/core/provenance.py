"""Which code a run ran: idsrl's version and, when the package is imported from a git checkout
(an editable install, a ``git worktree`` snapshot on ``PYTHONPATH``), the commit and whether
tracked files differed from it. config.json records it (:func:`code_record`), so a result can be
traced to the code that made it."""

from __future__ import annotations

import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

#: The idsrl package's directory (``src/idsrl`` in a checkout).
PACKAGE_DIR = Path(__file__).resolve().parents[1]


def _git(directory: Path, *args: str) -> str | None:
    """``git -C directory args`` stdout, stripped; None when git is missing or fails."""
    try:
        done = subprocess.run(
            ["git", "-C", str(directory), *args],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def code_record(source: Path | None = None) -> dict[str, Any]:
    """``{"idsrl": version, "git_commit": sha or None, "git_dirty": bool or None}`` for the
    code under ``source`` (default: :data:`PACKAGE_DIR`, the imported package's). ``idsrl``
    is the installed distribution's version (None when not installed); ``git_dirty`` is
    whether tracked files under ``source`` differ from the commit (untracked files are not
    counted); both git fields are None outside a git checkout or without git."""
    where = Path(source) if source is not None else PACKAGE_DIR
    commit = _git(where, "rev-parse", "HEAD")
    status = _git(where, "status", "--porcelain", "--untracked-files=no", "--", ".")
    return {
        "idsrl": _installed_version(),
        "git_commit": commit,
        "git_dirty": None if commit is None or status is None else bool(status),
    }


def _installed_version() -> str | None:
    try:
        return metadata.version("idsrl")
    except metadata.PackageNotFoundError:
        return None
