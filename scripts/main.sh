#!/usr/bin/env bash
# The main job on one machine: build, check the scripted expert on every task
# (100 seeded episodes each, at least 95% success), then write and check a
# 50-demonstration dataset per task under runs/demos/ (the first demo of each
# also as a Foxglove scene).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$root"
cargo build --locked --release -p ata-worker
worker="$CARGO_TARGET_DIR/release/ata-worker"
"$worker" suite check --episodes 100 --min-success 0.95
mkdir -p runs/demos
"$worker" suite list | while read -r task _; do
  "$worker" demos --task "$task" --count 50 --seed 0 --scene 1 --out "runs/demos/$task.mcap"
  "$worker" inspect "runs/demos/$task.mcap" | sed -n 's/^steps/  steps/p'
done
echo "datasets in $root/runs/demos/ (open any of them in Foxglove: topic /scene)"
