//! `synth --network-inputs` (issue 16): the training shards are a pure
//! function of the arguments for any thread count; their scenes are the
//! SPEC 8 scenes `synth` writes for the same seed; and each sample's render
//! half is exactly what `focalpose render` draws at the recorded `K_crop_in`
//! and `TCO_in` (the loop's render, docs/spec.md 4.4).

use std::path::Path;
use std::process::Command;

use focalpose::dump::Dump;

use crate::support::{root, Scratch, ScratchFile, EXE};

/// A path that does not exist yet, in a fresh scratch folder.
fn tmp(name: &str) -> ScratchFile {
    Scratch::new(&format!("train-inputs-{name}")).file("out")
}

fn write(out: &Path, threads: &str) {
    write_with(out, threads, &[]);
}

fn write_with(out: &Path, threads: &str, extra: &[&str]) {
    let o = Command::new(EXE)
        .env("RAYON_NUM_THREADS", threads)
        .env("XDG_CACHE_HOME", out.with_extension("cache"))
        .args([
            "synth",
            "--network-inputs",
            "--n",
            "5",
            "--seed",
            "5",
            "--shard-size",
            "3",
        ])
        .args([
            "--mesh",
            "golden/meshes/toy_chair/chair.obj:chair:toy_chair",
        ])
        .args(extra)
        .arg("--out")
        .arg(out)
        .current_dir(root())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn f64s(d: &Dump, name: &str) -> Vec<f64> {
    d.get_f64(name).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// `synth --network-inputs ARGS --out (fresh, in folders that do not
/// exist)` exits 2 with every one of `needles` in its error, and leaves
/// nothing behind: no output and none of the folders above it.
fn assert_refused(args: &[&str], needles: &[&str]) {
    let scratch = Scratch::new("train-inputs-refused");
    let o = Command::new(EXE)
        .args(["synth", "--network-inputs"])
        .args(args)
        .arg("--out")
        .arg(scratch.join("new/nested/out"))
        .current_dir(root())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{args:?}");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(needles.iter().all(|n| err.contains(n)), "{args:?}: {err}");
    let left: Vec<_> = std::fs::read_dir(&scratch).unwrap().collect();
    assert!(left.is_empty(), "{args:?} left {left:?}");
}

#[test]
fn shards_are_deterministic_and_match_the_renderer() {
    let (a, b) = (tmp("a"), tmp("b"));
    write(&a, "1");
    write(&b, "2");
    let names = ["coarse_0000", "coarse_0001", "refiner_0000", "refiner_0001"];
    for n in names {
        let (x, y) = (
            std::fs::read(a.join(format!("{n}.safetensors"))).unwrap(),
            std::fs::read(b.join(format!("{n}.safetensors"))).unwrap(),
        );
        assert!(x == y, "{n} differs between 1 and 2 threads");
    }
    // The scenes are those of `synth` with the same seed (its K is f).
    let ds = tmp("ds");
    let o = Command::new(EXE)
        .args(["synth", "--n", "5", "--seed", "5"])
        .args([
            "--mesh",
            "golden/meshes/toy_chair/chair.obj:chair:toy_chair",
        ])
        .arg("--out")
        .arg(&ds)
        .current_dir(root())
        .output()
        .unwrap();
    assert!(o.status.success());
    let pix3d: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ds.join("pix3d.json")).unwrap()).unwrap();
    let mut checked_render = 0;
    for (stage, shard, first) in [
        ("coarse", 0, 0),
        ("coarse", 1, 3),
        ("refiner", 0, 0),
        ("refiner", 1, 3),
    ] {
        let d = Dump::read(&a.join(format!("{stage}_{shard:04}.safetensors"))).unwrap();
        let input = d.get("input").unwrap();
        let nb = input.shape[0];
        assert_eq!(&input.shape[1..], &[6, 120, 160]);
        let k_gt = f64s(&d, "K_gt");
        let k_crop = f64s(&d, "K_crop_in");
        let tco_in = f64s(&d, "TCO_in");
        let tco_gt = f64s(&d, "TCO_gt");
        for i in 0..nb {
            let e = &pix3d[first + i];
            let f = e["focal_length"].as_f64().unwrap() * 640.0 / 32.0;
            assert!(
                (k_gt[9 * i] - f).abs() < 1e-9 * f,
                "{stage} scene {}",
                first + i
            );
            let dt: f64 = (0..16)
                .map(|j| (tco_in[16 * i + j] - tco_gt[16 * i + j]).abs())
                .sum();
            assert!(
                dt > 1e-3,
                "{stage} sample {i}: the input pose is the ground truth"
            );
        }
        // Render half of the first sample: the renderer at K_crop_in, TCO_in.
        let kc = &k_crop[0..9];
        let t = &tco_in[0..16];
        let pose: Vec<String> = [
            t[0], t[1], t[2], t[4], t[5], t[6], t[8], t[9], t[10], t[3], t[7], t[11],
        ]
        .iter()
        .map(|v| format!("{v:?}"))
        .collect();
        let png = a.join(format!("{stage}{shard}.png"));
        let o = Command::new(EXE)
            .args([
                "render",
                "--mesh",
                "golden/meshes/toy_chair/chair.obj",
                "--size",
                "120x160",
            ])
            .args(["--offset", "0.5,0.5", "--K"])
            .arg(format!("{:?},{:?},{:?},{:?}", kc[0], kc[4], kc[2], kc[5]))
            .arg("--pose")
            .arg(pose.join(","))
            .arg("-o")
            .arg(&png)
            .current_dir(root())
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let img = image::open(&png).unwrap().to_rgb8();
        let focalpose::dump::DumpData::U8(px) = &input.data else {
            panic!("input is not u8")
        };
        let plane = 120 * 160;
        let mut lit = 0;
        for (j, p) in img.pixels().enumerate() {
            for c in 0..3 {
                assert_eq!(
                    px[(3 + c) * plane + j],
                    p.0[c],
                    "{stage}{shard} render pixel {j}"
                );
            }
            lit += usize::from(p.0 != [0, 0, 0]);
        }
        assert!(lit > 200, "{stage}{shard}: render nearly empty ({lit} px)");
        // The crop half is a picture, not a constant.
        let crop = &px[..3 * plane];
        assert!(crop.iter().max() != crop.iter().min());
        checked_render += 1;
    }
    assert_eq!(checked_render, 4);
}

/// `--from-trained-iterates`: the refiner samples start where the embedded
/// trained networks' f32 loop is (a state of that loop: f32 values, the
/// coarse K_out with the GT principal point), the bytes are the same for 1
/// and 2 threads, the metadata names the weights, and the coarse shards are
/// those of the noise mode.
#[test]
fn trained_iterate_samples_are_loop_states() {
    let (a, b, c) = (tmp("it_a"), tmp("it_b"), tmp("it_noise"));
    write_with(&a, "1", &["--from-trained-iterates"]);
    write_with(&b, "2", &["--from-trained-iterates"]);
    write(&c, "2");
    for n in ["coarse_0000", "coarse_0001", "refiner_0000", "refiner_0001"] {
        let x = std::fs::read(a.join(format!("{n}.safetensors"))).unwrap();
        assert!(
            x == std::fs::read(b.join(format!("{n}.safetensors"))).unwrap(),
            "{n}: threads"
        );
        let noise = std::fs::read(c.join(format!("{n}.safetensors"))).unwrap();
        let da = Dump::read(&a.join(format!("{n}.safetensors"))).unwrap();
        let dc = Dump::read(&c.join(format!("{n}.safetensors"))).unwrap();
        if n.starts_with("coarse") {
            assert_eq!(f64s(&da, "TCO_in"), f64s(&dc, "TCO_in"), "{n}");
            assert_eq!(
                da.get("input").unwrap().data,
                dc.get("input").unwrap().data,
                "{n}"
            );
        } else {
            assert!(x != noise, "{n}: iterates equal the noise mode");
        }
    }
    let mut states = 0;
    for shard in 0..2 {
        let d = Dump::read(&a.join(format!("refiner_{shard:04}.safetensors"))).unwrap();
        // (Dump::read takes the `focalpose` metadata object as its meta.)
        let info = serde_json::Value::Object(d.meta.clone());
        let h = info["refiner_init"]["trained_iterates"].as_str().unwrap();
        assert_eq!(h.len(), 16, "{info}");
        let (k_in, k_gt) = (f64s(&d, "K_in"), f64s(&d, "K_gt"));
        let (t_in, t_gt) = (f64s(&d, "TCO_in"), f64s(&d, "TCO_gt"));
        for i in 0..k_in.len() / 9 {
            let k = &k_in[9 * i..9 * i + 9];
            for v in k.iter().chain(&t_in[16 * i..16 * i + 16]) {
                assert_eq!(
                    *v, *v as f32 as f64,
                    "refiner {shard}/{i}: {v} is not an f32 state"
                );
            }
            assert_eq!(k[0], k[4], "square pixels");
            assert_eq!(k[2] as f32, k_gt[9 * i + 2] as f32, "principal point x");
            assert_eq!(k[5] as f32, k_gt[9 * i + 5] as f32, "principal point y");
            // Neither the initial focal (600) nor the ground truth.
            assert!(k[0] != 600.0 && (k[0] - k_gt[9 * i]).abs() > 1e-3, "{k:?}");
            let dt: f64 = (0..16)
                .map(|j| (t_in[16 * i + j] - t_gt[16 * i + j]).abs())
                .sum();
            assert!(dt > 1e-4, "refiner {shard}/{i}: the ground truth");
            states += 1;
        }
    }
    assert_eq!(states, 5);
    // Another network size than the trained one is refused.
    assert_refused(
        &[
            "--from-trained-iterates",
            "--n",
            "1",
            "--net-size",
            "240x320",
        ],
        &["--from-trained-iterates", "120x160"],
    );
}

/// `--iterates-from J`: the refiner iteration is drawn from J on only. At
/// J = 15 (the last) every sample is the input of iteration 15: a loop
/// state (f32), other than the default draw's for some scene, recorded in
/// the metadata; the coarse samples are unchanged. J beyond the loop, 0,
/// or without --from-trained-iterates is refused.
#[test]
fn late_trained_iterates_only() {
    let (a, b) = (tmp("late_a"), tmp("late_b"));
    write_with(
        &a,
        "2",
        &["--from-trained-iterates", "--iterates-from", "15"],
    );
    write_with(&b, "2", &["--from-trained-iterates"]);
    let mut differ = 0;
    for shard in 0..2 {
        // The coarse shards: the same tensors (their metadata names the
        // refiner's draw too).
        let n = format!("coarse_{shard:04}.safetensors");
        let (ca, cb) = (
            Dump::read(&a.join(&n)).unwrap(),
            Dump::read(&b.join(&n)).unwrap(),
        );
        assert_eq!(f64s(&ca, "TCO_in"), f64s(&cb, "TCO_in"), "{n}");
        assert_eq!(
            ca.get("input").unwrap().data,
            cb.get("input").unwrap().data,
            "{n}"
        );
        let da = Dump::read(&a.join(format!("refiner_{shard:04}.safetensors"))).unwrap();
        let db = Dump::read(&b.join(format!("refiner_{shard:04}.safetensors"))).unwrap();
        let info = serde_json::Value::Object(da.meta.clone());
        assert_eq!(info["refiner_init"]["first_iterate"], 15, "{info}");
        let info_b = serde_json::Value::Object(db.meta.clone());
        assert!(
            info_b["refiner_init"].get("first_iterate").is_none(),
            "{info_b}"
        );
        let (ta, tb) = (f64s(&da, "TCO_in"), f64s(&db, "TCO_in"));
        assert!(ta.iter().all(|v| *v == *v as f32 as f64), "f32 loop states");
        differ += (0..ta.len() / 16)
            .filter(|i| ta[16 * i..16 * i + 16] != tb[16 * i..16 * i + 16])
            .count();
    }
    assert!(differ > 0, "every default draw was iteration 15");
    assert_refused(
        &[
            "--from-trained-iterates",
            "--iterates-from",
            "16",
            "--n",
            "1",
        ],
        &["first trained iterate", "16", "1 to 15"],
    );
    assert_refused(
        &[
            "--from-trained-iterates",
            "--iterates-from",
            "0",
            "--n",
            "1",
        ],
        &["--iterates-from"],
    );
    assert_refused(
        &["--iterates-from", "3", "--n", "1"],
        &["--from-trained-iterates"],
    );
}

/// `--from-trained-iterates --mirror-focal-depth`: the iterates of even
/// scenes are the unmirrored run's, bit for bit; those of odd scenes have
/// the same rotation, x, y and principal point, the same `f / z` to
/// rounding, and the opposite shared focal/depth log error
/// `(ln f/f* + ln z/z*) / 2` (checked on scenes where it is not tiny); the
/// metadata records it; without `--from-trained-iterates` it is refused.
#[test]
fn mirrored_trained_iterates() {
    let (a, b) = (tmp("mirror_a"), tmp("mirror_b"));
    write_with(
        &a,
        "2",
        &["--from-trained-iterates", "--mirror-focal-depth"],
    );
    write_with(&b, "2", &["--from-trained-iterates"]);
    let (mut even, mut odd) = (0, 0);
    for shard in 0..2 {
        let n = format!("refiner_{shard:04}.safetensors");
        let (da, db) = (
            Dump::read(&a.join(&n)).unwrap(),
            Dump::read(&b.join(&n)).unwrap(),
        );
        let info = serde_json::Value::Object(da.meta.clone());
        assert_eq!(
            info["refiner_init"]["mirror_focal_depth"], "odd scenes",
            "{info}"
        );
        let info_b = serde_json::Value::Object(db.meta.clone());
        assert!(
            info_b["refiner_init"].get("mirror_focal_depth").is_none(),
            "{info_b}"
        );
        let scenes = f64s(&da, "scene");
        assert_eq!(scenes, f64s(&db, "scene"));
        let (ta, tb, tg) = (
            f64s(&da, "TCO_in"),
            f64s(&db, "TCO_in"),
            f64s(&da, "TCO_gt"),
        );
        let (ka, kb, kg) = (f64s(&da, "K_in"), f64s(&db, "K_in"), f64s(&da, "K_gt"));
        for (i, scene) in scenes.iter().enumerate() {
            let (t, k) = (16 * i..16 * i + 16, 9 * i..9 * i + 9);
            if (*scene as u64).is_multiple_of(2) {
                assert_eq!(ta[t.clone()], tb[t], "scene {scene}");
                assert_eq!(ka[k.clone()], kb[k], "scene {scene}");
                even += 1;
                continue;
            }
            let (ta, tb, tg) = (&ta[t.clone()], &tb[t.clone()], &tg[t]);
            let (ka, kb, kg) = (&ka[k.clone()], &kb[k.clone()], &kg[k]);
            // Rotation rows and x, y unchanged; cx, cy unchanged.
            for j in [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10] {
                assert_eq!(ta[j], tb[j], "scene {scene} TCO[{j}]");
            }
            assert_eq!((ka[2], ka[5]), (kb[2], kb[5]), "scene {scene}");
            let ratio = |k: &[f64], t: &[f64]| k[0] / t[11];
            assert!(
                (ratio(ka, ta) / ratio(kb, tb) - 1.0).abs() < 1e-12,
                "scene {scene}: f/z {} vs {}",
                ratio(ka, ta),
                ratio(kb, tb)
            );
            let shared = |k: &[f64], t: &[f64]| 0.5 * ((k[0] / kg[0]).ln() + (t[11] / tg[11]).ln());
            let (sa, sb) = (shared(ka, ta), shared(kb, tb));
            assert!(
                (sa + sb).abs() < 1e-9,
                "scene {scene}: shared error {sa} vs {sb}"
            );
            if sb.abs() > 1e-3 {
                odd += 1;
            }
        }
    }
    assert!(
        even >= 2 && odd >= 1,
        "even {even}, odd with a shared error {odd}"
    );
    assert_refused(
        &["--mirror-focal-depth", "--n", "1"],
        &["--from-trained-iterates"],
    );
}

/// `--focal-depth-noise STD`: each refiner sample is the noise mode's draw
/// with its focal length and depth multiplied by one shared factor
/// `exp(scale STD n)` (the noise scales 1 and 2 alternate): rotation, x
/// and y and the principal point are the noise mode's, `f / z` is the
/// noise mode's to rounding, and `ln(factor) / (scale STD)` is a plausible
/// standard normal; the coarse shards are the noise mode's; a negative value
/// is refused.
#[test]
fn focal_depth_noise_scales_focal_and_depth_together() {
    let (a, c) = (tmp("fz_a"), tmp("fz_noise"));
    write_with(&a, "2", &["--focal-depth-noise", "0.3"]);
    write(&c, "2");
    let mut logs = Vec::new();
    for shard in 0..2 {
        let n = format!("coarse_{shard:04}.safetensors");
        assert_eq!(
            Dump::read(&a.join(&n)).unwrap().get("input").unwrap().data,
            Dump::read(&c.join(&n)).unwrap().get("input").unwrap().data,
            "{n}"
        );
        let n = format!("refiner_{shard:04}.safetensors");
        let (da, dc) = (
            Dump::read(&a.join(&n)).unwrap(),
            Dump::read(&c.join(&n)).unwrap(),
        );
        let info = serde_json::Value::Object(da.meta.clone());
        assert_eq!(info["focal_depth_std"].as_f64(), Some(0.3), "{info}");
        let (ka, kc) = (f64s(&da, "K_in"), f64s(&dc, "K_in"));
        let (ta, tc) = (f64s(&da, "TCO_in"), f64s(&dc, "TCO_in"));
        for i in 0..ka.len() / 9 {
            let (k, kn, t, tn) = (
                &ka[9 * i..9 * i + 9],
                &kc[9 * i..9 * i + 9],
                &ta[16 * i..16 * i + 16],
                &tc[16 * i..16 * i + 16],
            );
            for j in [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 12, 13, 14, 15] {
                assert_eq!(t[j], tn[j], "refiner {shard}/{i}: TCO_in[{j}]");
            }
            assert_eq!((k[2], k[5]), (kn[2], kn[5]), "principal point");
            let s = k[0] / kn[0];
            assert!(
                (k[4] / kn[4] - s).abs() < 1e-12 && (t[11] / tn[11] - s).abs() < 1e-12,
                "refiner {shard}/{i}: f x {s}, fy x {}, z x {}",
                k[4] / kn[4],
                t[11] / tn[11]
            );
            let scene = 3 * shard + i;
            logs.push(s.ln() / if scene % 2 == 0 { 0.3 } else { 0.6 });
        }
    }
    assert_eq!(logs.len(), 5);
    // Five standard normals: none is 0 and none is beyond 5.
    assert!(
        logs.iter().all(|n| n.abs() > 1e-6 && n.abs() < 5.0),
        "{logs:?}"
    );
    assert_refused(
        &["--n", "1", "--focal-depth-noise=-0.1"],
        &["focal/depth noise", "-0.1"],
    );
}

/// `--iterates-coarse C --iterates-refiner R`: the iterates of another
/// pair's loop (a training round's weights, before they are embedded). The
/// committed files give the embedded networks' shards byte for byte (the
/// metadata names the weights by content); the two swapped give other
/// refiner samples, a weights hash of their own and the same coarse
/// tensors. One flag without the other, a missing file and a file that is
/// not a network of the trained layout are refused, naming it.
#[test]
fn trained_iterates_from_weight_files() {
    let w = "golden/train/weights";
    let (coarse, refiner) = (
        format!("{w}/coarse.safetensors"),
        format!("{w}/refiner.safetensors"),
    );
    let (emb, files, swapped) = (tmp("w_emb"), tmp("w_files"), tmp("w_swapped"));
    write_with(&emb, "2", &["--from-trained-iterates"]);
    for (out, c, r) in [(&files, &coarse, &refiner), (&swapped, &refiner, &coarse)] {
        let flags = [
            "--from-trained-iterates",
            "--iterates-coarse",
            c,
            "--iterates-refiner",
            r,
        ];
        write_with(out, "2", &flags);
    }
    let hash = |d: &Path| {
        let d = Dump::read(&d.join("refiner_0000.safetensors")).unwrap();
        serde_json::Value::Object(d.meta.clone())["refiner_init"]["trained_iterates"]
            .as_str()
            .unwrap()
            .to_string()
    };
    assert_ne!(hash(&emb), hash(&swapped));
    for n in ["coarse_0000", "coarse_0001", "refiner_0000", "refiner_0001"] {
        let f = format!("{n}.safetensors");
        let e = std::fs::read(emb.join(&f)).unwrap();
        assert!(
            e == std::fs::read(files.join(&f)).unwrap(),
            "{n}: files vs embedded"
        );
        let (de, ds) = (
            Dump::read(&emb.join(&f)).unwrap(),
            Dump::read(&swapped.join(&f)).unwrap(),
        );
        let (ie, is) = (
            &de.get("input").unwrap().data,
            &ds.get("input").unwrap().data,
        );
        if n.starts_with("coarse") {
            assert_eq!(ie, is, "{n}");
            assert_eq!(f64s(&de, "TCO_in"), f64s(&ds, "TCO_in"), "{n}");
        } else {
            assert_ne!(f64s(&de, "TCO_in"), f64s(&ds, "TCO_in"), "{n}");
        }
    }
    // (--iterates-coarse, --iterates-refiner or none, what the error names)
    let missing = "golden/train/weights/missing.safetensors";
    let not_a_net = "golden/meshes/toy_chair/chair.obj";
    for (c, r, needles) in [
        (coarse.as_str(), None, &["--iterates-refiner"][..]),
        (
            missing,
            Some(refiner.as_str()),
            &["--iterates-coarse", "missing.safetensors"][..],
        ),
        (coarse.as_str(), Some(not_a_net), &["chair.obj"][..]),
    ] {
        let mut args = vec![
            "--from-trained-iterates",
            "--n",
            "1",
            "--iterates-coarse",
            c,
        ];
        if let Some(r) = r {
            args.extend(["--iterates-refiner", r]);
        }
        assert_refused(&args, needles);
    }
}
