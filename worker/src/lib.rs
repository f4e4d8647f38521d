//! The ata worker: the simulated suite, its scripted expert, the
//! demonstration datasets, the policy, and the bus loop that runs them as
//! leased jobs ([`serve`]).

pub mod allocator;
pub mod bench;
pub mod bench_matmul;
pub mod cli;
pub mod demos;
pub mod policy;
pub mod serve;
pub mod sim;
pub mod viz;
