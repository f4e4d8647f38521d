#!/usr/bin/env bash
# The main job on one machine: build the coordinator and the worker, then run
# experiments/transfer_small.toml (a 3 x 3 transfer matrix: datasets,
# pre-training, fine-tuning with per-epoch selection, evaluation) through the
# coordinator with two local workers. The run directory is printed at the
# end; its log-000.mcap holds every job's result.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$root"
cargo build --locked --release -p ata-coordinator -p ata-worker
"$CARGO_TARGET_DIR/release/ata" run experiments/transfer_small.toml --local 2 --out runs "$@"
