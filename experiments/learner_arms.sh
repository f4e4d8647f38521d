#!/usr/bin/env bash
# Own-task success of sources trained under named arms of the learner, side
# by side on the same tasks and seeds (docs/learner.md): four tasks (a can
# and a carton on each spot), 30 demos each (dataset seed 100), 60 epochs,
# training seeds 0, 1, 2; every source evaluated on its own task with 20
# rollouts (evaluation seed 1) under each acting rule. experiments/own_task.py
# prints the table at the end.
#
# Arms (what each changes against the suite's defaults):
#   wait, c1   the defaults: the expert waits 0.4 s after closing, one
#              action per step, start pose 0.28 m above the table
#   settle     the expert lifts as soon as its fingers stop (--grasp settle)
#   c10        chunks of 10 actions with temporal ensembling (--chunk 10)
#   high       the gripper starts 0.40 m above the table, off the carrying
#              path (--home-height 0.40, in demos and rollouts)
#   high-c10   both
#   carry      the expert carries at 0.36 m, above the start pose, so the
#              start is off the carrying path (--carry-height 0.36)
#   carry-c10  carry and chunks of 10
#   rel        object positions also relative to the end effector
#              (--relative-objects)
#   rel-c10    rel and chunks of 10
#   pad        training windows padded before each demo's start, rollouts
#              from a window of the first observation (--pad-start)
#   pad-c10    pad and chunks of 10
#   pad-settle pad and the settling expert
#
# Usage: experiments/learner_arms.sh OUT_DIR ARM... [-- ACTING...]
#   (ACTING defaults to: mode low-noise)
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/../scripts/env.sh"
cd "$root"
out=${1:?usage: learner_arms.sh OUT_DIR ARM... [-- ACTING...]}
shift
arms=() acting=(mode low-noise)
while [ $# -gt 0 ]; do
  if [ "$1" = "--" ]; then shift; acting=("$@"); break; fi
  arms+=("$1"); shift
done
[ ${#arms[@]} -gt 0 ] || { echo "name at least one arm" >&2; exit 2; }
cargo build --locked --release -p ata-worker
mkdir -p "$out"
# A copy, so a rebuild during the study does not change its binary.
[ -x "$out/ata-worker" ] || cp "$CARGO_TARGET_DIR/release/ata-worker" "$out/ata-worker"
w="$out/ata-worker"
start=$(date +%s)
tasks="alphabet_soup milk tomato_sauce orange_juice"

# Per arm: its dataset's name and flags, training flags, rollout flags.
arm_flags() { # arm -> "data|demos flags|train flags|eval flags"
  case $1 in
    wait|c1) echo "wait|--grasp wait||" ;;
    settle) echo "settle|--grasp settle||" ;;
    c10) echo "wait|--grasp wait|--chunk 10|" ;;
    high) echo "high|--home-height 0.40||--home-height 0.40" ;;
    high-c10) echo "high|--home-height 0.40|--chunk 10|--home-height 0.40" ;;
    carry) echo "carry|--carry-height 0.36||" ;;
    carry-c10) echo "carry|--carry-height 0.36|--chunk 10|" ;;
    rel) echo "wait|--grasp wait|--relative-objects|" ;;
    rel-c10) echo "wait|--grasp wait|--relative-objects --chunk 10|" ;;
    pad) echo "wait|--grasp wait|--pad-start|" ;;
    pad-c10) echo "wait|--grasp wait|--pad-start --chunk 10|" ;;
    pad-settle) echo "settle|--grasp settle|--pad-start|" ;;
    *) echo "unknown arm $1" >&2; return 1 ;;
  esac
}
for a in "${arms[@]}"; do arm_flags "$a" > /dev/null; done
for a in "${arms[@]}"; do
  IFS='|' read -r data demos _ _ < <(arm_flags "$a")
  for t in $tasks; do
    # shellcheck disable=SC2086
    [ -f "$out/$t-$data.mcap" ] || "$w" --threads 1 demos --task "$t" --count 30 --seed 100 $demos \
      --out "$out/$t-$data.mcap" > /dev/null
  done
done

source_job() { # task arm seed
  local t=$1 a=$2 s=$3 label="$1-$2-s$3" data train evalf
  IFS='|' read -r data _ train evalf < <(arm_flags "$a")
  # shellcheck disable=SC2086
  [ -f "$out/$label.ckpt" ] || "$w" --threads 1 train --demos "$out/$t-$data.mcap" --epochs 60 $train \
    --seed "$s" --out "$out/$label.ckpt" > "$out/$label.train.log" 2>&1
  for m in $ACTING; do
    # shellcheck disable=SC2086
    [ -f "$out/$label.$m.json" ] || "$w" --threads 1 eval --checkpoint "$out/$label.ckpt" --task "$t" \
      --trials 20 --seed 1 --sampling "$m" $evalf --json "$out/$label.$m.json" > "$out/$label.$m.log" 2>&1
  done
}
export -f source_job arm_flags
export w out
export ACTING="${acting[*]}"
for s in 0 1 2; do for a in "${arms[@]}"; do for t in $tasks; do echo "$t $a $s"; done; done; done \
  | xargs -P 2 -L 1 bash -c 'source_job $0 $1 $2'
python3 "$root/experiments/own_task.py" "$out" "${arms[@]}" --acting "$(IFS=,; echo "${acting[*]}")"
echo "wall time: $(( $(date +%s) - start )) s"
