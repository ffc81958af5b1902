//! Release preprocessing (SPEC 6) speed: a Pix3D-like 480x640 (H x W)
//! image to 640x640 and a cars-like 225x300 image to 200x300.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use focalpose::picture::Picture;
use focalpose::preprocess::release_preprocess;
use focalpose::Intrinsics;

fn input(h: usize, w: usize) -> (Picture, Vec<u8>, Intrinsics<f64>) {
    let mut s = 0x9E37_79B9_7F4A_7C15u64;
    let rgb = (0..3 * h * w)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 56) as u8
        })
        .collect();
    let mut m = vec![0u8; h * w];
    for r in h / 4..3 * h / 4 {
        for c in w / 4..3 * w / 4 {
            m[r * w + c] = 1;
        }
    }
    let k = Intrinsics {
        fx: 600.0,
        fy: 600.0,
        cx: w as f64 / 2.0,
        cy: h as f64 / 2.0,
    };
    (Picture::new(w, h, rgb).unwrap(), m, k)
}

fn bench(c: &mut Criterion) {
    let (img, m, k) = input(480, 640);
    c.bench_function("release_preprocess pix3d 480x640 -> 640x640", |b| {
        b.iter(|| release_preprocess(black_box(&img), Some(&m), &k, (640, 640)).unwrap())
    });
    let (img, m, k) = input(225, 300);
    c.bench_function("release_preprocess cars 225x300 -> 200x300", |b| {
        b.iter(|| release_preprocess(black_box(&img), Some(&m), &k, (200, 300)).unwrap())
    });
}

fn stages(c: &mut Criterion) {
    use focalpose::preprocess::{resize_bilinear, roi_pool, BilinearKernel};
    let src: Vec<f32> = (0..3 * 640 * 640)
        .map(|i| (i % 251) as f32 / 255.0)
        .collect();
    c.bench_function("roi_pool 3x640x640 box 641x641", |b| {
        b.iter(|| {
            roi_pool(
                black_box(&src),
                3,
                640,
                640,
                [0.0, -80.0, 640.0, 560.0],
                640,
                640,
            )
        })
    });
    for kernel in [BilinearKernel::ChannelsLast, BilinearKernel::Generic] {
        c.bench_function(
            &format!("resize_bilinear 3x131x131 -> 640x640 {kernel:?}"),
            |b| {
                b.iter(|| {
                    resize_bilinear(
                        black_box(&src[..3 * 131 * 131]),
                        3,
                        131,
                        131,
                        640,
                        640,
                        kernel,
                    )
                })
            },
        );
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = bench, stages
}
criterion_main!(benches);
