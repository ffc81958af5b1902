//! Materials as real loaders handle them (issue 12): on every subcommand that
//! loads meshes (`render`, `run` and its `--mesh-db`, `synth`, `eval`), a
//! mesh whose OBJ names a missing MTL file, or whose MTL names a missing
//! texture, loads by default with exactly one warning naming the file and
//! renders with the material's `Kd` (else white); `--strict-materials` makes
//! it exit 2 with a message naming the file and writes nothing.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::support::{root, Scratch, EXE};

fn tmpdir(name: &str) -> Scratch {
    Scratch::new(&format!("mat-{name}"))
}

fn cli(args: &[String]) -> (i32, String, String) {
    let o = Command::new(EXE)
        .args(args)
        .current_dir(root())
        .output()
        .unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn s(v: &[&str]) -> Vec<String> {
    v.iter().map(|x| x.to_string()).collect()
}

fn with(mut a: Vec<String>, extra: &[&str]) -> Vec<String> {
    a.extend(s(extra));
    a
}

/// Exactly one warning names `file` (and only once); no error. (Other
/// warnings may be printed, e.g. the oracle-K rounding of an image that
/// is preprocessed.)
fn one_warning(err: &str, file: &str, what: &str) {
    let naming: Vec<&str> = err.lines().filter(|l| l.contains(file)).collect();
    assert_eq!(naming.len(), 1, "{what}: {err}");
    assert!(naming[0].starts_with("warning: "), "{what}: {err}");
    assert_eq!(err.matches(file).count(), 1, "{what}: {err}");
    assert!(!err.contains("error: "), "{what}: {err}");
    let material_warnings = err
        .lines()
        .filter(|l| l.contains("MTL file") || l.contains("texture"))
        .count();
    assert_eq!(material_warnings, 1, "{what}: {err}");
}

/// Exit 2, an error naming `file` and the strict policy.
fn strict_error(code: i32, err: &str, file: &str, what: &str) {
    assert_eq!(code, 2, "{what}: {err}");
    assert!(
        err.contains("error: ") && err.contains(file) && err.contains("--strict-materials"),
        "{what}: {err}"
    );
    assert!(!err.contains("panicked"), "{what}: {err}");
}

const TORUS: &str = "golden/meshes/missing_mtl/torus.obj";
/// The torus's PyBullet ground truth (golden/robust/cases.json).
const TORUS_TCO: &str = "0.962043285369873,-0.2417949140071869,0.12652230262756348,0.2417949140071869,0.5403022766113281,-0.8059830069541931,0.12652230262756348,0.8059830069541931,0.5782589912414551,-0.019999999552965164,0.009999999776482582,1.2000000476837158";
const CHAIR_TCO: &str = "0.783572,-0.058775,0.618515,0.183637,0.972946,-0.140188,-0.593543,0.223430,0.773166,0.02,-0.01,1.6";

/// The toy chair without its texture file (`chair.mtl` still names
/// `chair_wood.png`), and the same chair whose MTL has no `map_Kd`.
fn chair_without_texture(d: &Path) -> (PathBuf, PathBuf) {
    let g = root().join("golden/meshes/toy_chair");
    let obj = std::fs::read(g.join("chair.obj")).unwrap();
    let mtl = std::fs::read_to_string(g.join("chair.mtl")).unwrap();
    let a = d.join("notex");
    let b = d.join("kdonly");
    for x in [&a, &b] {
        std::fs::create_dir_all(x).unwrap();
        std::fs::write(x.join("chair.obj"), &obj).unwrap();
    }
    std::fs::write(a.join("chair.mtl"), &mtl).unwrap();
    let kd_only: String = mtl
        .lines()
        .filter(|l| !l.trim_start().starts_with("map_Kd"))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_ne!(kd_only, mtl);
    std::fs::write(b.join("chair.mtl"), kd_only).unwrap();
    (a.join("chair.obj"), b.join("chair.obj"))
}

fn render_args(mesh: &str, out: &Path) -> Vec<String> {
    s(&[
        "render",
        "--mesh",
        mesh,
        "--K",
        "500,500,200,150",
        "--pose",
        "0.8,0,0.6,0,1,0,-0.6,0,0.8,0,0,1.3",
        "--size",
        "300x400",
        "-o",
        &out.display().to_string(),
    ])
}

#[test]
fn render_missing_mtl_renders_white_and_strict_fails() {
    let d = tmpdir("render_mtl");
    let out = d.join("torus.png");
    let (code, _, err) = cli(&render_args(TORUS, &out));
    assert_eq!(code, 0, "{err}");
    one_warning(&err, "gone.mtl", "render");
    assert!(err.contains("white"), "{err}");
    // White: the same bytes as the torus without its `mtllib` line.
    let text = std::fs::read_to_string(root().join(TORUS)).unwrap();
    assert!(text.contains("mtllib gone.mtl"));
    let plain = d.join("plain.obj");
    std::fs::write(&plain, text.replace("mtllib gone.mtl\n", "")).unwrap();
    let out2 = d.join("plain.png");
    let (code, _, err) = cli(&render_args(&plain.display().to_string(), &out2));
    assert_eq!(code, 0, "{err}");
    assert!(err.is_empty(), "{err}");
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&out2).unwrap());
    // Strict: exit 2 naming the file, no output.
    let out3 = d.join("strict.png");
    let (code, _, err) = cli(&with(render_args(TORUS, &out3), &["--strict-materials"]));
    strict_error(code, &err, "gone.mtl", "render --strict-materials");
    assert!(!out3.exists());
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn render_missing_texture_renders_kd_and_strict_fails() {
    let d = tmpdir("render_tex");
    let (notex, kdonly) = chair_without_texture(&d);
    let out = d.join("notex.png");
    let (code, _, err) = cli(&render_args(&notex.display().to_string(), &out));
    assert_eq!(code, 0, "{err}");
    one_warning(&err, "chair_wood.png", "render");
    assert!(err.contains("its Kd (0.8, 0.6, 0.4)"), "{err}");
    // Kd: the same bytes as the chair whose MTL has no map_Kd.
    let out2 = d.join("kdonly.png");
    let (code, _, err) = cli(&render_args(&kdonly.display().to_string(), &out2));
    assert_eq!(code, 0, "{err}");
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&out2).unwrap());
    // ... and not the textured chair's.
    let out3 = d.join("textured.png");
    let (code, _, _) = cli(&render_args("golden/meshes/toy_chair/chair.obj", &out3));
    assert_eq!(code, 0);
    assert_ne!(std::fs::read(&out).unwrap(), std::fs::read(&out3).unwrap());
    let out4 = d.join("strict.png");
    let (code, _, err) = cli(&with(
        render_args(&notex.display().to_string(), &out4),
        &["--strict-materials"],
    ));
    strict_error(code, &err, "chair_wood.png", "render --strict-materials");
    assert!(!out4.exists());
    let _ = std::fs::remove_dir_all(&d);
}

/// `run` on the PyBullet render of the torus (golden/robust), the oracle
/// towards its ground truth.
fn torus_run(dump: &Path) -> Vec<String> {
    s(&[
        "run",
        "--image",
        "golden/robust/torus.png",
        "--mesh",
        TORUS,
        "--box",
        "90,71,288,250",
        "--K",
        "600,600,200,150",
        "--oracle-pose",
        TORUS_TCO,
        "--oracle-K",
        "500,500,200,150",
        "--mesh-points",
        "mesh-vertices",
        "--iterations",
        "2",
        "--dump",
        &dump.display().to_string(),
    ])
}

#[test]
fn run_missing_mtl_loads_and_strict_fails() {
    let d = tmpdir("run");
    let dump = d.join("a.safetensors");
    let (code, _, err) = cli(&torus_run(&dump));
    assert_eq!(code, 0, "{err}");
    one_warning(&err, "gone.mtl", "run");
    assert!(dump.is_file());
    let dump2 = d.join("b.safetensors");
    let (code, out, err) = cli(&with(torus_run(&dump2), &["--strict-materials"]));
    strict_error(code, &err, "gone.mtl", "run --strict-materials");
    assert!(out.is_empty());
    assert!(!dump2.exists());
    let _ = std::fs::remove_dir_all(&d);
}

/// A release-profile oracle run (as the README's) in the database listed
/// in `list` (release-trimesh points padded over it).
fn db_run(list: &Path, mesh: &str, image: &str, bbox: &str, tco: &str, k: &str) -> Vec<String> {
    s(&[
        "run",
        "--image",
        image,
        "--mesh",
        mesh,
        "--box",
        bbox,
        "--K",
        "600,600,200,150",
        "--profile",
        "release",
        "--mesh-db",
        &list.display().to_string(),
        "--iterations",
        "1",
        "--oracle-pose",
        tco,
        "--oracle-K",
        k,
    ])
}

#[test]
fn run_mesh_db_members_follow_the_material_policy() {
    let d = tmpdir("meshdb");
    let list = d.join("db.txt");
    // The README's pair database (the chair alone has fewer points than
    // the release's 2000-point sample) and the torus.
    let chair = root().join("golden/meshes/toy_chair/chair.obj");
    let car = root().join("golden/torch_reference/inputs/toycar.obj");
    let torus = root().join(TORUS);
    let names = [&chair, &car, &torus].map(|p| p.display().to_string());
    std::fs::write(&list, names.join("\n") + "\n").unwrap();
    let img = "golden/robust/chair.png";
    let bbox = "90,0,324,286";
    // The chair's run reads the torus only for its points: one warning.
    let a = db_run(
        &list,
        "golden/meshes/toy_chair/chair.obj",
        img,
        bbox,
        CHAIR_TCO,
        "520,520,200,150",
    );
    let (code, _, err) = cli(&a);
    assert_eq!(code, 0, "{err}");
    one_warning(&err, "gone.mtl", "run --mesh-db");
    let (code, _, err) = cli(&with(a, &["--strict-materials"]));
    strict_error(code, &err, "gone.mtl", "run --mesh-db --strict-materials");
    // The torus's own run in that database: still one warning (its mesh is
    // loaded for rendering and read for the database's points).
    let a = db_run(
        &list,
        TORUS,
        "golden/robust/torus.png",
        "90,71,288,250",
        TORUS_TCO,
        "500,500,200,150",
    );
    let (code, _, err) = cli(&a);
    assert_eq!(code, 0, "{err}");
    one_warning(&err, "gone.mtl", "run --mesh TORUS --mesh-db");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn synth_missing_texture_loads_and_strict_fails() {
    let d = tmpdir("synth");
    let (notex, _) = chair_without_texture(&d);
    let mesh = format!("{}:chair:notex", notex.display());
    let out = d.join("ds");
    let a = s(&[
        "synth",
        "--mesh",
        &mesh,
        "--n",
        "1",
        "--out",
        &out.display().to_string(),
    ]);
    let (code, _, err) = cli(&with(a.clone(), &["--strict-materials"]));
    strict_error(code, &err, "chair_wood.png", "synth --strict-materials");
    assert!(!out.exists());
    let (code, _, err) = cli(&a);
    assert_eq!(code, 0, "{err}");
    one_warning(&err, "chair_wood.png", "synth");
    let m = out.join("model/chair/notex");
    assert!(m.join("chair.mtl").is_file());
    assert!(!m.join("chair_wood.png").exists());
    let _ = std::fs::remove_dir_all(&d);
}

/// A copy of golden/datasets/pix3d_mini (every file) under `d`.
fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let p = e.path();
        if p.is_dir() {
            copy_tree(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

#[test]
fn eval_missing_mtl_loads_and_strict_fails() {
    let d = tmpdir("eval");
    let ds = d.join("pix3d");
    copy_tree(&root().join("golden/datasets/pix3d_mini"), &ds);
    std::fs::remove_file(ds.join("model/sofa/snowman/snowman.mtl")).unwrap();
    let out = d.join("out");
    let a = s(&[
        "eval",
        "--pix3d",
        &ds.display().to_string(),
        "--predictor",
        "oracle",
        // The meshes are under the release's 2000 points.
        "--mesh-points",
        "mesh-vertices",
        "--quiet",
        "--out",
        &out.display().to_string(),
    ]);
    let (code, _, err) = cli(&with(a.clone(), &["--strict-materials"]));
    strict_error(code, &err, "snowman.mtl", "eval --strict-materials");
    assert!(!out.exists());
    let (code, _, err) = cli(&a);
    assert_eq!(code, 0, "{err}");
    one_warning(&err, "snowman.mtl", "eval");
    // Every image scored, the white snowman's too.
    let csv = std::fs::read_to_string(out.join("errors.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 5, "{csv}");
    assert!(csv.contains("img/sofa/0001.png"), "{csv}");
    let _ = std::fs::remove_dir_all(&d);
}
