//! The `focalpose` command line (clap). Each subcommand lives in its own
//! file; `main` returns the process exit status (0 ok, 1 a check failed,
//! 2 bad input). A panic never reaches the user as exit 101: bad input is an
//! `Error` (printed as `error: ...`, exit 2).

use clap::{Parser, Subcommand};

mod args;
mod compare;
mod demo;
mod eval;
mod forward;
mod render;
mod run;
mod synth;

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
    /// Estimate pose and focal length of a known object in one image.
    Run(run::RunArgs),
    /// Run the embedded demo (oracle and untrained network predictors).
    Demo(demo::DemoArgs),
    /// Compare two stage dumps (exit 1 when a tensor is over tolerance).
    Compare(compare::CompareArgs),
    /// Render a mesh with the reference renderer (SPEC 4.4).
    Render(render::RenderArgs),
    /// Run the FocalPose network on an input tensor (SPEC 3).
    Forward(forward::ForwardArgs),
    /// Evaluate on a dataset or a predictions file; tables, plots, shard merge.
    Eval(eval::EvalArgs),
    /// Render a seeded synthetic Pix3D-format dataset (SPEC 8).
    Synth(synth::SynthArgs),
}

/// The CLI's string parsers, exposed for the fuzz targets and their replay
/// test (`crate::fuzzing`); the subcommands call exactly these.
pub mod parsers {
    pub use super::args::parse_numbers;
    pub use super::compare::parse_tol;
    pub use super::render::RenderArgs;
    pub use super::render::{numbers as render_numbers, params as render_params, size};
    pub use super::run::{parse_k, parse_pose};
}

/// Parse the arguments, run, and return the exit status.
/// Time `repeat` calls of `f` and print `<name> min=.. median=.. threads=..`
/// (milliseconds) to stderr: the `--repeat` line of `forward` and `render`.
fn print_timing(name: &str, repeat: usize, mut f: impl FnMut()) {
    if repeat == 0 {
        return;
    }
    let mut ms: Vec<f64> = (0..repeat)
        .map(|_| {
            let t0 = std::time::Instant::now();
            f();
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ms.sort_by(|a, b| a.total_cmp(b));
    eprintln!(
        "{name} min={:.2} median={:.2} threads={}",
        ms[0],
        ms[ms.len() / 2],
        rayon::current_num_threads()
    );
}

pub fn main() -> i32 {
    // A malformed FOCALPOSE_LIMITS is bad input (exit 2), not a silent
    // fallback to the defaults.
    if let Err(e) = crate::base::limits::Limits::from_env() {
        eprintln!("error: {e}");
        return 2;
    }
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return code;
        }
    };
    if matches!(
        cli.command,
        Command::Eval(_) | Command::Synth(_) | Command::Demo(_)
    ) {
        if let Err(e) = crate::eval::outdir::install_signal_handlers() {
            eprintln!("error: {e}");
            return 2;
        }
    }
    // The command runs on a worker of the global rayon pool: from the main
    // thread, every parallel loop (hundreds per network forward) would be
    // injected into the pool and wait for a sleeping worker to wake.
    let result = rayon::scope(|_| match cli.command {
        Command::Run(a) => run::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Compare(a) => compare::run(a),
        Command::Render(a) => Ok(render::run(&a)),
        Command::Forward(a) => forward::run(&a).map(|()| 0),
        Command::Eval(a) => eval::run(a),
        Command::Synth(a) => synth::run(a),
    });
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            // Interrupted by SIGINT/SIGTERM: the shell's 128 + SIGINT.
            if crate::eval::outdir::interrupted() {
                130
            } else {
                2
            }
        }
    }
}
