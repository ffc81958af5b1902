//! Benchmarks of the network F (issue 4): ResNet-50 forward, batch 1, at
//! 240x320 (release), 200x300 and 640x640 (paper), f32 at 1 and 2 rayon
//! threads and f64 at 2 threads; then a per-layer-type GFLOP/s table
//! (GFLOP = 2 x MACs). Baselines (torch eager, torch inductor,
//! onnxruntime) on the same shapes and threads: `benches/baselines.py`.
//!
//! Run: `cargo bench --bench resnet -- --sample-size 10`; only the
//! per-layer tables: `FOCALPOSE_PROFILE_ONLY=1 cargo bench --profile release
//! --bench resnet` (`FOCALPOSE_PROFILE_SPLIT=1`: per stage;
//! `FOCALPOSE_PROFILE_SHAPE=HxW`: f32 at that size, 1 and 2 threads,
//! instead of the 240x320 tables). Also:
//! `FOCALPOSE_CONV3X3=winograd2|winograd4|winograd` (the opt-in 3x3 algorithm),
//! `FOCALPOSE_GEMM_SHAPES=1` (faer alone on the network's GEMM shapes,
//! more as `GEMM_EXTRA="m,n,k;m,n,k"`), `FOCALPOSE_FORWARD_HASH=1` (a hash of
//! the outputs and taps: a change that must keep the bits keeps it).

use criterion::{criterion_group, criterion_main, Criterion};
use focalpose::resnet::{generate_input, generate_weights, Conv3x3, FocalPoseNet, ResNetConfig};
use focalpose::{Real, Tensor};
use std::time::Duration;

fn pool(n: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .unwrap()
}

fn print_profile<T: Real>(net: &FocalPoseNet<T>, x: &Tensor<T>, label: &str, threads: usize) {
    let s = x.shape();
    let p = pool(threads);
    // Warm up, then keep the best of 3 per kind (FOCALPOSE_PROFILE_REPS:
    // more, for a noisy machine).
    let reps: usize = std::env::var("FOCALPOSE_PROFILE_REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let mut best: Vec<(&'static str, u64, f64)> = Vec::new();
    for _ in 0..=reps {
        let prof = p.install(|| net.profile(x.data(), s[2], s[3]));
        if best.is_empty() {
            best = prof.kinds;
            for b in best.iter_mut() {
                b.2 = f64::INFINITY;
            }
            continue;
        }
        for (b, k) in best.iter_mut().zip(&prof.kinds) {
            b.2 = b.2.min(k.2);
        }
    }
    let total: f64 = best.iter().map(|b| b.2).sum();
    let macs: u64 = best.iter().map(|b| b.1).sum();
    // The whole forward as the CLI times it: min and median of 7 (or more).
    let mut whole: Vec<f64> = (0..reps.max(7))
        .map(|_| {
            let t0 = std::time::Instant::now();
            p.install(|| net.forward(x, false).unwrap());
            t0.elapsed().as_secs_f64()
        })
        .collect();
    whole.sort_by(f64::total_cmp);
    eprintln!(
        "profile {label} {threads} thr: total {:.1} ms (sum of per-kind minima; whole forward \
         min {:.1} median {:.1} ms), {:.1} GFLOP, {:.1} GFLOP/s",
        total * 1e3,
        whole[0] * 1e3,
        whole[whole.len() / 2] * 1e3,
        2.0 * macs as f64 / 1e9,
        2.0 * macs as f64 / 1e9 / total
    );
    for (kind, m, t) in &best {
        eprintln!(
            "  {kind:>14}: {:7.2} ms  {:6.2} GFLOP  {:6.1} GFLOP/s",
            t * 1e3,
            2.0 * *m as f64 / 1e9,
            if *m > 0 {
                2.0 * *m as f64 / 1e9 / t
            } else {
                0.0
            }
        );
    }
}

fn gemm_shapes() {
    use focalpose::resnet::layers::gemm;
    let p = pool(1);
    let extra: Vec<(usize, usize, usize)> = std::env::var("GEMM_EXTRA")
        .map(|v| {
            v.split(';')
                .map(|t| {
                    let d: Vec<usize> = t.split(',').map(|x| x.parse().unwrap()).collect();
                    (d[0], d[1], d[2])
                })
                .collect()
        })
        .unwrap_or_default();
    for (m, n, k) in extra.into_iter().chain([
        (1024, 1024, 1024),
        (64, 1024, 64),
        (64, 1024, 256),
        (256, 1024, 64),
        (64, 4800, 576),
        (64, 800, 294),
        (128, 1200, 1152),
        (256, 300, 2304),
        (1024, 300, 256),
        (512, 80, 4608),
        (2048, 80, 512),
    ]) {
        let a: Vec<f32> = (0..m * k).map(|i| (i % 7) as f32 * 0.1).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i % 5) as f32 * 0.1).collect();
        let mut c = vec![0f32; m * n];
        let mut best = f64::INFINITY;
        let reps = (2e8 / (m * n * k) as f64).ceil() as usize;
        for _ in 0..5 {
            let t0 = std::time::Instant::now();
            for _ in 0..reps {
                p.install(|| gemm(m, n, k, &a, k, &b, n, &mut c, n));
            }
            best = best.min(t0.elapsed().as_secs_f64() / reps as f64);
        }
        eprintln!(
            "gemm m={m:5} n={n:5} k={k:5}: {:7.3} ms {:6.1} GFLOP/s",
            best * 1e3,
            2.0 * (m * n * k) as f64 / best / 1e9
        );
    }
}

fn bench(c: &mut Criterion) {
    let cfg = ResNetConfig::resnet50();
    let sd = generate_weights(&cfg, 1);
    let mut n32 = FocalPoseNet::<f32>::from_state_dict(&cfg, &sd).unwrap();
    let mut n64 = FocalPoseNet::<f64>::from_state_dict(&cfg, &sd).unwrap();
    // `FOCALPOSE_CONV3X3=winograd2|winograd4|winograd`: the opt-in 3x3 algorithm.
    if let Ok(a) = std::env::var("FOCALPOSE_CONV3X3") {
        let algo = Conv3x3::parse(&a)
            .expect("FOCALPOSE_CONV3X3: direct, winograd2, winograd4 or winograd");
        n32.set_conv3x3(algo);
        n64.set_conv3x3(algo);
    }
    // `FOCALPOSE_GEMM_SHAPES=1`: GFLOP/s of the GEMM alone on the network's
    // shapes (m = cout, n = output pixels per call, k = cin k^2), 1 thread.
    if std::env::var_os("FOCALPOSE_GEMM_SHAPES").is_some() {
        gemm_shapes();
        return;
    }
    // `FOCALPOSE_FORWARD_HASH=1`: a hash of the outputs and taps, f32 at the
    // three sizes and f64 at 240x320, on 2 threads (a change that must keep
    // the bits keeps it).
    if std::env::var_os("FOCALPOSE_FORWARD_HASH").is_some() {
        fn hash<T: Real>(o: &focalpose::resnet::ForwardOutput<T>) -> u64 {
            let mut hsh = 0xcbf2_9ce4_8422_2325u64;
            for t in std::iter::once(&o.outputs).chain(o.taps.iter().map(|(_, t)| t)) {
                for v in t.data() {
                    let b = v.to_f64().to_bits();
                    hsh = (hsh ^ b ^ (b >> 29)).wrapping_mul(0x100_0000_01b3);
                }
            }
            hsh
        }
        for (h, w) in [(240usize, 320usize), (200, 300), (640, 640)] {
            let x = generate_input(1, "bench", &[1, 6, h, w]);
            let o = pool(2).install(|| n32.forward(&x, true).unwrap());
            eprintln!("hash {h}x{w}: {:016x}", hash(&o));
        }
        let x = generate_input(1, "bench", &[1, 6, 240, 320]).cast();
        let o = pool(2).install(|| n64.forward(&x, true).unwrap());
        eprintln!("hash f64 240x320: {:016x}", hash(&o));
        return;
    }
    // `FOCALPOSE_PROFILE_ONLY=1`: only the per-layer tables (quick).
    if std::env::var_os("FOCALPOSE_PROFILE_ONLY").is_some() {
        if let Ok(shape) = std::env::var("FOCALPOSE_PROFILE_SHAPE") {
            let (h, w) = shape
                .split_once('x')
                .and_then(|(h, w)| Some((h.parse().ok()?, w.parse().ok()?)))
                .expect("FOCALPOSE_PROFILE_SHAPE is HxW, e.g. 640x640");
            let x = generate_input(1, "bench", &[1, 6, h, w]);
            print_profile(&n32, &x, &format!("f32 {h}x{w}"), 1);
            print_profile(&n32, &x, &format!("f32 {h}x{w}"), 2);
            return;
        }
        let x = generate_input(1, "bench", &[1, 6, 240, 320]);
        print_profile(&n32, &x, "f32 240x320", 1);
        print_profile(&n32, &x, "f32 240x320", 2);
        print_profile(&n64, &x.cast(), "f64 240x320", 1);
        return;
    }
    let mut g = c.benchmark_group("resnet50_forward");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    for (h, w) in [(240usize, 320usize), (200, 300), (640, 640)] {
        let x = generate_input(1, "bench", &[1, 6, h, w]);
        for threads in [2usize, 1] {
            if threads == 1 && h != 240 {
                continue;
            }
            let p = pool(threads);
            g.bench_function(format!("f32_{h}x{w}_{threads}thr"), |b| {
                b.iter(|| p.install(|| n32.forward(&x, false).unwrap()))
            });
        }
        if h == 240 {
            let x64: Tensor<f64> = x.cast();
            let p = pool(2);
            g.bench_function(format!("f64_{h}x{w}_2thr"), |b| {
                b.iter(|| p.install(|| n64.forward(&x64, false).unwrap()))
            });
            print_profile(&n64, &x64, "f64 240x320", 2);
        }
        print_profile(&n32, &x, &format!("f32 {h}x{w}"), 2);
        if h == 240 {
            print_profile(&n32, &x, "f32 240x320", 1);
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
