#!/usr/bin/env bash
# The GPU measurements that issues 11 (bfloat16) and 12 (several seeds per process) ask for,
# as ONE short script for a lent device machine (PyTorch with CUDA, no registry access).
# Prepare here:   bash ../shared/scripts/offline-wheels.sh      # wheels into .whl/ (ignored)
# Run there:      (device `run`, carry [".whl"], timeout ~540 s)  bash scripts/gpu_check.sh
# It writes under $OUT (default /tmp/gpu-check): nvidia-smi.txt, smoke-<dtype>/ (a short
# CUDA training per precision: config.json, metrics.csv), bench-dtypes.json (ids and sac,
# float32 vs bfloat16, alternating rounds), bench-seeds4.json (4 seeds in one process vs 4
# lone runs), and log.txt. Each step has its own time limit, so a slow one cannot starve the
# others. DEVICE=cpu STEPS=4 SMOKE=300 PY=.venv/bin/python bash scripts/gpu_check.sh tries the plumbing on this machine.
set -uo pipefail
OUT=${OUT:-/tmp/gpu-check}
mkdir -p "$OUT"
exec > >(tee "$OUT/log.txt") 2>&1
DEVICE=${DEVICE:-cuda}
STEPS=${STEPS:-100}
SMOKE=${SMOKE:-1500}
PY=${PY:-python3}
if [ -d .whl ]; then
  $PY -m pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl
fi
export PYTHONPATH=/tmp/site:$PWD/src MUJOCO_GL=egl
nvidia-smi > "$OUT/nvidia-smi.txt" 2>&1 || true
$PY -c "import torch; print(torch.__version__, torch.cuda.get_device_name(0) if torch.cuda.is_available() else 'no CUDA')"
date -u +%FT%TZ
# 1. the CUDA path trains: a short IDS run per precision reaches its updates and evaluates
for dt in float32 bfloat16; do
  timeout 120 $PY -m idsrl.cli train --device "$DEVICE" --matmul-dtype $dt --steps "$SMOKE" \
      --learning-starts "$((SMOKE / 3))" --eval-every "$SMOKE" --eval-episodes 2 --no-progress \
      --no-tensorboard --out "$OUT/smoke-$dt" --overwrite; echo "smoke $dt rc=$?"
  rm -rf "$OUT/smoke-$dt/checkpoints"
done
# 2. issue 11: steps/s of ids and sac in float32 and bfloat16 on the GPU
timeout 200 $PY -m idsrl.cli bench --device "$DEVICE" --algos ids sac \
    --matmul-dtype float32 bfloat16 --steps "$STEPS" --rounds 3 --no-sb3 \
    --json "$OUT/bench-dtypes.json"; echo "bench dtypes rc=$?"
# 3. issue 12: 4 seeds in one process against 4 lone runs (target >= 3x for ids on a GPU)
timeout 200 $PY -m idsrl.cli bench --device "$DEVICE" --algos ids sac \
    --matmul-dtype bfloat16 --seeds 4 --steps "$((STEPS / 2))" --rounds 2 --no-sb3 \
    --json "$OUT/bench-seeds4.json"; echo "bench seeds rc=$?"
date -u +%FT%TZ
