//! `focalpose forward` end to end (SPEC 3): the committed width/16
//! `torch.save` checkpoint on a generated input reproduces the torch
//! float32 / float64 goldens; bad input exits with status 2.

use crate::support::root;
use focalpose::resnet::generate_input;
use focalpose::resnet::weights::{read_safetensors, write_safetensors, AnyTensor};
use std::collections::BTreeMap;

use std::process::Command;

fn rel(a: &[f64], b: &[f64]) -> f64 {
    let mag = b.iter().fold(0f64, |m, v| m.max(v.abs()));
    a.iter().zip(b).fold(0f64, |m, (x, y)| m.max((x - y).abs())) / mag
}

fn f64s(t: &AnyTensor) -> Vec<f64> {
    match t {
        AnyTensor::F32(t) => t.data().iter().map(|&v| v as f64).collect(),
        AnyTensor::F64(t) => t.data().to_vec(),
        AnyTensor::I64(t) => t.data().iter().map(|&v| v as f64).collect(),
    }
}

#[test]
fn forward_cli_matches_golden() {
    let dir = crate::support::Scratch::new("resnet-cli");
    let x = generate_input(4, "r50_div16", &[2, 6, 96, 128]);
    let inp = dir.join("in.safetensors");
    write_safetensors(&inp, &[("input".into(), AnyTensor::F32(x))]).unwrap();
    let g: BTreeMap<_, _> = read_safetensors(&root().join("golden/resnet/golden.safetensors"))
        .expect("golden present")
        .into_iter()
        .collect();
    for (flag, dn, tol, algo) in [
        (None, "f32", 1e-4, "direct"),
        (Some("--f64"), "f64", 1e-10, "direct"),
        (None, "f32", 1e-4, "winograd2"),
        (Some("--f64"), "f64", 1e-10, "winograd4"),
        (None, "f32", 1e-4, "winograd"),
    ] {
        let out = dir.join(format!("out-{dn}-{algo}.safetensors"));
        let mut cmd = Command::new(crate::support::EXE);
        cmd.arg("forward")
            .arg("--weights")
            .arg(root().join("golden/resnet/r50_div16.pth.tar"))
            .arg("--input")
            .arg(&inp)
            .arg("-o")
            .arg(&out)
            .args(["--width-divisor", "16", "--taps", "--conv3x3", algo]);
        if let Some(f) = flag {
            cmd.arg(f);
        }
        let st = cmd.status().unwrap();
        assert!(st.success(), "{st}");
        let res: BTreeMap<_, _> = read_safetensors(&out).unwrap().into_iter().collect();
        for (ours, key) in [("outputs", "outputs"), ("features", "features")] {
            let e = rel(
                &f64s(&res[ours]),
                &f64s(&g[&format!("r50_div16/{dn}/{key}")]),
            );
            assert!(e <= tol, "{dn} {algo} {ours}: {e:e}");
        }
        assert_eq!(res["net/layer4"].shape(), &[2, 128, 3, 4]);
        match (&res["outputs"], dn) {
            (AnyTensor::F32(_), "f32") | (AnyTensor::F64(_), "f64") => {}
            _ => panic!("output dtype"),
        }
    }
    // Wrong channel count: exit status 2.
    let bad = dir.join("bad.safetensors");
    write_safetensors(
        &bad,
        &[(
            "input".into(),
            AnyTensor::F32(generate_input(1, "bad", &[1, 3, 32, 32])),
        )],
    )
    .unwrap();
    // `forward` with the width/16 weights on `input` and `extra` flags.
    let forward = |input: &std::path::Path, extra: &[&str]| {
        Command::new(crate::support::EXE)
            .arg("forward")
            .arg("--weights")
            .arg(root().join("golden/resnet/r50_div16.pth.tar"))
            .arg("--input")
            .arg(input)
            .arg("-o")
            .arg(dir.join("never.safetensors"))
            .args(extra)
            .output()
            .unwrap()
    };
    assert_eq!(
        forward(&bad, &["--width-divisor", "16"]).status.code(),
        Some(2)
    );
    // Input of another spatial size than required: exit status 2.
    let o = forward(&inp, &["--width-divisor", "16", "--size", "240x320"]);
    assert_eq!(o.status.code(), Some(2));
    // An unknown --conv3x3: exit status 2, the flag and value named.
    let o = forward(&inp, &["--width-divisor", "16", "--conv3x3", "winograd3"]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--conv3x3") && err.contains("winograd3"),
        "{err}"
    );
    // Weights for another width: exit status 2.
    assert_eq!(forward(&inp, &[]).status.code(), Some(2));
    assert!(!dir.join("never.safetensors").exists());
}
