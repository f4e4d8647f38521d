#!/usr/bin/env bash
# The main job on one machine: build the coordinator and the worker, then run
# experiments/quick.toml (the paper's pipeline on three tasks: the transfer
# matrix with its competence gate, two affinity methods, ATA and its
# baselines) through the coordinator with two local workers. At the end it
# prints where the report (RUN_DIR/report/report.md and its SVG figures) and
# the run log (RUN_DIR/log-000.mcap) are.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$root"
cargo build --locked --release -p ata-coordinator -p ata-worker
"$CARGO_TARGET_DIR/release/ata" run experiments/quick.toml --local 2 --out runs "$@"
