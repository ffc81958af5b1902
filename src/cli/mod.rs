//! The `focalpose` command line (clap). Each subcommand lives in its own
//! file; `run` returns the process exit status (0 ok, 1 a check failed,
//! 2 bad input).

use clap::{Parser, Subcommand};

mod compare;

/// FocalPose reference implementation: deterministic CPU oracle.
#[derive(Debug, Parser)]
#[command(name = "focalpose", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Compare two stage dumps (exit 1 when a tensor is over tolerance).
    Compare(compare::CompareArgs),
}

/// Parse the arguments, run, and return the exit status.
pub fn main() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return code;
        }
    };
    let result = match cli.command {
        Command::Compare(a) => compare::run(a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            2
        }
    }
}
