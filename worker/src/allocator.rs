//! The worker's allocator settings (mimalloc is its global allocator,
//! `main.rs`).
//!
//! mimalloc hands memory it has not used for a second back to the kernel
//! (a purge). A training step frees and reallocates its activations and
//! gradients (tens of MiB), so every second's purge had the next steps
//! fault them in again, and the kernel zeroed every fresh (huge) page:
//! 14,343 page faults in 200 steps of the small model, 986 without
//! purging (`perf stat -e page-faults ata-worker --threads 1 train ...`),
//! and about 2% of a step's samples in the faults (`perf record`). A
//! worker keeps what it has used instead; it gives it back when it exits.

use std::ffi::{c_int, c_long};

// The C library the two functions below are in (linked where no binary's
// global allocator brings it: the library's tests).
use mimalloc as _;

/// `mi_option_purge_delay` in the mimalloc that `libmimalloc-sys` 0.1.49
/// builds, version 3 (its header's `mi_option_e`; the Rust crate names no
/// constant for it). The test checks it is the option whose default is
/// 1000 ms (version 3's options table).
const PURGE_DELAY: c_int = 15;

#[allow(unsafe_code)]
unsafe extern "C" {
    fn mi_option_get(option: c_int) -> c_long;
    fn mi_option_set(option: c_int, value: c_long);
}

/// Never purge: keep freed memory committed for the next allocation.
pub fn keep_freed_memory() {
    // SAFETY: mimalloc's option setter takes any option and value; the
    // option is the purge delay (the test), -1 its "never".
    #[allow(unsafe_code)]
    unsafe {
        mi_option_set(PURGE_DELAY, -1)
    };
}

/// The purge delay mimalloc uses now, in milliseconds (-1: never).
pub fn purge_delay() -> c_long {
    // SAFETY: a read of an option's value.
    #[allow(unsafe_code)]
    unsafe {
        mi_option_get(PURGE_DELAY)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The constant names the purge delay: its default (1000 ms, unless
    /// the environment sets it), then "never" once set.
    #[test]
    fn the_option_is_mimallocs_purge_delay() {
        if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
            assert_eq!(purge_delay(), 1000);
        }
        keep_freed_memory();
        assert_eq!(purge_delay(), -1);
    }
}
