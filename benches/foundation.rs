//! Speed of the geometry foundation stages (issue 2): roi_align at the
//! release pipeline size, robust projection of 2000 points, DeepIM crop box +
//! K_crop, and one full update step.

use criterion::{criterion_group, criterion_main, Criterion};
use focalpose::crop::{deepim_crop_box, k_crop, roi_align};
use focalpose::geometry::project_points_robust;
use focalpose::update::{update_focal, update_pose, NetOutput};
use focalpose::{BBox, Intrinsics, Pose, Tensor};
use std::hint::black_box;

fn inputs() -> (Intrinsics<f32>, Pose<f32>, Vec<[f32; 3]>) {
    let k = Intrinsics::new(600.0, 600.0, 320.0, 320.0);
    let pose = Pose::new(
        [[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]],
        [0.05, -0.02, 1.5],
    );
    let pts = (0..2000)
        .map(|i| {
            let t = i as f32 * 0.37;
            [0.3 * t.sin(), 0.2 * (1.3 * t).cos(), 0.25 * (0.7 * t).sin()]
        })
        .collect();
    (k, pose, pts)
}

fn bench(c: &mut Criterion) {
    let (k, pose, pts) = inputs();
    let img: Vec<f32> = (0..3 * 640 * 640)
        .map(|i| (i % 251) as f32 / 251.0)
        .collect();
    let image = Tensor::from_vec(&[3, 640, 640], img).unwrap();
    let b = BBox::new(100.5f32, 80.25, 520.0, 395.0);
    c.bench_function("roi_align 3x640x640 -> 240x320 sr4 f32", |bn| {
        bn.iter(|| roi_align(black_box(&image), black_box(&b), 240, 320, 4).unwrap())
    });
    c.bench_function("project_points_robust 2000 f32", |bn| {
        bn.iter(|| project_points_robust(black_box(&k), black_box(&pose), black_box(&pts)).unwrap())
    });
    c.bench_function("deepim_crop_box + k_crop 2000 pts f32", |bn| {
        bn.iter(|| {
            let cb = deepim_crop_box(black_box(&k), &pose, &pts, 1.4, 1.0).unwrap();
            k_crop(&k, &cb.crop_box, 240, 320).unwrap()
        })
    });
    let out = NetOutput::from_array([1.0, 0.1, 0.0, 0.0, 1.0, 0.2, 3.0, -2.0, 1.05, 0.1]);
    c.bench_function("update step (focal, crop K, pose) 2000 pts f32", |bn| {
        bn.iter(|| {
            let ko = update_focal(black_box(&k), out.vf).unwrap();
            let cb = deepim_crop_box(&ko, &pose, &pts, 1.4, 1.0).unwrap();
            let kc = k_crop(&ko, &cb.crop_box, 240, 320).unwrap();
            update_pose(&pose, black_box(&out), &kc).unwrap()
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10).measurement_time(std::time::Duration::from_secs(2)).warm_up_time(std::time::Duration::from_millis(500));
    targets = bench
}
criterion_main!(benches);
