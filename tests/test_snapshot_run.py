"""scripts/snapshot_run.sh: an idsrl command run from a git worktree of one commit."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from git_repo import git

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "snapshot_run.sh"

pytestmark = pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")

CLI = """import sys
def main(argv):
    print("{tag}", __file__, argv)
    return 3 if argv[:1] == ["fail"] else 0
"""


@pytest.fixture
def repo(tmp_path: Path) -> Path:
    """A checkout whose fake idsrl.cli prints its tag, file and arguments: 'v1' committed
    first, then 'v2' committed, then 'v3' left uncommitted in the checkout."""
    root = tmp_path / "repo"
    (root / "src" / "idsrl").mkdir(parents=True)
    (root / "scripts").mkdir()
    shutil.copy(SCRIPT, root / "scripts" / "snapshot_run.sh")
    (root / "src" / "idsrl" / "__init__.py").write_text("")
    git(root, "init", "-q")
    for tag in ("v1", "v2"):
        (root / "src" / "idsrl" / "cli.py").write_text(CLI.format(tag=tag))
        git(root, "add", ".")
        git(root, "commit", "-q", "-m", tag)
    (root / "src" / "idsrl" / "cli.py").write_text(CLI.format(tag="v3"))
    return root


def run(repo: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {"PATH": "/usr/bin:/bin:/usr/local/bin", "PYTHON": sys.executable,
           "IDSRL_SNAPSHOTS": str(repo.parent / "snaps")}  # fmt: skip
    return subprocess.run(["bash", "scripts/snapshot_run.sh", *args], cwd=repo, env=env,
                          capture_output=True, text=True)  # fmt: skip


def test_the_command_runs_the_snapshots_code_not_the_checkouts(repo: Path) -> None:
    first = git(repo, "rev-parse", "HEAD~1")
    done = run(repo, "HEAD~1", "logs/a.log", "train", "--seed", "1")
    log = (repo / "logs" / "a.log").read_text()
    assert done.returncode == 0, done.stderr
    snap = repo.parent / "snaps" / first[:12]
    assert log.splitlines() == [f"v1 {snap / 'src' / 'idsrl' / 'cli.py'} ['train', '--seed', '1']",
                                "rc 0"]  # fmt: skip
    # The worktree is reused, and a second commit gets its own.
    assert run(repo, first, "logs/b.log", "x").returncode == 0
    assert run(repo, "HEAD", "logs/c.log", "x").returncode == 0
    assert (repo / "logs" / "c.log").read_text().startswith("v2 ")


def test_runs_started_together_on_a_new_commit_all_run(repo: Path) -> None:
    """Four at once on a commit without a worktree: one makes it, none fails for the race."""
    env = {"PATH": "/usr/bin:/bin:/usr/local/bin", "PYTHON": sys.executable,
           "IDSRL_SNAPSHOTS": str(repo.parent / "snaps")}  # fmt: skip
    procs = [subprocess.Popen(["bash", "scripts/snapshot_run.sh", "HEAD", f"logs/{k}.log", "x"],
                              cwd=repo, env=env, stderr=subprocess.PIPE, text=True)
             for k in range(4)]  # fmt: skip
    assert [p.wait(timeout=60) for p in procs] == [0, 0, 0, 0]
    for k in range(4):
        assert (repo / "logs" / f"{k}.log").read_text().startswith("v2 ")


def test_a_failing_command_keeps_its_status_and_a_bad_commit_is_refused(repo: Path) -> None:
    done = run(repo, "HEAD", "f.log", "fail")
    assert done.returncode == 3
    assert (repo / "f.log").read_text().splitlines()[-1] == "rc 3"
    bad = run(repo, "no-such-commit", "g.log", "train")
    assert bad.returncode == 2 and "is not a commit" in bad.stderr
    assert not (repo / "g.log").exists()
    assert run(repo, "HEAD").returncode == 2  # too few arguments: usage
