//! Issue 12, "real runs must not break": long float32 runs, meshes as they
//! ship, images at any size, replays of real dumps, and the inputs that were
//! silently accepted. Each numbered item of the issue is tested from the
//! user's side (the CLI) with the command that failed; the observations are
//! PyBullet TinyRenderer renders (`golden/robust/render_pybullet.py`), whose
//! segmentation masks equal our renderer's at `--offset 0,1`.

use std::path::Path;
use std::process::Command;
use std::sync::Arc;

use focalpose::dump::names::{iter_name, IterTensor};
use focalpose::dump::Dump;
use focalpose::mesh::{LoadOptions, Mesh};
use focalpose::pipeline::{
    IterationInput, Observation, Pipeline, Prediction, Predictor, RunGeometry,
};
use focalpose::render::{Renderer, ROTATION_TOLERANCE};
use focalpose::{BBox, Config, DatasetKind, Intrinsics, Pose, Profile, Real, Result};
use serde_json::Value;

use crate::support::{root, Scratch, EXE};

fn tmpdir(name: &str) -> Scratch {
    Scratch::new(&format!("robust-{name}"))
}

fn run(args: &[String]) -> (i32, String, String) {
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

/// One PyBullet-rendered case of `golden/robust/cases.json`.
#[derive(Clone)]
struct Case {
    name: String,
    mesh: String,
    tco: Vec<f64>,
    k: [f64; 4],
    mask_box: [f64; 4],
}

impl Case {
    fn image(&self) -> String {
        format!("golden/robust/{}.png", self.name)
    }
    fn pose_arg(&self) -> String {
        join(&self.tco)
    }
    fn k_arg(&self) -> String {
        join(&self.k)
    }
    fn box_arg(&self) -> String {
        join(&self.mask_box)
    }
    /// `run` with the oracle towards the PyBullet ground truth; `--K` has
    /// the true principal point and the initial focal guess 600.
    fn oracle_args(&self) -> Vec<String> {
        let k = format!("600,600,{},{}", self.k[2], self.k[3]);
        s(&[
            "run",
            "--image",
            &self.image(),
            "--mesh",
            &self.mesh,
            "--box",
            &self.box_arg(),
            "--K",
            &k,
            "--oracle-pose",
            &self.pose_arg(),
            "--oracle-K",
            &self.k_arg(),
            "--json",
            // Several of these meshes have fewer points than the release's
            // 2000-point sample as the released loader reads them: these
            // tests are about the loop, so they take the mesh's vertices.
            "--mesh-points",
            "mesh-vertices",
        ])
    }
}

fn join(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:?}"))
        .collect::<Vec<_>>()
        .join(",")
}

fn cases() -> Vec<Case> {
    let txt = std::fs::read_to_string(root().join("golden/robust/cases.json")).unwrap();
    let v: Value = serde_json::from_str(&txt).unwrap();
    let nums = |x: &Value| -> Vec<f64> {
        x.as_array()
            .unwrap()
            .iter()
            .map(|y| y.as_f64().unwrap())
            .collect()
    };
    v["cases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let k = nums(&c["K"]);
            let b = nums(&c["mask_box"]);
            Case {
                name: c["case"].as_str().unwrap().into(),
                mesh: c["mesh"].as_str().unwrap().into(),
                tco: nums(&c["TCO"]),
                k: [k[0], k[1], k[2], k[3]],
                mask_box: [b[0], b[1], b[2], b[3]],
            }
        })
        .collect()
}

fn case(name: &str) -> Case {
    cases().into_iter().find(|c| c.name == name).unwrap()
}

fn matrix(v: &Value) -> Vec<Vec<f64>> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        })
        .collect()
}

/// Rotation angle between two row-major 3x3 rotations, and the relative
/// translation error.
fn pose_errors(tco: &[Vec<f64>], want: &[f64]) -> (f64, f64) {
    let r = |i: usize, j: usize| tco[i][j];
    let w = |i: usize, j: usize| want[3 * i + j];
    // ||R - W||_F / sqrt(2): the rotation angle for small angles, and well
    // conditioned (acos of the trace is not, near 0).
    let mut f = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            f += (r(i, j) - w(i, j)).powi(2);
        }
    }
    let angle = (f / 2.0).sqrt();
    let t = [tco[0][3], tco[1][3], tco[2][3]];
    let wt = &want[9..12];
    let dt = ((t[0] - wt[0]).powi(2) + (t[1] - wt[1]).powi(2) + (t[2] - wt[2]).powi(2)).sqrt();
    let nt = (wt[0].powi(2) + wt[1].powi(2) + wt[2].powi(2)).sqrt();
    (angle, dt / nt)
}

// ---------------------------------------------------------------------
// Verification: the oracle converges in float32 with the default iteration
// counts, both profiles, both dataset settings, six kinds of mesh.
// ---------------------------------------------------------------------

#[test]
fn oracle_converges_f32_default_iterations_six_meshes_both_profiles_both_datasets() {
    let all = cases();
    assert_eq!(all.len(), 6);
    let jobs: Vec<(Case, &str, &str)> = all
        .iter()
        .flat_map(|c| {
            [
                ("paper", "pix3d"),
                ("paper", "cars"),
                ("release", "pix3d"),
                ("release", "cars"),
            ]
            .map(|(p, d)| (c.clone(), p, d))
        })
        .collect();
    let results: Vec<(String, i32, String, String)> = std::thread::scope(|sc| {
        let chunks: Vec<_> = jobs
            .chunks(jobs.len().div_ceil(4))
            .map(|chunk| {
                sc.spawn(move || {
                    chunk
                        .iter()
                        .map(|(c, p, d)| {
                            let mut a = c.oracle_args();
                            a.extend(s(&["--profile", p, "--dataset", d]));
                            let (code, out, err) = run(&a);
                            (format!("{} {p} {d}", c.name), code, out, err)
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        chunks.into_iter().flat_map(|h| h.join().unwrap()).collect()
    });
    for ((label, code, out, err), (c, _, d)) in results.iter().zip(&jobs) {
        assert_eq!(code, &0, "{label}: {err}");
        let v: Value = serde_json::from_str(out).unwrap();
        let n = v["iterations"].as_array().unwrap().len();
        assert_eq!(n, if *d == "cars" { 56 } else { 16 }, "{label}");
        let (angle, trel) = pose_errors(&matrix(&v["TCO"]), &c.tco);
        assert!(angle < 1e-5, "{label}: rotation error {angle} rad");
        assert!(trel < 1e-5, "{label}: translation error {trel}");
        // The focal in the input frame is the true one (frame policy).
        let f = v["f"].as_f64().unwrap();
        assert!((f / c.k[0] - 1.0).abs() < 1e-5, "{label}: f = {f}");
        assert_eq!(v["frame"], "input");
        // The missing-MTL mesh warns once, naming the file.
        if c.name == "torus" {
            assert_eq!(err.matches("gone.mtl").count(), 1, "{label}: {err}");
        }
    }
}

// ---------------------------------------------------------------------
// 1. Float32 rotation drift.
// ---------------------------------------------------------------------

/// A predictor that rotates by a fixed non-trivial `dR` every iteration (as
/// a network does), translation and focal unchanged.
struct Spin;

fn rodrigues(ax: [f64; 3], angle: f64) -> [[f64; 3]; 3] {
    let n = (ax[0] * ax[0] + ax[1] * ax[1] + ax[2] * ax[2]).sqrt();
    let a = ax.map(|x| x / n);
    let k = [[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]];
    let mut r = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            let kk: f64 = (0..3).map(|m| k[i][m] * k[m][j]).sum();
            let id = if i == j { 1.0 } else { 0.0 };
            r[i][j] = id + angle.sin() * k[i][j] + (1.0 - angle.cos()) * kk;
        }
    }
    r
}

fn spin_dr() -> [[f64; 3]; 3] {
    rodrigues([0.3, 1.0, 0.2], 0.37)
}

fn spin_outputs() -> [f64; 10] {
    let r = spin_dr();
    [
        r[0][0], r[1][0], r[2][0], r[0][1], r[1][1], r[2][1], 0.0, 0.0, 1.0, 0.0,
    ]
}

impl<T: Real> Predictor<T> for Spin {
    fn predict(&mut self, _geo: &RunGeometry<T>, _in: &IterationInput<T>) -> Result<Prediction<T>> {
        Ok(Prediction {
            outputs: spin_outputs().map(T::from_f64),
            features: None,
            taps: Vec::new(),
        })
    }
}

fn orthonormality_error<T: Real>(p: &Pose<T>) -> f64 {
    let r = p.r.map(|row| row.map(|x| x.to_f64()));
    let mut e = 0.0f64;
    for i in 0..3 {
        for j in 0..3 {
            let g: f64 =
                (0..3).map(|k| r[i][k] * r[j][k]).sum::<f64>() - if i == j { 1.0 } else { 0.0 };
            e = e.max(g.abs());
        }
    }
    e
}

#[test]
fn thousand_f32_iterations_render_the_drifted_rotation_in_both_profiles() {
    let mesh = Mesh::load_obj(
        &root().join("golden/meshes/snowman/snowman.obj"),
        &LoadOptions::default(),
    )
    .unwrap();
    let renderer = Arc::new(Renderer::new(Arc::new(mesh)).unwrap());
    for profile in [Profile::Paper, Profile::Release] {
        let mut cfg = Config::new(profile, DatasetKind::Cars);
        // The drift comes from the update, not the image: a small network
        // input keeps 1000 renders fast.
        cfg.net_h = 24;
        cfg.net_w = 32;
        cfg.n_refiner = 999;
        cfg.mesh_points = focalpose::config::MeshPointsSource::MeshVertices;
        let (h, w) = cfg.full_image_size();
        let mut pipe = Pipeline::<f32>::new(cfg, renderer.clone(), (h, w)).unwrap();
        pipe.keep_dump = false;
        let obs = Observation {
            image: focalpose::Tensor::from_vec(&[3, h, w], vec![0.5f32; 3 * h * w]).unwrap(),
            bbox: BBox::new(100.0, 50.0, 200.0, 150.0),
            k: Intrinsics::new(600.0, 600.0, w as f32 / 2.0, h as f32 / 2.0),
        };
        // A non-trivial start: 1.1 rad about (1, -0.4, 0.7), off-centre.
        let r0 = rodrigues([1.0, -0.4, 0.7], 1.1).map(|row| row.map(|x| x as f32));
        let pose0 = Pose::new(r0, [0.02, -0.01, 1.5]);
        let k0 = Intrinsics::new(600.0, 600.0, w as f32 / 2.0, h as f32 / 2.0);
        let r = pipe
            .run_from(&obs, pose0, k0, &mut Spin)
            .unwrap_or_else(|e| panic!("{profile:?}: {e}"));
        assert_eq!(r.iterations.len(), 1000);
        let errs: Vec<f64> = r
            .iterations
            .iter()
            .map(|it| orthonormality_error(&it.pose_out))
            .collect();
        let max = errs.iter().cloned().fold(0.0, f64::max);
        eprintln!("{profile:?}: f32 max |R R^T - I| over 1000 iterations = {max:e}");
        // The drift is real (the old 1e-6 bound is crossed) ...
        assert!(max > 1e-6, "{profile:?}: drift {max:e} never crossed 1e-6");
        // ... grows by a few float32 ulp per update at most (measured 2.7e-7
        // with this 0.37 rad step; refiner steps near identity give ~1e-8),
        // and extrapolated linearly to max_iterations it stays 3x inside the
        // renderer's bound.
        let per_iter = max / 1000.0;
        assert!(per_iter < 1e-6, "{profile:?}: {per_iter:e} per iteration");
        assert!(
            per_iter * 10_000.0 * 3.0 <= ROTATION_TOLERANCE,
            "{profile:?}: {max:e}"
        );
        // No dump asked: nothing per iteration is kept.
        assert!(r.dump.get(&iter_name(1, IterTensor::Outputs)).is_none());
        assert!(r.dump.get("final/TCO").is_some());
    }
}

/// A dump whose network outputs rotate by `spin_dr` every iteration (and,
/// from `bad_from` on, put the object behind the camera), in the metadata
/// layout `run --dump` writes.
fn spin_dump(
    path: &Path,
    profile: Profile,
    dataset: DatasetKind,
    iterations: usize,
    bad_from: Option<usize>,
) {
    let mut cfg = Config::new(profile, dataset);
    cfg.mesh_points = focalpose::config::MeshPointsSource::MeshVertices;
    let mut d = Dump::new();
    d.meta
        .insert("profile".into(), serde_json::to_value(cfg.profile).unwrap());
    d.meta
        .insert("config".into(), serde_json::to_value(&cfg).unwrap());
    d.meta.insert("dtype".into(), Value::String("F32".into()));
    for i in 1..=iterations {
        let mut o = spin_outputs().map(|x| x as f32);
        if bad_from.is_some_and(|b| i >= b) {
            o[8] = -0.5;
        }
        d.push(&iter_name(i, IterTensor::Outputs), &[10], o.to_vec());
    }
    d.write(path).unwrap();
}

#[test]
fn item1_cars_run_of_55_refiner_iterations_completes_in_f32() {
    // The failing command: a cars-setting run whose predictor rotates every
    // iteration stopped at ~26 with "R is not a rotation" and wrote nothing.
    let dir = tmpdir("drift");
    let c = case("snowman");
    let replay = dir.join("spin.safetensors");
    spin_dump(&replay, Profile::Release, DatasetKind::Cars, 56, None);
    let dump = dir.join("run.safetensors");
    let a = s(&[
        "run",
        "--image",
        &c.image(),
        "--mesh",
        &c.mesh,
        "--box",
        &c.box_arg(),
        "--replay",
        replay.to_str().unwrap(),
        "--dump",
        dump.to_str().unwrap(),
        "--dump-level",
        "geometry",
        "--json",
    ]);
    let (code, out, err) = run(&a);
    assert_eq!(code, 0, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["iterations"].as_array().unwrap().len(), 56);
    let d = Dump::read(&dump).unwrap();
    assert!(d.get(&iter_name(56, IterTensor::TcoOut)).is_some());
    assert!(d.meta.get("incomplete").is_none());
}

#[test]
fn item1_a_failing_run_writes_the_partial_dump_and_names_iteration_and_step() {
    let dir = tmpdir("partial");
    let c = case("snowman");
    let replay = dir.join("bad.safetensors");
    spin_dump(&replay, Profile::Release, DatasetKind::Pix3d, 16, Some(3));
    let dump = dir.join("run.safetensors");
    let a = s(&[
        "run",
        "--image",
        &c.image(),
        "--mesh",
        &c.mesh,
        "--box",
        &c.box_arg(),
        "--replay",
        replay.to_str().unwrap(),
        "--dump",
        dump.to_str().unwrap(),
    ]);
    let (code, out, err) = run(&a);
    assert_eq!(code, 2, "{out}{err}");
    assert!(err.contains("iteration 3 of 16 (refiner, update)"), "{err}");
    assert!(
        err.contains("behind the camera") && err.contains(dump.to_str().unwrap()),
        "{err}"
    );
    let d = Dump::read(&dump).unwrap();
    let inc = &d.meta["incomplete"];
    assert_eq!(inc["iteration"], 3);
    assert_eq!(inc["stage"], "refiner");
    assert_eq!(inc["step"], "update");
    // Iterations 1-2 are complete; iteration 3 has what was computed.
    assert!(d.get(&iter_name(2, IterTensor::TcoOut)).is_some());
    assert!(d.get(&iter_name(2, IterTensor::Render)).is_some());
    let o3 = d.get_f64(&iter_name(3, IterTensor::Outputs)).unwrap();
    assert_eq!(o3[8], -0.5);
    assert!(d.get("final/TCO").is_none());
    // The same run without --dump says how to keep it, and writes nothing.
    let (code, _, err) = run(&a[..a.len() - 2]);
    assert_eq!(code, 2);
    assert!(err.contains("--dump"), "{err}");
}

// ---------------------------------------------------------------------
// 2. Meshes as they ship.
// ---------------------------------------------------------------------

#[test]
fn item2_missing_mtl_loads_by_default_and_is_an_error_under_strict_materials() {
    let c = case("torus");
    // By default: one warning naming the file, then the run (the
    // convergence test checks the result).
    let (code, _, err) = run(&c.oracle_args());
    assert_eq!(code, 0, "{err}");
    assert_eq!(err.matches("gone.mtl").count(), 1, "{err}");
    assert!(err.contains("warning") && err.contains("white"), "{err}");
    let mut a = c.oracle_args();
    a.push("--strict-materials".into());
    let (code, out, err) = run(&a);
    assert_eq!(code, 2, "{err}");
    assert!(out.is_empty(), "{out}");
    assert!(
        err.contains("error: golden/meshes/missing_mtl/torus.obj: MTL file")
            && err.contains("gone.mtl")
            && err.contains("--strict-materials"),
        "{err}"
    );
    // --texture-fallback is an accepted no-op alias of the default, and
    // contradicts --strict-materials.
    let mut a = c.oracle_args();
    a.push("--texture-fallback".into());
    let (code, out_alias, _) = run(&a);
    assert_eq!(code, 0);
    assert_eq!(out_alias, run(&c.oracle_args()).1);
    a.push("--strict-materials".into());
    let (code, _, err) = run(&a);
    assert_eq!(code, 2);
    assert!(err.contains("cannot be used with"), "{err}");
}

#[test]
fn item2_map_kd_with_a_parent_folder_resolves_from_the_mtl_folder() {
    // crate.obj: `mtllib materials/crate.mtl`, whose `map_Kd
    // ../textures/crate.png` is quad_crate/textures/crate.png.
    let m = Mesh::load_obj(
        &root().join("golden/meshes/quad_crate/crate.obj"),
        &LoadOptions::default(),
    )
    .unwrap();
    assert_eq!(m.materials.len(), 1);
    let t = m.materials[0].texture.as_ref().expect("texture loaded");
    let png = image::open(root().join("golden/meshes/quad_crate/textures/crate.png"))
        .unwrap()
        .to_rgb8();
    assert_eq!((t.width as u32, t.height as u32), png.dimensions());
    // Quads are triangulated: 6 faces x 16 quads x 2 triangles.
    assert_eq!(m.triangles.len(), 6 * 16 * 2);
}

// ---------------------------------------------------------------------
// 3. One frame policy.
// ---------------------------------------------------------------------

#[test]
fn item3_json_reports_k_in_the_input_frame_and_the_processed_one_separately() {
    let c = case("chair");
    let mut a = c.oracle_args();
    a.extend(s(&["--profile", "release", "--iterations", "2"]));
    let (code, out, err) = run(&a);
    assert_eq!(code, 0, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    // The image is 400x300; Pix3D runs at 640x640 (SPEC 6): the true focal
    // 520 in the input frame is 520 * 640 / 400 = 832 in the processed one.
    assert_eq!(v["frames"]["input_hw"], serde_json::json!([300, 400]));
    assert_eq!(v["frames"]["processed_hw"], serde_json::json!([640, 640]));
    let k = matrix(&v["K"]);
    assert!((k[0][0] - 520.0).abs() < 1e-3, "{k:?}");
    assert!(
        (k[0][2] - 200.0).abs() < 1e-3 && (k[1][2] - 150.0).abs() < 1e-3,
        "{k:?}"
    );
    let kp = matrix(&v["K_processed"]);
    assert!((kp[0][0] - 832.0).abs() < 1e-2, "{kp:?}");
    assert!((v["f_processed"].as_f64().unwrap() - 832.0).abs() < 1e-2);
}

fn edges(mask: &[bool], w: usize, h: usize) -> Vec<(usize, usize)> {
    let mut e = Vec::new();
    for r in 0..h {
        for col in 0..w {
            let i = r * w + col;
            if mask[i]
                && (r == 0
                    || col == 0
                    || r + 1 == h
                    || col + 1 == w
                    || !mask[i - 1]
                    || !mask[i + 1]
                    || !mask[i - w]
                    || !mask[i + w])
            {
                e.push((r, col));
            }
        }
    }
    e
}

#[test]
fn item3_overlay_draws_the_ground_truth_where_pybullet_sees_the_object() {
    let dir = tmpdir("overlay");
    let c = case("chair");
    let overlay = dir.join("overlay.png");
    for profile in ["paper", "release"] {
        let _ = std::fs::remove_file(&overlay);
        let mut a = c.oracle_args();
        a.extend(s(&[
            "--profile",
            profile,
            "--iterations",
            "1",
            "--overlay",
            overlay.to_str().unwrap(),
        ]));
        let (code, _, err) = run(&a);
        assert_eq!(code, 0, "{err}");
        let img = image::open(&overlay).unwrap().to_rgb8();
        let (w, h) = (400usize, 300usize);
        // input | ground truth | prediction, 4 px gaps, at the input size.
        assert_eq!(img.dimensions(), (3 * 400 + 8, 300));
        let mask_png = image::open(root().join("golden/robust/chair_mask.png"))
            .unwrap()
            .to_luma8();
        let mask: Vec<bool> = mask_png.pixels().map(|p| p.0[0] > 0).collect();
        let near = |r: usize, col: usize, px: usize| {
            (r.saturating_sub(px)..=(r + px).min(h - 1)).any(|rr| {
                (col.saturating_sub(px)..=(col + px).min(w - 1))
                    .any(|cc| edges_set_contains(&mask, w, h, rr, cc))
            })
        };
        // The ground truth within 1 px (the render offsets differ by up to
        // one pixel from TinyRenderer's (0, 1)); the prediction within 2 px
        // (paper profile: the loop's principal point is the processed
        // image's centre, 0.8 px from the true one in the input frame).
        for (panel, px) in [(1usize, 1usize), (2, 2)] {
            let x0 = panel * (w + 4);
            let contour: Vec<(usize, usize)> = (0..h)
                .flat_map(|r| (0..w).map(move |col| (r, col)))
                .filter(|&(r, col)| img.get_pixel((x0 + col) as u32, r as u32).0 == [0, 255, 0])
                .collect();
            let e = edges(&mask, w, h);
            assert!(
                contour.len() as f64 > 0.8 * e.len() as f64,
                "{profile} panel {panel}"
            );
            let on = contour.iter().filter(|&&(r, col)| near(r, col, px)).count();
            assert!(
                on as f64 >= 0.95 * contour.len() as f64,
                "{profile} panel {panel}: {on} of {} contour pixels on PyBullet's silhouette",
                contour.len()
            );
        }
    }
}

fn edges_set_contains(mask: &[bool], w: usize, h: usize, r: usize, col: usize) -> bool {
    let i = r * w + col;
    mask[i]
        && (r == 0
            || col == 0
            || r + 1 == h
            || col + 1 == w
            || !mask[i - 1]
            || !mask[i + 1]
            || !mask[i - w]
            || !mask[i + w])
}

// ---------------------------------------------------------------------
// 4. Replays of real dumps.
// ---------------------------------------------------------------------

#[test]
fn item4_replay_uses_the_dumps_config_and_refuses_other_inputs() {
    let dir = tmpdir("replay");
    let c = case("chair");
    let dump = dir.join("release.safetensors");
    let mut a = c.oracle_args();
    a.extend(s(&[
        "--profile",
        "release",
        "--dump",
        dump.to_str().unwrap(),
        "--dump-level",
        "geometry",
    ]));
    let (code, first, err) = run(&a);
    assert_eq!(code, 0, "{err}");
    // The README command: no --profile. It replays under the dump's release
    // config and lands on the same pose, bit for bit.
    let replay = |extra: &[&str], image: &str, mesh: &str| {
        let mut a = s(&[
            "run",
            "--image",
            image,
            "--mesh",
            mesh,
            "--box",
            &c.box_arg(),
            "--K",
            "600,600,200,150",
            "--replay",
            dump.to_str().unwrap(),
            "--json",
        ]);
        a.extend(s(extra));
        run(&a)
    };
    let (code, out, err) = replay(&[], &c.image(), &c.mesh);
    assert_eq!(code, 0, "{err}");
    let v0: Value = serde_json::from_str(&first).unwrap();
    let v1: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v0["TCO"], v1["TCO"]);
    assert_eq!(v0["K"], v1["K"]);
    assert_eq!(v1["iterations"].as_array().unwrap().len(), 16);
    // A profile other than the dump's is refused, naming both.
    let (code, _, err) = replay(&["--profile", "paper"], &c.image(), &c.mesh);
    assert_eq!(code, 2);
    assert!(
        err.contains("--profile") && err.contains("Release"),
        "{err}"
    );
    // Another image or mesh than the dump's.
    let (code, _, err) = replay(&[], "golden/robust/snowman.png", &c.mesh);
    assert_eq!(code, 2);
    assert!(
        err.contains("--image") && err.contains("chair.png"),
        "{err}"
    );
    let (code, _, err) = replay(&[], &c.image(), "golden/meshes/snowman/snowman.obj");
    assert_eq!(code, 2);
    assert!(err.contains("--mesh") && err.contains("chair.obj"), "{err}");
    // More iterations than the dump holds: names the file and its count.
    let (code, _, err) = replay(&["--iterations", "20"], &c.image(), &c.mesh);
    assert_eq!(code, 2);
    assert!(
        err.contains("release.safetensors") && err.contains("16 iterations"),
        "{err}"
    );
    assert!(err.contains("--iterations 15 or fewer"), "{err}");
    // Fewer is a prefix of the same run.
    let (code, out, err) = replay(&["--iterations", "3"], &c.image(), &c.mesh);
    assert_eq!(code, 0, "{err}");
    let v3: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v3["iterations"][3], v0["iterations"][3]);
}

// ---------------------------------------------------------------------
// 6. Silent acceptance, and the issue-13 items of `run`.
// ---------------------------------------------------------------------

#[test]
fn item6_inputs_that_were_silently_accepted_are_typed_errors_naming_the_flag() {
    let dir = tmpdir("silent");
    let c = case("chair");
    let with = |flag: &str, value: &str| {
        let mut a = c.oracle_args();
        let i = a.iter().position(|x| x == flag).unwrap();
        a[i + 1] = value.into();
        a.extend(s(&["--profile", "release", "--iterations", "1"]));
        a
    };
    let out_file = dir.join("never.png");
    let cases: Vec<(Vec<String>, Vec<&str>)> = vec![
        (
            with("--oracle-pose", "2,0,0,0,2,0,0,0,2,0,0,1.5"),
            vec!["--oracle-pose", "not a rotation"],
        ),
        (
            with("--oracle-pose", "1,0,0,0,1,0,0,0,-1,0,0,1.5"),
            vec!["--oracle-pose", "det R = -1"],
        ),
        (
            with("--oracle-pose", "1,0,0,0,0,1,0,0,0,0,1,1.5"),
            vec!["--oracle-pose", "3x4 [R|t]"],
        ),
        (
            with("--oracle-pose", "1,0,0,0,1,0,0,0,1,0,0,-1"),
            vec!["--oracle-pose", "behind the camera"],
        ),
        (
            with("--oracle-K", "520,520,100,150"),
            vec!["--oracle-K", "principal point"],
        ),
        (
            with("--oracle-K", "520,600,200,150"),
            vec!["--oracle-K", "fy/fx"],
        ),
        (
            with("--box", "150,100,60,80"),
            vec!["--box", "--box-format xywh"],
        ),
        (
            {
                let mut a = c.oracle_args();
                a.extend(s(&["--iterations", "20000"]));
                a
            },
            vec!["--iterations", "max_iterations"],
        ),
        (
            {
                let mut a = with("--box", &c.box_arg());
                a.extend(s(&[
                    "--dump",
                    out_file.to_str().unwrap(),
                    "--overlay",
                    out_file.to_str().unwrap(),
                ]));
                a
            },
            vec!["--dump", "--overlay", "same file"],
        ),
        (
            {
                let mut a = with("--box", &c.box_arg());
                a.extend(s(&["--overlay", &c.image(), "--force"]));
                a
            },
            vec!["--overlay", "input"],
        ),
        (
            {
                let mut a = with("--box", &c.box_arg());
                a.extend(s(&[
                    "--coarse",
                    "/nonexistent",
                    "--refiner",
                    "/nonexistent",
                    "--replay",
                    "obs.png",
                ]));
                a
            },
            vec!["cannot be used with"],
        ),
        (
            {
                let mut a = with("--box", &c.box_arg());
                a.extend(s(&["--gt-pose", &c.pose_arg()]));
                a
            },
            vec!["--gt-K"],
        ),
    ];
    for (args, needles) in cases {
        let (code, _, err) = run(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        for n in needles {
            assert!(err.contains(n), "{args:?}: {err:?} lacks {n:?}");
        }
        assert!(!err.contains("panicked"), "{err}");
        assert!(!out_file.exists());
    }
    // The image is untouched by the refused --overlay.
    let png = std::fs::read(root().join(c.image())).unwrap();
    assert!(png.starts_with(b"\x89PNG"));
}

#[test]
fn item6_box_formats_principal_point_warning_and_iterations_zero() {
    let c = case("chair");
    let b = c.mask_box;
    let base = |bx: &str, extra: &[&str]| {
        let mut a = c.oracle_args();
        let i = a.iter().position(|x| x == "--box").unwrap();
        a[i + 1] = bx.into();
        a.extend(s(&["--iterations", "0"]));
        a.extend(s(extra));
        run(&a)
    };
    let xyxy = join(&b);
    let xywh = join(&[b[0], b[1], b[2] - b[0], b[3] - b[1]]);
    let (c1, o1, e1) = base(&xyxy, &[]);
    let (c2, o2, e2) = base(&xywh, &["--box-format", "xywh"]);
    assert_eq!((c1, c2), (0, 0), "{e1}{e2}");
    let (v1, v2): (Value, Value) = (
        serde_json::from_str(&o1).unwrap(),
        serde_json::from_str(&o2).unwrap(),
    );
    assert_eq!(v1["init"], v2["init"]);
    // --iterations 0: the coarse iteration only, in front of the camera.
    assert_eq!(v1["iterations"].as_array().unwrap().len(), 1);
    assert!(matrix(&v1["TCO"])[2][3] > 0.0);
    // A principal point outside the image is accepted (the release does)
    // with a warning.
    let mut a = c.oracle_args();
    let i = a.iter().position(|x| x == "--K").unwrap();
    a[i + 1] = "600,600,900,150".into();
    a.extend(s(&["--iterations", "0", "--profile", "paper"]));
    let (code, _, err) = run(&a);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("warning: --K principal point (900, 150) lies outside"),
        "{err}"
    );
}

#[test]
fn item5_the_reduced_width_network_fails_clearly_and_keeps_its_dump() {
    // The README's network example: the committed r50_div16 weights are
    // untrained; the coarse update puts the object behind the camera.
    let dir = tmpdir("net");
    let c = case("chair");
    let dump = dir.join("net.safetensors");
    let a = s(&[
        "run",
        "--image",
        &c.image(),
        "--mesh",
        &c.mesh,
        "--box",
        &c.box_arg(),
        "--profile",
        "release",
        "--mesh-points",
        "mesh-vertices",
        "--coarse",
        "golden/resnet/r50_div16.pth.tar",
        "--refiner",
        "golden/resnet/r50_div16.pth.tar",
        "--width-divisor",
        "16",
        "--iterations",
        "0",
        "--dump",
        dump.to_str().unwrap(),
    ]);
    let (code, out, err) = run(&a);
    assert_eq!(code, 2, "{out}{err}");
    assert!(
        err.contains("iteration 1 of 1 (coarse, update)") && err.contains("behind the camera"),
        "{err}"
    );
    assert!(out.is_empty(), "no pose printed: {out}");
    let d = Dump::read(&dump).unwrap();
    assert_eq!(d.meta["incomplete"]["step"], "update");
    let t = d.get_f64(&iter_name(1, IterTensor::TcoOut)).unwrap();
    assert!(
        t[11] < 0.0,
        "the dump shows the z the update produced: {t:?}"
    );
    assert!(d.get(&iter_name(1, IterTensor::Features)).is_some());
}
