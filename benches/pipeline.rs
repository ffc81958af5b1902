//! End-to-end benchmark (issue: pipeline): release profile, coarse + 15
//! refiner iterations on the 640x640 demo image with full-width ResNet-50
//! networks (generated weights), against its 16 network forward passes alone
//! measured in the same run. Prints the ratio and the peak RSS.
//!
//! `cargo bench --bench pipeline` (2 threads by default: `RAYON_NUM_THREADS`;
//! `FOCALPOSE_PIPELINE_REPS` side-by-side repetitions, default 10;
//! `FOCALPOSE_PIPELINE_SIDE_BY_SIDE=1` skips the criterion groups).

use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::Criterion;
use focalpose::pipeline::{DumpLevel, NetworkPredictor, Pipeline};
use focalpose::resnet::{FocalPoseNet, ResNetConfig};
use focalpose::synth::demo::{
    demo_case, demo_weights, observation, WEIGHT_SEED_COARSE, WEIGHT_SEED_REFINER,
};

fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| {
                l.split_whitespace()
                    .nth(1)
                    .and_then(|v| v.parse::<f64>().ok())
            })
        })
        .map(|kb| kb / 1024.0)
        .unwrap_or(f64::NAN)
}

fn main() {
    let threads: usize = std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let case = demo_case().unwrap();
    let net_cfg = ResNetConfig::resnet50();
    let coarse = Arc::new(
        FocalPoseNet::<f32>::from_state_dict(
            &net_cfg,
            &demo_weights(&net_cfg, WEIGHT_SEED_COARSE).unwrap(),
        )
        .unwrap(),
    );
    let refiner = Arc::new(
        FocalPoseNet::<f32>::from_state_dict(
            &net_cfg,
            &demo_weights(&net_cfg, WEIGHT_SEED_REFINER).unwrap(),
        )
        .unwrap(),
    );
    let rss_loaded = peak_rss_mb();
    let mut cfg = case.config.clone();
    cfg.n_refiner = 15;
    let mut pipe = Pipeline::<f32>::new(cfg, case.renderer.clone(), (640, 640)).unwrap();
    pipe.dump_level = DumpLevel::Geometry;
    let obs = observation::<f32>(&case);
    // The network inputs of a real run, for the forward-only baseline.
    let inputs: Vec<_> = {
        let mut p2 = Pipeline::<f32>::new(
            pipe.geometry.config.clone(),
            case.renderer.clone(),
            (640, 640),
        )
        .unwrap();
        p2.dump_level = DumpLevel::Full;
        let mut pred = NetworkPredictor {
            coarse: coarse.clone(),
            refiner: refiner.clone(),
        };
        let r = pool.install(|| p2.run(&obs, &mut pred).unwrap());
        (1..=16)
            .map(|i| {
                let t = r.dump.get(&format!("iter{i:02}/net_input")).unwrap();
                let d: Vec<f32> = t.data.to_f64().into_iter().map(|x| x as f32).collect();
                focalpose::Tensor::from_vec(&[1, 6, 240, 320], d).unwrap()
            })
            .collect()
    };
    let mut c = Criterion::default()
        .sample_size(10)
        .measurement_time(Duration::from_secs(30))
        .warm_up_time(Duration::from_secs(3))
        .configure_from_args();
    // FOCALPOSE_PIPELINE_SIDE_BY_SIDE=1: only the side-by-side ratio below.
    let criterion_groups = std::env::var_os("FOCALPOSE_PIPELINE_SIDE_BY_SIDE").is_none();
    let mut g = c.benchmark_group(format!("pipeline_release_640x640_{threads}threads"));
    if criterion_groups {
        g.bench_function("end_to_end_coarse_plus_15", |b| {
            b.iter(|| {
                let mut pred = NetworkPredictor {
                    coarse: coarse.clone(),
                    refiner: refiner.clone(),
                };
                pool.install(|| pipe.run(&obs, &mut pred).unwrap())
            })
        });
        g.bench_function("forward_only_16", |b| {
            b.iter(|| {
                pool.install(|| {
                    for (i, x) in inputs.iter().enumerate() {
                        let net = if i == 0 { &coarse } else { &refiner };
                        net.forward(x, false).unwrap();
                    }
                })
            })
        });
    }
    g.finish();
    // A direct side-by-side measurement for the ratio: reps alternate one
    // end-to-end run and its 16 forwards, so both see the same machine
    // state; the ratio of the minima is the least disturbed by other load.
    let reps: usize = std::env::var("FOCALPOSE_PIPELINE_REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    let mut e2e = Vec::with_capacity(reps);
    let mut fwd = Vec::with_capacity(reps);
    for _ in 0..reps {
        let t0 = Instant::now();
        let mut pred = NetworkPredictor {
            coarse: coarse.clone(),
            refiner: refiner.clone(),
        };
        pool.install(|| pipe.run(&obs, &mut pred).unwrap());
        e2e.push(t0.elapsed().as_secs_f64() * 1e3);
        let t0 = Instant::now();
        pool.install(|| {
            for (i, x) in inputs.iter().enumerate() {
                let net = if i == 0 { &coarse } else { &refiner };
                net.forward(x, false).unwrap();
            }
        });
        fwd.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    let mut ratios: Vec<f64> = e2e.iter().zip(&fwd).map(|(e, f)| e / f).collect();
    ratios.sort_by(f64::total_cmp);
    let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    println!(
        "side by side ({reps} reps, {threads} threads): end-to-end min {:.1} / mean {:.1} ms, \
         16 forwards min {:.1} / mean {:.1} ms; ratio of minima {:.3}, of means {:.3}, \
         median per-rep ratio {:.3} (target <= 1.10)",
        min(&e2e),
        mean(&e2e),
        min(&fwd),
        mean(&fwd),
        min(&e2e) / min(&fwd),
        mean(&e2e) / mean(&fwd),
        ratios[reps / 2]
    );
    println!(
        "peak RSS: {:.0} MB after loading two full networks, {:.0} MB at the end (target <= 700 MB)",
        rss_loaded,
        peak_rss_mb()
    );
    c.final_summary();
}
