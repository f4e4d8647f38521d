//! End-to-end test package: its tests live in `e2e/`.
