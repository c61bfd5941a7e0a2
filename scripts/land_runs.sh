#!/usr/bin/env bash
# Land finished runs as they appear: every run directory under docs/results that a sweep has
# copied there (config.json and metrics.csv both present, neither tracked) is committed, those
# two files only, so that a session cut off mid-way still keeps the runs it finished. When no
# markdown file of the docs has local edits and nothing else is staged, the generated tables
# (idsrl docs-tables) are regenerated and committed with the run, so that the check of CI
# (idsrl docs-tables --check) holds on every commit this makes.
#
#   nohup bash scripts/land_runs.sh > runs/land.out 2>&1 &   # every 60 s until killed
#   bash scripts/land_runs.sh --once                         # one pass, then exit
#
# $IDSRL (default: .venv/bin/idsrl of this checkout) regenerates the tables; $LAND_EVERY sets
# the seconds between passes.
set -uo pipefail
once=0
if [ "${1:-}" = "--once" ]; then once=1; shift; fi
if [ $# -gt 0 ]; then
    echo "usage: bash scripts/land_runs.sh [--once]" >&2
    exit 2
fi
root=$(git rev-parse --show-toplevel) || exit 2
cd "$root" || exit 2
idsrl=${IDSRL:-$root/.venv/bin/idsrl}

land() {  # land DIR: commit DIR's config.json and metrics.csv (and the regenerated tables)
    local d=$1 tables=() try
    if git diff --quiet -- README.md 'docs/*.md' && git diff --cached --quiet; then
        git add -- "$d/config.json" "$d/metrics.csv"
        if "$idsrl" docs-tables > /dev/null 2>&1; then
            mapfile -t tables < <(git diff --name-only -- README.md 'docs/*.md')
        else
            git checkout -- README.md 'docs/*.md' 2> /dev/null  # a failed regeneration changes nothing
        fi
    fi
    for try in 1 2 3 4 5; do  # another git command may hold the index lock for a moment
        if git add -- "$d/config.json" "$d/metrics.csv" "${tables[@]}" 2> /dev/null &&
            git commit -q -m "results: ${d#docs/results/} (config.json, metrics.csv${tables:+; tables regenerated})" \
                -- "$d/config.json" "$d/metrics.csv" "${tables[@]}"; then
            echo "landed $d${tables:+ with ${#tables[@]} regenerated table file(s)}"
            return 0
        fi
        sleep 7
    done
    echo "land_runs.sh: error: could not commit $d" >&2
    return 1
}

while true; do
    git ls-files --others --exclude-standard -- docs/results |
        grep -E '/(config\.json|metrics\.csv)$' | xargs -r -n1 dirname | sort -u |
        while read -r d; do
            if [ -f "$d/config.json" ] && [ -f "$d/metrics.csv" ]; then land "$d"; fi
        done
    [ $once = 1 ] && exit 0
    sleep "${LAND_EVERY:-60}"
done
