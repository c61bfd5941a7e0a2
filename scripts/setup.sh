#!/usr/bin/env bash
# Create .venv (once) and install idsrl with its dev tools. Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
. .venv/bin/activate
python -m pip install -q --upgrade pip
# The CPU build first: a bare "torch" requirement would pull a multi-GB CUDA build.
python -c "import torch" 2>/dev/null || python -m pip install -q "torch==2.13.0"
# dmc: the DeepMind Control Suite (shimmy + dm-control, about 300 MB and 15 s more), whose
# tests run in CI (tests/test_envs.py fails instead of skipping them when CI is set).
python -m pip install -q -e ".[dev,plot,video,bench,dmc]"
