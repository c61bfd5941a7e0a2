#!/usr/bin/env bash
# Set up, then train IDS (N=8) on Hopper-v5 for a few thousand steps and print the result.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
exec idsrl train --algo ids --env Hopper-v5 --steps 3000 --learning-starts 1000 \
  --eval-every 1000 --eval-episodes 3 --seed 0 --out runs/quickstart --overwrite "$@"
