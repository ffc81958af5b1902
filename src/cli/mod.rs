//! The `focalpose` command line (clap). Each subcommand lives in its own
//! file; `run` returns the process exit status (0 ok, 1 a check failed,
//! 2 bad input).

mod forward;

use clap::{Parser, Subcommand};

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
    /// Run the network F on a safetensors input (SPEC 3).
    Forward(forward::ForwardArgs),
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
    match cli.command {
        Command::Forward(a) => match forward::run(&a) {
            Ok(()) => 0,
            Err(e) => {
                eprintln!("error: {e}");
                2
            }
        },
    }
}
