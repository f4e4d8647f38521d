use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let args = ata_coordinator::cli::Args::parse();
    ata_coordinator::cli::init_tracing(&args);
    match ata_coordinator::cli::run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
