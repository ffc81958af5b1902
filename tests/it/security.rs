//! Issue 13, reproduced from the user's side (the CLI): one test per
//! numbered defect, each failing before the fix. Every hostile run must
//! exit 2 (bad input) or 1 (a check failed) with a message naming the
//! problem, never panic, and leave no partial output.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use crate::support::{root, Scratch, EXE};

fn scratch(name: &str) -> Scratch {
    Scratch::new(&format!("sec-{name}"))
}

fn fp(args: &[&str]) -> Output {
    Command::new(EXE).args(args).output().unwrap()
}

fn fp_env(args: &[&str], env: (&str, &str)) -> Output {
    Command::new(EXE)
        .args(args)
        .env(env.0, env.1)
        .output()
        .unwrap()
}

fn err(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Exit status `code` and a message holding every word of `needles`.
fn expect(o: &Output, code: i32, needles: &[&str]) {
    let e = err(o);
    assert_eq!(o.status.code(), Some(code), "stderr: {e}");
    assert!(!e.contains("panicked"), "{e}");
    for n in needles {
        assert!(
            e.contains(n) || String::from_utf8_lossy(&o.stdout).contains(n),
            "{n:?} not in: {e}"
        );
    }
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Files under `d` (recursive, relative), sorted.
fn files(d: &Path) -> Vec<String> {
    fn walk(b: &Path, d: &Path, out: &mut Vec<String>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(b, &p, out);
            } else {
                out.push(p.strip_prefix(b).unwrap().display().to_string());
            }
        }
    }
    let mut v = Vec::new();
    if d.exists() {
        walk(d, d, &mut v);
    }
    v.sort();
    v
}

/// A geometry-level dump of a few oracle tensors.
fn write_dump(path: &Path, names: &[&str]) {
    let mut d = focalpose::dump::Dump::new();
    for n in names {
        d.push(n, &[2], vec![1.0f64, 2.0]);
    }
    d.write(path).unwrap();
}

// 1. compare never passes vacuously.
#[test]
fn d1_compare_fails_on_empty_disjoint_or_incomplete_dumps() {
    let d = scratch("d1");
    let (empty, other, reference, partial) = (
        d.join("empty.safetensors"),
        d.join("other.safetensors"),
        d.join("ref.safetensors"),
        d.join("partial.safetensors"),
    );
    write_dump(&empty, &[]);
    write_dump(&other, &["port/tco", "port/k"]);
    write_dump(&reference, &["init/TCO", "init/K", "iter01/TCO_out"]);
    write_dump(&partial, &["init/TCO", "init/K"]);
    for a in [&empty, &other] {
        for extra in [&[][..], &["--exact"][..]] {
            let mut args = vec!["compare", s(a), s(&reference)];
            args.extend_from_slice(extra);
            expect(&fp(&args), 1, &["share no tensor"]);
        }
    }
    // A reference tensor at A's level missing from A: both lists printed.
    let o = fp(&["compare", s(&partial), s(&reference)]);
    expect(&o, 1, &["iter01/TCO_out", "missing"]);
    // Opted out by pattern: passes.
    let o = fp(&[
        "compare",
        s(&partial),
        s(&reference),
        "--allow-missing",
        "iter*/TCO_out",
    ]);
    expect(&o, 0, &["within tolerance"]);
    // --json carries the missing and extra names.
    let o = fp(&["compare", s(&other), s(&reference), "--json"]);
    assert_eq!(o.status.code(), Some(1));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["missing"].as_array().unwrap().len(), 3, "{v}");
    assert_eq!(v["extra"], serde_json::json!(["port/tco", "port/k"]));
    // The same dump against itself still passes.
    expect(&fp(&["compare", s(&reference), s(&reference)]), 0, &[]);
    let _ = std::fs::remove_dir_all(&d);
}

fn render_args(out: &str) -> Vec<&str> {
    vec![
        "render",
        "--mesh",
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/golden/meshes/toy_chair/chair.obj"
        ),
        "--K",
        "100,100,32,24",
        "--pose",
        "1,0,0,0,-1,0,0,0,-1,0,0,2",
        "--size",
        "48x64",
        "-o",
        out,
    ]
}

// 2. A planted symlink or a device as the output is refused.
#[cfg(unix)]
#[test]
fn d2_symlink_and_device_outputs_are_refused() {
    let d = scratch("d2");
    let victim = d.join("victim");
    std::fs::write(&victim, b"keep").unwrap();
    let link = d.join("r.png");
    std::os::unix::fs::symlink(&victim, &link).unwrap();
    for force in [false, true] {
        let mut a = render_args(s(&link));
        if force {
            a.push("--force");
        }
        expect(&fp(&a), 2, &["symbolic link"]);
    }
    assert_eq!(std::fs::read(&victim).unwrap(), b"keep");
    // /dev/null stays a device, even with --force.
    let mut a = render_args("/dev/null");
    a.push("--force");
    expect(&fp(&a), 2, &["character device"]);
    use std::os::unix::fs::FileTypeExt;
    assert!(std::fs::metadata("/dev/null")
        .unwrap()
        .file_type()
        .is_char_device());
    // No temporary file left next to the planted link.
    assert_eq!(files(&d), vec!["r.png".to_string(), "victim".to_string()]);
    let _ = std::fs::remove_dir_all(&d);
}

// 3. Counts over the limits are refused before anything is allocated.
#[test]
fn d3_huge_counts_are_refused_at_once() {
    let d = scratch("d3");
    let out = d.join("o");
    let t0 = std::time::Instant::now();
    expect(
        &fp(&["synth", "--n", "1000000000", "--out", s(&out)]),
        2,
        &["synth --n", "100000"],
    );
    expect(
        &fp(&["eval", "--demo", "1000000000", "--out", s(&out)]),
        2,
        &["eval --demo N"],
    );
    expect(
        &fp(&[
            "eval",
            "--demo",
            "1",
            "--iterations",
            "1000000000",
            "--out",
            s(&out),
        ]),
        2,
        &["--iterations", "1000"],
    );
    // The limits are configurable.
    expect(
        &fp_env(
            &["synth", "--n", "3", "--out", s(&out)],
            ("FOCALPOSE_LIMITS", "max_synth_scenes=2"),
        ),
        2,
        &["synth --n"],
    );
    assert!(t0.elapsed().as_secs() < 20, "{:?}", t0.elapsed());
    assert!(!out.exists());
    let _ = std::fs::remove_dir_all(&d);
}

// 4. Devices and FIFOs are refused from their metadata, never read.
#[cfg(unix)]
#[test]
fn d4_devices_and_fifos_are_not_read() {
    let d = scratch("d4");
    let fifo = d.join("fifo");
    let st = Command::new("mkfifo").arg(&fifo).status().unwrap();
    assert!(st.success());
    let out = d.join("o");
    for bad in ["/dev/zero", s(&fifo)] {
        expect(
            &fp(&["eval", "--quiet", "--predictions", bad, "--out", s(&out)]),
            2,
            &[bad],
        );
        expect(&fp(&["compare", bad, bad]), 2, &[bad]);
        let pix = d.join("pix");
        std::fs::create_dir_all(&pix).unwrap();
        let json = pix.join("pix3d.json");
        let _ = std::fs::remove_file(&json);
        std::os::unix::fs::symlink(bad, &json).unwrap();
        expect(
            &fp(&["eval", "--quiet", "--pix3d", s(&pix), "--out", s(&out)]),
            2,
            &["pix3d.json"],
        );
    }
    // eval --merge reads meta.json through the bounded reader.
    let shard = d.join("shard");
    std::fs::create_dir_all(&shard).unwrap();
    std::os::unix::fs::symlink("/dev/zero", shard.join("meta.json")).unwrap();
    expect(
        &fp(&["eval", "--merge", s(&shard), "--out", s(&out)]),
        2,
        &["meta.json", "character device"],
    );
    // ... and applies max_json_bytes to it.
    let big = d.join("big");
    std::fs::create_dir_all(&big).unwrap();
    std::fs::write(big.join("meta.json"), vec![b' '; 4096]).unwrap();
    expect(
        &fp_env(
            &["eval", "--merge", s(&big), "--out", s(&out)],
            ("FOCALPOSE_LIMITS", "max_json_bytes=1000"),
        ),
        2,
        &["meta.json", "exceeds the limit"],
    );
    // Every JSON reader is bounded by max_json_bytes (a parsed value takes
    // up to ~16x its text), before parsing.
    let pj = d.join("pj");
    std::fs::create_dir_all(&pj).unwrap();
    std::fs::write(pj.join("pix3d.json"), format!("[{}0]", "0,".repeat(2000))).unwrap();
    std::fs::write(d.join("pred.jsonl"), "{}\n".repeat(1000)).unwrap();
    for args in [
        vec!["eval", "--quiet", "--pix3d", s(&pj), "--out", s(&out)],
        vec![
            "eval",
            "--pix3d",
            s(&pj),
            "--predictions",
            s(&d.join("pred.jsonl")),
            "--out",
            s(&out),
        ],
    ] {
        let o = fp_env(&args, ("FOCALPOSE_LIMITS", "max_json_bytes=1000"));
        expect(&o, 2, &["exceeds the limit", "1000"]);
        assert!(
            err(&o).contains("pix3d.json") || err(&o).contains("pred.jsonl"),
            "{}",
            err(&o)
        );
    }
    // A checkpoint whose storages inflate past max_checkpoint_bytes (a zip
    // may compress gigabytes of zeros into kilobytes) is refused before the
    // storage that crosses it is inflated.
    let ck = root().join("golden/resnet/r50_div16.pth.tar");
    let o = fp_env(
        &[
            "forward",
            "--weights",
            s(&ck),
            "--width-divisor",
            "16",
            "--input",
            s(&root().join("golden/robust/forward_input.safetensors")),
            "-o",
            s(&d.join("y.safetensors")),
        ],
        ("FOCALPOSE_LIMITS", "max_checkpoint_bytes=100000"),
    );
    expect(
        &o,
        2,
        &["total bytes of the checkpoint's storages", "100000"],
    );
    assert!(!d.join("y.safetensors").exists());
    assert!(!out.exists());
    let _ = std::fs::remove_dir_all(&d);
}

// 5. Sizes inside the old limits that took gigabytes are now refused.
#[test]
fn d5_large_sizes_are_bounded() {
    let d = scratch("d5");
    let out = d.join("r.png");
    let mut a = render_args(s(&out));
    let i = a.iter().position(|x| *x == "48x64").unwrap();
    a[i] = "8192x8192";
    expect(&fp(&a), 2, &["--size", "16777216"]);
    expect(
        &fp(&[
            "eval",
            "--demo",
            "1",
            "--net-size",
            "8192x8192",
            "--out",
            s(&d.join("o")),
        ]),
        2,
        &["--net-size"],
    );
    assert!(files(&d).is_empty(), "{:?}", files(&d));
    let _ = std::fs::remove_dir_all(&d);
}

// 6. Names that become paths cannot leave --out.
#[test]
fn d6_traversal_names_are_refused() {
    let d = scratch("d6");
    let out = d.join("a/b/out");
    let chair = root().join("golden/meshes/toy_chair/chair.obj");
    for spec in [
        format!("{}:chair:../../../escape", chair.display()),
        format!("{}:../chair:x", chair.display()),
        format!("{}:chair:/abs", chair.display()),
        format!("{}:chair:..", chair.display()),
    ] {
        expect(
            &fp(&["synth", "--n", "1", "--mesh", &spec, "--out", s(&out)]),
            2,
            &["--mesh", "a name may not"],
        );
    }
    assert!(files(&d).is_empty(), "{:?}", files(&d));
    // A dataset whose entries point outside its root.
    let pix = d.join("pix");
    std::fs::create_dir_all(&pix).unwrap();
    let entry = serde_json::json!([{
        "img": "../../../../etc/passwd", "category": "chair", "img_size": [64, 48],
        "focal_length": 35.0, "rot_mat": [[1,0,0],[0,1,0],[0,0,1]], "trans_mat": [0,0,2],
        "bbox": [1, 1, 10, 10], "mask": "mask/chair/0.png", "model": "model/chair/x/model.obj",
        "occluded": false, "truncated": false, "slightly_occluded": false
    }]);
    std::fs::write(pix.join("pix3d.json"), entry.to_string()).unwrap();
    expect(
        &fp(&[
            "eval",
            "--quiet",
            "--pix3d",
            s(&pix),
            "--out",
            s(&d.join("o")),
        ]),
        2,
        &["img", "dataset root"],
    );
    let _ = std::fs::remove_dir_all(&d);
}

// 6 (fuzz seeds). The traversal seeds of the dataset corpus are refused,
// naming the key.
#[test]
fn d6_traversal_seeds_are_refused_by_the_readers() {
    let dir = root().join("fuzz/corpus/dataset");
    let pix = std::fs::read_to_string(dir.join("seed_pix3d_traversal")).unwrap();
    let e = focalpose::eval::datasets::pix3d::parse(Path::new("r"), &pix, "p.json", &[], None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("key 'img'") && e.contains("dataset root"), "{e}");
    let cars = std::fs::read_to_string(dir.join("seed_cars_traversal")).unwrap();
    let e = focalpose::eval::datasets::cars::parse(Path::new("r"), &cars, "c.jsonl", "cars")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("key 'model_id'") && e.contains("separator"),
        "{e}"
    );
}

// 7. No silent overwrite: inputs, outputs given twice, stale folders.
#[test]
fn d7_no_silent_overwrite_and_no_stale_files() {
    let d = scratch("d7");
    let w = root().join("golden/resnet/r50_div16.pth.tar");
    let input = d.join("in.safetensors");
    std::fs::write(&input, b"not a tensor file").unwrap();
    for force in [false, true] {
        let mut a = vec![
            "forward",
            "--weights",
            s(&w),
            "--input",
            s(&input),
            "-o",
            s(&input),
            "--width-divisor",
            "16",
        ];
        if force {
            a.push("--force");
        }
        expect(&fp(&a), 2, &["input"]);
    }
    assert_eq!(std::fs::read(&input).unwrap(), b"not a tensor file");
    let existing = d.join("exists.safetensors");
    std::fs::write(&existing, b"keep").unwrap();
    expect(
        &fp(&[
            "forward",
            "--weights",
            s(&w),
            "--input",
            s(&input),
            "-o",
            s(&existing),
        ]),
        2,
        &["--force"],
    );
    assert_eq!(std::fs::read(&existing).unwrap(), b"keep");
    // render: one output given twice.
    let r = d.join("r.png");
    let mut a = render_args(s(&r));
    a.extend(["--mask", s(&r)]);
    expect(&fp(&a), 2, &["same file"]);
    // synth: a larger run, then a smaller one over it with --force: only
    // the smaller run's files remain; without --force it is refused.
    let out = d.join("ds");
    expect(&fp(&["synth", "--n", "3", "--out", s(&out)]), 0, &[]);
    let before = files(&out);
    assert!(
        before.contains(&"img/chair/0002.png".to_string()),
        "{before:?}"
    );
    expect(
        &fp(&["synth", "--n", "1", "--out", s(&out)]),
        2,
        &["not empty", "--force"],
    );
    assert_eq!(files(&out), before);
    expect(
        &fp(&["synth", "--n", "1", "--out", s(&out), "--force"]),
        0,
        &[],
    );
    let after = files(&out);
    assert!(
        after.contains(&"img/chair/0000.png".to_string()),
        "{after:?}"
    );
    assert!(
        !after
            .iter()
            .any(|f| f.contains("0001") || f.contains("0002")),
        "{after:?}"
    );
    // A folder holding a file focalpose did not write is never cleared.
    std::fs::write(out.join("precious.txt"), b"mine").unwrap();
    expect(
        &fp(&["synth", "--n", "1", "--out", s(&out), "--force"]),
        2,
        &["precious.txt"],
    );
    assert_eq!(std::fs::read(out.join("precious.txt")).unwrap(), b"mine");
    // Nor is a folder without a manifest.
    let foreign = d.join("foreign");
    std::fs::create_dir_all(&foreign).unwrap();
    std::fs::write(foreign.join("a"), b"a").unwrap();
    expect(
        &fp(&["synth", "--n", "1", "--out", s(&foreign), "--force"]),
        2,
        &["manifest"],
    );
    assert_eq!(files(&foreign), vec!["a".to_string()]);
    // compare --report: a non-empty folder that is no earlier report is
    // refused; a report replaces an earlier one with --force.
    let dump = d.join("dump.safetensors");
    write_dump(&dump, &["init/TCO"]);
    let rep = d.join("rep");
    expect(
        &fp(&["compare", s(&dump), s(&dump), "--report", s(&rep)]),
        0,
        &[],
    );
    assert!(rep.join("index.html").exists());
    expect(
        &fp(&["compare", s(&dump), s(&dump), "--report", s(&rep)]),
        2,
        &["--force"],
    );
    expect(
        &fp(&[
            "compare",
            s(&dump),
            s(&dump),
            "--report",
            s(&rep),
            "--force",
        ]),
        0,
        &[],
    );
    expect(
        &fp(&[
            "compare",
            s(&dump),
            s(&dump),
            "--report",
            s(&foreign),
            "--force",
        ]),
        2,
        &["manifest"],
    );
    // eval: the output folder may not be its dataset.
    expect(
        &fp(&[
            "eval",
            "--quiet",
            "--pix3d",
            s(&out),
            "--out",
            s(&out),
            "--force",
        ]),
        2,
        &["input"],
    );
    let _ = std::fs::remove_dir_all(&d);
}

// 8. No partial output after an error or a signal.
#[test]
fn d8_no_partial_outputs() {
    let d = scratch("d8");
    let r = d.join("r.png");
    let mut a = render_args(s(&r));
    let depth = d.join("missing_dir/d.npy");
    a.extend(["--depth", s(&depth)]);
    expect(&fp(&a), 2, &["missing_dir"]);
    assert!(!r.exists());
    // eval: a late failure (unreadable weights, after the demo dataset was
    // written) leaves no folder and no temporary folder.
    let junk = d.join("w.pth.tar");
    std::fs::write(&junk, b"junk").unwrap();
    let out = d.join("o");
    expect(
        &fp(&[
            "eval",
            "--quiet",
            "--demo",
            "1",
            "--predictor",
            "network",
            "--coarse",
            s(&junk),
            "--refiner",
            s(&junk),
            "--out",
            s(&out),
        ]),
        2,
        &["w.pth.tar"],
    );
    assert!(
        files(&d) == vec!["w.pth.tar".to_string()],
        "{:?}",
        files(&d)
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// Entries of `d` whose name starts with `prefix`.
fn entries_with(d: &Path, prefix: &str) -> Vec<String> {
    std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(prefix))
        .collect()
}

// 8 (signals). A killed synth or eval leaves nothing, and a rerun works.
#[cfg(unix)]
#[test]
fn d8_sigterm_and_sigint_remove_temporaries_and_rerun_starts_clean() {
    let d = scratch("d8sig");
    for (cmd, sig) in [("synth", "-TERM"), ("eval", "-INT")] {
        let out = d.join(format!("{cmd}_out"));
        let mut c = Command::new(EXE);
        match cmd {
            "synth" => c.args(["synth", "--n", "400"]),
            _ => c.args(["eval", "--quiet", "--demo", "400"]),
        };
        let child = c
            .arg("--out")
            .arg(&out)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // Wait until the run is writing into its temporary folder.
        let prefix = format!(".{cmd}_out.focalpose-");
        let t0 = std::time::Instant::now();
        while entries_with(&d, &prefix).is_empty() {
            assert!(t0.elapsed().as_secs() < 60, "{cmd}: no temporary folder");
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        std::thread::sleep(std::time::Duration::from_millis(300));
        let st = Command::new("kill")
            .arg(sig)
            .arg(child.id().to_string())
            .status()
            .unwrap();
        assert!(st.success());
        let o = child.wait_with_output().unwrap();
        let e = err(&o);
        assert_eq!(o.status.code(), Some(130), "{cmd}: {e}");
        assert!(e.contains("interrupted"), "{cmd}: {e}");
        assert!(!out.exists(), "{cmd}: output folder left");
        assert!(
            entries_with(&d, &prefix).is_empty(),
            "{cmd}: temporary left"
        );
        // A rerun starts clean and completes.
        let o = match cmd {
            "synth" => fp(&["synth", "--n", "1", "--out", s(&out)]),
            _ => fp(&["eval", "--quiet", "--demo", "1", "--out", s(&out)]),
        };
        expect(&o, 0, &[]);
        assert!(out.join(".focalpose-manifest.json").exists());
    }
    let _ = std::fs::remove_dir_all(&d);
}

// 9. --write-golden takes an explicit destination.
#[test]
fn d9_write_golden_needs_a_destination() {
    expect(&fp(&["demo", "--write-golden"]), 2, &["--write-golden"]);
    let d = scratch("d9");
    let p = d.join("g.safetensors");
    expect(
        &fp(&["demo", "--write-golden", s(&p), "--out", s(&d.join("x"))]),
        2,
        &["--out"],
    );
    // An existing file is not replaced without --force.
    std::fs::write(&p, b"keep").unwrap();
    expect(&fp(&["demo", "--write-golden", s(&p)]), 2, &["--force"]);
    assert_eq!(std::fs::read(&p).unwrap(), b"keep");
    let _ = std::fs::remove_dir_all(&d);
}

// 10. Conflicting or irrelevant options are refused.
#[test]
fn d10_conflicting_options_are_refused() {
    let d = scratch("d10");
    let out = d.join("o");
    let o = s(&out);
    let p = s(&d);
    for (args, needle) in [
        (
            vec![
                "eval",
                "--predictions",
                "x.jsonl",
                "--predictor",
                "noisy",
                "--out",
                o,
            ],
            "--predictor",
        ),
        (
            vec![
                "eval",
                "--predictions",
                "x.jsonl",
                "--mesh-points",
                "mesh-vertices",
                "--out",
                o,
            ],
            "--mesh-points",
        ),
        (
            vec![
                "eval",
                "--predictions",
                "x.jsonl",
                "--net-size",
                "bogus",
                "--out",
                o,
            ],
            "--net-size",
        ),
        (
            vec!["eval", "--demo", "2", "--pix3d", p, "--out", o],
            "--pix3d",
        ),
        (
            vec!["eval", "--merge", p, "--demo", "2", "--out", o],
            "--demo",
        ),
        (vec!["eval", "--demo", "0", "--out", o], "--demo"),
        (
            vec!["eval", "--width-divisor", "0", "--out", o],
            "--width-divisor",
        ),
        (
            vec!["eval", "--predictor", "bogus", "--out", o],
            "--predictor",
        ),
        (
            vec![
                "forward",
                "--weights",
                "w",
                "--input",
                "i",
                "-o",
                o,
                "--width-divisor",
                "0",
            ],
            "--width-divisor",
        ),
        (
            vec!["compare", "a", "b", "--tol", "network=0,0,2"],
            "at most 1",
        ),
        (vec!["synth", "--n", "0", "--out", o], "--n"),
    ] {
        expect(&fp(&args), 2, &[needle]);
    }
    assert!(!out.exists());
    let _ = std::fs::remove_dir_all(&d);
}

// 11. Messages name the file and suggest the fix.
#[test]
fn d11_messages_name_the_file_and_the_fix() {
    let d = scratch("d11");
    // A directory or /dev/zero as --mesh.
    let r = d.join("r.png");
    let mut a = render_args(s(&r));
    let i = a.iter().position(|x| x.ends_with("chair.obj")).unwrap();
    let dir = s(&d).to_string();
    a[i] = &dir;
    expect(&fp(&a), 2, &["--mesh", "directory"]);
    a[i] = "/dev/zero";
    expect(&fp(&a), 2, &["--mesh", "character device"]);
    // A .pth.tar that is not a zip.
    let junk = d.join("w.pth.tar");
    std::fs::write(&junk, b"\x00\x00\x00\x00\x00\x00\x00\x00junk").unwrap();
    let input = d.join("in.safetensors");
    write_dump(&input, &["input"]);
    let out = d.join("out.safetensors");
    let o = fp(&[
        "forward",
        "--weights",
        s(&junk),
        "--input",
        s(&input),
        "-o",
        s(&out),
    ]);
    expect(&o, 2, &["w.pth.tar", "not a zip", "safetensors"]);
    // Shapes of a reduced-width checkpoint: the implied divisor.
    let w = root().join("golden/resnet/r50_div16.pth.tar");
    let o = fp(&[
        "forward",
        "--weights",
        s(&w),
        "--input",
        s(&input),
        "-o",
        s(&out),
    ]);
    expect(
        &o,
        2,
        &["r50_div16.pth.tar", "--width-divisor 16", "resnet50"],
    );
    assert!(!out.exists());
    let _ = std::fs::remove_dir_all(&d);
}

/// [`fp`] with a deadline: a reader that opened a FIFO would block in
/// `open(2)` forever, so a run still alive after 60 s is killed and fails
/// the test instead of hanging it.
fn fp_deadline(args: &[&str]) -> Output {
    let mut child = Command::new(EXE)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed().as_secs() > 60 {
            let _ = child.kill();
            let o = child.wait_with_output().unwrap();
            panic!(
                "{args:?} still running after 60 s (blocked on a FIFO?): {}",
                err(&o)
            );
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    child.wait_with_output().unwrap()
}

/// The hostile places of the matrix below: `/dev/zero` (an endless
/// device), a FIFO nobody writes (an open for reading blocks), a symlink to
/// `/dev/zero` (the type is that of the target) and a directory.
#[cfg(unix)]
fn hostile_inputs(d: &Path) -> Vec<(PathBuf, &'static str)> {
    let fifo = d.join("in_fifo");
    assert!(Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let zlink = d.join("in_zero_link");
    std::os::unix::fs::symlink("/dev/zero", &zlink).unwrap();
    let dir = d.join("in_dir");
    std::fs::create_dir_all(&dir).unwrap();
    vec![
        (PathBuf::from("/dev/zero"), "character device"),
        (fifo, "a FIFO"),
        (zlink, "character device"),
        (dir, "a directory"),
    ]
}

// 4 (matrix). Every file input of every subcommand, given as a device, a
// FIFO, a symlink to a device or a directory: exit 2 at once, naming the
// path and what it is; nothing written.
#[cfg(unix)]
#[test]
fn matrix_every_file_input_refuses_devices_fifos_and_folders() {
    let d = scratch("mx_in");
    let img = root().join("golden/torch_reference/inputs/demo_observation.png");
    let chair = root().join("golden/meshes/toy_chair/chair.obj");
    let w = root().join("golden/resnet/r50_div16.pth.tar");
    let fwd_in = root().join("golden/robust/forward_input.safetensors");
    let dump = root().join("golden/demo/network_dump.safetensors");
    let out = d.join("out");
    let o = s(&out);
    let (img, chair, w, fwd_in, dump) = (s(&img), s(&chair), s(&w), s(&fwd_in), s(&dump));
    let oracle = [
        "--oracle-pose",
        "1,0,0,0,-1,0,0,0,-1,0,0,2",
        "--oracle-K",
        "720,720,320,320",
    ];
    for (bad, kind) in hostile_inputs(&d) {
        let b = s(&bad);
        fn run<'a>(image: &'a str, mesh: &'a str) -> Vec<&'a str> {
            vec![
                "run",
                "--image",
                image,
                "--mesh",
                mesh,
                "--box",
                "188,118,482,533",
                "--K",
                "720,720,320,320",
                "--iterations",
                "1",
            ]
        }
        let mut cases: Vec<Vec<&str>> = vec![
            [run(b, chair), oracle.to_vec()].concat(),
            [run(img, b), oracle.to_vec()].concat(),
            [run(img, chair), oracle.to_vec(), vec!["--points", b]].concat(),
            [run(img, chair), vec!["--replay", b]].concat(),
        ];
        for (c, r) in [(b, w), (w, b)] {
            cases.push(
                [
                    run(img, chair),
                    vec!["--coarse", c, "--refiner", r, "--width-divisor", "16"],
                ]
                .concat(),
            );
        }
        cases.push(vec!["forward", "--weights", b, "--input", fwd_in, "-o", o]);
        cases.push(vec![
            "forward",
            "--weights",
            w,
            "--width-divisor",
            "16",
            "--input",
            b,
            "-o",
            o,
        ]);
        cases.push(vec![
            "render",
            "--mesh",
            b,
            "--K",
            "100,100,32,24",
            "--pose",
            "1,0,0,0,-1,0,0,0,-1,0,0,2",
            "--size",
            "48x64",
            "-o",
            o,
        ]);
        cases.push(vec!["compare", b, dump]);
        cases.push(vec!["compare", dump, b]);
        let spec = format!("{b}:chair");
        let spec = Box::leak(spec.into_boxed_str());
        cases.push(vec!["synth", "--n", "1", "--mesh", spec, "--out", o]);
        cases.push(vec!["eval", "--quiet", "--predictions", b, "--out", o]);
        cases.push(vec![
            "eval",
            "--quiet",
            "--cars",
            b,
            "--cars-root",
            s(&d),
            "--out",
            o,
        ]);
        cases.push(vec![
            "eval",
            "--quiet",
            "--demo",
            "1",
            "--predictor",
            "network",
            "--coarse",
            b,
            "--refiner",
            w,
            "--width-divisor",
            "16",
            "--out",
            o,
        ]);
        for a in &cases {
            let r = fp_deadline(a);
            expect(&r, 2, &[b, kind]);
        }
        assert!(!out.exists(), "{b}: {:?}", files(&d));
    }
    let _ = std::fs::remove_dir_all(&d);
}

// 4 (matrix). A mesh whose MTL file or texture is a FIFO or a symlink to
// /dev/zero: refused by name under --strict-materials (render and synth);
// by default render and synth warn and use Kd for the texture, never read
// it, and synth does not copy it.
#[cfg(unix)]
#[test]
fn matrix_mtl_and_texture_devices_and_fifos_are_not_read() {
    let d = scratch("mx_tex");
    let src = root().join("golden/meshes/toy_chair");
    for (kind, what) in [
        ("fifo", "chair_wood.png"),
        ("zero", "chair_wood.png"),
        ("fifo", "chair.mtl"),
        ("zero", "chair.mtl"),
    ] {
        let m = d.join(format!("{kind}_{what}"));
        std::fs::create_dir_all(&m).unwrap();
        for f in ["chair.obj", "chair.mtl", "chair_wood.png"] {
            std::fs::copy(src.join(f), m.join(f)).unwrap();
        }
        let target = m.join(what);
        std::fs::remove_file(&target).unwrap();
        let named = if kind == "fifo" {
            assert!(Command::new("mkfifo")
                .arg(&target)
                .status()
                .unwrap()
                .success());
            "a FIFO"
        } else {
            std::os::unix::fs::symlink("/dev/zero", &target).unwrap();
            "character device"
        };
        let obj = m.join("chair.obj");
        let r = d.join("r.png");
        let render = |extra: Option<&str>| {
            let mut a = render_args(s(&r));
            let i = a.iter().position(|x| x.ends_with("chair.obj")).unwrap();
            a[i] = s(&obj);
            a.extend(extra);
            fp_deadline(&a)
        };
        // Under --strict-materials nothing it names may be unusable.
        expect(&render(Some("--strict-materials")), 2, &[what, named]);
        assert!(!r.exists());
        let spec = format!("{}:chair", obj.display());
        let out = d.join("ds");
        expect(
            &fp_deadline(&[
                "synth",
                "--n",
                "1",
                "--mesh",
                &spec,
                "--out",
                s(&out),
                "--strict-materials",
            ]),
            2,
            &[what, named],
        );
        assert!(!out.exists());
        // By default synth renders as the loader does (the texture's Kd)
        // and does not copy the unusable texture (never opened); an MTL
        // that cannot be read stays an error.
        let sy = fp_deadline(&["synth", "--n", "1", "--mesh", &spec, "--out", s(&out)]);
        if what == "chair.mtl" {
            expect(&sy, 2, &[what, named]);
            assert!(!out.exists());
        } else {
            expect(&sy, 0, &[what]);
            let copied = files(&out);
            assert!(
                copied.iter().any(|f| f.ends_with("chair.mtl"))
                    && !copied.iter().any(|f| f.ends_with(what)),
                "{copied:?}"
            );
            std::fs::remove_dir_all(&out).unwrap();
        }
        // The default fallback covers an unusable texture (one warning
        // naming it; the file is never read), not an MTL that cannot be
        // read.
        let fb = render(None);
        if what == "chair.mtl" {
            expect(&fb, 2, &[what, named]);
            assert!(!r.exists());
        } else {
            expect(&fb, 0, &["unusable", what, named]);
            assert!(r.exists());
            std::fs::remove_file(&r).unwrap();
        }
    }
    let _ = std::fs::remove_dir_all(&d);
}

// 2 (matrix). Every output file of every subcommand, given as a device
// (/dev/null, /dev/full), a FIFO, a planted symlink or a directory: refused
// with and without --force, the device still a device, the symlink's target
// untouched, no temporary file left.
#[cfg(unix)]
#[test]
fn matrix_every_file_output_refuses_devices_fifos_and_symlink_plants() {
    use std::os::unix::fs::FileTypeExt;
    let d = scratch("mx_out");
    let img = root().join("golden/torch_reference/inputs/demo_observation.png");
    let chair = root().join("golden/meshes/toy_chair/chair.obj");
    let w = root().join("golden/resnet/r50_div16.pth.tar");
    let fwd_in = root().join("golden/robust/forward_input.safetensors");
    let (img, chair, w, fwd_in) = (s(&img), s(&chair), s(&w), s(&fwd_in));
    let victim = d.join("victim");
    std::fs::write(&victim, b"keep").unwrap();
    let ok_png = d.join("ok.png");
    let mut places: Vec<(PathBuf, &str)> = vec![
        (PathBuf::from("/dev/null"), "character device"),
        (PathBuf::from("/dev/full"), "character device"),
    ];
    for ext in ["png", "npy", "safetensors"] {
        let fifo = d.join(format!("fifo.{ext}"));
        assert!(Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success());
        places.push((fifo, "a FIFO"));
        let link = d.join(format!("plant.{ext}"));
        std::os::unix::fs::symlink(&victim, &link).unwrap();
        places.push((link, "symbolic link"));
        let dir = d.join(format!("dir.{ext}"));
        std::fs::create_dir_all(&dir).unwrap();
        places.push((dir, "a directory"));
    }
    let before = files(&d);
    for (bad, kind) in &places {
        let b = s(bad);
        let ext = bad.extension().and_then(|e| e.to_str()).unwrap_or("");
        let mut cases: Vec<Vec<&str>> = Vec::new();
        let run = [
            "run",
            "--image",
            img,
            "--mesh",
            chair,
            "--box",
            "188,118,482,533",
            "--K",
            "720,720,320,320",
            "--iterations",
            "1",
            "--oracle-pose",
            "1,0,0,0,-1,0,0,0,-1,0,0,2",
            "--oracle-K",
            "720,720,320,320",
        ];
        cases.push([&run[..], &["--dump", b]].concat());
        cases.push([&run[..], &["--overlay", b]].concat());
        cases.push(render_args(b));
        cases.push([render_args(s(&ok_png)), vec!["--mask", b]].concat());
        if ext != "png" {
            cases.push([render_args(s(&ok_png)), vec!["--depth", b]].concat());
        }
        if ext == "safetensors" {
            cases.push([render_args(s(&ok_png)), vec!["--ids", b]].concat());
        }
        cases.push(vec![
            "forward",
            "--weights",
            w,
            "--width-divisor",
            "16",
            "--input",
            fwd_in,
            "-o",
            b,
        ]);
        cases.push(vec!["demo", "--write-golden", b]);
        for a in &cases {
            for force in [false, true] {
                let mut a = a.clone();
                if force {
                    a.push("--force");
                }
                let r = fp_deadline(&a);
                // A device as --depth without a known extension is refused
                // for its extension first; the rest name what the path is.
                if b.starts_with("/dev/") && a.contains(&"--depth") {
                    expect(&r, 2, &["--depth"]);
                } else {
                    expect(&r, 2, &[b, kind]);
                }
                assert!(!ok_png.exists(), "{a:?}");
            }
        }
    }
    for dev in ["/dev/null", "/dev/full"] {
        assert!(std::fs::metadata(dev).unwrap().file_type().is_char_device());
    }
    assert_eq!(std::fs::read(&victim).unwrap(), b"keep");
    assert_eq!(files(&d), before, "temporary or partial files left");
    let _ = std::fs::remove_dir_all(&d);
}

// 2/7 (matrix). Output folders (synth/demo/eval --out, compare --report)
// that are a device, a FIFO, a planted symlink to a folder or a symlink to
// a file: refused with and without --force, the linked folder untouched.
#[cfg(unix)]
#[test]
fn matrix_output_folders_refuse_devices_fifos_and_symlink_plants() {
    let d = scratch("mx_dir");
    let target = d.join("target_dir");
    std::fs::create_dir_all(&target).unwrap();
    std::fs::write(target.join("precious"), b"keep").unwrap();
    let dplant = d.join("dir_plant");
    std::os::unix::fs::symlink(&target, &dplant).unwrap();
    let fplant = d.join("file_plant");
    std::os::unix::fs::symlink(target.join("precious"), &fplant).unwrap();
    let fifo = d.join("fifo");
    assert!(Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let dump = root().join("golden/demo/network_dump.safetensors");
    let before = files(&d);
    for bad in [
        Path::new("/dev/null"),
        fifo.as_path(),
        dplant.as_path(),
        fplant.as_path(),
    ] {
        let b = s(bad);
        for force in [false, true] {
            for mut a in [
                vec!["synth", "--n", "1", "--out", b],
                vec!["demo", "--out", b],
                vec![
                    "eval",
                    "--quiet",
                    "--demo",
                    "1",
                    "--iterations",
                    "1",
                    "--out",
                    b,
                ],
                vec!["compare", s(&dump), s(&dump), "--report", b],
            ] {
                if force {
                    a.push("--force");
                }
                expect(&fp_deadline(&a), 2, &[b, "not a folder"]);
            }
        }
    }
    assert_eq!(std::fs::read(target.join("precious")).unwrap(), b"keep");
    assert_eq!(files(&d), before);
    let _ = std::fs::remove_dir_all(&d);
}
