#!/usr/bin/env bash
# Why a source fails: rolls a checkpoint out (20 trials, evaluation seed 1,
# acting the mode) and counts its failed episodes whose very first action
# closes the gripper (the policy takes the start pose for the carrying
# path, docs/learner.md) apart from the other failures.
#
# Usage: experiments/start_confusion.sh WORKER CHECKPOINT TASK [EVAL FLAGS...]
set -euo pipefail
w=${1:?usage: start_confusion.sh WORKER CHECKPOINT TASK [EVAL FLAGS...]}
ckpt=${2:?} task=${3:?}
shift 3
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
RUST_LOG=ata_worker::policy::rollout=trace "$w" --threads 1 eval --checkpoint "$ckpt" --task "$task" \
  --trials 20 --seed 1 --sampling mode --json "$tmp/report.json" "$@" 2>&1 \
  | grep -o 'trial=[0-9]* step=0 action=\[[^]]*\]' \
  | sed 's/trial=\([0-9]*\) step=0 action=\[.*, \([-0-9.e]*\)\]/\1 \2/' > "$tmp/first.txt"
python3 - "$ckpt" "$tmp" <<'PY'
import json, sys
from pathlib import Path
ckpt, tmp = sys.argv[1], Path(sys.argv[2])
report = json.loads((tmp / "report.json").read_text())
grip = {int(t): float(g) for t, g in (l.split() for l in (tmp / "first.txt").read_text().splitlines())}
# An episode ends before the horizon (300 steps) only on success.
failed = [i for i, n in enumerate(report["lengths"]) if n >= 300]
closes = [i for i in failed if grip.get(i, -1.0) > 0]
print(f"{Path(ckpt).stem}: {report['successes']}/{report['trials']}, failures {len(failed)}: "
      f"closes at the start {len(closes)}, other {len(failed) - len(closes)}")
PY
