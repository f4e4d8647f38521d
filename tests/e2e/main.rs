//! End-to-end tests: they spawn the real binaries, as a user would.
//! One test binary with many modules keeps link time down.

// A test binary: a failed unwrap is a failed test, with its message.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod demos_cli;
mod deploy;
mod faults;
mod foxglove;
mod harness;
mod intruder;
mod orchestrator;
mod pipeline;
mod policy_cli;
mod runs;
mod simd;
mod stats;
#[cfg(feature = "wgpu")]
mod wgpu;
