#!/usr/bin/env bash
# The few-shot gap the paper rests on (its table 2, LFS with 50 vs 10 target
# demos), on the default (small) model: for each task, train from scratch on
# its first 50 and first 10 demos (50 epochs), evaluate each final policy
# with 50 rollouts, print a Markdown table with Wilson 95% intervals.
#
# Usage: experiments/fewshot_gap.sh [TASK ...]   (default: one task per shape family)
# Needs the release build (scripts/main.sh builds it and writes runs/demos/).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/../scripts/env.sh"
cd "$root"
cargo build --locked --release -p ata-worker
w="$CARGO_TARGET_DIR/release/ata-worker"
tasks=("$@")
[ ${#tasks[@]} -gt 0 ] || tasks=(alphabet_soup milk butter ketchup)
out=runs/fewshot_gap
mkdir -p "$out" runs/demos
start=$(date +%s)
rows=()
for task in "${tasks[@]}"; do
  demos="runs/demos/$task.mcap"
  [ -f "$demos" ] || "$w" demos --task "$task" --count 50 --seed 0 --out "$demos"
  row="| $task"
  for n in 50 10; do
    "$w" train --demos "$demos:$n" --epochs 50 --seed 0 --out "$out/$task-$n.ckpt" --curve "$out/$task-$n.curve.json" | tail -1
    "$w" eval --checkpoint "$out/$task-$n.ckpt" --task "$task" --trials 50 --seed 1 --json "$out/$task-$n.eval.json"
    row+=" | $(python3 -c "import json,sys; r=json.load(open(sys.argv[1])); print(f\"{r['success_rate']:.2f} [{r['interval'][0]:.2f}, {r['interval'][1]:.2f}]\")" "$out/$task-$n.eval.json")"
  done
  rows+=("$row |")
done
echo
echo "| task | LFS-50 | LFS-10 |"
echo "| --- | --- | --- |"
printf '%s\n' "${rows[@]}"
echo
echo "wall time: $(( $(date +%s) - start )) s"
