#!/usr/bin/env bash
# Run an idsrl command from a snapshot of the code: a git worktree of COMMIT, so that later
# changes to this checkout do not change a study that is running (every arm of a comparison
# from one commit). config.json's code.git_commit then names COMMIT.
#
#   bash scripts/snapshot_run.sh COMMIT LOG SUBCOMMAND [ARGS...]
#   nohup bash scripts/snapshot_run.sh 1d4b153 runs/ids-seed1.log train --algo ids \
#       --env dm_control/cartpole-swingup_sparse-v0 --threads 1 --out runs/ids-seed1 &
#
# The worktree goes to $IDSRL_SNAPSHOTS/<commit> (default: ../snapshots beside this checkout)
# and is reused; the command runs with this checkout's Python ($PYTHON, default
# .venv/bin/python) and the snapshot's source on PYTHONPATH; its output goes to LOG, and its
# exit status is the script's, also appended to LOG as "rc N".
set -euo pipefail
if [ $# -lt 3 ]; then
    echo "usage: bash scripts/snapshot_run.sh COMMIT LOG SUBCOMMAND [ARGS...]" >&2
    exit 2
fi
commit=$1 log=$2
shift 2
root=$(git rev-parse --show-toplevel)
sha=$(git -C "$root" rev-parse --verify --quiet "$commit^{commit}") || {
    echo "snapshot_run.sh: error: $commit is not a commit of $root" >&2
    exit 2
}
snapshots=${IDSRL_SNAPSHOTS:-$root/../snapshots}
snap=$snapshots/${sha:0:12}
if [ ! -d "$snap/src/idsrl" ]; then
    mkdir -p "$snapshots"
    # Runs started together on a new commit take turns (flock, where there is one): the first
    # makes the worktree, the others find it made.
    (
        if command -v flock > /dev/null; then flock 9; fi
        [ -d "$snap/src/idsrl" ] || git -C "$root" worktree add --detach "$snap" "$sha" > /dev/null 2>&1
    ) 9> "$snapshots/.lock" || {
        echo "snapshot_run.sh: error: cannot create the worktree $snap" >&2
        exit 2
    }
fi
python=${PYTHON:-$root/.venv/bin/python}
mkdir -p "$(dirname "$log")"
set +e
PYTHONPATH="$snap/src" "$python" -c \
    'import sys; from idsrl.cli import main; sys.exit(main(sys.argv[1:]))' "$@" > "$log" 2>&1
rc=$?
set -e
echo "rc $rc" >> "$log"
exit $rc
