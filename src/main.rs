//! The `raypack` command line: view (default) | render | stats | raycast.

// `!(x > 0.0)` is the NaN-rejecting test this crate relies on throughout.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

mod app;
mod cli;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("raypack=info")).init();
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("raypack: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
