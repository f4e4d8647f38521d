//! The ata coordinator: expands an experiment into a job graph, leases its
//! jobs to workers over zenoh, keeps their artifacts, and writes the run log.
//!
//! The scheduler at its centre is pure (see [`scheduler`]); the bus loop in
//! [`server`] feeds it events and carries out its decisions.
//!
//! ```
//! use ata_coordinator::experiment::Experiment;
//! let e = Experiment::parse(
//!     "name = \"s\"\nseed = 1\n[synthetic]\nsources = 2\ntargets = 3\npretrain_ms = 5\nfinetune_ms = 5\n",
//! ).unwrap();
//! assert_eq!(ata_coordinator::plan::plan(&e).len(), 2 + 2 * 3);
//! ```

pub mod bench;
pub mod cli;
pub mod display;
pub mod experiment;
pub mod export;
pub mod fetch;
pub mod live;
pub mod local;
pub mod lock;
pub mod plan;
pub mod replay;
pub mod report;
pub mod resume;
pub mod reuse;
pub mod runlog;
pub mod scheduler;
pub mod server;
pub mod store;
