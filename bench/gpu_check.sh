#!/usr/bin/env bash
# Samples/s of the training step on one CUDA GPU with each speed option (docs/design.md "Speed").
#
#   make dev && bench/gpu_check.sh            # about 10 minutes on one H100 (torch.compile is most of it)
#
# Runs bench/bench_step_compare.py --device cuda --no-base: for the presets `paper` (ResNet-50,
# 128x416, batch 8) and `cpu-synth`, the float32 step and each option as its own side, interleaved,
# with the ratio to float32. Prints figures only. Needs a CUDA build of torch (the pinned one is).
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PY:-.venv/bin/python}"
"$PY" -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else "gpu_check.sh: torch sees no CUDA device")'
exec "$PY" bench/bench_step_compare.py --device cuda --no-base --presets "${PRESETS:-paper,cpu-synth}" \
  --rounds "${ROUNDS:-20}" \
  --variant fp32: \
  --variant bf16:amp=bf16 \
  --variant channels_last:channels_last=true \
  --variant cudnn_benchmark:cudnn_benchmark=true \
  --variant all:amp=bf16,channels_last=true,cudnn_benchmark=true \
  --variant compile:compile=true
