//! Every command in README.md's ```sh blocks, run exactly as written
//! (issue 12, item 5). Commands run in order in one scratch folder whose
//! `golden` is a link to the repository's, so relative paths to committed
//! files work and outputs stay out of the tree. `focalpose` and `cargo run
//! --release --` are the binary under test. A comment line `# exits N`
//! before a command sets its expected exit status (default 0). Blocks whose
//! first line starts with `# needs your data` are not run: their commands
//! must be exactly [`NEEDS_USER_DATA`], each naming a file the repository
//! does not have. `cargo test` itself is listed in [`NOT_RUN`].

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use crate::support::{root, EXE};

/// Commands of the `# needs your data` blocks (joined lines, comments
/// removed), in README order.
const NEEDS_USER_DATA: &[&str] = &[
    "focalpose run --image photo.jpg --mesh chair.obj --box 120,80,460,600 --profile release --dataset pix3d --coarse pix3d-chair-coarse-F05p-disent--cvpr2022/checkpoint.pth.tar --refiner pix3d-chair-refine-F05p-disent--cvpr2022/checkpoint.pth.tar --overlay overlay.png --dump run.safetensors --json",
    "focalpose eval --pix3d /data/pix3d --classes chair --test-list pix3d_test_list.txt --predictor network --coarse coarse.pth.tar --refiner refine.pth.tar --out eval_pix3d",
    "focalpose eval --cars stanfordcars3d.jsonl --cars-root /data/cars --meshes /data/cars/models --out eval_cars",
    "focalpose eval --pix3d /data/pix3d --predictions preds.jsonl --out scored",
    "focalpose eval --pix3d /data/pix3d --shard 3/16 --out shard3",
    "focalpose eval --merge shard0 shard1 shard2 shard3 --out merged",
];

/// Commands in runnable blocks that the test does not run, with the reason.
const NOT_RUN: &[(&str, &str)] = &[("cargo test --release", "the suite this test is part of")];

struct Cmd {
    line: String,
    exit: i32,
    user_data: bool,
}

fn commands(readme: &str) -> Vec<Cmd> {
    let mut out = Vec::new();
    let mut in_block = false;
    let mut first_line = false;
    let mut user_data = false;
    let mut exit = 0;
    let mut pending = String::new();
    for raw in readme.lines() {
        let t = raw.trim();
        if !in_block {
            if t == "```sh" {
                in_block = true;
                first_line = true;
                user_data = false;
            }
            continue;
        }
        if t == "```" {
            assert!(
                pending.is_empty(),
                "README: a command ends with '\\': {pending}"
            );
            in_block = false;
            continue;
        }
        if first_line {
            user_data = t.starts_with("# needs your data");
            first_line = false;
        }
        if t.starts_with('#') {
            if let Some(n) = t.strip_prefix("# exits ") {
                exit = n.trim().parse().expect("# exits N");
            }
            continue;
        }
        if t.is_empty() {
            continue;
        }
        // A trailing comment: `#` after whitespace.
        let body = match t.find(" #") {
            Some(i) => t[..i].trim_end(),
            None => t,
        };
        if let Some(cont) = body.strip_suffix('\\') {
            pending.push_str(cont.trim());
            pending.push(' ');
            continue;
        }
        pending.push_str(body);
        out.push(Cmd {
            line: std::mem::take(&mut pending)
                .split_whitespace()
                .collect::<Vec<_>>()
                .join(" "),
            exit,
            user_data,
        });
        exit = 0;
    }
    assert!(!in_block, "README: unterminated ```sh block");
    out
}

#[test]
fn every_readme_command_runs_as_written() {
    let start = Instant::now();
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let cmds = commands(&readme);
    let user: Vec<&str> = cmds
        .iter()
        .filter(|c| c.user_data)
        .map(|c| c.line.as_str())
        .collect();
    assert_eq!(
        user, NEEDS_USER_DATA,
        "the `# needs your data` commands changed"
    );
    for c in &user {
        // Each names at least one file the repository does not have.
        let missing = c
            .split_whitespace()
            .skip(2)
            .any(|w| !w.starts_with('-') && w.contains(['.', '/']) && !root().join(w).exists())
            || c.contains("--merge");
        assert!(
            missing,
            "{c}: every path exists in the repository; run it instead"
        );
    }
    let dir = crate::support::Scratch::new("readme");
    #[cfg(unix)]
    std::os::unix::fs::symlink(root().join("golden"), dir.join("golden")).unwrap();
    let mut ran = 0;
    for c in cmds.iter().filter(|c| !c.user_data) {
        if let Some((_, why)) = NOT_RUN.iter().find(|(l, _)| *l == c.line) {
            eprintln!("not run ({why}): {}", c.line);
            continue;
        }
        let words: Vec<&str> = c.line.split_whitespace().collect();
        let args: &[&str] = match words.as_slice() {
            ["focalpose", rest @ ..] => rest,
            ["cargo", "run", "--release", "--", rest @ ..] => rest,
            _ => panic!(
                "README command neither focalpose nor listed in NOT_RUN: {}",
                c.line
            ),
        };
        let o = Command::new(EXE)
            .args(args)
            .current_dir(&dir)
            .output()
            .unwrap();
        let code = o.status.code().unwrap_or(-1);
        assert_eq!(
            code,
            c.exit,
            "README command `{}`:\n{}{}",
            c.line,
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        ran += 1;
    }
    assert!(ran >= 10, "only {ran} README commands ran");
    // What the commands promise.
    for f in [
        "demo_out/summary.json",
        "run.safetensors",
        "overlay.png",
        "replay.safetensors",
        "report_dir/index.html",
        "render.png",
        "y.safetensors",
        "net.safetensors",
        "eval_oracle/table.md",
        "eval_noisy/plots",
        "synth_ds/pix3d.json",
        "eval_pix3d/errors.csv",
    ] {
        assert!(Path::new(&dir.join(f)).exists(), "{f} not written");
    }
    let elapsed = start.elapsed();
    assert!(
        elapsed < Duration::from_secs(60),
        "README commands took {elapsed:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
