//! The embedded trained networks (issue 16, `golden/train`).
//!
//! - `eval --demo N --predictor network` with no weight flags runs them on
//!   the held-out synthetic set (seed 1000) and reproduces the committed
//!   200-image evaluation (`golden/train/heldout_eval`, written by the same
//!   command) image for image on its first images;
//! - the embedded weights are the committed files, within the size budget,
//!   with the layout and input size the code assumes;
//! - `run --trained` on a held-out image gives the estimate `eval` scored
//!   for it (ground truth from `golden/train/heldout.json`);
//! - the committed evaluation meets the bars: medians under them
//!   and every mean falling at every iteration.

use std::process::Command;

use crate::support::{root, Scratch, ScratchFile, EXE};

/// A path that does not exist yet, in a fresh scratch folder.
fn tmp(name: &str) -> ScratchFile {
    Scratch::new(&format!("trained-{name}")).file("out")
}

/// `(id, the named columns)` of each row of an eval CSV (`errors.csv`,
/// `iterations.csv`), in file order.
fn rows(path: &std::path::Path, names: &[&str]) -> Vec<(String, Vec<f64>)> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| head.iter().position(|h| *h == n).unwrap();
    let id = col("id");
    let cols: Vec<usize> = names.iter().map(|n| col(n)).collect();
    lines
        .map(|l| {
            let v: Vec<&str> = l.split(',').collect();
            let vals = cols.iter().map(|&i| v[i].parse::<f64>().unwrap()).collect();
            (v[id].to_string(), vals)
        })
        .collect()
}

/// `id -> (e_r, e_t, e_f, e_p)` of an `errors.csv`, in file order.
fn errors(path: &std::path::Path) -> Vec<(String, [f64; 4])> {
    rows(path, &["e_r", "e_t", "e_f", "e_p"])
        .into_iter()
        .map(|(id, v)| (id, [v[0], v[1], v[2], v[3]]))
        .collect()
}

#[test]
fn eval_demo_network_runs_the_trained_networks_on_the_heldout_set() {
    let golden = root().join("golden/train/heldout_eval");
    let all = errors(&golden.join("errors.csv"));
    assert!(
        all.len() >= 200,
        "the committed held-out run has {} images",
        all.len()
    );
    let out = tmp("eval");
    let o = Command::new(EXE)
        .env("XDG_CACHE_HOME", out.with_extension("cache"))
        .args([
            "eval",
            "--quiet",
            "--demo",
            "6",
            "--predictor",
            "network",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let got = errors(&out.join("errors.csv"));
    assert_eq!(got.len(), 6);
    for ((id, e), (gid, g)) in got.iter().zip(&all) {
        assert_eq!(id, gid);
        for k in 0..4 {
            // Bitwise on the generating machine type; the margin covers
            // machines whose float32 GEMM rounds differently (docs/performance.md).
            assert!(
                (e[k] - g[k]).abs() <= 1e-4 * g[k].abs() + 1e-6,
                "{id} error {k}: {} vs committed {}",
                e[k],
                g[k]
            );
        }
    }
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_dir_all(out.with_extension("cache"));
}

#[test]
fn embedded_weights_are_the_committed_files() {
    use focalpose::pipeline::trained;
    let mut total = 0;
    for (name, bytes) in [("coarse", trained::COARSE), ("refiner", trained::REFINER)] {
        let p = root().join(format!("golden/train/weights/{name}.safetensors"));
        let file = std::fs::read(&p).unwrap();
        assert!(
            file == bytes,
            "{} differs from the embedded weights",
            p.display()
        );
        total += file.len();
        let sd = focalpose::resnet::weights::StateDict::from_bytes(&file, name).unwrap();
        assert!(sd.get("pose_fc.weight").is_some());
    }
    assert!(
        total <= 10 << 20,
        "weights take {total} bytes (budget 10 MB)"
    );
    let (c, r) = trained::networks::<f32>().unwrap();
    // Trained, not the identity initialisation: the heads are not zero.
    for net in [c, r] {
        let x = focalpose::Tensor::<f32>::from_vec(
            &[1, 6, trained::NET_SIZE.0, trained::NET_SIZE.1],
            vec![0.5; 6 * trained::NET_SIZE.0 * trained::NET_SIZE.1],
        )
        .unwrap();
        let y = net.forward(&x, false).unwrap().outputs;
        let id = [1.0f32, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        let d: f32 = y.data().iter().zip(id).map(|(a, b)| (a - b).abs()).sum();
        assert!(
            d > 1e-3 && y.data().iter().all(|v| v.is_finite()),
            "{:?}",
            y.data()
        );
    }
}

/// `(e_t, e_f)` of `run --trained` (plus `extra`) on held-out image 0.
fn run_trained_heldout_0(extra: &[&str]) -> (f64, f64) {
    let gt: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(root().join("golden/train/heldout.json")).unwrap(),
    )
    .unwrap();
    let im = &gt["images"][0];
    let nums = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    let b = nums(&im["box"]);
    let k = nums(&im["K"]);
    let o = Command::new(EXE)
        .current_dir(root())
        .args([
            "run",
            "--trained",
            "--json",
            "--mesh",
            "golden/meshes/toy_chair/chair.obj",
        ])
        .args(extra)
        .arg("--image")
        .arg(im["image"].as_str().unwrap())
        .arg("--box")
        .arg(
            b.iter()
                .map(|x| x.to_string())
                .collect::<Vec<_>>()
                .join(","),
        )
        .arg("--K")
        .arg(
            k.iter()
                .map(|x| x.to_string())
                .collect::<Vec<_>>()
                .join(","),
        )
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let f = j["K"][0][0].as_f64().unwrap();
    let e_f = (f - k[0]).abs() / k[0];
    let t: Vec<f64> = (0..3).map(|i| j["TCO"][i][3].as_f64().unwrap()).collect();
    let tg: Vec<f64> = (0..3).map(|i| im["TCO"][i][3].as_f64().unwrap()).collect();
    let norm = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let e_t = norm([t[0] - tg[0], t[1] - tg[1], t[2] - tg[2]]) / norm([tg[0], tg[1], tg[2]]);
    (e_t, e_f)
}

#[test]
fn run_trained_on_a_heldout_image_is_the_eval_run() {
    // `run --trained` on held-out image 0 (its file is the eval dataset's
    // image 0) gives the estimate `eval` scored for that image.
    let (e_t, e_f) = run_trained_heldout_0(&[]);
    let committed = errors(&root().join("golden/train/heldout_eval/errors.csv"));
    let (id, g) = &committed[0];
    assert_eq!(id, "img/chair/0000.png");
    assert!(
        (e_t - g[1]).abs() <= 1e-5 * g[1],
        "e_t {e_t} vs eval {}",
        g[1]
    );
    assert!(
        (e_f - g[2]).abs() <= 1e-5 * g[2] + 1e-9,
        "e_f {e_f} vs eval {}",
        g[2]
    );
    // The opt-in Winograd convolutions: their rounding, carried through 16
    // iterations of a loop that wanders near its solution, moves the end
    // point a little. Measured on this image, whose focal length and depth
    // the refiner walks down from the coarse network's +15 % and +17 %, as
    // e_t and e_f for direct, winograd2, winograd4 and winograd:
    // - committed weights: e_t 0.0234, 0.0224, 0.0242, 0.0241;
    //   e_f 0.0222, 0.0218, 0.0228, 0.0230;
    // - refiner of a1227bb: e_t 0.0191, 0.0148, 0.0166, 0.0135;
    //   e_f 0.0157, 0.0120, 0.0114, 0.0123;
    // - refiner of d2c2813: e_t 0.0078, 0.0063, 0.0031, 0.0041;
    //   e_f 0.0042, 0.0004, 0.0012, 0.0007;
    // - refiner of e2c5819: e_t 0.0073, 0.0047, 0.0014, 0.0073;
    //   e_f 0.0027, 0.0075, 0.0053, 0.0122;
    // - refiner of a16ddfe: e_t 0.0237, 0.0172, 0.0131, 0.0213;
    //   e_f 0.0288, 0.0218, 0.0193, 0.0249;
    // - refiner of 9e2fa2f: e_t 0.0038, 0.0014, 0.0010, 0.0039;
    //   e_f 0.0098, 0.0060, 0.0040, 0.0037;
    // - refiner of 01c678a: e_t 0.0217, 0.0276, 0.0256, 0.0183;
    //   e_f 0.0297, 0.0377, 0.0361, 0.0251;
    // - refiner before 2026-12-21 (fourth session): e_t 0.0319, 0.0240,
    //   0.0340, 0.0122; e_f 0.0355, 0.0292, 0.0386, 0.0153 (and 0.0511 /
    //   0.0609 in `winograd` while it took F(2x2) on layer4 too).
    // The end points are within 3 % of each other, along the focal/depth
    // ambiguity (2-2.5 % with the two sets of weights before those). The
    // check: within 0.03 + 10 % of the direct errors (0.02 + 10 % until
    // the weights of 2026-12-21, evening, whose end points were within
    // 1.8 %).
    for algo in ["winograd2", "winograd4", "winograd"] {
        let (wt, wf) = run_trained_heldout_0(&["--conv3x3", algo]);
        eprintln!("{algo}: e_t {wt} (direct {e_t}), e_f {wf} (direct {e_f})");
        assert!(
            (wt - e_t).abs() < 0.03 + 0.1 * e_t && (wf - e_f).abs() < 0.03 + 0.1 * e_f,
            "{algo}: e_t {wt}, e_f {wf} against direct {e_t}, {e_f}"
        );
    }
}

/// Issue 16's bars, read off the committed 200-image evaluation (which the
/// test above ties to a live run image for image): after the coarse step
/// and 15 refiner iterations the median rotation error is at most 10
/// degrees, the median relative focal error at most 8 % and the median
/// translation error at most 10 % of the depth, and the mean of each of
/// the three errors falls at every iteration (the paper's Fig. 7 curve).
/// The per-iteration file's last iteration must be the errors file.
#[test]
fn committed_heldout_evaluation_meets_the_bars_and_its_mean_curve_falls() {
    let dir = root().join("golden/train/heldout_eval");
    // per iteration (1 = coarse): per image [e_r deg, e_t, e_f], file order
    let mut per: Vec<Vec<(String, [f64; 3])>> = vec![Vec::new(); 16];
    for (id, v) in rows(
        &dir.join("iterations.csv"),
        &["iteration", "e_r", "e_t", "e_f"],
    ) {
        let k = v[0] as usize;
        assert!(
            (1..=16).contains(&k) && v[0] == k as f64,
            "iteration {}",
            v[0]
        );
        per[k - 1].push((id, [v[1].to_degrees(), v[2], v[3]]));
    }
    let n = per[0].len();
    assert!(n >= 200, "{n} images");
    assert!(
        per.iter().all(|p| p.len() == n),
        "an image lacks an iteration"
    );
    let last = errors(&dir.join("errors.csv"));
    assert_eq!(last.len(), n);
    for ((gid, g), (id, e)) in last.iter().zip(&per[15]) {
        assert_eq!(gid, id);
        assert_eq!(g[0].to_degrees(), e[0], "{id}: e_r");
        assert_eq!((g[1], g[2]), (e[1], e[2]), "{id}: e_t, e_f");
    }
    let median = |k: usize| {
        let v: Vec<f64> = per[15].iter().map(|(_, e)| e[k]).collect();
        focalpose::eval::metrics::median(&v).unwrap()
    };
    let (mr, mt, mf) = (median(0), median(1), median(2));
    eprintln!("medians after 16 iterations: e_R {mr:.3} deg, e_t {mt:.4}, e_f {mf:.4}");
    assert!(mr <= 10.0, "median e_R {mr} deg");
    assert!(mt <= 0.10, "median e_t {mt}");
    assert!(mf <= 0.08, "median e_f {mf}");
    for (k, name) in ["e_R", "e_t", "e_f"].iter().enumerate() {
        let means: Vec<f64> = per
            .iter()
            .map(|p| p.iter().map(|(_, e)| e[k]).sum::<f64>() / n as f64)
            .collect();
        eprintln!("mean {name} per iteration: {means:.4?}");
        for i in 1..16 {
            assert!(
                means[i] < means[i - 1],
                "mean {name} rises at iteration {}: {} -> {}",
                i + 1,
                means[i - 1],
                means[i]
            );
        }
    }
}
