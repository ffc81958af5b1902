//! Scoring throughput (issue 6 target: 10,000 predictions with meshes of
//! 10k vertices in at most 2 s on 2 threads). Run:
//! `cargo bench --bench eval -- --sample-size 10`.

use std::sync::Arc;

use criterion::{criterion_group, criterion_main, Criterion};
use focalpose::eval::datasets::{Dataset, Sample};
use focalpose::eval::{score_predictions, MeshDb, PredictionEntry};
use focalpose::mesh::Mesh;
use focalpose::{BBox, Intrinsics, Pose};

fn setup(n_img: usize, n_mesh: usize, n_vert: usize) -> (Dataset, Vec<PredictionEntry>, MeshDb) {
    let mut meshes = Vec::new();
    for m in 0..n_mesh {
        let pos: Vec<[f64; 3]> = (0..n_vert)
            .map(|i| {
                let a = (i * 7919 + m * 13) as f64;
                [
                    0.3 * (a * 0.001).sin(),
                    0.3 * (a * 0.0017).cos(),
                    0.3 * (a * 0.0023).sin(),
                ]
            })
            .collect();
        let tris: Vec<[u32; 3]> = (0..(n_vert as u32 - 2))
            .step_by(3)
            .map(|i| [i, i + 1, i + 2])
            .collect();
        let nt = tris.len();
        let mesh = Mesh::from_parts(pos, vec![], tris, vec![None; nt], vec![]).unwrap();
        meshes.push((format!("mesh{m}"), Arc::new(mesh)));
    }
    let mut samples = Vec::new();
    let mut preds = Vec::new();
    for i in 0..n_img {
        let a = i as f64 * 0.37;
        let (s, c) = (a.sin(), a.cos());
        let r = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
        let pose = Pose::new(r, [0.05, -0.02, 2.0 + 0.1 * s]);
        let k = Intrinsics::new(600.0, 600.0, 320.0, 320.0);
        let id = format!("img/{i:05}.png");
        samples.push(Sample {
            id: id.clone(),
            image_path: id.clone().into(),
            mask_path: None,
            mesh_id: format!("mesh{}", i % n_mesh),
            category: ["bed", "chair", "sofa", "table"][i % 4].into(),
            k,
            pose,
            bbox: BBox::new(200.0, 210.0, 420.0, 430.0),
            image_size: (640, 640),
        });
        let rp = [[c, -s, 0.01], [s, c, 0.0], [-0.01, 0.0, 1.0]];
        preds.push(PredictionEntry {
            id,
            pose: Pose::new(rp, [0.06, -0.02, 2.1]),
            k: Intrinsics::new(630.0, 630.0, 320.0, 320.0),
            bbox: BBox::new(205.0, 200.0, 425.0, 440.0),
        });
    }
    let ds = Dataset {
        name: "bench".into(),
        root: ".".into(),
        samples,
    };
    (ds, preds, MeshDb::from_meshes(meshes))
}

fn bench(c: &mut Criterion) {
    let (ds, preds, meshes) = setup(10_000, 10, 10_000);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let mut g = c.benchmark_group("eval");
    g.sample_size(10);
    g.bench_function("score_10k_images_10k_vertices_2_threads", |b| {
        b.iter(|| pool.install(|| score_predictions(&ds, &preds, &meshes, None, false).unwrap()))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
