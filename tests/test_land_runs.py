"""scripts/land_runs.sh: finished runs under docs/results committed as they appear."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from git_repo import git

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "land_runs.sh"

pytestmark = pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")

# A stand-in for `idsrl docs-tables`: the README's table block becomes the number of runs.
FAKE_IDSRL = """#!/usr/bin/env bash
n=$(git ls-files docs/results | grep -c '/config.json$')
printf 'intro\\n<!-- generated -->\\nruns: %s\\n<!-- end generated -->\\n' "$n" > README.md
"""


@pytest.fixture
def repo(tmp_path: Path) -> Path:
    root = tmp_path / "repo"
    (root / "docs" / "results").mkdir(parents=True)
    (root / "README.md").write_text("intro\n<!-- generated -->\nruns: 0\n<!-- end generated -->\n")
    (root / ".gitignore").write_text("runs/\n")
    git(root, "init", "-q")
    git(root, "config", "user.name", "t")
    git(root, "config", "user.email", "t@t")
    git(root, "add", ".")
    git(root, "commit", "-q", "-m", "start")
    fake = tmp_path / "fake-idsrl"
    fake.write_text(FAKE_IDSRL)
    fake.chmod(0o755)
    return root


def run_dir(repo: Path, name: str, *files: str) -> Path:
    d = repo / "docs" / "results" / name
    d.mkdir(parents=True)
    for f in files:
        (d / f).write_text(f"{name} {f}\n")
    return d


def land_once(repo: Path) -> subprocess.CompletedProcess[str]:
    env = {"PATH": "/usr/bin:/bin:/usr/local/bin", "IDSRL": str(repo.parent / "fake-idsrl")}
    return subprocess.run(["bash", str(SCRIPT), "--once"], cwd=repo, env=env,
                          capture_output=True, text=True, timeout=60)  # fmt: skip


def test_a_finished_run_lands_with_its_regenerated_tables(repo: Path) -> None:
    run_dir(repo, "task/ids/seed0", "config.json", "metrics.csv", "summary.json")
    run_dir(repo, "task/ids/seed1", "config.json")  # still training: no metrics.csv yet
    done = land_once(repo)
    assert done.returncode == 0, done.stderr
    tracked = git(repo, "ls-files", "docs").splitlines()
    assert tracked == ["docs/results/task/ids/seed0/config.json",
                       "docs/results/task/ids/seed0/metrics.csv"]  # fmt: skip
    assert "runs: 1" in git(repo, "show", "HEAD:README.md")
    assert git(repo, "status", "--porcelain", "README.md") == ""
    assert "tables regenerated" in git(repo, "log", "-1", "--format=%s")
    # A second pass finds nothing new: no commit.
    head = git(repo, "rev-parse", "HEAD")
    assert land_once(repo).returncode == 0
    assert git(repo, "rev-parse", "HEAD") == head


def test_local_edits_to_the_docs_are_never_committed(repo: Path) -> None:
    (repo / "README.md").write_text("a sentence being written\n")
    run_dir(repo, "task/sac/seed0", "config.json", "metrics.csv")
    done = land_once(repo)
    assert done.returncode == 0, done.stderr
    assert git(repo, "show", "--name-only", "--format=", "HEAD").splitlines() == [
        "docs/results/task/sac/seed0/config.json",
        "docs/results/task/sac/seed0/metrics.csv",
    ]
    assert (repo / "README.md").read_text() == "a sentence being written\n"
    assert "tables regenerated" not in git(repo, "log", "-1", "--format=%s")


def test_bad_arguments_are_refused(repo: Path) -> None:
    done = subprocess.run(["bash", str(SCRIPT), "--twice"], cwd=repo,
                          capture_output=True, text=True)  # fmt: skip
    assert done.returncode == 2 and "usage" in done.stderr
