#!/usr/bin/env bash
# Do sources trained with different seeds agree? The learner's first gate
# (own-task success of three training seeds within 0.15) at the main run's
# scale and recipe: the main run's five tasks, 3,600 optimiser steps,
# padded windows, acting the mode; 50 rollouts per policy (evaluation seed
# 1000, episodes no training run selects on), so that the rollouts' own
# binomial noise (SD 0.057 at 0.8) is small beside what the seeds add.
# experiments/seed_agreement.py prints the table: per source the rates, their spread, and the variance between seeds beyond
# the rollouts' binomial variance.
#
# Arms:
#   d30   30 demos (dataset seed 100): the main run's sources
#   d60   60 demos (dataset seed 100), the same 3,600 steps
#   s7200 30 demos, twice the steps
#   sel   30 demos, 3,600 steps, and the checkpoint kept is the best of six
#         evenly spaced ones by 10 rollouts of the task (training seed's
#         episodes): LIBERO's way of choosing a policy
#   ema   30 demos, 3,600 steps, the weights' moving average kept
#         (--ema 0.999: about the last thousand steps)
#   blend 30 demos of an expert that passes the point above the object at
#         speed (demos --approach-tolerance 0.03), 3,600 steps
#   grip  30 demos, 3,600 steps, the gripper as its own binary head
#         (train --gripper-head)
#   gema  grip and ema together
#   d60e  60 demos (dataset seed 100), 3,600 steps, the weights' moving
#         average kept (--ema 0.999)
#   motion 30 demos of an expert that changes phase while still moving
#         (demos --switches in-motion), 3,600 steps
#   mema  motion and ema together
#   mw1   motion with a window of one step (train --window 1): the policy
#         acts on the current observation alone
#   w1    d30 with a window of one step
#   dart  motion demos whose executed motion is perturbed (demos --perturb
#         0.3: a slowly varying offset of 1.5 cm SD), recording the
#         expert's corrections: states off its path with the way back
#   dart5 the same with --perturb 0.5
#   dart7 the same with --perturb 0.7
#   dart5m dart5 with a floor of 0.05 under every mode's standard
#         deviation (train --min-std 0.05; LIBERO's is 1e-4)
#   dart5c dart5 with chunks of 10 actions, temporal ensembling
#         (train --chunk 10)
#
# Usage: [SEEDS="3 4 5"] experiments/seed_agreement.sh OUT_DIR ARM...
# (SEEDS: the training seeds, default 0 1 2.)
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/../scripts/env.sh"
cd "$root"
out=${1:?usage: seed_agreement.sh OUT_DIR ARM...}
shift
[ $# -gt 0 ] || { echo "name at least one arm (d30 d60 s7200 sel ema blend grip gema d60e motion mema mw1 w1 dart dart5 dart7 dart5m dart5c)" >&2; exit 2; }
arms=("$@")
mkdir -p "$out"
# A copy, so a rebuild during the study does not change its binary (put a
# worker there first to study that build instead).
if [ ! -x "$out/ata-worker" ]; then
  cargo build --locked --release -p ata-worker
  cp "$CARGO_TARGET_DIR/release/ata-worker" "$out/ata-worker"
fi
w="$out/ata-worker"
start=$(date +%s)
tasks="alphabet_soup milk butter tomato_sauce orange_juice"

arm_flags() { # arm -> "dataset|steps|selects|train flags"
  case $1 in
    d30) echo "d30|3600||" ;;
    d60) echo "d60|3600||" ;;
    s7200) echo "d30|7200||" ;;
    sel) echo "d30|3600|yes|" ;;
    ema) echo "d30|3600||--ema 0.999" ;;
    blend) echo "blend|3600||" ;;
    grip) echo "d30|3600||--gripper-head" ;;
    gema) echo "d30|3600||--gripper-head --ema 0.999" ;;
    d60e) echo "d60|3600||--ema 0.999" ;;
    motion) echo "motion|3600||" ;;
    mema) echo "motion|3600||--ema 0.999" ;;
    mw1) echo "motion|3600||--window 1" ;;
    w1) echo "d30|3600||--window 1" ;;
    dart) echo "dart|3600||" ;;
    dart5) echo "dart5|3600||" ;;
    dart7) echo "dart7|3600||" ;;
    dart5m) echo "dart5|3600||--min-std 0.05" ;;
    dart5c) echo "dart5|3600||--chunk 10" ;;
    *) echo "unknown arm $1" >&2; return 1 ;;
  esac
}
for a in "${arms[@]}"; do arm_flags "$a" > /dev/null; done
for a in "${arms[@]}"; do
  IFS='|' read -r data _ _ _ < <(arm_flags "$a")
  case $data in
    blend) demos=(--count 30 --approach-tolerance 0.03) ;;
    motion) demos=(--count 30 --switches in-motion) ;;
    dart) demos=(--count 30 --switches in-motion --perturb 0.3) ;;
    dart5) demos=(--count 30 --switches in-motion --perturb 0.5) ;;
    dart7) demos=(--count 30 --switches in-motion --perturb 0.7) ;;
    *) demos=(--count "${data#d}") ;;
  esac
  for t in $tasks; do
    [ -f "$out/$t-$data.mcap" ] || "$w" --threads 1 demos --task "$t" --seed 100 "${demos[@]}" \
      --out "$out/$t-$data.mcap" > /dev/null
  done
done

source_job() { # task arm seed
  local t=$1 a=$2 s=$3 label="$1-$2-s$3" data steps selects flags select=()
  IFS='|' read -r data steps selects flags < <(arm_flags "$a")
  [ -n "$selects" ] && select=(--eval-task "$t" --eval-trials 10 --eval-points 6 --eval-sampling mode)
  # shellcheck disable=SC2086
  [ -f "$out/$label.ckpt" ] || "$w" --threads 1 train --demos "$out/$t-$data.mcap" --steps "$steps" \
    --pad-start --seed "$s" $flags "${select[@]}" --curve "$out/$label.curve.json" \
    --out "$out/$label.ckpt" > "$out/$label.train.log" 2>&1
  [ -f "$out/$label.json" ] || "$w" --threads 1 eval --checkpoint "$out/$label.ckpt" --task "$t" \
    --trials 50 --seed 1000 --sampling mode --json "$out/$label.json" > "$out/$label.eval.log" 2>&1
}
export -f source_job arm_flags
export w out
for s in ${SEEDS:-0 1 2}; do for a in "${arms[@]}"; do for t in $tasks; do echo "$t $a $s"; done; done; done \
  | xargs -P 2 -L 1 bash -c 'source_job $0 $1 $2'
python3 "$root/experiments/seed_agreement.py" "$out" "${arms[@]}" --seeds "$(echo ${SEEDS:-0 1 2} | tr ' ' ,)"
echo "wall time: $(( $(date +%s) - start )) s"
