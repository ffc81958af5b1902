//! The CLI hostile-input matrix (issue 7): every subcommand (`run`, `demo`,
//! `compare`, `render`, `forward`) given missing, empty, truncated,
//! wrong-type and huge inputs exits 2 with an `error:` message naming the
//! input, never 101 (a panic), and leaves no output file (nor a temporary
//! file beside it).

use crate::support::{root, Scratch};
use std::path::{Path, PathBuf};
use std::process::Command;

/// A fresh scratch folder holding every hostile fixture.
struct Fx {
    dir: Scratch,
}

impl Fx {
    fn new(name: &str) -> Fx {
        let fx = Fx {
            dir: Scratch::new(&format!("hostile-{name}")),
        };
        let g = root().join("golden");
        let png = std::fs::read(g.join("preprocess/in_b160x120.png")).unwrap();
        let obj = std::fs::read(g.join("meshes/snowman/snowman.obj")).unwrap();
        let chair = g.join("meshes/toy_chair");
        let tex = std::fs::read(chair.join("chair_wood.png")).unwrap();
        let pth = std::fs::read(g.join("resnet/r50_div16.pth.tar")).unwrap();
        let dump = std::fs::read(g.join("demo/network_dump.safetensors")).unwrap();
        fx.write("empty", b"");
        fx.write("image.png", &png);
        fx.write("trunc.png", &png[..png.len() / 2]);
        fx.write("snowman.obj", &obj);
        fx.write(
            "snowman.mtl",
            &std::fs::read(g.join("meshes/snowman/snowman.mtl")).unwrap(),
        );
        // A textured mesh whose texture is cut in half.
        std::fs::create_dir_all(fx.p("tchair")).unwrap();
        fx.write(
            "tchair/chair.obj",
            &std::fs::read(chair.join("chair.obj")).unwrap(),
        );
        fx.write(
            "tchair/chair.mtl",
            &std::fs::read(chair.join("chair.mtl")).unwrap(),
        );
        fx.write("tchair/chair_wood.png", &tex[..tex.len() / 3]);
        // Faces without their vertices: the back half of an OBJ.
        let cut = obj.len() / 2;
        let nl = obj[cut..].iter().position(|&b| b == b'\n').unwrap() + cut + 1;
        fx.write("back_half.obj", &obj[nl..]);
        fx.write("net.pth.tar", &pth);
        fx.write("trunc.pth.tar", &pth[..pth.len() / 2]);
        fx.write("dump.safetensors", &dump);
        fx.write("trunc.safetensors", &dump[..dump.len() / 2]);
        // A PNG header claiming 100000 x 100000 pixels.
        fx.write("huge.png", &huge_png());
        // A safetensors header claiming 2^40 elements.
        let hdr = br#"{"input":{"dtype":"F32","shape":[1048576,1048576],"data_offsets":[0,8]}}"#;
        let mut st = (hdr.len() as u64).to_le_bytes().to_vec();
        st.extend_from_slice(hdr);
        st.extend_from_slice(&[0u8; 8]);
        fx.write("huge.safetensors", &st);
        // A safetensors header length of 2^40 bytes.
        let mut st = (1u64 << 40).to_le_bytes().to_vec();
        st.extend_from_slice(b"{}");
        fx.write("huge_header.safetensors", &st);
        fx
    }
    fn p(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }
    fn s(&self, name: &str) -> String {
        self.p(name).display().to_string()
    }
    fn write(&self, name: &str, b: &[u8]) {
        std::fs::write(self.p(name), b).unwrap();
    }
    fn out(&self) -> PathBuf {
        self.p("out")
    }
}

impl Drop for Fx {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn crc32(b: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &x in b {
        c ^= x as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

fn huge_png() -> Vec<u8> {
    let chunk = |kind: &[u8], body: &[u8]| {
        let mut v = (body.len() as u32).to_be_bytes().to_vec();
        let mut kb = kind.to_vec();
        kb.extend_from_slice(body);
        v.extend_from_slice(&kb);
        v.extend_from_slice(&crc32(&kb).to_be_bytes());
        v
    };
    let mut ihdr = 100_000u32.to_be_bytes().to_vec();
    ihdr.extend_from_slice(&100_000u32.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    let mut v = b"\x89PNG\r\n\x1a\n".to_vec();
    v.extend(chunk(b"IHDR", &ihdr));
    // zlib stream of 16 zero bytes (stored block).
    let mut z = vec![0x78, 0x01, 0x01, 16, 0, 0xef, 0xff];
    z.extend_from_slice(&[0u8; 16]);
    z.extend_from_slice(&[0, 0, 0, 1]);
    v.extend(chunk(b"IDAT", &z));
    v.extend(chunk(b"IEND", b""));
    v
}

/// Run the CLI; assert exit 2, `error:` on stderr naming `needle`, and that
/// none of `outputs` (nor a `.NAME.tmp*` beside one) exists afterwards.
fn expect_2(
    fx: &Fx,
    case: &str,
    args: &[String],
    env: &[(&str, &str)],
    needle: &str,
    outputs: &[PathBuf],
) {
    let mut c = Command::new(crate::support::EXE);
    c.args(args)
        .env_remove("FOCALPOSE_LIMITS")
        .current_dir(&fx.dir);
    for (k, v) in env {
        c.env(k, v);
    }
    let o = c.output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        o.status.code(),
        Some(2),
        "{case}: exit {:?} (101 = panic)\nargs {args:?}\nstderr: {err}",
        o.status.code()
    );
    assert!(err.contains("error"), "{case}: no error message: {err}");
    assert!(
        err.contains(needle),
        "{case}: message does not name {needle:?}: {err}"
    );
    assert!(!err.contains("panicked"), "{case}: {err}");
    for p in outputs {
        assert!(!p.exists(), "{case}: output {} left behind", p.display());
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        if let Ok(rd) = std::fs::read_dir(p.parent().unwrap()) {
            for e in rd.flatten() {
                let n = e.file_name().to_string_lossy().to_string();
                assert!(
                    !(n.starts_with(&format!(".{name}")) && n.contains("tmp")),
                    "{case}: temporary {n} left behind"
                );
            }
        }
    }
}

fn v(xs: &[&str]) -> Vec<String> {
    xs.iter().map(|s| s.to_string()).collect()
}

const POSE: &str = "1,0,0,0,1,0,0,0,1,0,0,2";
const K: &str = "600,600,80,60";

#[test]
fn render_matrix() {
    let fx = Fx::new("render");
    let out = fx.out().with_extension("png");
    let depth = fx.p("depth.npy");
    let o = out.display().to_string();
    let base = |mesh: &str, size: &str| {
        let mut a = v(&[
            "render", "--mesh", mesh, "--K", K, "--pose", POSE, "--size", size, "-o",
        ]);
        a.push(o.clone());
        a.push("--depth".into());
        a.push(depth.display().to_string());
        a
    };
    let outs = [out.clone(), depth.clone()];
    let cases: Vec<(&str, Vec<String>, &str)> = vec![
        (
            "missing mesh",
            base(&fx.s("nope.obj"), "120x160"),
            "nope.obj",
        ),
        ("empty mesh", base(&fx.s("empty"), "120x160"), "empty"),
        (
            "truncated mesh",
            base(&fx.s("back_half.obj"), "120x160"),
            "back_half.obj",
        ),
        (
            // By default a truncated texture falls back to Kd (a warning);
            // --strict-materials makes it an error naming it.
            "truncated texture",
            {
                let mut a = base(&fx.s("tchair/chair.obj"), "120x160");
                a.push("--strict-materials".into());
                a
            },
            "chair_wood.png",
        ),
        (
            "png as mesh",
            base(&fx.s("image.png"), "120x160"),
            "image.png",
        ),
        (
            "huge size",
            base(&fx.s("snowman.obj"), "100000x100000"),
            "--size",
        ),
        (
            "overflowing size",
            base(&fx.s("snowman.obj"), "18446744073709551615x3"),
            "--size",
        ),
        (
            "zero size",
            base(&fx.s("snowman.obj"), "0x10"),
            "render size",
        ),
        ("bad size", base(&fx.s("snowman.obj"), "12x"), "--size"),
    ];
    for (case, args, needle) in cases {
        expect_2(&fx, case, &args, &[], needle, &outs);
    }
    let mut a = base(&fx.s("snowman.obj"), "120x160");
    a[4] = "1e400,600,80,60".into();
    expect_2(&fx, "non-finite K", &a, &[], "--K", &outs);
    a[4] = String::new();
    expect_2(&fx, "empty K", &a, &[], "--K", &outs);
    expect_2(
        &fx,
        "triangle limit",
        &base(&fx.s("snowman.obj"), "120x160"),
        &[("FOCALPOSE_LIMITS", "max_triangles=10")],
        "triangle count",
        &outs,
    );
    expect_2(
        &fx,
        "bad limits variable",
        &base(&fx.s("snowman.obj"), "120x160"),
        &[("FOCALPOSE_LIMITS", "max_wombats=1")],
        "FOCALPOSE_LIMITS",
        &outs,
    );
    expect_2(
        &fx,
        "missing arguments",
        &v(&["render", "--mesh", "x.obj"]),
        &[],
        "--K",
        &outs,
    );
}

#[test]
fn run_matrix() {
    let fx = Fx::new("run");
    let dump = fx.p("run_dump.safetensors");
    let overlay = fx.p("overlay.png");
    let outs = [dump.clone(), overlay.clone()];
    let base = |image: &str, mesh: &str| {
        let mut a = v(&[
            "run",
            "--image",
            image,
            "--mesh",
            mesh,
            "--box",
            "20,20,100,90",
            "--K",
            K,
        ]);
        a.extend(v(&[
            "--oracle-pose",
            POSE,
            "--oracle-K",
            K,
            "--iterations",
            "1",
            "--dump",
        ]));
        a.push(dump.display().to_string());
        a.push("--overlay".into());
        a.push(overlay.display().to_string());
        a
    };
    let (img, obj) = (fx.s("image.png"), fx.s("snowman.obj"));
    let cases: Vec<(&str, Vec<String>, &str)> = vec![
        ("missing image", base(&fx.s("nope.png"), &obj), "nope.png"),
        ("empty image", base(&fx.s("empty"), &obj), "empty"),
        (
            "truncated image",
            base(&fx.s("trunc.png"), &obj),
            "trunc.png",
        ),
        ("obj as image", base(&obj, &obj), "snowman.obj"),
        ("huge image", base(&fx.s("huge.png"), &obj), "huge.png"),
        ("missing mesh", base(&img, &fx.s("nope.obj")), "nope.obj"),
        ("empty mesh", base(&img, &fx.s("empty")), "empty"),
        (
            "truncated mesh",
            base(&img, &fx.s("back_half.obj")),
            "back_half.obj",
        ),
        ("png as mesh", base(&img, &img), "image.png"),
    ];
    for (case, args, needle) in cases {
        expect_2(&fx, case, &args, &[], needle, &outs);
    }
    expect_2(
        &fx,
        "image pixel limit",
        &base(&img, &obj),
        &[("FOCALPOSE_LIMITS", "max_image_pixels=100")],
        "image pixels",
        &outs,
    );
    let mut a = base(&img, &obj);
    a[6] = "20,20,1e999,90".into();
    expect_2(&fx, "non-finite box", &a, &[], "--box", &outs);
    a[6] = "".into();
    expect_2(&fx, "empty box", &a, &[], "--box", &outs);
    // Network predictor: weights files.
    let net = |w: &str| {
        let mut a = v(&[
            "run",
            "--image",
            &img,
            "--mesh",
            &obj,
            "--box",
            "20,20,100,90",
            "--K",
            K,
        ]);
        a.extend(v(&[
            "--coarse",
            w,
            "--refiner",
            w,
            "--width-divisor",
            "16",
            "--dump",
        ]));
        a.push(dump.display().to_string());
        a
    };
    for (case, w, needle) in [
        ("missing weights", fx.s("nope.pth.tar"), "nope.pth.tar"),
        ("empty weights", fx.s("empty"), "empty"),
        ("truncated weights", fx.s("trunc.pth.tar"), "trunc.pth.tar"),
        ("png as weights", fx.s("image.png"), "image.png"),
        ("huge weights", fx.s("huge.safetensors"), "huge.safetensors"),
        (
            "huge header weights",
            fx.s("huge_header.safetensors"),
            "huge_header.safetensors",
        ),
    ] {
        expect_2(&fx, case, &net(&w), &[], needle, &outs);
    }
    // Replay predictor: dump files.
    let replay = |d: &str| {
        let mut a = v(&[
            "run",
            "--image",
            &img,
            "--mesh",
            &obj,
            "--box",
            "20,20,100,90",
            "--K",
            K,
        ]);
        a.extend(v(&["--replay", d, "--dump"]));
        a.push(dump.display().to_string());
        a
    };
    for (case, d, needle) in [
        (
            "missing replay",
            fx.s("nope.safetensors"),
            "nope.safetensors",
        ),
        ("empty replay", fx.s("empty"), "empty"),
        (
            "truncated replay",
            fx.s("trunc.safetensors"),
            "trunc.safetensors",
        ),
        ("png as replay", fx.s("image.png"), "image.png"),
        ("huge replay", fx.s("huge.safetensors"), "huge.safetensors"),
    ] {
        expect_2(&fx, case, &replay(&d), &[], needle, &outs);
    }
    expect_2(
        &fx,
        "wrong enum",
        &v(&["run", "--profile", "best"]),
        &[],
        "--profile",
        &outs,
    );
}

#[test]
fn compare_matrix() {
    let fx = Fx::new("compare");
    let good = fx.s("dump.safetensors");
    for (case, bad, needle) in [
        ("missing dump", fx.s("nope.safetensors"), "nope.safetensors"),
        ("empty dump", fx.s("empty"), "empty"),
        (
            "truncated dump",
            fx.s("trunc.safetensors"),
            "trunc.safetensors",
        ),
        ("png as dump", fx.s("image.png"), "image.png"),
        ("huge dump", fx.s("huge.safetensors"), "huge.safetensors"),
        (
            "huge header dump",
            fx.s("huge_header.safetensors"),
            "huge_header.safetensors",
        ),
    ] {
        for args in [
            v(&["compare", &good, &bad]),
            v(&["compare", &bad, &good, "--json"]),
        ] {
            let mut c = Command::new(crate::support::EXE);
            let o = c
                .args(&args)
                .env_remove("FOCALPOSE_LIMITS")
                .output()
                .unwrap();
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{case}: {err}");
            assert!(
                err.contains("error") && err.contains(needle),
                "{case}: {err}"
            );
            assert!(o.stdout.is_empty(), "{case}: partial report on stdout");
        }
    }
    for tol in [
        "render=1,x",
        "bogus=1,2",
        "render=-1,0",
        "render=1e999,0",
        "",
    ] {
        expect_2(
            &fx,
            "bad --tol",
            &v(&["compare", &good, &good, "--tol", tol]),
            &[],
            "--tol",
            &[],
        );
    }
}

#[test]
fn forward_matrix() {
    let fx = Fx::new("forward");
    let out = fx.p("fwd.safetensors");
    let outs = [out.clone()];
    let args = |w: &str, i: &str| {
        let mut a = v(&[
            "forward",
            "--weights",
            w,
            "--input",
            i,
            "--width-divisor",
            "16",
            "-o",
        ]);
        a.push(out.display().to_string());
        a
    };
    let (w, dump) = (fx.s("net.pth.tar"), fx.s("dump.safetensors"));
    for (case, a, needle) in [
        (
            "missing weights",
            args(&fx.s("nope.pth.tar"), &dump),
            "nope.pth.tar",
        ),
        ("empty weights", args(&fx.s("empty"), &dump), "empty"),
        (
            "truncated weights",
            args(&fx.s("trunc.pth.tar"), &dump),
            "trunc.pth.tar",
        ),
        (
            "png as weights",
            args(&fx.s("image.png"), &dump),
            "image.png",
        ),
        (
            "huge weights",
            args(&fx.s("huge.safetensors"), &dump),
            "huge.safetensors",
        ),
        (
            "missing input",
            args(&w, &fx.s("nope.safetensors")),
            "nope.safetensors",
        ),
        ("empty input", args(&w, &fx.s("empty")), "empty"),
        (
            "truncated input",
            args(&w, &fx.s("trunc.safetensors")),
            "trunc.safetensors",
        ),
        ("png as input", args(&w, &fx.s("image.png")), "image.png"),
        (
            "huge input",
            args(&w, &fx.s("huge.safetensors")),
            "huge.safetensors",
        ),
        ("wrong input tensors", args(&w, &dump), "input"),
    ] {
        expect_2(&fx, case, &a, &[], needle, &outs);
    }
    expect_2(
        &fx,
        "tensor element limit",
        &args(&w, &dump),
        &[("FOCALPOSE_LIMITS", "max_tensor_elements=10")],
        "elements of tensor",
        &outs,
    );
    expect_2(
        &fx,
        "bad arch",
        &args(&w, &dump)
            .into_iter()
            .chain(v(&["--arch", "vgg"]))
            .collect::<Vec<_>>(),
        &[],
        "--arch",
        &outs,
    );
}

#[test]
fn demo_matrix() {
    let fx = Fx::new("demo");
    // --out names an existing regular file, or a folder below one.
    fx.write("a_file", b"x");
    expect_2(
        &fx,
        "out is a file",
        &v(&["demo", "--out", &fx.s("a_file")]),
        &[],
        "a_file",
        &[],
    );
    expect_2(
        &fx,
        "out below a file",
        &v(&["demo", "--out", &fx.s("a_file/sub")]),
        &[],
        "a_file",
        &[fx.p("a_file/sub")],
    );
    expect_2(
        &fx,
        "unknown flag",
        &v(&["demo", "--bogus"]),
        &[],
        "--bogus",
        &[],
    );
    assert_eq!(std::fs::read(fx.p("a_file")).unwrap(), b"x");
}

#[test]
fn matrix_fixtures_are_sound() {
    // The matrix means something only if the good inputs work: a render of
    // the snowman succeeds and writes its output.
    let fx = Fx::new("sound");
    let out = fx.p("ok.png");
    let o = Command::new(crate::support::EXE)
        .args(v(&[
            "render",
            "--mesh",
            &fx.s("snowman.obj"),
            "--K",
            K,
            "--pose",
            POSE,
            "--size",
            "120x160",
            "-o",
        ]))
        .arg(&out)
        .env_remove("FOCALPOSE_LIMITS")
        .output()
        .unwrap();
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(out.exists());
    let _ = Path::new(&out);
}
