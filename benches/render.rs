//! Renderer benchmarks (issues 3 and 14): BVH build and renders of a
//! textured UV sphere of ~10k and ~100k triangles at 320x240 and 640x640, 1
//! and 2 rayon threads, by the rasteriser (`render`) and by the BVH ray
//! caster (`render_ray_cast`, the same bits) side by side. Run: `cargo bench --bench render -- --sample-size 10`.

use std::hint::black_box;
use std::sync::Arc;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use focalpose::mesh::{Material, Mesh};
use focalpose::picture::Picture;
use focalpose::render::{RenderParams, Renderer};
use focalpose::{Intrinsics, Pose};

/// UV sphere with `2 * seg * (seg / 2)` triangles, radius 0.3, textured.
pub fn textured_sphere(seg: usize) -> Mesh {
    let stacks = seg / 2;
    let mut pos = Vec::new();
    let mut uv = Vec::new();
    for j in 0..=stacks {
        let th = std::f64::consts::PI * j as f64 / stacks as f64;
        for i in 0..=seg {
            let ph = 2.0 * std::f64::consts::PI * i as f64 / seg as f64;
            pos.push([
                0.3 * th.sin() * ph.cos(),
                0.3 * th.cos(),
                0.3 * th.sin() * ph.sin(),
            ]);
            uv.push([i as f64 / seg as f64, 1.0 - j as f64 / stacks as f64]);
        }
    }
    let mut tris = Vec::new();
    for j in 0..stacks as u32 {
        for i in 0..seg as u32 {
            let a = j * (seg as u32 + 1) + i;
            let (b, c, d) = (a + 1, a + seg as u32 + 2, a + seg as u32 + 1);
            tris.push([a, b, c]);
            tris.push([a, c, d]);
        }
    }
    let (tw, th) = (256, 128);
    let rgb: Vec<u8> = (0..tw * th)
        .flat_map(|p| {
            let (x, y) = (p % tw, p / tw);
            let c = ((x / 16 + y / 16) % 2) as u8;
            [200 - 100 * c, 80 + 100 * c, (x % 256) as u8]
        })
        .collect();
    let tex = Arc::new(Picture::new(tw, th, rgb).unwrap());
    let n = tris.len();
    let m = Material {
        name: "tex".into(),
        kd: None,
        texture: Some(tex),
    };
    Mesh::from_parts(pos, uv, tris, vec![Some(0); n], vec![m]).unwrap()
}

/// The benchmark view: the sphere at 1 m, focal length `H`, principal point
/// at the image centre.
pub fn params(h: usize, w: usize) -> RenderParams {
    // the sphere (0.6 m) at 1 m fills about 60 % of the image height
    let f = h as f64;
    let r = [[0.96, 0.0, 0.28], [0.0, 1.0, 0.0], [-0.28, 0.0, 0.96]];
    let k = Intrinsics::new(f, f, (w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    RenderParams::new(h, w, k, Pose::new(r, [0.01, 0.02, 1.0]), [0.0, 0.0])
}

fn bench(c: &mut Criterion) {
    let meshes = [
        ("10k", Arc::new(textured_sphere(100))),
        ("100k", Arc::new(textured_sphere(316))),
    ];
    let mut g = c.benchmark_group("bvh_build");
    g.sample_size(10).measurement_time(Duration::from_secs(3));
    for (name, m) in &meshes {
        g.bench_function(format!("{name} ({} tris)", m.triangles.len()), |b| {
            b.iter(|| Renderer::new(black_box(m.clone())).unwrap())
        });
    }
    g.finish();
    let mut g = c.benchmark_group("render");
    g.sample_size(10).measurement_time(Duration::from_secs(3));
    for (name, m) in &meshes {
        let r = Renderer::new(m.clone()).unwrap();
        for (h, w) in [(240, 320), (640, 640)] {
            let p = params(h, w);
            let hits = r.render(&p).unwrap().hit_count();
            for threads in [1, 2] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let id = format!("{name}/{h}x{w}/{threads}t ({hits} object px)");
                g.bench_function(id, |b| {
                    b.iter(|| pool.install(|| r.render(black_box(&p)).unwrap()))
                });
                // the BVH ray caster for every ray (the same bits): the
                // baseline of the rasteriser, in the same run
                let id = format!("{name}/{h}x{w}/{threads}t ray cast");
                g.bench_function(id, |b| {
                    b.iter(|| pool.install(|| r.render_ray_cast(black_box(&p)).unwrap()))
                });
            }
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
