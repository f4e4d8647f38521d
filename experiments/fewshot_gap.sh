#!/usr/bin/env bash
# The few-shot gap the paper rests on (its table 2, LFS with 50 vs 10 target
# demos), on the default (small) model: for each task, train from scratch on
# its first 50 and first 10 demos (50 epochs, defaults otherwise), evaluate
# each final policy with 50 rollouts (acting the most likely mode, and
# LIBERO's low-noise sampling), print a Markdown table with Wilson 95%
# intervals. Two trainings run side by side, one thread each.
#
# Usage: experiments/fewshot_gap.sh [TASK ...]   (default: one task per shape family)
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/../scripts/env.sh"
cd "$root"
cargo build --locked --release -p ata-worker
w="$CARGO_TARGET_DIR/release/ata-worker"
tasks=("$@")
[ ${#tasks[@]} -gt 0 ] || tasks=(alphabet_soup milk butter ketchup)
out=runs/fewshot_gap
mkdir -p "$out"
start=$(date +%s)
one() { # task, demos
  local task=$1 n=$2
  "$w" --threads 1 train --demos "$out/$task.mcap:$n" --epochs 50 --seed 0 \
    --out "$out/$task-$n.ckpt" --curve "$out/$task-$n.curve.json" > "$out/$task-$n.train.log" 2>&1
  for s in mode low-noise; do
    "$w" --threads 1 eval --checkpoint "$out/$task-$n.ckpt" --task "$task" --trials 50 --seed 1 \
      --sampling "$s" --json "$out/$task-$n.$s.json" > "$out/$task-$n.$s.log" 2>&1
  done
}
for task in "${tasks[@]}"; do
  [ -f "$out/$task.mcap" ] || "$w" demos --task "$task" --count 50 --seed 0 --out "$out/$task.mcap"
  one "$task" 50 &
  one "$task" 10
  wait
done
cell() {
  python3 -c "import json,sys; r=json.load(open(sys.argv[1])); print(f\"{r['successes']}/{r['trials']} = {r['success_rate']:.2f} [{r['interval'][0]:.2f}, {r['interval'][1]:.2f}]\")" "$1"
}
echo "| task | LFS-50 (mode) | LFS-10 (mode) | LFS-50 (low-noise) | LFS-10 (low-noise) |"
echo "| --- | --- | --- | --- | --- |"
for task in "${tasks[@]}"; do
  echo "| $task | $(cell "$out/$task-50.mode.json") | $(cell "$out/$task-10.mode.json") | $(cell "$out/$task-50.low-noise.json") | $(cell "$out/$task-10.low-noise.json") |"
done
echo
echo "wall time: $(( $(date +%s) - start )) s"
