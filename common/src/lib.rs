//! What the ata coordinator and its workers must agree on.
//!
//! Both sides read and write the same MCAP files (demonstration datasets now,
//! run logs later), derive the same seeds from the same labels, and name
//! tasks the same way. Everything of that kind lives here, so the two
//! binaries never depend on each other.
//!
//! ```
//! use ata_common::seed::derive_seed;
//! // The same labels give the same seed on every machine and in every process.
//! assert_eq!(derive_seed(7, &["demos", "milk"]), derive_seed(7, &["demos", "milk"]));
//! assert_ne!(derive_seed(7, &["demos", "milk"]), derive_seed(8, &["demos", "milk"]));
//! ```

pub mod bus;
pub mod cli;
pub mod dataset;
pub mod foxglove;
pub mod ids;
pub mod logging;
pub mod mcap_io;
pub mod protocol;
pub mod rng;
pub mod runlog;
pub mod seed;
pub mod stats;
pub mod usage;
