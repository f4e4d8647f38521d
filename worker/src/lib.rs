//! The ata worker: the simulated suite, its scripted expert and the
//! demonstration datasets; later the policy and the job kinds.

pub mod bench;
pub mod cli;
pub mod demos;
pub mod policy;
pub mod sim;
pub mod viz;
