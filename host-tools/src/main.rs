//! `foresight`: one CLI for the whole workstation side.
//!
//! Every command prints one clear line and exits non-zero on error.

use std::process::ExitCode;

use clap::Parser;

use foresight_host::cli::{Cli, run};

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // One line: the error and its causes joined, for people and for scripts.
            let causes: Vec<String> = e.chain().map(|c| c.to_string()).collect();
            eprintln!("foresight: error: {}", causes.join(": "));
            ExitCode::FAILURE
        }
    }
}
