//! The `khfarm` binary: parse, run, turn the outcome into an exit code. Nothing else.

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = khfarm::cli::Cli::parse();
    match khfarm::commands::run(cli) {
        Ok(outcome) => ExitCode::from(outcome.exit_code()),
        Err(err) => {
            eprintln!("khfarm: error: {}", khfarm::commands::error_line(&err));
            ExitCode::from(if khfarm::commands::is_usage(&err) { 2 } else { 1 })
        }
    }
}
