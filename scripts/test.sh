#!/usr/bin/env bash
# The whole test suite, on a fresh machine too: fetches MuJoCo and the test
# tools when missing, checks formatting, builds every binary (the end-to-end
# tests spawn them), runs clippy with warnings as errors, then runs every
# test of the workspace. One build, with the worker's wgpu backend in it:
# its tests (CPU against wgpu, checkpoints across backends, a run with a
# wgpu worker) execute on Mesa's software Vulkan driver where there is no
# GPU; every other test runs on the CPU backend, the default.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
"$root/scripts/test-tools.sh"
cd "$root"
features=(--features ata-worker/wgpu,ata-e2e/wgpu)
# The Vulkan loader wants a runtime directory (it prints an error per
# device it opens without one).
if [ -z "${XDG_RUNTIME_DIR:-}" ]; then
  XDG_RUNTIME_DIR=$(mktemp -d)
  export XDG_RUNTIME_DIR
fi
cargo fmt --all --check
# Lints as errors on every target (tests and benches too), in the same
# compilation that builds them: clippy's driver compiles the workspace's own
# crates (and only those: the dependencies are built by rustc as always),
# reading `-D warnings` from CLIPPY_ARGS as `cargo clippy -- -D warnings`
# passes it. `cargo clippy` instead type-checks every dependency a second
# time, which cost 10 min 19 s of a 57 min cold run here.
RUSTC_WORKSPACE_WRAPPER="$(rustup which clippy-driver 2>/dev/null || command -v clippy-driver || true)"
if [ -z "$RUSTC_WORKSPACE_WRAPPER" ]; then
  echo "scripts/test.sh: clippy-driver not found; install it with \`rustup component add clippy\`" >&2
  exit 1
fi
export RUSTC_WORKSPACE_WRAPPER
export CLIPPY_ARGS="-D__CLIPPY_HACKERY__warnings__CLIPPY_HACKERY__"
cargo build --locked --workspace --all-targets "${features[@]}"
cargo test --locked --workspace "${features[@]}"
