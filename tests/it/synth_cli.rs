//! `focalpose synth`: SPEC 8 scenes from the seeded samplers, rendered into
//! a Pix3D-format dataset; same seed gives the same bytes, shards give the
//! full run's scenes, bad input exits 2 naming the problem.

use std::path::{Path, PathBuf};
use std::process::Command;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("focalpose_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn synth(args: &[&str], out: &Path) -> std::process::Output {
    Command::new(crate::support::EXE)
        .arg("synth")
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

fn entries(d: &Path) -> Vec<serde_json::Value> {
    serde_json::from_str::<serde_json::Value>(
        &std::fs::read_to_string(d.join("pix3d.json")).unwrap(),
    )
    .unwrap()
    .as_array()
    .unwrap()
    .clone()
}

#[test]
fn same_seed_same_bytes_and_shards() {
    let (a, b, c, s1) = (tmp("sy_a"), tmp("sy_b"), tmp("sy_c"), tmp("sy_s1"));
    assert!(synth(&["--n", "3", "--seed", "5"], &a).status.success());
    assert!(synth(&["--n", "3", "--seed", "5"], &b).status.success());
    assert!(synth(&["--n", "3", "--seed", "6"], &c).status.success());
    for f in [
        "pix3d.json",
        "img/chair/0000.png",
        "img/chair/0002.png",
        "mask/chair/0001.png",
    ] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f}"
        );
    }
    assert_ne!(
        std::fs::read(a.join("pix3d.json")).unwrap(),
        std::fs::read(c.join("pix3d.json")).unwrap()
    );
    assert!(synth(&["--n", "3", "--seed", "5", "--shard", "1/2"], &s1)
        .status
        .success());
    let (full, part) = (entries(&a), entries(&s1));
    assert_eq!(part.len(), 1);
    assert_eq!(part[0], full[1]);
    assert_eq!(
        std::fs::read(a.join("img/chair/0001.png")).unwrap(),
        std::fs::read(s1.join("img/chair/0001.png")).unwrap()
    );
    // SPEC 8: f in [200, 1000] px, object inside the 640 x 640 image.
    let ds = focalpose::eval::datasets::pix3d::load(&a, &a.join("pix3d.json"), &[], None).unwrap();
    for s in &ds.samples {
        assert!(s.k.fx >= 200.0 && s.k.fx <= 1000.0, "{}", s.k.fx);
        assert_eq!(s.image_size, (640, 640));
        assert!(s.bbox.x1 >= 0.0 && s.bbox.x2 < 640.0 && s.bbox.y2 < 640.0);
    }
    for d in [a, b, c, s1] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn bad_input_exits_2() {
    let d = tmp("sy_bad");
    let mesh = focalpose::synth::demo::demo_mesh_path();
    let o = synth(&["--mesh", &format!("{}:lamp", mesh.display())], &d);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("lamp"));
    let o = synth(&["--mesh", "/no/such.obj:chair"], &d);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("/no/such.obj"));
    let o = synth(&["--shard", "2/2"], &d);
    assert_eq!(o.status.code(), Some(2));
    let o = synth(&["--n", "0"], &d);
    assert_eq!(o.status.code(), Some(2));
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn missing_mtl_needs_texture_fallback() {
    // The torus names an MTL file that does not exist (issue 12 item 2).
    let mesh = format!(
        "{}:chair:torus",
        crate::support::root()
            .join("golden/meshes/missing_mtl/torus.obj")
            .display()
    );
    let out = tmp("synth_missing_mtl");
    let o = synth(&["--mesh", &mesh, "--n", "1"], &out);
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("MTL"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(!out.exists());
    let o = synth(&["--mesh", &mesh, "--n", "1", "--texture-fallback"], &out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    assert!(
        err.contains("warning") && err.contains("not found"),
        "{err}"
    );
    assert_eq!(entries(&out).len(), 1);
    assert!(out.join("model/chair/torus/model.obj").is_file());
    let _ = std::fs::remove_dir_all(&out);
}
