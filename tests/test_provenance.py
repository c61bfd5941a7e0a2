"""idsrl.core.provenance: the code a run ran, as config.json records it."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from idsrl.core.provenance import PACKAGE_DIR, code_record

needs_git = pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")


def git(where: Path, *args: str) -> str:
    env = {"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
           "GIT_COMMITTER_EMAIL": "t@t", "PATH": "/usr/bin:/bin:/usr/local/bin"}  # fmt: skip
    done = subprocess.run(["git", "-C", str(where), *args], capture_output=True, text=True,
                          env=env, check=True)  # fmt: skip
    return done.stdout.strip()


@needs_git
def test_a_checkout_records_its_commit_and_whether_tracked_files_changed(tmp_path: Path) -> None:
    repo = tmp_path / "repo"
    (repo / "pkg").mkdir(parents=True)
    git(repo, "init", "-q")
    (repo / "pkg" / "a.py").write_text("x = 1\n")
    git(repo, "add", ".")
    git(repo, "commit", "-q", "-m", "one")
    head = git(repo, "rev-parse", "HEAD")
    clean = code_record(repo / "pkg")
    assert clean["git_commit"] == head and clean["git_dirty"] is False
    (repo / "pkg" / "new.py").write_text("untracked\n")  # untracked files do not count
    assert code_record(repo / "pkg")["git_dirty"] is False
    (repo / "pkg" / "a.py").write_text("x = 2\n")
    assert code_record(repo / "pkg") == {**clean, "git_dirty": True}


def test_outside_a_checkout_the_git_fields_are_none(tmp_path: Path) -> None:
    record = code_record(tmp_path)
    assert record["git_commit"] is None and record["git_dirty"] is None
    assert set(record) == {"idsrl", "git_commit", "git_dirty"}


def test_the_default_source_is_the_imported_package() -> None:
    assert (PACKAGE_DIR / "core" / "provenance.py").is_file()
