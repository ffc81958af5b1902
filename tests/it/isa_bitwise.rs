//! Bitwise across x86 instruction sets (issue 14, SPEC 0): the same binary
//! run natively and under `qemu-x86_64 -cpu Haswell` (AVX2 + FMA, no
//! AVX-512: faer and the other runtime-dispatched kernels take their AVX2
//! paths there) gives identical bits for a reduced-width network forward
//! (f32 and f64) and for an oracle `focalpose run`. Machines without FMA
//! are tolerance-only (docs/performance.md), so they are not tested here.
//!
//! The test needs `qemu-x86_64` (Debian package `qemu-user`) and fails,
//! never skips, without it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use crate::support::{root, Scratch, EXE};
use focalpose::resnet::generate_input;
use focalpose::resnet::weights::{write_safetensors, AnyTensor};
use focalpose::synth::demo::{demo_case, demo_mesh_path};

/// The CPU model qemu emulates: AVX2 and FMA, no AVX-512.
const QEMU_CPU: &str = "Haswell";

fn qemu() -> PathBuf {
    let found = std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|d| d.join("qemu-x86_64"))
            .find(|p| p.is_file())
    });
    match found {
        Some(p) => p,
        None => panic!(
            "qemu-x86_64 not found on PATH: the ISA bitwise test needs it; install the \
             Debian package `qemu-user` (apt-get install -y qemu-user)"
        ),
    }
}

fn tmpdir(name: &str) -> Scratch {
    Scratch::new(&format!("isa-{name}"))
}

/// Run `focalpose args` natively (`emulated == false`) or under qemu.
fn focalpose(args: &[String], emulated: bool) -> Output {
    let mut cmd = if emulated {
        let mut c = Command::new(qemu());
        c.args(["-cpu", QEMU_CPU]).arg(EXE);
        c
    } else {
        Command::new(EXE)
    };
    let o = cmd.args(args).output().unwrap();
    assert!(
        o.status.success(),
        "focalpose {args:?} (emulated: {emulated}) failed: {}\n{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// Every tensor of a safetensors file as (dtype, shape, raw little-endian
/// bytes): any dtype (dumps hold `u8` renders), compared bit for bit.
fn tensor_bits(path: &Path) -> BTreeMap<String, (String, Vec<usize>, Vec<u8>)> {
    let bytes = std::fs::read(path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    st.tensors()
        .into_iter()
        .map(|(name, t)| {
            (
                name,
                (
                    format!("{:?}", t.dtype()),
                    t.shape().to_vec(),
                    t.data().to_vec(),
                ),
            )
        })
        .collect()
}

/// Assert two dumps hold the same tensors bit for bit, naming the first
/// differing tensor and element.
fn assert_same_bits(native: &Path, emulated: &Path, what: &str) {
    let a = tensor_bits(native);
    let b = tensor_bits(emulated);
    assert!(!a.is_empty(), "{what}: no tensors in {}", native.display());
    assert_eq!(
        a.keys().collect::<Vec<_>>(),
        b.keys().collect::<Vec<_>>(),
        "{what}: tensor names differ"
    );
    for (name, (dt, shape, bits)) in &a {
        let (dt2, shape2, bits2) = &b[name];
        assert_eq!((dt, shape), (dt2, shape2), "{what}: {name} dtype/shape");
        if let Some(i) = bits.iter().zip(bits2).position(|(x, y)| x != y) {
            panic!(
                "{what}: {name} byte {i} differs natively ({:#04x}) and under -cpu {QEMU_CPU} ({:#04x})",
                bits[i], bits2[i]
            );
        }
    }
}

#[test]
fn network_forward_is_bitwise_identical_under_haswell() {
    let q = qemu();
    let d = tmpdir("forward");
    let inp = d.join("in.safetensors");
    let x = generate_input(14, "isa_bitwise", &[1, 6, 120, 160]);
    write_safetensors(&inp, &[("input".into(), AnyTensor::F32(x))]).unwrap();
    // The reference convolutions in f32 and f64, and the opt-in Winograd
    // F(2x2, 3x3) in f32.
    for (prec, conv3x3) in [("f32", "direct"), ("f64", "direct"), ("f32", "winograd2")] {
        let mut outs = Vec::new();
        for emulated in [false, true] {
            let out = d.join(format!("out-{prec}-{conv3x3}-{emulated}.safetensors"));
            let mut a: Vec<String> = vec![
                "forward".into(),
                "--weights".into(),
                root()
                    .join("golden/resnet/r50_div16.pth.tar")
                    .display()
                    .to_string(),
                "--input".into(),
                inp.display().to_string(),
                "-o".into(),
                out.display().to_string(),
                "--width-divisor".into(),
                "16".into(),
                "--taps".into(),
                "--conv3x3".into(),
                conv3x3.into(),
            ];
            if prec == "f64" {
                a.push("--f64".into());
            }
            focalpose(&a, emulated);
            outs.push(out);
        }
        // The comparison is meaningful: the forward produced real outputs.
        let bits = tensor_bits(&outs[0]);
        assert!(bits.contains_key("outputs") && bits.contains_key("net/layer4"));
        assert_same_bits(
            &outs[0],
            &outs[1],
            &format!("forward {prec} {conv3x3} ({})", q.display()),
        );
    }
}

#[test]
fn oracle_run_is_bitwise_identical_under_haswell() {
    qemu();
    let d = tmpdir("run");
    let c = demo_case().unwrap();
    let obs = d.join("obs.png");
    c.picture.save_png(&obs).unwrap();
    let b = c.bbox;
    let pose: Vec<String> = c
        .gt_pose
        .r
        .iter()
        .flatten()
        .chain(c.gt_pose.t.iter())
        .map(|x| format!("{x:.17e}"))
        .collect();
    let mut stdouts = Vec::new();
    let mut dumps = Vec::new();
    for emulated in [false, true] {
        let dump = d.join(format!("run-{emulated}.safetensors"));
        let a: Vec<String> = vec![
            "run".into(),
            "--image".into(),
            obs.display().to_string(),
            "--mesh".into(),
            demo_mesh_path().display().to_string(),
            "--box".into(),
            format!("{},{},{},{}", b.x1, b.y1, b.x2, b.y2),
            "--K".into(),
            "720,720,320,320".into(),
            "--profile".into(),
            "release".into(),
            "--mesh-points".into(),
            "mesh-vertices".into(),
            "--iterations".into(),
            "2".into(),
            "--oracle-pose".into(),
            pose.join(","),
            "--oracle-K".into(),
            "720,720,320,320".into(),
            "--dump".into(),
            dump.display().to_string(),
            "--json".into(),
        ];
        let o = focalpose(&a, emulated);
        stdouts.push(String::from_utf8(o.stdout).unwrap());
        dumps.push(dump);
    }
    let v: serde_json::Value = serde_json::from_str(&stdouts[0]).unwrap();
    assert_eq!(v["iterations"].as_array().unwrap().len(), 3, "{v}");
    // The JSON prints every float with round-trip precision: equal text is
    // equal bits.
    assert_eq!(
        stdouts[0], stdouts[1],
        "run --json differs under -cpu {QEMU_CPU}"
    );
    assert_same_bits(&dumps[0], &dumps[1], "oracle run dump");
}
