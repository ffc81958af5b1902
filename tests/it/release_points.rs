//! Release mesh points (issue 11, docs/release_points.md) against the
//! trimesh 3.5.16 goldens of golden/release_points (generate.py): vertex
//! arrays bit for bit, the released sample_points and batched() padding,
//! and the points file of `run --points`.

use std::path::PathBuf;

use focalpose::config::{Config, CropPoints, DatasetKind, MeshPointsSource};
use focalpose::mesh::release::{release_vertices, release_vertices_f32, ObjError, ObjLimits};
use focalpose::pipeline::MeshPoints;
use safetensors::SafeTensors;
use serde_json::Value;

use crate::support::root;

fn dir() -> PathBuf {
    root().join("golden/release_points")
}

fn index() -> Value {
    serde_json::from_slice(&std::fs::read(dir().join("index.json")).expect("golden index.json"))
        .unwrap()
}

fn blob() -> Vec<u8> {
    std::fs::read(dir().join("release_points.safetensors"))
        .expect("golden release_points.safetensors")
}

fn bits64(st: &SafeTensors, k: &str) -> Vec<u64> {
    let t = st.tensor(k).unwrap_or_else(|_| panic!("golden tensor {k}"));
    t.data()
        .chunks_exact(8)
        .map(|b| u64::from_le_bytes(b.try_into().unwrap()))
        .collect()
}
fn bits32(st: &SafeTensors, k: &str) -> Vec<u32> {
    let t = st.tensor(k).unwrap_or_else(|_| panic!("golden tensor {k}"));
    t.data()
        .chunks_exact(4)
        .map(|b| u32::from_le_bytes(b.try_into().unwrap()))
        .collect()
}
fn ints(st: &SafeTensors, k: &str) -> Vec<usize> {
    bits64(st, k)
        .into_iter()
        .map(|b| b as i64 as usize)
        .collect()
}

const LIMITS: ObjLimits = ObjLimits {
    max_bytes: 64 << 20,
    max_vertices: 1 << 22,
    max_faces: 1 << 22,
};

#[test]
fn vertex_arrays_equal_trimesh_bit_for_bit() {
    let idx = index();
    let b = blob();
    let st = SafeTensors::deserialize(&b).unwrap();
    let (mut ok, mut rejected, mut values) = (0, 0, 0usize);
    let mut failures = Vec::new();
    for (name, e) in idx["meshes"].as_object().unwrap() {
        let path = root().join(e["path"].as_str().unwrap());
        let got = release_vertices(&path, &LIMITS);
        if e["outcome"] == "ok" {
            let got = match got {
                Ok(g) => g,
                Err(x) => {
                    failures.push(format!("{name}: expected vertices, got {x}"));
                    continue;
                }
            };
            assert_eq!(
                got.len() as u64,
                e["vertex_count"].as_u64().unwrap(),
                "{name}"
            );
            let want = bits64(&st, &format!("{name}.vertices_f64"));
            let got_bits: Vec<u64> = got
                .iter()
                .flat_map(|p| p.iter().map(|x| x.to_bits()))
                .collect();
            if got_bits != want {
                failures.push(format!("{name}: f64 vertices differ"));
                continue;
            }
            let g32: Vec<u32> = release_vertices_f32(&path, &LIMITS)
                .unwrap()
                .iter()
                .flat_map(|p| p.iter().map(|x| x.to_bits()))
                .collect();
            if g32 != bits32(&st, &format!("{name}.vertices_f32")) {
                failures.push(format!("{name}: f32 vertices differ"));
                continue;
            }
            values += want.len();
            ok += 1;
        } else {
            match got {
                Err(ObjError::Rejected { .. }) => rejected += 1,
                other => failures.push(format!(
                    "{name}: the release fails ({}), got {:?}",
                    e["error"],
                    other.map(|v| v.len())
                )),
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    // Not vacuous: every committed mesh and the edge cases were checked.
    assert!(
        ok >= 40 && values > 20_000 && rejected >= 3,
        "{ok} meshes, {values} values, {rejected} rejected"
    );
    for m in [
        "toy_chair",
        "snowman",
        "blob",
        "toycar",
        "two_tone",
        "quad_torus",
    ] {
        assert_eq!(idx["meshes"][m]["outcome"], "ok", "{m}");
    }
}

#[test]
fn demo_chair_count_and_the_release_assertion() {
    // 2424 `v` lines, 1923 vertices as the release loads them: under the
    // 2000-point sample, so the release profile refuses it, naming both.
    let chair = root().join("golden/meshes/toy_chair/chair.obj");
    assert_eq!(release_vertices(&chair, &LIMITS).unwrap().len(), 1923);
    let cfg = Config::release(DatasetKind::Pix3d);
    let db = vec![focalpose::mesh::release::load_release_vertices(&chair).unwrap()];
    let e = MeshPoints::<f32>::release_database(&cfg, &db, 0)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("2000") && e.contains("1923") && e.contains("assert"),
        "{e}"
    );
}

#[test]
fn sample_points_and_batched_padding_match_the_release() {
    let idx = index();
    let b = blob();
    let st = SafeTensors::deserialize(&b).unwrap();
    let load = |m: &str| {
        focalpose::mesh::release::load_release_vertices(
            &root().join(idx["meshes"][m]["path"].as_str().unwrap()),
        )
        .unwrap()
    };
    let cfg = Config::release(DatasetKind::Pix3d);
    assert_eq!(cfg.mesh_points, MeshPointsSource::ReleaseTrimesh);
    assert_eq!(cfg.crop_points, CropPoints::Subset(2000));
    let mut checked = 0;
    // Single-mesh databases.
    for (name, e) in idx["meshes"].as_object().unwrap() {
        if e["outcome"] != "ok" {
            continue;
        }
        let r = MeshPoints::<f32>::release_database(&cfg, &[load(name)], 0);
        if e["sample_points_2000"] == "ok" {
            let p = r.unwrap();
            let got: Vec<u32> = p
                .crop
                .iter()
                .flat_map(|q| q.iter().map(|x| x.to_bits()))
                .collect();
            assert_eq!(
                got,
                bits32(&st, &format!("{name}.sample_points_f32")),
                "{name}"
            );
            assert_eq!(p.init.len() as u64, e["vertex_count"].as_u64().unwrap());
            checked += 1;
        } else {
            assert!(r.is_err(), "{name}: the release asserts");
        }
    }
    // Multi-mesh databases: one padding generator shared in database order.
    for (bname, e) in idx["batched"].as_object().unwrap() {
        let members: Vec<&str> = e["meshes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| m.as_str().unwrap())
            .collect();
        let db: Vec<_> = members.iter().map(|m| load(m)).collect();
        let mut all = Vec::new();
        let mut sampled = Vec::new();
        for i in 0..members.len() {
            let p = MeshPoints::<f32>::release_database(&cfg, &db, i).unwrap();
            all.extend(p.init.iter().flat_map(|q| q.iter().map(|x| x.to_bits())));
            sampled.extend(p.crop.iter().flat_map(|q| q.iter().map(|x| x.to_bits())));
        }
        assert_eq!(
            all,
            bits32(&st, &format!("batched_{bname}.points_f32")),
            "{bname}"
        );
        assert_eq!(
            sampled,
            bits32(&st, &format!("batched_{bname}.sample_points_f32")),
            "{bname}"
        );
        assert_eq!(
            ints(&st, &format!("batched_{bname}.sample_ids")).len(),
            2000
        );
        checked += 1;
    }
    // blob, toycar, two_tone and quad_torus alone (>= 2000 points), then
    // the two databases.
    assert_eq!(checked, 6, "{checked}");
}

#[test]
fn points_files_are_checked() {
    let d = tempfile::tempdir().unwrap();
    let npy = |name: &str, shape: &[usize], v: &[f64]| {
        let p = d.path().join(name);
        std::fs::write(&p, focalpose::npy::f64_bytes(shape, v)).unwrap();
        p
    };
    let good = npy("good.npy", &[2, 3], &[0.0, 0.1, 0.2, 1.0, 1.1, 1.2]);
    let p = MeshPoints::<f64>::from_file(&good).unwrap();
    assert_eq!(p.init, vec![[0.0, 0.1, 0.2], [1.0, 1.1, 1.2]]);
    assert_eq!(p.crop, p.init);
    let e = MeshPoints::<f64>::from_file(&npy("shape.npy", &[3, 2], &[0.0; 6]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("shape.npy") && e.contains("N x 3"), "{e}");
    let e = MeshPoints::<f64>::from_file(&npy("nan.npy", &[1, 3], &[0.0, f64::NAN, 1.0]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("nan.npy"), "{e}");
    let e = MeshPoints::<f64>::from_file(&d.path().join("missing.npy"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing.npy"), "{e}");
    std::fs::write(d.path().join("junk.safetensors"), b"not a file").unwrap();
    assert!(MeshPoints::<f64>::from_file(&d.path().join("junk.safetensors")).is_err());
}

fn run_cli(args: &[&str]) -> (i32, String, String) {
    let o = std::process::Command::new(crate::support::EXE)
        .current_dir(root())
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn run_takes_release_points_from_the_database_and_records_them() {
    let d = tempfile::tempdir().unwrap();
    let dump = d.path().join("d.safetensors");
    let dump_s = dump.to_str().unwrap();
    let base = [
        "run",
        "--image",
        "golden/robust/chair.png",
        "--mesh",
        "golden/meshes/toy_chair/chair.obj",
        "--box",
        "90,0,324,286",
        "--K",
        "600,600,200,150",
        "--profile",
        "release",
        "--iterations",
        "1",
        "--oracle-pose",
        "0.783572,-0.058775,0.618515,0.183637,0.972946,-0.140188,-0.593543,0.223430,0.773166,0.02,-0.01,1.6",
        "--oracle-K",
        "520,520,200,150",
    ];
    // The chair alone: the release's assertion, as a clear error.
    let (code, _, err) = run_cli(&base);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("2000") && err.contains("1923") && err.contains("--mesh-db"),
        "{err}"
    );
    // In the golden "pair" database: padded to 2522 with the shared
    // generator, then sample_points(2000), bit for bit.
    let mut a = base.to_vec();
    a.extend([
        "--mesh-db",
        "golden/release_points/pair.txt",
        "--dump",
        dump_s,
        "--dump-level",
        "geometry",
    ]);
    let (code, _, err) = run_cli(&a);
    assert_eq!(code, 0, "{err}");
    let got = focalpose::dump::Dump::read(&dump).unwrap();
    let b = blob();
    let st = SafeTensors::deserialize(&b).unwrap();
    let bits = |name: &str| -> Vec<u32> {
        match &got.get(name).unwrap().data {
            focalpose::dump::DumpData::F32(v) => v.iter().map(|x| x.to_bits()).collect(),
            other => panic!("{name}: {}", other.dtype_name()),
        }
    };
    assert_eq!(
        bits("points/init"),
        bits32(&st, "batched_pair.points_f32")[..2522 * 3].to_vec()
    );
    assert_eq!(
        bits("points/crop"),
        bits32(&st, "batched_pair.sample_points_f32")[..2000 * 3].to_vec()
    );
    // The recorded points fed back with --points give the same run.
    let dump2 = d.path().join("d2.safetensors");
    let mut a = base.to_vec();
    a.extend([
        "--points",
        dump_s,
        "--dump",
        dump2.to_str().unwrap(),
        "--dump-level",
        "geometry",
    ]);
    let (code, _, err) = run_cli(&a);
    assert_eq!(code, 0, "{err}");
    let r = focalpose::dump::compare::compare(
        &focalpose::dump::Dump::read(&dump2).unwrap(),
        &got,
        &focalpose::dump::compare::Tolerances::exact(),
    );
    assert!(r.passed() && r.tensors.len() > 20, "{}", r.to_text());
    // A points file of the wrong shape is a typed error naming it.
    let bad = d.path().join("bad.npy");
    std::fs::write(&bad, focalpose::npy::f64_bytes(&[2, 2], &[0.0; 4])).unwrap();
    let mut a = base.to_vec();
    a.extend(["--points", bad.to_str().unwrap()]);
    let (code, _, err) = run_cli(&a);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("bad.npy") && err.contains("N x 3"), "{err}");
}
