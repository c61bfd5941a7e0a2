#!/usr/bin/env bash
# The behaviour check of a refactoring of the training loop (issue 26): short Hopper-v5 runs
# of ids, sac, redq and sunrise, seeds 0 and 1 as lone runs and as one --seeds 0 1 process,
# plus a checkpoint to resume, written under OUT by the code at SRC (default: this checkout).
# Compare two such trees with:  python scripts/same_metrics.py OUT_BEFORE OUT_AFTER
#   usage: bash scripts/loop_check.sh OUT [SRC]
set -euo pipefail
out=${1:?usage: loop_check.sh OUT [SRC]}
src=${2:-$(cd "$(dirname "$0")/.." && pwd)/src}
py=${PYTHON:-python}
idsrl() { PYTHONPATH="$src" "$py" -c "import sys; from idsrl.cli import main; sys.exit(main(sys.argv[1:]))" "$@"; }
common=(--env Hopper-v5 --steps 1500 --learning-starts 1000 --eval-every 500 --eval-episodes 2
        --checkpoint-every 500 --threads 1 --matmul-dtype float32 --no-tensorboard --no-progress)
for algo in ids sac redq sunrise; do
  for seed in 0 1; do
    idsrl train --algo "$algo" --seed "$seed" "${common[@]}" --out "$out/$algo/lone/seed$seed" > /dev/null
  done
  idsrl train --algo "$algo" --seeds 0 1 "${common[@]}" --out "$out/$algo/seeds" > /dev/null
done
# A run stopped at 1250 steps (checkpoints at 1000 and 1250), which the code after the
# change resumes to 1500: it must log what the uninterrupted lone run did.
idsrl train --algo ids --seed 0 "${common[@]}" --steps 1250 --out "$out/ids/stopped/seed0" > /dev/null
echo "loop_check: runs under $out"
