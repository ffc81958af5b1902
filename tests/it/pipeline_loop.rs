//! The render-and-compare loop end to end (SPEC 4, 9): golden regression of
//! the demo case, oracle convergence for both profiles, replay, thread-count
//! independence, and `compare` localising an injected perturbation.

use focalpose::config::{Config, DatasetKind, Profile};
use focalpose::dump::compare::{compare, Tolerances};
use focalpose::dump::Dump;
use focalpose::pipeline::{cpu_features, DumpLevel, Pipeline, ReplayPredictor};
use focalpose::synth::demo::{demo_case, golden_dump_path, network_run, oracle_run, DemoCase};
use focalpose::{Pose, Real};

fn case() -> DemoCase {
    demo_case().expect("demo case builds")
}

fn pose_err<T: Real>(p: &Pose<T>, gt: &Pose<f64>) -> f64 {
    let p: Pose<f64> = p.cast();
    let mut worst = 0.0f64;
    for i in 0..3 {
        for j in 0..3 {
            worst = worst.max((p.r[i][j] - gt.r[i][j]).abs());
        }
        worst = worst.max((p.t[i] - gt.t[i]).abs() / gt.t[2].abs());
    }
    worst
}

fn in_pool<R: Send>(n: usize, f: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .unwrap()
        .install(f)
}

#[test]
fn demo_network_dump_matches_committed_golden() {
    let golden = Dump::read(&golden_dump_path()).expect("golden demo dump is committed");
    let run = network_run(&case(), DumpLevel::Geometry).unwrap();
    let same_cpu = golden.meta.get("cpu").and_then(|v| v.as_str()) == Some(cpu_features().as_str());
    let tol = if same_cpu {
        Tolerances::exact()
    } else {
        Tolerances::default()
    };
    let report = compare(&run.dump, &golden, &tol);
    assert!(
        report.only_in_a.is_empty() && report.only_in_b.is_empty(),
        "{}",
        report.to_text()
    );
    assert!(
        report.passed(),
        "demo dump differs from golden (bitwise required: {same_cpu}):\n{}",
        report.to_text()
    );
    assert!(
        report.tensors.len() >= 40,
        "{} tensors",
        report.tensors.len()
    );
}

fn oracle_converges(profile: Profile) {
    let mut c = case();
    c.config = Config::new(profile, DatasetKind::Pix3d);
    c.config.mesh_points = focalpose::config::MeshPointsSource::MeshVertices;
    c.config.n_refiner = 2;
    let r64 = oracle_run::<f64>(&c, DumpLevel::Geometry).unwrap();
    let r32 = oracle_run::<f32>(&c, DumpLevel::Geometry).unwrap();
    // theta^0 is far from the ground truth ...
    assert!(pose_err(&r64.init_pose, &c.gt_pose) > 0.1, "{profile:?}");
    // ... and one iteration lands on it.
    let it1 = &r64.iterations[0];
    let e64 = pose_err(&it1.pose_out, &c.gt_pose);
    let f64_err = (it1.k_out.fx - c.gt_k.fx).abs() / c.gt_k.fx;
    assert!(
        e64 < 1e-12 && f64_err < 1e-14,
        "{profile:?}: f64 pose {e64:e} focal {f64_err:e}"
    );
    let it1 = &r32.iterations[0];
    let e32 = pose_err(&it1.pose_out, &c.gt_pose);
    let f32_err = (it1.k_out.fx as f64 - c.gt_k.fx).abs() / c.gt_k.fx;
    assert!(
        e32 < 1e-5 && f32_err < 1e-6,
        "{profile:?}: f32 pose {e32:e} focal {f32_err:e}"
    );
    // The refiner iterations stay there.
    let e = pose_err(&r64.pose, &c.gt_pose);
    assert!(e < 1e-12, "{profile:?}: final {e:e}");
}

#[test]
fn oracle_converges_in_one_iteration_release() {
    oracle_converges(Profile::Release);
}

#[test]
fn oracle_converges_in_one_iteration_paper() {
    oracle_converges(Profile::Paper);
}

#[test]
fn replay_of_own_outputs_reproduces_dump_bitwise_and_perturbation_is_localised() {
    let c = case();
    let run = network_run(&c, DumpLevel::Geometry).unwrap();
    let bytes = run.dump.to_bytes().unwrap();
    let mut cfg = c.config.clone();
    cfg.n_refiner = focalpose::synth::demo::NETWORK_REFINER_ITERATIONS;
    let pipe = Pipeline::<f32>::new(cfg, c.renderer.clone(), (640, 640)).map(|mut p| {
        p.dump_level = DumpLevel::Geometry;
        p
    });
    let pipe = pipe.unwrap();
    let obs = focalpose::synth::demo::observation::<f32>(&c);
    let mut replay = ReplayPredictor {
        dump: Dump::from_bytes(&bytes, "mem").unwrap(),
    };
    let again = pipe.run(&obs, &mut replay).unwrap();
    assert_eq!(
        again.dump.to_bytes().unwrap(),
        bytes,
        "replay differs from its source dump"
    );

    // Inject a perturbation into the outputs of iteration 2 (vz * 1.01, over the network tolerance of 1e-3).
    let mut perturbed = Dump::from_bytes(&bytes, "mem").unwrap();
    let mut out: Vec<f32> = perturbed
        .get_f64("iter02/outputs")
        .unwrap()
        .into_iter()
        .map(|x| x as f32)
        .collect();
    out[8] *= 1.01;
    perturbed.push("iter02/outputs", &[10], out);
    let mut replay = ReplayPredictor { dump: perturbed };
    let b = pipe.run(&obs, &mut replay).unwrap();
    let report = compare(&b.dump, &run.dump, &Tolerances::default());
    assert_eq!(
        report.first_failure.as_deref(),
        Some("iter02/outputs"),
        "{}",
        report.to_text()
    );
    let pos = report
        .tensors
        .iter()
        .position(|t| t.name == "iter02/outputs")
        .unwrap();
    assert!(report.tensors[..pos]
        .iter()
        .all(|t| t.pass && t.max_abs == 0.0));
    for later in [
        "iter02/TCO_out",
        "iter03/TCO_in",
        "iter03/points_uv",
        "iter03/box_crop",
        "final/TCO",
    ] {
        let t = report.tensors.iter().find(|t| t.name == later).unwrap();
        assert!(!t.pass, "{later} should be flagged:\n{}", report.to_text());
    }
    // vz does not touch the focal: the K chain stays equal.
    let k = report
        .tensors
        .iter()
        .find(|t| t.name == "iter02/K_out")
        .unwrap();
    assert!(k.pass && k.max_abs == 0.0);
}

#[test]
fn dumps_are_bitwise_identical_for_1_2_4_threads() {
    let c = case();
    let base = in_pool(1, || {
        oracle_run::<f32>(&c, DumpLevel::Images)
            .unwrap()
            .dump
            .to_bytes()
            .unwrap()
    });
    for n in [2, 4] {
        let other = in_pool(n, || {
            oracle_run::<f32>(&c, DumpLevel::Images)
                .unwrap()
                .dump
                .to_bytes()
                .unwrap()
        });
        assert!(other == base, "oracle dump differs with {n} threads");
    }
    let net1 = in_pool(1, || {
        network_run(&c, DumpLevel::Geometry)
            .unwrap()
            .dump
            .to_bytes()
            .unwrap()
    });
    let net4 = in_pool(4, || {
        network_run(&c, DumpLevel::Geometry)
            .unwrap()
            .dump
            .to_bytes()
            .unwrap()
    });
    assert!(net1 == net4, "network dump differs between 1 and 4 threads");
}

#[test]
fn dump_records_profile_config_and_version() {
    let c = case();
    let r = oracle_run::<f64>(&c, DumpLevel::Geometry).unwrap();
    let d = Dump::from_bytes(&r.dump.to_bytes().unwrap(), "mem").unwrap();
    assert_eq!(d.meta["profile"], "release");
    assert_eq!(d.meta["dtype"], "F64");
    assert_eq!(d.meta["crate_version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(d.meta["config"]["net_h"], 240);
    let names: Vec<&str> = d.tensors().iter().map(|t| t.name.as_str()).collect();
    assert_eq!(
        &names[..5],
        &[
            "points/init",
            "points/crop",
            "init/TCO",
            "init/K",
            "iter01/TCO_in"
        ]
    );
    assert_eq!(names.last(), Some(&"final/K"));
    assert_eq!(names.iter().filter(|n| n.ends_with("/TCO_out")).count(), 16);
}

/// `run --dump` streams the dump to disk ([`DumpWriter`]): the file holds
/// the bytes of the in-memory dump, at the full level (network taps and
/// features) and for a run that fails (the partial dump, marked
/// incomplete), whatever the thread count; the result keeps only the
/// metadata, `init/*` and `final/*`.
#[test]
fn streamed_dump_has_the_bytes_of_the_in_memory_dump() {
    use focalpose::dump::DumpWriter;
    use focalpose::pipeline::{NetworkPredictor, Predictor, Step};
    use focalpose::resnet::{FocalPoseNet, ResNetConfig};
    use focalpose::synth::demo::{
        demo_weights, observation, NETWORK_REFINER_ITERATIONS, WEIGHT_SEED_COARSE,
        WEIGHT_SEED_REFINER,
    };
    use std::sync::Arc;
    let c = case();
    let net_cfg = ResNetConfig::resnet50();
    let net = |seed| {
        Arc::new(
            FocalPoseNet::<f32>::from_state_dict(&net_cfg, &demo_weights(&net_cfg, seed).unwrap())
                .unwrap(),
        )
    };
    let mut pred = NetworkPredictor {
        coarse: net(WEIGHT_SEED_COARSE),
        refiner: net(WEIGHT_SEED_REFINER),
    };
    let mut cfg = c.config.clone();
    cfg.n_refiner = NETWORK_REFINER_ITERATIONS;
    let mut pipe = Pipeline::<f32>::new(cfg, c.renderer.clone(), (640, 640)).unwrap();
    pipe.dump_level = DumpLevel::Full;
    let obs = observation::<f32>(&c);
    let dir = crate::support::Scratch::new("stream");
    let mem = pipe.run(&obs, &mut pred).unwrap();
    // The full level: network input, features and layer taps included.
    for name in ["iter01/net_input", "iter01/features", "iter02/render"] {
        assert!(mem.dump.get(name).is_some(), "{name}");
    }
    assert!(mem.dump.tensors().iter().any(|t| t.name.contains("layer")));
    let want = mem.dump.to_bytes().unwrap();
    for threads in [1, 3] {
        let p = dir.join(format!("t{threads}.safetensors"));
        let mut w = DumpWriter::create(&p).unwrap();
        let r = in_pool(threads, || {
            pipe.run_partial_streaming(&obs, &mut pred, &mut w)
        })
        .unwrap();
        // Only what the result reports is kept in memory.
        let names: Vec<&str> = r.dump.tensors().iter().map(|t| t.name.as_str()).collect();
        assert_eq!(names, ["init/TCO", "init/K", "final/TCO", "final/K"]);
        assert_eq!(r.pose.t, mem.pose.t);
        w.finish(&r.dump.meta).unwrap();
        assert!(std::fs::read(&p).unwrap() == want, "{threads} threads");
    }
    // A run that fails at iteration 2's update: the partial dump.
    let bad_cfg = {
        let mut cfg = c.config.clone();
        cfg.n_refiner = 3;
        cfg
    };
    let mut bad_pipe = Pipeline::<f32>::new(bad_cfg, c.renderer.clone(), (640, 640)).unwrap();
    bad_pipe.dump_level = DumpLevel::Images;
    let mut src = mem.dump.clone();
    let mut out: Vec<f32> = src
        .get_f64("iter02/outputs")
        .unwrap()
        .into_iter()
        .map(|x| x as f32)
        .collect();
    out[8] = -50.0; // vz: the object behind the camera
    src.push("iter02/outputs", &[10], out);
    let mut replay = ReplayPredictor { dump: src.clone() };
    let failure = bad_pipe
        .run_partial(&obs, &mut replay as &mut dyn Predictor<f32>)
        .unwrap_err();
    assert_eq!(failure.step, Some(Step::Update));
    let want = failure.dump.to_bytes().unwrap();
    let p = dir.join("partial.safetensors");
    let mut w = DumpWriter::create(&p).unwrap();
    let mut replay = ReplayPredictor { dump: src };
    let f2 = bad_pipe
        .run_partial_streaming(&obs, &mut replay, &mut w)
        .unwrap_err();
    assert_eq!((f2.iteration, f2.step), (2, Some(Step::Update)));
    assert_eq!(
        f2.dump.meta.get("incomplete"),
        failure.dump.meta.get("incomplete")
    );
    w.finish(&f2.dump.meta).unwrap();
    assert!(std::fs::read(&p).unwrap() == want);
    let d = Dump::read(&p).unwrap();
    assert!(d.get("iter02/render").is_some() && d.get("iter02/TCO_out").is_some());
    let _ = std::fs::remove_dir_all(&dir);
}
