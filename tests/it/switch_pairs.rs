//! Perturbed pairs for the switches of issue 11: a run with the wrong
//! choice is caught by `compare` at the first tensor the switch changes.

use std::path::Path;
use std::sync::Arc;

use focalpose::config::{Config, DatasetKind, MeshPointsSource, Profile};
use focalpose::dump::compare::{compare, Tolerances};
use focalpose::dump::Dump;
use focalpose::mesh::{LoadOptions, Mesh};
use focalpose::picture::Picture;
use focalpose::pipeline::{MeshPoints, Observation, OraclePredictor, Pipeline};
use focalpose::render::Renderer;
use focalpose::{BBox, Intrinsics, Pose};

use crate::support::root;

fn run(cfg: Config, mesh: &Path, image: &Path, bbox: BBox<f64>, k: Intrinsics<f64>) -> Dump {
    let m = Mesh::load_obj(mesh, &LoadOptions::default()).unwrap();
    let pts = MeshPoints::<f32>::for_run(&cfg, &m, Some(mesh), &[]).unwrap();
    let renderer = Arc::new(Renderer::new(Arc::new(m)).unwrap());
    let pic = Picture::load(image).unwrap();
    let obs = Observation {
        image: pic.to_tensor::<f32>(),
        bbox: bbox.cast(),
        k: k.cast(),
    };
    let pipe = Pipeline::with_points(cfg, renderer, (pic.height, pic.width), pts).unwrap();
    let flip = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];
    let mut oracle = OraclePredictor {
        target_pose: Pose::new(flip, [0.0f32, 0.0, 2.0]),
        target_k: k.cast(),
    };
    pipe.run(&obs, &mut oracle).unwrap().dump
}

#[test]
fn points_switch_is_caught_at_the_points() {
    // blob: 2342 vertices in both loaders, in a different order.
    let mesh = root().join("golden/torch_reference/inputs/blob.obj");
    let image = root().join("golden/torch_reference/inputs/pix3d_640.png");
    let bbox = BBox::new(220.0, 180.0, 430.0, 470.0);
    let k = Intrinsics::new(700.0, 700.0, 323.5, 316.25);
    let mut cfg = Config::release(DatasetKind::Pix3d);
    cfg.n_refiner = 1;
    assert_eq!(cfg.mesh_points, MeshPointsSource::ReleaseTrimesh);
    let right = run(cfg.clone(), &mesh, &image, bbox, k);
    let wrong = run(
        Config {
            mesh_points: MeshPointsSource::MeshVertices,
            ..cfg
        },
        &mesh,
        &image,
        bbox,
        k,
    );
    let r = compare(&wrong, &right, &Tolerances::default());
    assert_eq!(
        r.first_failure.as_deref(),
        Some("points/init"),
        "{}",
        r.to_text()
    );
    assert!(r.tensors.iter().any(|t| t.name == "points/crop" && !t.pass));
    // Same runs, same bits.
    let again = run(cfg_release_1(), &mesh, &image, bbox, k);
    assert!(compare(&again, &right, &Tolerances::exact()).passed());
}

fn cfg_release_1() -> Config {
    Config {
        n_refiner: 1,
        ..Config::release(DatasetKind::Pix3d)
    }
}

#[test]
fn k_init_switch_is_caught_at_the_initialisation() {
    // A 300x200 image: the single-image script's (H/2, W/2) = (100, 150)
    // differs from the given principal point (152, 97.5).
    let mesh = root().join("golden/torch_reference/inputs/toycar.obj");
    let image = root().join("golden/torch_reference/inputs/cars_300x200.png");
    let bbox = BBox::new(80.0, 60.0, 230.0, 150.0);
    let k = Intrinsics::new(450.0, 450.0, 152.0, 97.5);
    let base = Config {
        n_refiner: 1,
        ..Config::new(Profile::Release, DatasetKind::Cars)
    };
    let single = Config {
        n_refiner: 1,
        ..Config::new(Profile::ReleaseSingleImage, DatasetKind::Cars)
    };
    let a = run(single, &mesh, &image, bbox, k);
    let b = run(base, &mesh, &image, bbox, k);
    let r = compare(&a, &b, &Tolerances::default());
    // Points agree; the initial pose (auto-depth back-projects the box
    // through K) is the first tensor the principal point changes.
    assert!(r.tensors.iter().take(2).all(|t| t.pass), "{}", r.to_text());
    assert_eq!(
        r.first_failure.as_deref(),
        Some("init/TCO"),
        "{}",
        r.to_text()
    );
    assert!(r.tensors.iter().any(|t| t.name == "init/K" && !t.pass));
    let kk = a.get_f64("init/K").unwrap();
    assert_eq!((kk[2], kk[5]), (100.0, 150.0));
}
