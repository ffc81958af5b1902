//! `focalpose demo`: the embedded default case (see [`crate::synth::demo`]).
//! `--out` is written as a fresh temporary folder renamed into place
//! ([`crate::eval::outdir`]); `--write-golden PATH` writes the network dump
//! to an explicit destination (never into the source tree implicitly).

use std::path::PathBuf;

use crate::eval::outdir::OutDir;
use crate::io::fs::check_outputs;
use crate::pipeline::DumpLevel;
use crate::synth::demo::{network_run, run_demo};
use crate::Result;

/// Run the embedded demo: oracle and (untrained) network predictor on a
/// committed mesh; writes dumps, overlays and a summary, and checks the
/// network dump against the committed golden dump.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Output folder (missing or empty; with --force, an earlier demo
    /// output to replace).
    #[arg(long, default_value = "demo_out")]
    pub out: PathBuf,
    /// Replace an earlier focalpose output at --out, or an existing
    /// regular file at --write-golden.
    #[arg(long)]
    pub force: bool,
    /// Regenerate the golden dump into this file instead (maintainers:
    /// `golden/demo/network_dump.safetensors` of a checkout).
    #[arg(long, value_name = "PATH", conflicts_with = "out")]
    pub write_golden: Option<PathBuf>,
}

/// Run; exit status 0 when the golden check passes, 1 when it does not.
pub fn run(args: DemoArgs) -> Result<i32> {
    if let Some(path) = &args.write_golden {
        check_outputs(&[("--write-golden", path)], &[], args.force)?;
        let case = crate::synth::demo::demo_case()?;
        let r = network_run(&case, DumpLevel::Geometry)?;
        r.dump.write(path)?;
        println!("wrote {}", path.display());
        return Ok(0);
    }
    let out = OutDir::prepare("--out", &args.out, args.force, &[])?;
    let (summary, ok) = run_demo(out.path())?;
    out.commit()?;
    let o = &summary["oracle"]["final"];
    let n = &summary["network_untrained"];
    println!("demo written to {}", args.out.display());
    println!(
        "oracle predictor (release profile, 1 coarse + 15 refiner): rotation error {:.3e} rad, translation error {:.3e}, focal error {:.3e}",
        o["rotation_rad"].as_f64().unwrap_or(f64::NAN),
        o["translation_rel"].as_f64().unwrap_or(f64::NAN),
        o["focal_rel"].as_f64().unwrap_or(f64::NAN)
    );
    let t = &summary["network_trained"]["final"];
    println!(
        "trained networks (ResNet-18/4, 120x160, trained on synthetic scenes of this chair): rotation error {:.2} deg, translation error {:.3}, focal error {:.3}",
        t["rotation_rad"].as_f64().unwrap_or(f64::NAN).to_degrees(),
        t["translation_rel"].as_f64().unwrap_or(f64::NAN),
        t["focal_rel"].as_f64().unwrap_or(f64::NAN)
    );
    println!(
        "network predictor (UNTRAINED seeded weights: a numeric reference, not an estimate): final f = {:.4} px",
        n["final_f"].as_f64().unwrap_or(f64::NAN)
    );
    println!(
        "golden dump check: {} ({})",
        if ok { "PASS" } else { "FAIL" },
        if n["bitwise_equal_to_golden"].as_bool() == Some(true) {
            "bitwise identical"
        } else {
            "within tolerance, not bitwise"
        }
    );
    println!("files: oracle_dump.safetensors trained_dump.safetensors network_dump.safetensors overlay_oracle.png overlay_trained.png overlay_network.png summary.json");
    Ok(if ok { 0 } else { 1 })
}
