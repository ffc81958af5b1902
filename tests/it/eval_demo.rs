//! The embedded default (a synthetic Pix3D-format dataset of the committed
//! demo chair): oracle predictor gives ~0 errors, the noisy predictor a
//! non-trivial table; thread independence; shard merge of pipeline runs;
//! the CLI's exit status and outputs.

use crate::support::{root, Scratch, ScratchFile};
use std::path::{Path, PathBuf};
use std::process::Command;

use focalpose::config::{Config, DatasetKind as DsKind};
use focalpose::eval::datasets::pix3d;
use focalpose::eval::*;

/// A path that does not exist yet, in a fresh scratch folder.
fn tmp(name: &str) -> ScratchFile {
    Scratch::new(&format!("eval-demo-{name}")).file("out")
}

fn config() -> Config {
    let mut c = Config::release(DsKind::Pix3d);
    c.mesh_points = focalpose::config::MeshPointsSource::MeshVertices;
    c.n_refiner = 2;
    c.net_h = 60;
    c.net_w = 80;
    c
}

fn run(root: &Path, p: PredictorChoice<f64>, shard: Option<(usize, usize)>) -> EvalResults {
    let ds = pix3d::load(root, &root.join("pix3d.json"), &[], None).unwrap();
    let meshes = MeshDb::for_samples(
        &ds.root,
        &ds.samples,
        &MeshLocator::Pix3d,
        &focalpose::mesh::LoadOptions::default(),
    )
    .unwrap();
    run_dataset(
        &ds,
        &meshes,
        &RunOptions {
            config: config(),
            predictor: p,
            shard,
            progress: false,
        },
    )
    .unwrap()
}

#[test]
fn embedded_default_oracle_and_noisy() {
    let root = tmp("demo_ds");
    focalpose::synth::writer::write_demo_dataset(&root, 4).unwrap();
    let res = run(&root, PredictorChoice::Oracle, None);
    assert!(res.failures.is_empty(), "{:?}", res.failures);
    assert_eq!(res.images.len(), 4);
    for r in &res.images {
        let e = r.errors;
        // The oracle converges in one iteration (f64 rounding only).
        assert!(
            e.e_r < 1e-9 && e.e_t < 1e-9 && e.e_f < 1e-9 && e.e_p < 1e-9,
            "{e:?}"
        );
        assert_eq!(r.per_iteration.len(), 3);
        assert!(r.per_iteration[0].e_p < 1e-9);
    }
    let noisy = PredictorChoice::Noisy {
        sigma: 0.03,
        seed: 7,
    };
    let res = run(&root, noisy, None);
    let t = table(&res).unwrap();
    let all = &t.raw.last().unwrap().1;
    assert!(all.median_e_r > 1e-3 && all.median_e_r < 0.5, "{all:?}");
    assert!(all.median_e_f > 1e-4 && all.median_e_p > 1e-4, "{all:?}");
    // Thread independence: 1 and 2 threads give identical bytes.
    let mut outs = Vec::new();
    for n in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap();
        let r = pool.install(|| {
            run(
                &root,
                PredictorChoice::Noisy {
                    sigma: 0.03,
                    seed: 7,
                },
                None,
            )
        });
        outs.push(errors_csv(&r) + &iterations_csv(&r));
    }
    assert_eq!(outs[0], outs[1]);
    assert_eq!(outs[0], errors_csv(&res) + &iterations_csv(&res));
    // Shards of the pipeline run merge into the single-run table.
    let out = tmp("demo_shards");
    let dirs: Vec<PathBuf> = (0..2)
        .map(|k| {
            let r = run(
                &root,
                PredictorChoice::Noisy {
                    sigma: 0.03,
                    seed: 7,
                },
                Some((k, 2)),
            );
            let d = out.join(format!("s{k}"));
            write_outputs(&d, &r, Some((k, 2)), 4).unwrap();
            d
        })
        .collect();
    let merged = merge_shards(&dirs).unwrap();
    assert_eq!(merged, res);
    assert_eq!(table(&merged).unwrap(), t);
    // Plots: SVG files, identical on a rerun.
    let p1 = focalpose::eval::plots::write_all(&res, &out.join("plots1")).unwrap();
    let p2 = focalpose::eval::plots::write_all(&merged, &out.join("plots2")).unwrap();
    assert_eq!(p1.len(), 5);
    for (a, b) in p1.iter().zip(&p2) {
        let (x, y) = (std::fs::read(a).unwrap(), std::fs::read(b).unwrap());
        assert!(String::from_utf8_lossy(&x).contains("<svg"));
        assert_eq!(x, y, "{}", a.display());
    }
    let _ = std::fs::remove_dir_all(&root);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn missing_image_is_a_failure_and_cli_exits_1() {
    let root = tmp("demo_missing");
    focalpose::synth::writer::write_demo_dataset(&root, 3).unwrap();
    std::fs::remove_file(root.join("img/chair/0001.png")).unwrap();
    let res = run(&root, PredictorChoice::Oracle, None);
    assert_eq!(res.images.len(), 2);
    assert_eq!(res.failures.len(), 1);
    assert_eq!(res.failures[0].id, "img/chair/0001.png");
    assert!(
        res.failures[0].reason.to_string().contains("0001.png"),
        "{}",
        res.failures[0].reason
    );
    let out = tmp("demo_missing_out");
    let st = Command::new(crate::support::EXE)
        .args([
            "eval",
            "--quiet",
            "--iterations",
            "1",
            "--net-size",
            "60x80",
            // The demo chair has 1923 release vertices, under the released
            // sample_points' 2000.
            "--mesh-points",
            "mesh-vertices",
            "--pix3d",
        ])
        .arg(&root)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(
        st.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    assert!(String::from_utf8_lossy(&st.stderr).contains("img/chair/0001.png"));
    assert!(out.join("table.md").exists());
    // Bad input: exit 2 with a message naming the problem.
    let st = Command::new(crate::support::EXE)
        .args(["eval", "--quiet", "--pix3d"])
        .arg(&root)
        .args(["--classes", "lamp", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(st.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&st.stderr).contains("lamp"));
    let _ = std::fs::remove_dir_all(&root);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn cli_scores_predictions_and_merges_shards() {
    let fx = root().join("golden/eval/fixture");
    let out = tmp("cli_merge");
    let exe = crate::support::EXE;
    let score = |extra: &[&str], dir: &Path| {
        Command::new(exe)
            .args(["eval", "--quiet", "--pix3d"])
            .arg(&fx)
            .arg("--predictions")
            .arg(fx.join("predictions.jsonl"))
            .args(extra)
            .arg("--out")
            .arg(dir)
            .output()
            .unwrap()
    };
    // The fixture has one image without a prediction: exit 1.
    assert_eq!(score(&[], &out.join("single")).status.code(), Some(1));
    // The image without a prediction (index 10) is in shard 0 of 2.
    let codes: Vec<Option<i32>> = (0..2)
        .map(|k| {
            let s = format!("{k}/2");
            score(&["--shard", &s], &out.join(format!("s{k}")))
                .status
                .code()
        })
        .collect();
    assert_eq!(codes, vec![Some(1), Some(0)]);
    let st = Command::new(exe)
        .args(["eval", "--quiet", "--merge"])
        .arg(out.join("s0"))
        .arg(out.join("s1"))
        .arg("--out")
        .arg(out.join("merged"))
        .output()
        .unwrap();
    assert_eq!(st.status.code(), Some(1));
    for f in ["errors.csv", "failures.csv", "table.md", "table.json"] {
        assert_eq!(
            std::fs::read(out.join("single").join(f)).unwrap(),
            std::fs::read(out.join("merged").join(f)).unwrap(),
            "{f}"
        );
    }
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn synthetic_dataset_is_deterministic() {
    let a = tmp("synth_a");
    let b = tmp("synth_b");
    focalpose::synth::writer::write_demo_dataset(&a, 2).unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    pool.install(|| focalpose::synth::writer::write_demo_dataset(&b, 2).unwrap());
    for f in [
        "pix3d.json",
        "img/chair/0000.png",
        "img/chair/0001.png",
        "mask/chair/0001.png",
        "model/chair/toy_chair/model.obj",
    ] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f}"
        );
    }
    // The reader recovers the scenes (K, pose) of the writer.
    let ds = pix3d::load(&a, &a.join("pix3d.json"), &[], None).unwrap();
    let sc = focalpose::synth::writer::demo_scenes(2);
    for (s, c) in ds.samples.iter().zip(&sc) {
        assert!((s.k.fx - c.k.fx).abs() < 1e-9 && s.k.cx == 320.0);
        for i in 0..3 {
            assert!((s.pose.t[i] - c.pose.t[i]).abs() < 1e-15);
            for j in 0..3 {
                assert!((s.pose.r[i][j] - c.pose.r[i][j]).abs() < 1e-15);
            }
        }
    }
    // Unknown class and missing mesh are errors naming them.
    let bad = focalpose::synth::writer::SynthMesh {
        obj: focalpose::synth::demo::demo_mesh_path(),
        category: "lamp".into(),
        name: "x".into(),
    };
    let e = focalpose::synth::writer::write_pix3d(&[bad], &sc, &tmp("synth_c"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("lamp"), "{e}");
    let missing = focalpose::synth::writer::SynthMesh {
        obj: "/no/such/mesh.obj".into(),
        category: "chair".into(),
        name: "x".into(),
    };
    let e = focalpose::synth::writer::write_pix3d(&[missing], &sc, &tmp("synth_d"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("/no/such/mesh.obj"), "{e}");
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

#[test]
fn cli_network_predictor_reports_failures_per_image() {
    // Untrained reduced-width weights (golden/resnet) give large updates:
    // the pipeline rejects the pose (negative depth) and each image is
    // reported with its id; exit status 1, failures.csv lists them.
    let w = root().join("golden/resnet/r50_div16.pth.tar");
    let out = tmp("cli_network");
    let o = Command::new(crate::support::EXE)
        .args(["eval", "--quiet", "--demo", "2", "--predictor", "network"])
        .arg("--coarse")
        .arg(&w)
        .arg("--refiner")
        .arg(&w)
        .args([
            "--width-divisor",
            "16",
            "--iterations",
            "1",
            "--net-size",
            "60x80",
        ])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("img/chair/0000.png") && err.contains("img/chair/0001.png"),
        "{err}"
    );
    let f = std::fs::read_to_string(out.join("failures.csv")).unwrap();
    assert_eq!(f.lines().count(), 3, "{f}");
    // Half a pair of weights: bad input, exit 2, naming the other flag
    // (no weights at all runs the embedded trained networks).
    let o = Command::new(crate::support::EXE)
        .args(["eval", "--quiet", "--demo", "1", "--predictor", "network"])
        .arg("--coarse")
        .arg(&w)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--refiner"));
    let _ = std::fs::remove_dir_all(&out);
}
