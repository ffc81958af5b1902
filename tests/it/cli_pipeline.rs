//! The `run`, `demo` and `compare` subcommands as a user calls them: exit
//! status 0 / 1 / 2, messages naming the bad input, no partial outputs.

use crate::support::Scratch;
use std::path::{Path, PathBuf};
use std::process::Command;

use focalpose::synth::demo::{demo_case, demo_mesh_path};

fn bin() -> Command {
    Command::new(crate::support::EXE)
}

fn tmpdir(name: &str) -> Scratch {
    Scratch::new(&format!("cli-{name}"))
}

fn observation(dir: &Path) -> PathBuf {
    let p = dir.join("obs.png");
    demo_case().unwrap().picture.save_png(&p).unwrap();
    p
}

fn run_args(obs: &Path) -> Vec<String> {
    let c = demo_case().unwrap();
    let b = c.bbox;
    let g = c.gt_pose;
    let pose: Vec<String> =
        g.r.iter()
            .flatten()
            .chain(g.t.iter())
            .map(|x| format!("{x:.17e}"))
            .collect();
    vec![
        "run".into(),
        "--image".into(),
        obs.display().to_string(),
        "--mesh".into(),
        demo_mesh_path().display().to_string(),
        "--box".into(),
        format!("{},{},{},{}", b.x1, b.y1, b.x2, b.y2),
        "--K".into(),
        "720,720,320,320".into(),
        "--profile".into(),
        "release".into(),
        "--mesh-points".into(),
        "mesh-vertices".into(),
        "--iterations".into(),
        "1".into(),
        "--oracle-pose".into(),
        pose.join(","),
        "--oracle-K".into(),
        "720,720,320,320".into(),
    ]
}

fn out(cmd: &mut Command) -> (i32, String, String) {
    // A freshly copied executable (the demo test's) can be busy for a
    // moment: another test's child forked while the copy's write handle was
    // open holds it until that child execs (ETXTBSY). Retry briefly.
    let mut tries = 0;
    let o = loop {
        match cmd.output() {
            Err(e) if e.kind() == std::io::ErrorKind::ExecutableFileBusy && tries < 100 => {
                tries += 1;
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            r => break r.unwrap(),
        }
    };
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn run_with_oracle_writes_dump_overlay_and_json() {
    let d = tmpdir("ok");
    let obs = observation(&d);
    let dump = d.join("run.safetensors");
    let overlay = d.join("overlay.png");
    let mut a = run_args(&obs);
    a.extend([
        "--dump".into(),
        dump.display().to_string(),
        "--overlay".into(),
        overlay.display().to_string(),
        "--json".into(),
    ]);
    let (code, stdout, stderr) = out(bin().args(&a));
    assert_eq!(code, 0, "{stderr}");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert!((v["f"].as_f64().unwrap() - 720.0).abs() < 1e-3, "{v}");
    assert_eq!(v["iterations"].as_array().unwrap().len(), 2);
    assert!(dump.exists() && overlay.exists());
    // The same command again refuses to overwrite, and leaves the files.
    let before = std::fs::read(&dump).unwrap();
    let (code, _, stderr) = out(bin().args(&a));
    assert_eq!(code, 2);
    assert!(
        stderr.contains("exists") && stderr.contains("--force"),
        "{stderr}"
    );
    assert_eq!(std::fs::read(&dump).unwrap(), before);
    // compare: identical -> 0; the demo golden is another run -> 1; garbage -> 2.
    let (code, stdout, _) =
        out(bin().args(["compare", dump.to_str().unwrap(), dump.to_str().unwrap()]));
    assert_eq!(code, 0, "{stdout}");
    let golden = focalpose::synth::demo::golden_dump_path();
    let (code, stdout, _) = out(bin().args([
        "compare",
        "--json",
        dump.to_str().unwrap(),
        golden.to_str().unwrap(),
    ]));
    assert_eq!(code, 1);
    let rep: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert!(rep["first_failure"].is_string());
    let junk = d.join("junk.safetensors");
    std::fs::write(&junk, b"not a dump").unwrap();
    let (code, _, stderr) =
        out(bin().args(["compare", junk.to_str().unwrap(), dump.to_str().unwrap()]));
    assert_eq!(code, 2);
    assert!(stderr.contains("junk.safetensors"), "{stderr}");
}

#[test]
fn run_bad_inputs_exit_2_with_a_message_and_no_output() {
    let d = tmpdir("bad");
    let obs = observation(&d);
    let dump = d.join("never.safetensors");
    let base = run_args(&obs);
    let set = |flag: &str, val: &str| -> Vec<String> {
        let mut a = base.clone();
        let i = a.iter().position(|x| x == flag).unwrap();
        a[i + 1] = val.to_string();
        a.extend(["--dump".into(), dump.display().to_string()]);
        a
    };
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            set("--image", "/nonexistent/obs.png"),
            "/nonexistent/obs.png",
        ),
        (set("--mesh", "/nonexistent/m.obj"), "/nonexistent/m.obj"),
        (set("--box", "700,700,800,800"), "outside"),
        (set("--box", "10,10,5,50"), "--box"),
        (set("--box", "1,2,nan,4"), "--box"),
        (set("--K", "720,inf,320,320"), "--K"),
        (set("--K", "-720,720,320,320"), "--K"),
        (set("--oracle-pose", "1,0,0"), "--oracle-pose"),
        (set("--iterations", "x"), "iterations"),
    ];
    for (args, needle) in cases {
        let (code, _, stderr) = out(bin().args(&args));
        assert_eq!(code, 2, "{args:?}: {stderr}");
        assert!(
            stderr.contains(needle),
            "{args:?}: stderr {stderr:?} lacks {needle:?}"
        );
        assert!(!dump.exists(), "{args:?} left an output");
    }
    // An image file that is not an image.
    let fake = d.join("fake.png");
    std::fs::write(&fake, b"\x89PNG garbage").unwrap();
    let (code, _, stderr) = out(bin().args(set("--image", fake.to_str().unwrap())));
    assert_eq!(code, 2);
    assert!(stderr.contains("fake.png"), "{stderr}");
}

#[test]
fn run_rejects_weights_of_the_wrong_architecture() {
    let d = tmpdir("arch");
    let obs = observation(&d);
    let w = d.join("r18.safetensors");
    let sd = focalpose::resnet::generate_weights(
        &focalpose::resnet::ResNetConfig::resnet18().scaled(8),
        1,
    );
    sd.save_safetensors(&w).unwrap();
    let dump = d.join("never.safetensors");
    let mut a: Vec<String> = run_args(&obs);
    let i = a.iter().position(|x| x == "--oracle-pose").unwrap();
    a.drain(i..i + 4);
    a.extend(
        [
            "--coarse",
            w.to_str().unwrap(),
            "--refiner",
            w.to_str().unwrap(),
            "--dump",
            dump.to_str().unwrap(),
        ]
        .map(String::from),
    );
    let (code, _, stderr) = out(bin().args(&a));
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("error:"), "{stderr}");
    assert!(!dump.exists());
}

#[test]
fn demo_runs_and_passes_its_golden_check() {
    // As an installed binary would: a copy of the executable, run from an
    // empty folder, with its own cache folder: the demo's mesh, texture and
    // golden dump are embedded in the binary.
    let d = tmpdir("demo");
    let exe = d.join("focalpose");
    std::fs::copy(crate::support::EXE, &exe).unwrap();
    let cache = d.join("cache");
    let outdir = d.join("demo_out");
    let mut cmd = Command::new(&exe);
    cmd.current_dir(&d).env("XDG_CACHE_HOME", &cache);
    let (code, stdout, stderr) = out(cmd.args(["demo", "--out", "demo_out"]));
    assert_eq!(code, 0, "{stdout}{stderr}");
    assert!(stdout.contains("golden dump check: PASS"), "{stdout}");
    assert!(stdout.contains("UNTRAINED"), "{stdout}");
    for f in [
        "oracle_dump.safetensors",
        "network_dump.safetensors",
        "overlay_oracle.png",
        "overlay_network.png",
        "summary.json",
    ] {
        assert!(outdir.join(f).exists(), "{f}");
    }
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(outdir.join("summary.json")).unwrap())
            .unwrap();
    assert!(s["oracle"]["final"]["rotation_rad"].as_f64().unwrap() < 1e-9);
    assert!(s["oracle"]["final"]["focal_rel"].as_f64().unwrap() < 1e-12);
    assert_eq!(
        s["case"]["mesh"],
        "embedded golden/meshes/toy_chair/chair.obj"
    );
    // synth without --mesh copies the embedded chair out of the cache
    // folder, byte for byte the committed files.
    let mut cmd = Command::new(&exe);
    cmd.current_dir(&d).env("XDG_CACHE_HOME", &cache);
    let (code, stdout, stderr) = out(cmd.args(["synth", "--n", "1", "--out", "synth_out"]));
    assert_eq!(code, 0, "{stdout}{stderr}");
    let extracted: Vec<_> = std::fs::read_dir(cache.join("focalpose"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(extracted.len(), 1, "{extracted:?}");
    for f in ["chair.obj", "chair.mtl", "chair_wood.png"] {
        assert_eq!(
            std::fs::read(extracted[0].join(f)).unwrap(),
            std::fs::read(
                crate::support::root()
                    .join("golden/meshes/toy_chair")
                    .join(f)
            )
            .unwrap(),
            "{f}"
        );
    }
}
