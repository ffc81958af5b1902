//! `focalpose synth`: SPEC 8 scenes from the seeded samplers, rendered into
//! a Pix3D-format dataset; same seed gives the same bytes, shards give the
//! full run's scenes, bad input exits 2 naming the problem.

use crate::support::{Scratch, ScratchFile};
use std::path::Path;
use std::process::Command;

/// A path that does not exist yet, in a fresh scratch folder.
fn tmp(name: &str) -> ScratchFile {
    Scratch::new(&format!("synth-{name}")).file("out")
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
fn missing_mtl_loads_by_default_and_fails_under_strict_materials() {
    // The torus names an MTL file that does not exist (issue 12 item 2).
    let mesh = format!(
        "{}:chair:torus",
        crate::support::root()
            .join("golden/meshes/missing_mtl/torus.obj")
            .display()
    );
    let out = tmp("synth_missing_mtl");
    let o = synth(&["--mesh", &mesh, "--n", "1", "--strict-materials"], &out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("gone.mtl") && err.contains("strict"), "{err}");
    assert!(!out.exists());
    // By default: one warning naming the file (the mesh is loaded twice,
    // to sample and to render, and copied: still one), the MTL is not
    // copied, and the dataset is written.
    let o = synth(&["--mesh", &mesh, "--n", "1"], &out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    assert_eq!(err.matches("warning").count(), 1, "{err}");
    assert_eq!(err.matches("gone.mtl").count(), 1, "{err}");
    assert_eq!(entries(&out).len(), 1);
    assert!(out.join("model/chair/torus/model.obj").is_file());
    assert!(!out.join("model/chair/torus/gone.mtl").exists());
    let _ = std::fs::remove_dir_all(&out);
    // --texture-fallback is an accepted no-op: the same bytes.
    let alias = tmp("synth_missing_mtl_alias");
    let o = synth(&["--mesh", &mesh, "--n", "1", "--texture-fallback"], &alias);
    assert_eq!(o.status.code(), Some(0));
    let again = tmp("synth_missing_mtl_again");
    assert!(synth(&["--mesh", &mesh, "--n", "1"], &again)
        .status
        .success());
    for f in ["pix3d.json", "img/chair/0000.png", "mask/chair/0000.png"] {
        assert_eq!(
            std::fs::read(alias.join(f)).unwrap(),
            std::fs::read(again.join(f)).unwrap(),
            "{f}"
        );
    }
    let _ = std::fs::remove_dir_all(&alias);
    let _ = std::fs::remove_dir_all(&again);
}

#[test]
fn textures_named_from_a_subfolder_mtl_are_copied_where_the_mtl_finds_them() {
    // crate.obj: `mtllib materials/crate.mtl`, whose `map_Kd
    // ../textures/crate.png` resolves from the MTL's folder.
    let g = crate::support::root().join("golden/meshes/quad_crate");
    let mesh = format!("{}:table:crate", g.join("crate.obj").display());
    let out = tmp("synth_crate");
    let o = synth(&["--mesh", &mesh, "--n", "1", "--strict-materials"], &out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    assert!(!err.contains("warning"), "{err}");
    let m = out.join("model/table/crate");
    for f in ["materials/crate.mtl", "textures/crate.png"] {
        assert_eq!(
            std::fs::read(m.join(f)).unwrap(),
            std::fs::read(g.join(f)).unwrap(),
            "{f}"
        );
    }
    // The copy loads with its texture, as the original does.
    let a = focalpose::mesh::Mesh::load_obj(
        &m.join("model.obj"),
        &focalpose::mesh::LoadOptions::with_strict_materials(true),
    )
    .unwrap();
    let b = focalpose::mesh::Mesh::load_obj(
        &g.join("crate.obj"),
        &focalpose::mesh::LoadOptions::with_strict_materials(true),
    )
    .unwrap();
    assert!(a.materials[0].texture.is_some());
    assert_eq!(a, b);
    let _ = std::fs::remove_dir_all(&out);
}
