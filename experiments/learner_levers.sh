#!/usr/bin/env bash
# What makes the behaviour-cloning learner stable in closed loop: the levers
# of the science issue measured side by side on one source task (milk, spot
# A, 30 demos) with three training seeds each, by the worker's own commands.
#
# - convergence: 30, 60 and 120 pre-training epochs (AdamW 1e-3, cosine);
# - the action the policy acts: the mixture's mode, low-noise, full sampling;
# - from the 60- and 120-epoch sources, 20 fine-tuning epochs at 1e-4 on ten
#   demos of the same task (new ones), of a same-spot task (alphabet soup)
#   and of an other-spot task (orange juice).
#
# Every evaluation is 20 rollouts with evaluation seed 1; each policy's
# per-seed successes go to OUT/results.jsonl, and experiments/levers.py
# prints the tables. Jobs run two at a time, one thread each.
#
# Usage: experiments/learner_levers.sh OUT_DIR
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/../scripts/env.sh"
cd "$root"
out=${1:?usage: learner_levers.sh OUT_DIR}
cargo build --locked --release -p ata-worker
mkdir -p "$out"
# A copy, so a rebuild during the study does not change its binary.
[ -x "$out/ata-worker" ] || cp "$CARGO_TARGET_DIR/release/ata-worker" "$out/ata-worker"
w="$out/ata-worker"
start=$(date +%s)

# Datasets: the source's 30 demos and ten fresh demos of each target (other
# seeds, so the same-task fine-tune sees demos the source never saw).
[ -f "$out/milk-src.mcap" ] || "$w" demos --task milk --count 30 --seed 100 --out "$out/milk-src.mcap"
for t in milk alphabet_soup orange_juice; do
  [ -f "$out/$t-ft.mcap" ] || "$w" demos --task "$t" --count 10 --seed 200 --out "$out/$t-ft.mcap"
done

eval_one() { # checkpoint task sampling label
  local ckpt=$1 task=$2 s=$3 label=$4
  local json="$out/$label.$task.$s.json"
  [ -f "$json" ] || "$w" --threads 1 eval --checkpoint "$ckpt" --task "$task" --trials 20 --seed 1 \
    --sampling "$s" --json "$json" > "$out/$label.$task.$s.log" 2>&1
}
export -f eval_one
export w out

source_job() { # epochs seed
  local e=$1 s=$2 label="src-e$1-s$2"
  [ -f "$out/$label.ckpt" ] || "$w" --threads 1 train --demos "$out/milk-src.mcap:30" --epochs "$e" \
    --seed "$s" --out "$out/$label.ckpt" --curve "$out/$label.curve.json" > "$out/$label.train.log" 2>&1
  for m in mode low-noise full; do eval_one "$out/$label.ckpt" milk "$m" "$label"; done
}
finetune_job() { # epochs seed target
  local e=$1 s=$2 t=$3 label="ft-e$1-s$2-$3"
  [ -f "$out/$label.ckpt" ] || "$w" --threads 1 train --init "$out/src-e$1-s$2.ckpt" \
    --demos "$out/$t-ft.mcap:10" --epochs 20 --lr 1e-4 --seed 7 \
    --out "$out/$label.ckpt" --curve "$out/$label.curve.json" > "$out/$label.train.log" 2>&1
  for m in mode low-noise; do
    eval_one "$out/$label.ckpt" "$t" "$m" "$label"
    # What the fine-tune kept of the source's own task.
    [ "$t" = milk ] || eval_one "$out/$label.ckpt" milk "$m" "$label"
  done
}
export -f source_job finetune_job

# Longest first, so the two slots finish together.
printf '%s\n' "120 0" "120 1" "120 2" "60 0" "60 1" "60 2" "30 0" "30 1" "30 2" \
  | xargs -P 2 -L 1 bash -c 'source_job $0 $1'
for e in 60 120; do for s in 0 1 2; do for t in milk alphabet_soup orange_juice; do
  echo "$e $s $t"
done; done; done | xargs -P 2 -L 1 bash -c 'finetune_job $0 $1 $2'

python3 "$root/experiments/levers.py" "$out"
echo "wall time: $(( $(date +%s) - start )) s"
