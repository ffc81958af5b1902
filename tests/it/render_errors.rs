//! Bad input to the mesh loader and the renderer (issue 3): a typed error
//! naming the file/value, or the specified empty render; never a panic.

use crate::support::{root, Scratch};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use focalpose::eval::meshes::MeshDb;
use focalpose::mesh::{LoadOptions, Mesh};
use focalpose::render::{RenderParams, Renderer, NO_HIT};
use focalpose::{Error, Intrinsics, Pose};

fn tmpdir(name: &str) -> Scratch {
    Scratch::new(&format!("render-err-{name}"))
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

const TRI: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n";

fn load(p: &Path) -> Result<Mesh, Error> {
    Mesh::load_obj(p, &LoadOptions::default())
}

fn msg(e: &Error) -> String {
    e.to_string()
}

#[test]
fn malformed_obj_is_a_format_error_naming_the_file() {
    let d = tmpdir("malformed");
    for (name, text) in [
        ("bad_vertex.obj", "v 1 zz 3\nv 0 0 0\nv 1 1 1\nf 1 2 3\n"),
        ("bad_face.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 x 3\n"),
        ("out_of_range.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"),
        ("zero_index.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n"),
    ] {
        let p = write(&d, name, text);
        let e = load(&p).expect_err(name);
        assert!(matches!(e, Error::Format { .. }), "{name}: {e:?}");
        assert!(msg(&e).contains(name), "{name}: {e}");
    }
}

#[test]
fn nan_vertices_and_empty_meshes_are_rejected() {
    let d = tmpdir("nan");
    let p = write(&d, "nan.obj", "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n");
    let e = load(&p).unwrap_err();
    assert!(
        msg(&e).contains("nan.obj") && msg(&e).contains("non-finite"),
        "{e}"
    );
    let p = write(&d, "inf.obj", "v 0 0 0\nv inf 0 0\nv 0 1 0\nf 1 2 3\n");
    assert!(msg(&load(&p).unwrap_err()).contains("non-finite"));
    let p = write(&d, "empty.obj", "v 0 0 0\nv 1 0 0\n");
    let e = load(&p).unwrap_err();
    assert!(
        msg(&e).contains("empty.obj") && msg(&e).contains("no triangles"),
        "{e}"
    );
    let p = write(&d, "blank.obj", "");
    assert!(load(&p).is_err());
    // from_parts
    let e = Mesh::from_parts(vec![[0.0; 3]; 3], vec![], vec![], vec![], vec![]).unwrap_err();
    assert!(matches!(e, Error::Invalid { .. }));
    let e = Mesh::from_parts(
        vec![[0.0, f64::NAN, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
        vec![],
        vec![[0, 1, 2]],
        vec![None],
        vec![],
    )
    .unwrap_err();
    assert!(matches!(e, Error::NonFinite { .. }), "{e:?}");
    let e = Mesh::from_parts(
        vec![[0.0; 3]; 3],
        vec![],
        vec![[0, 1, 3]],
        vec![None],
        vec![],
    )
    .unwrap_err();
    assert!(msg(&e).contains("vertex 3"), "{e}");
    let e = Mesh::from_parts(
        vec![[0.0; 3]; 3],
        vec![],
        vec![[0, 1, 2]],
        vec![Some(0)],
        vec![],
    )
    .unwrap_err();
    assert!(msg(&e).contains("material 0"), "{e}");
    let e = Mesh::from_parts(
        vec![[0.0; 3]; 3],
        vec![[0.0; 2]; 2],
        vec![[0, 1, 2]],
        vec![None],
        vec![],
    )
    .unwrap_err();
    assert!(matches!(e, Error::Shape { .. }));
    // a mesh whose public fields were corrupted after validation
    let mut m = Mesh::from_parts(
        vec![[0.0; 3]; 3],
        vec![],
        vec![[0, 1, 2]],
        vec![None],
        vec![],
    )
    .unwrap();
    m.triangles[0] = [0, 1, 7];
    assert!(Renderer::new(Arc::new(m)).is_err());
    let m = Mesh::from_parts(
        vec![[1e300, 0.0, 0.0], [0.0; 3], [0.0; 3]],
        vec![],
        vec![[0, 1, 2]],
        vec![None],
        vec![],
    )
    .unwrap();
    assert!(Renderer::new(Arc::new(m)).is_err());
}

#[test]
fn missing_files_and_textures() {
    let d = tmpdir("tex");
    let e = load(&d.join("nope.obj")).unwrap_err();
    assert!(
        matches!(e, Error::Io { .. }) && msg(&e).contains("nope.obj"),
        "{e}"
    );
    let strict = LoadOptions::with_strict_materials(true);
    // missing MTL: by default its materials are undefined (white); strict,
    // an error naming the OBJ and the MTL file
    let p = write(
        &d,
        "nomtl.obj",
        &format!("mtllib absent.mtl\n{TRI}usemtl a\nf 1/1 2/2 3/3\n"),
    );
    let m = load(&p).unwrap();
    assert!(m.materials.is_empty());
    assert_eq!(m.triangle_material, vec![None]);
    let e = Mesh::load_obj(&p, &strict).unwrap_err();
    assert!(
        matches!(&e, Error::Material { file, .. } if file.ends_with("absent.mtl"))
            && msg(&e).contains("nomtl.obj")
            && msg(&e).contains("absent.mtl"),
        "{e}"
    );
    // missing texture: by default Kd (with a warning); strict, an error
    // naming the texture
    write(
        &d,
        "m.mtl",
        "newmtl a\nKd 0.2 0.4 0.6\nmap_Kd missing_tex.png\n",
    );
    let p = write(
        &d,
        "tex.obj",
        &format!("mtllib m.mtl\n{TRI}usemtl a\nf 1/1 2/2 3/3\n"),
    );
    let e = Mesh::load_obj(&p, &strict).unwrap_err();
    assert!(
        matches!(&e, Error::Material { .. }) && msg(&e).contains("missing_tex.png"),
        "{e}"
    );
    let m = load(&p).unwrap();
    assert_eq!(
        m.materials[0].kd,
        Some([0.2f32 as f64, 0.4f32 as f64, 0.6f32 as f64])
    );
    assert!(m.materials[0].texture.is_none());
    // unreadable (corrupt) texture
    std::fs::write(
        d.join("missing_tex.png"),
        b"\x89PNG\r\n\x1a\nnot really a png",
    )
    .unwrap();
    let e = Mesh::load_obj(&p, &strict).unwrap_err();
    assert!(msg(&e).contains("missing_tex.png"), "{e}");
    assert!(load(&p).unwrap().materials[0].texture.is_none());
    // a real texture over the size limit
    image::RgbImage::new(8, 8)
        .save(d.join("missing_tex.png"))
        .unwrap();
    let small = LoadOptions {
        max_texture_pixels: 10,
        ..LoadOptions::default()
    };
    assert!(matches!(
        Mesh::load_obj(&p, &small).unwrap_err(),
        Error::Limit { .. }
    ));
    let m = load(&p).unwrap();
    assert_eq!(m.materials[0].texture.as_ref().unwrap().width, 8);
    // triangle limit
    let few = LoadOptions {
        max_triangles: 0,
        ..LoadOptions::default()
    };
    assert!(matches!(
        Mesh::load_obj(&p, &few).unwrap_err(),
        Error::Limit { .. }
    ));
}

fn tri_renderer() -> Renderer {
    let m = Mesh::from_parts(
        vec![[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [0.0, 0.5, 0.0]],
        vec![],
        vec![[0, 1, 2]],
        vec![None],
        vec![],
    )
    .unwrap();
    Renderer::new(Arc::new(m)).unwrap()
}

fn ok_params() -> RenderParams {
    let id = focalpose::geometry::identity::<f64>();
    RenderParams::new(
        8,
        10,
        Intrinsics::new(10.0, 10.0, 5.0, 4.0),
        Pose::new(id, [0.0, 0.0, 1.0]),
        [0.0, 0.0],
    )
}

#[test]
fn bad_render_parameters_are_typed_errors() {
    let r = tri_renderer();
    assert!(r.render(&ok_params()).unwrap().hit_count() > 0);
    let mut cases: Vec<(&str, RenderParams)> = Vec::new();
    let mut p = ok_params();
    p.height = 0;
    cases.push(("render size", p));
    let mut p = ok_params();
    p.width = 0;
    cases.push(("render size", p));
    let mut p = ok_params();
    p.height = 1 << 14;
    p.width = 1 << 14;
    cases.push(("render pixels", p));
    let mut p = ok_params();
    p.k.fx = 0.0;
    cases.push(("intrinsics", p));
    let mut p = ok_params();
    p.k.cy = f64::NAN;
    cases.push(("intrinsics", p));
    let mut p = ok_params();
    p.pose.t[2] = f64::INFINITY;
    cases.push(("pose", p));
    let mut p = ok_params();
    p.pose.r[0][0] = 2.0;
    cases.push(("not a rotation", p));
    let mut p = ok_params();
    p.pose.r[2] = [0.0, 0.0, -1.0]; // reflection, det -1
    cases.push(("not a rotation", p));
    let mut p = ok_params();
    p.offset[0] = f64::NAN;
    cases.push(("offset", p));
    let mut p = ok_params();
    p.offset[1] = 1e7;
    cases.push(("offset", p));
    let mut p = ok_params();
    p.k.fy = 1e-9;
    cases.push(("intrinsics", p));
    let mut p = ok_params();
    p.supersample = 0;
    cases.push(("supersample", p));
    let mut p = ok_params();
    p.supersample = 99;
    cases.push(("supersample", p));
    for (what, p) in cases {
        let e = r.render(&p).expect_err(what);
        assert!(msg(&e).contains(what), "{what}: {e}");
        assert!(r.render_brute_force(&p).is_err());
    }
}

#[test]
fn object_behind_camera_gives_the_empty_render() {
    let r = tri_renderer();
    let mut p = ok_params();
    p.pose.t = [0.0, 0.0, -1.0];
    let out = r.render(&p).unwrap();
    assert_eq!(out.hit_count(), 0);
    assert!(out.image.rgb.iter().all(|&x| x == 0));
    assert!(out.depth.iter().all(|&x| x == 0.0));
    assert!(out.triangle_id.iter().all(|&x| x == NO_HIT));
    assert!(out.barycentric.iter().all(|&b| b == [0.0, 0.0]));
    // nearer than NEAR (0.01) or farther than FAR (10): empty too
    p.pose.t = [0.0, 0.0, 0.005];
    assert_eq!(r.render(&p).unwrap().hit_count(), 0);
    p.pose.t = [0.0, 0.0, 10.5];
    assert_eq!(r.render(&p).unwrap().hit_count(), 0);
    // all-degenerate mesh: valid, never hit
    let m = Mesh::from_parts(
        vec![[0.0; 3]; 3],
        vec![],
        vec![[0, 1, 2]],
        vec![None],
        vec![],
    )
    .unwrap();
    let r = Renderer::new(Arc::new(m)).unwrap();
    assert_eq!(r.bvh_node_count(), 0);
    assert_eq!(r.render(&ok_params()).unwrap().hit_count(), 0);
}

#[test]
fn camera_inside_mesh_sees_the_inside() {
    // a closed tetrahedron around the camera: every pixel hits (two-sided)
    let m = Mesh::from_parts(
        vec![
            [0.0, 0.0, 3.0],
            [3.0, 0.0, -1.0],
            [-3.0, 2.0, -1.0],
            [-3.0, -2.0, -1.0],
        ],
        vec![],
        vec![[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]],
        vec![None; 4],
        vec![],
    )
    .unwrap();
    let r = Renderer::new(Arc::new(m)).unwrap();
    let mut p = ok_params();
    p.pose.t = [0.0, 0.0, 0.0];
    let out = r.render(&p).unwrap();
    assert_eq!(out.hit_count(), 80);
    assert_eq!(out, r.render_brute_force(&p).unwrap());
}

#[test]
fn mesh_db_errors() {
    let mut db = MeshDb::new(LoadOptions::default());
    let e = db.renderer("x").unwrap_err();
    assert!(matches!(e, Error::Missing { .. }) && msg(&e).contains("\"x\""));
    let m = Mesh::from_parts(
        vec![[0.0; 3]; 3],
        vec![],
        vec![[0, 1, 2]],
        vec![None],
        vec![],
    )
    .unwrap();
    db.insert("x", m.clone()).unwrap();
    assert!(db.insert("x", m).is_err());
    assert!(db.load("y", Path::new("/nonexistent/y.obj")).is_err());
    assert!(db.renderer("y").is_err());
    let chair = root().join("golden/meshes/toy_chair/chair.obj");
    db.load("chair", &chair).unwrap();
    let a = db.renderer("chair").unwrap();
    db.load("chair", &chair).unwrap(); // same path: cached
    assert!(Arc::ptr_eq(&a, &db.renderer("chair").unwrap()));
    assert_eq!(a.mesh().triangles.len(), 3840);
    assert_eq!(db.ids(), vec!["chair".to_string(), "x".to_string()]);
    let snow = root().join("golden/meshes/snowman/snowman.obj");
    assert!(db.load("chair", &snow).is_err());
}
