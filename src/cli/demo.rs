//! `focalpose demo`: the embedded default case (see [`crate::synth::demo`]).

use std::path::PathBuf;

use crate::pipeline::DumpLevel;
use crate::synth::demo::{golden_dump_path, network_run, run_demo};
use crate::Result;

/// Run the embedded demo: oracle and (untrained) network predictor on a
/// committed mesh; writes dumps, overlays and a summary, and checks the
/// network dump against the committed golden dump.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Output folder.
    #[arg(long, default_value = "demo_out")]
    pub out: PathBuf,
    /// Regenerate the committed golden dump instead (maintainers only).
    #[arg(long)]
    pub write_golden: bool,
}

/// Run; exit status 0 when the golden check passes, 1 when it does not.
pub fn run(args: DemoArgs) -> Result<i32> {
    if args.write_golden {
        let case = crate::synth::demo::demo_case()?;
        let r = network_run(&case, DumpLevel::Geometry)?;
        let path = golden_dump_path();
        r.dump.write(&path)?;
        println!("wrote {}", path.display());
        return Ok(0);
    }
    let (summary, ok) = run_demo(&args.out)?;
    let o = &summary["oracle"]["final"];
    let n = &summary["network_untrained"];
    println!("demo written to {}", args.out.display());
    println!(
        "oracle predictor (release profile, 1 coarse + 15 refiner): rotation error {:.3e} rad, translation error {:.3e}, focal error {:.3e}",
        o["rotation_rad"].as_f64().unwrap_or(f64::NAN),
        o["translation_rel"].as_f64().unwrap_or(f64::NAN),
        o["focal_rel"].as_f64().unwrap_or(f64::NAN)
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
    println!("files: oracle_dump.safetensors network_dump.safetensors overlay_oracle.png overlay_network.png summary.json");
    Ok(if ok { 0 } else { 1 })
}
