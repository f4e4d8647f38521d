#!/usr/bin/env bash
# The whole test suite, on a fresh machine too: fetches MuJoCo and the test
# tools when missing, checks formatting, builds every binary (the end-to-end
# tests spawn them), runs clippy with warnings as errors, type-checks the
# wgpu backend, then runs every test of the workspace.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
"$root/scripts/test-tools.sh"
cd "$root"
cargo fmt --all --check
cargo build --locked --workspace --bins
# Lints as errors, every target (tests and benches too).
cargo clippy --locked --workspace --all-targets -- -D warnings
# The GPU path must keep compiling even where no GPU is: type-check it.
cargo check --locked -p ata-worker --features wgpu
cargo test --locked --workspace
