#!/usr/bin/env bash
# The GPU benchmark, prepared for a machine with an NVIDIA GPU and PyTorch
# with CUDA: burn on wgpu against PyTorch on CUDA on the same model
# (bench/torch_bc.py), batch 32 and 256, the `small` and `paper` sizes,
# printed as ratios; then the paper-size model trained on one task (milk,
# 50 demos) on wgpu and evaluated to its success rate, with its wall time.
#
# Usage: bench/gpu.sh [ATA_WORKER]
#   ATA_WORKER  an ata-worker built with `--features wgpu` (default: build
#               one here, release)
# Environment: PYTHON (default python3), STEPS (timed steps per point,
# default 100), TRAIN_STEPS (the paper-size training, default 2000),
# LIMIT (seconds per command, default 240).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
worker=${1:-}
if [ -z "$worker" ]; then
  source "$root/scripts/env.sh"
  (cd "$root" && cargo build --locked --release -p ata-worker --features wgpu)
  worker="$CARGO_TARGET_DIR/release/ata-worker"
fi
python=${PYTHON:-python3}
steps=${STEPS:-100}
train_steps=${TRAIN_STEPS:-2000}
limit=${LIMIT:-240}
if ! "$python" -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)'; then
  echo "PyTorch with CUDA is needed for the reference side ($python)" >&2
  exit 2
fi
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader || true
echo "== training throughput: burn wgpu against PyTorch CUDA =="
for size in small paper; do
  for batch in 32 256; do
    timeout "$limit" "$worker" bench train --backend wgpu --torch-device cuda \
      --size "$size" --batch-size "$batch" --steps "$steps" --python "$python" \
      || echo "size $size batch $batch: failed or over ${limit}s"
  done
done
echo "== paper-size training of milk on wgpu, to its success rate =="
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
"$worker" demos --task milk --count 50 --seed 100 --out "$out/milk.mcap" > /dev/null
start=$(date +%s)
timeout "$limit" "$worker" train --backend wgpu --size paper --pad-start \
  --steps "$train_steps" --seed 0 --demos "$out/milk.mcap" --out "$out/milk.ckpt" > "$out/train.log" 2>&1 \
  || { tail -5 "$out/train.log"; echo "training failed or over ${limit}s"; exit 1; }
echo "trained $train_steps steps in $(( $(date +%s) - start )) s"
timeout "$limit" "$worker" eval --backend wgpu --checkpoint "$out/milk.ckpt" --task milk \
  --trials 50 --seed 1000 --sampling mode
