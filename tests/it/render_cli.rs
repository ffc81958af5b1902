//! `focalpose render` end to end: outputs written and equal to the library
//! render; bad input exits with status 2 and a message; existing outputs are
//! refused without `--force`.

use crate::support::root;
use std::path::PathBuf;
use std::process::Command;
use std::sync::Arc;

use focalpose::mesh::{LoadOptions, Mesh};
use focalpose::render::{RenderParams, Renderer};
use focalpose::{Intrinsics, Pose};

fn bin() -> Command {
    Command::new(crate::support::EXE)
}

fn chair() -> PathBuf {
    root().join("golden/meshes/toy_chair/chair.obj")
}

const POSE: &str = "1,0,0,0,-1,0,0,0,-1,0.01,-0.02,1.8";

#[test]
fn cli_render_writes_all_outputs() {
    let d = crate::support::Scratch::new("cli-render");
    let (png, depth, mask, ids) = (
        d.join("a.png"),
        d.join("d.npy"),
        d.join("m.png"),
        d.join("i.safetensors"),
    );
    let run = |extra: &[&str]| {
        let mut c = bin();
        c.args([
            "render",
            "--mesh",
            chair().to_str().unwrap(),
            "--K",
            "80,80,31.5,23.5",
            "--pose",
            POSE,
        ]);
        c.args([
            "--size",
            "48x64",
            "--offset",
            "0.5,0.5",
            "-o",
            png.to_str().unwrap(),
        ]);
        c.args([
            "--depth",
            depth.to_str().unwrap(),
            "--mask",
            mask.to_str().unwrap(),
            "--ids",
            ids.to_str().unwrap(),
        ]);
        c.args(extra);
        c.output().unwrap()
    };
    let o = run(&[]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    // the same render through the library
    let mesh = Mesh::load_obj(&chair(), &LoadOptions::default()).unwrap();
    let r = Renderer::new(Arc::new(mesh)).unwrap();
    let rr = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];
    let p = RenderParams::new(
        48,
        64,
        Intrinsics::new(80.0, 80.0, 31.5, 23.5),
        Pose::new(rr, [0.01, -0.02, 1.8]),
        [0.5, 0.5],
    );
    let out = r.render(&p).unwrap();
    assert!(out.hit_count() > 200);
    let img = image::open(&png).unwrap().to_rgb8();
    assert_eq!(img.into_raw(), out.image.rgb);
    let m = image::open(&mask).unwrap().to_luma8().into_raw();
    assert_eq!(
        m,
        out.mask
            .iter()
            .map(|&b| if b { 255 } else { 0 })
            .collect::<Vec<u8>>()
    );
    let npy = std::fs::read(&depth).unwrap();
    assert_eq!(&npy[..6], b"\x93NUMPY");
    let hl = u16::from_le_bytes([npy[8], npy[9]]) as usize;
    assert_eq!((10 + hl) % 64, 0);
    let vals: Vec<f64> = npy[10 + hl..]
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
        .collect();
    assert_eq!(vals.len(), 48 * 64);
    assert!(vals
        .iter()
        .zip(&out.depth)
        .all(|(a, b)| a.to_bits() == b.to_bits()));
    let bytes = std::fs::read(&ids).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let t = st.tensor("triangle_id").unwrap();
    assert_eq!(t.shape(), &[48, 64]);
    let got: Vec<u32> = t
        .data()
        .chunks_exact(4)
        .map(|b| u32::from_le_bytes(b.try_into().unwrap()))
        .collect();
    assert_eq!(got, out.triangle_id);
    // existing outputs: refused (exit 2), files untouched; --force overwrites
    let before = std::fs::read(&png).unwrap();
    let o = run(&[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("exists"));
    assert_eq!(std::fs::read(&png).unwrap(), before);
    let o = run(&["--force"]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    // --repeat times repeated renders (benches/baselines.py --render) and
    // writes the same outputs
    let o = run(&["--force", "--repeat", "3"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    let line = err
        .lines()
        .find(|l| l.starts_with("render_ms min="))
        .unwrap_or_else(|| panic!("no render_ms line in {err:?}"));
    let min: f64 = line["render_ms min=".len()..]
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(min > 0.0, "{line}");
    assert_eq!(std::fs::read(&png).unwrap(), before);
    // no temporary files left behind
    let left: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left.len(), 4, "{left:?}");
}

#[test]
fn cli_render_bad_input_exits_2() {
    let d = crate::support::Scratch::new("cli-render-bad");
    let out = d.join("x.png");
    let m = chair();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["--K", "80,80,31.5", "--pose", POSE, "--size", "48x64"],
            "--K",
        ),
        (
            vec!["--K", "80,80,31.5,nan", "--pose", POSE, "--size", "48x64"],
            "non-finite",
        ),
        (
            vec![
                "--K",
                "80,80,31.5,23.5",
                "--pose",
                "1,0,0",
                "--size",
                "48x64",
            ],
            "--pose",
        ),
        (
            vec!["--K", "80,80,31.5,23.5", "--pose", POSE, "--size", "0x64"],
            "render size",
        ),
        (
            vec!["--K", "80,80,31.5,23.5", "--pose", POSE, "--size", "48by64"],
            "--size",
        ),
        (
            vec![
                "--K",
                "80,80,31.5,23.5",
                "--pose",
                "2,0,0,0,1,0,0,0,1,0,0,1",
                "--size",
                "4x4",
            ],
            "rotation",
        ),
        (
            vec![
                "--K",
                "80,80,31.5,23.5",
                "--pose",
                POSE,
                "--size",
                "4x4",
                "--depth",
                "/tmp/x.tiff",
            ],
            "--depth",
        ),
    ];
    for (args, expect) in cases {
        let o = bin()
            .args([
                "render",
                "--mesh",
                m.to_str().unwrap(),
                "-o",
                out.to_str().unwrap(),
            ])
            .args(&args)
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(expect), "{args:?}: {err}");
        assert!(!out.exists());
    }
    let o = bin()
        .args([
            "render",
            "--mesh",
            "/nonexistent.obj",
            "--K",
            "1,1,0,0",
            "--pose",
            POSE,
            "--size",
            "4x4",
            "-o",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("nonexistent.obj"));
}
