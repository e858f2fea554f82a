#!/usr/bin/env bash
# The GPU check (docs/RESULTS.md): on a machine with one CUDA GPU and ~16 cores, in under
# 10 minutes: the matmul peak, `vtt bench learner` at the paper preset in fp32 and bf16 with
# the roofline fields, the policy step on the GPU, and a short pushing training with 12 CPU
# actor processes feeding a CUDA learner. Outputs (logs, one JSON per stage, summary.json)
# go to $OUT, or to the folder given as the first argument. Extra arguments go to
# `vtt bench gpu` (e.g. --device cpu --tiny --actors 2 to try it without a GPU).
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-.venv/bin/python}"
[ -x "$PY" ] || PY=python3
if [ $# -gt 0 ] && [ "${1#-}" = "$1" ]; then OUT="$1"; shift; fi
export OUT="${OUT:-gpu-check-$(date +%Y%m%d-%H%M%S)}"
mkdir -p "$OUT"
{ date -u; uptime; nproc; nvidia-smi --query-gpu=name,memory.total,clocks.max.sm --format=csv 2>/dev/null || true
  "$PY" -c "import torch; print('torch', torch.__version__, 'cuda', torch.version.cuda, torch.cuda.is_available())"
} > "$OUT/machine.txt" 2>&1 || true
exec "$PY" -m services.cli bench gpu --out "$OUT" --json "$@"
