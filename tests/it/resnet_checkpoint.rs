//! Checkpoints (SPEC 3): the committed width/16 ResNet-50 written by
//! `torch.save` (`golden/resnet/r50_div16.pth.tar`, `module.` prefix) is read
//! by the data-only pickle reader, equals the Rust counter-based generator
//! bit for bit, and reproduces the torch goldens; safetensors round trip;
//! every bad-input case gives a typed error naming the culprit.

use crate::support::{root, Scratch, ScratchFile};
use focalpose::resnet::weights::{read_safetensors, AnyTensor};
use focalpose::resnet::{generate_input, generate_weights, FocalPoseNet, ResNetConfig, StateDict};
use focalpose::{Error, Tensor};
use std::io::Write;
use std::path::{Path, PathBuf};

fn ckpt_path() -> PathBuf {
    root().join("golden/resnet/r50_div16.pth.tar")
}

fn cfg16() -> ResNetConfig {
    ResNetConfig::resnet50().scaled(16)
}

/// The path of file `name` in a fresh scratch folder.
fn tmp(name: &str) -> ScratchFile {
    Scratch::new("resnet-checkpoint").file(name)
}

/// A stored (uncompressed) zip with the given entries.
fn make_zip(entries: &[(&str, &[u8])]) -> Vec<u8> {
    let mut w = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opt =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    for (name, data) in entries {
        w.start_file(*name, opt).unwrap();
        w.write_all(data).unwrap();
    }
    w.finish().unwrap().into_inner()
}

fn unicode(out: &mut Vec<u8>, s: &str) {
    out.push(b'X');
    out.extend((s.len() as u32).to_le_bytes());
    out.extend(s.as_bytes());
}

fn int_tuple(out: &mut Vec<u8>, v: &[i32]) {
    out.push(b'(');
    for &x in v {
        out.push(b'J');
        out.extend(x.to_le_bytes());
    }
    out.push(b't');
}

/// A protocol-2 pickle of `{'state_dict': {name: tensor}}` for one float
/// tensor with the given storage element count, size and stride.
fn tensor_pickle(name: &str, numel: i32, size: &[i32], stride: &[i32]) -> Vec<u8> {
    let mut p = b"\x80\x02}(".to_vec();
    unicode(&mut p, "state_dict");
    p.extend(b"}(");
    unicode(&mut p, name);
    p.extend(b"ctorch._utils\n_rebuild_tensor_v2\n((");
    unicode(&mut p, "storage");
    p.extend(b"ctorch\nFloatStorage\n");
    unicode(&mut p, "0");
    unicode(&mut p, "cpu");
    p.push(b'J');
    p.extend(numel.to_le_bytes());
    p.extend(b"tQK\x00");
    int_tuple(&mut p, size);
    int_tuple(&mut p, stride);
    p.extend(b"\x89}tRuu.");
    p
}

fn load_bytes(bytes: &[u8]) -> focalpose::Result<StateDict> {
    StateDict::from_bytes(bytes, "test.pth.tar")
}

#[test]
fn torch_save_checkpoint_equals_generator_and_matches_torch() {
    let sd = StateDict::load(&ckpt_path()).expect("committed checkpoint loads");
    let gen = generate_weights(&cfg16(), 4);
    assert_eq!(sd.len(), gen.len(), "tensor count");
    for name in gen.names() {
        let a = sd
            .get(name)
            .unwrap_or_else(|| panic!("{name} missing in checkpoint"));
        let b = gen.get(name).unwrap();
        assert_eq!(a.shape(), b.shape(), "{name}");
        let same = a
            .data()
            .iter()
            .zip(b.data())
            .all(|(x, y)| x.to_bits() == y.to_bits());
        assert!(same, "{name}: checkpoint differs from the Rust generator");
    }
    // Forward from the loaded checkpoint against the torch float32 golden.
    let g: std::collections::BTreeMap<_, _> =
        read_safetensors(&root().join("golden/resnet/golden.safetensors"))
            .expect("golden present")
            .into_iter()
            .collect();
    let net = FocalPoseNet::<f32>::from_state_dict(&cfg16(), &sd).unwrap();
    let x = generate_input(4, "r50_div16", &[2, 6, 96, 128]);
    let out = net.forward(&x, false).unwrap();
    let AnyTensor::F32(r) = &g["r50_div16/f32/outputs"] else {
        panic!("golden dtype")
    };
    let mag = r.data().iter().fold(0f32, |m, v| m.max(v.abs()));
    let err = out
        .outputs
        .data()
        .iter()
        .zip(r.data())
        .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
    assert!(err <= 1e-4 * mag, "err {err} mag {mag}");
    assert!(out.taps.is_empty());
}

#[test]
fn safetensors_round_trip_and_load_by_content() {
    let gen = generate_weights(&cfg16(), 9);
    let p = tmp("rt.safetensors");
    gen.save_safetensors(&p).unwrap();
    let back = StateDict::load(&p).unwrap();
    assert_eq!(back, gen);
}

#[test]
fn state_dict_errors_name_the_tensor() {
    let cfg = cfg16();
    let good = generate_weights(&cfg, 1);
    // Missing.
    let mut sd = good.clone();
    sd.remove("backbone.backbone.5.0.downsample.0.weight");
    let e = FocalPoseNet::<f32>::from_state_dict(&cfg, &sd).unwrap_err();
    assert!(
        matches!(&e, Error::Missing { what } if what.contains("backbone.backbone.5.0.downsample.0.weight")),
        "{e}"
    );
    // Extra.
    let mut sd = good.clone();
    sd.insert("backbone.backbone.8.weight", Tensor::zeros(&[1]));
    let e = FocalPoseNet::<f32>::from_state_dict(&cfg, &sd).unwrap_err();
    assert!(
        matches!(&e, Error::Invalid { detail, .. } if detail.contains("backbone.backbone.8.weight")),
        "{e}"
    );
    // Mis-shaped.
    let mut sd = good.clone();
    sd.insert("pose_fc.weight", Tensor::zeros(&[9, 127]));
    let e = FocalPoseNet::<f32>::from_state_dict(&cfg, &sd).unwrap_err();
    assert!(
        matches!(&e, Error::Shape { name, .. } if name == "pose_fc.weight"),
        "{e}"
    );
    // NaN weight.
    let mut sd = good.clone();
    sd.get_mut("backbone.backbone.6.1.bn2.running_var")
        .unwrap()
        .data_mut()[3] = f32::NAN;
    let e = FocalPoseNet::<f64>::from_state_dict(&cfg, &sd).unwrap_err();
    assert!(
        matches!(&e, Error::NonFinite { what } if what.contains("backbone.backbone.6.1.bn2.running_var")),
        "{e}"
    );
    // Wrong layout: ResNet-18 weights into a ResNet-50 config.
    let r18 = generate_weights(&ResNetConfig::resnet18().scaled(16), 1);
    assert!(FocalPoseNet::<f32>::from_state_dict(&cfg, &r18).is_err());
}

#[test]
fn bad_inputs_are_typed_errors() {
    let cfg = cfg16();
    let net = FocalPoseNet::<f32>::from_state_dict(&cfg, &generate_weights(&cfg, 1)).unwrap();
    let e = net
        .forward(&Tensor::zeros(&[1, 3, 32, 32]), false)
        .unwrap_err();
    assert!(matches!(e, Error::Shape { .. }), "{e}");
    let e = net
        .forward(&Tensor::zeros(&[6, 32, 32]), false)
        .unwrap_err();
    assert!(matches!(e, Error::Shape { .. }), "{e}");
    let e = net
        .forward(&Tensor::zeros(&[1, 6, 0, 32]), false)
        .unwrap_err();
    assert!(matches!(e, Error::Invalid { .. }), "{e}");
    let e = net
        .forward(&Tensor::zeros(&[0, 6, 32, 32]), false)
        .unwrap_err();
    assert!(matches!(e, Error::Invalid { .. }), "{e}");
    // Too large a side is refused before any allocation.
    let big = Tensor::from_vec(&[1, 6, 5000, 1], vec![0f32; 30000]).unwrap();
    let e = net.forward(&big, false).unwrap_err();
    assert!(matches!(e, Error::Limit { .. }), "{e}");
    let mut x = Tensor::zeros(&[1, 6, 16, 16]);
    x.data_mut()[100] = f32::INFINITY;
    let e = net.forward(&x, false).unwrap_err();
    assert!(matches!(e, Error::NonFinite { .. }), "{e}");
}

#[test]
fn corrupt_files_are_typed_errors() {
    let good = std::fs::read(ckpt_path()).expect("committed checkpoint");
    // Truncated zip.
    let e = load_bytes(&good[..good.len() / 2]).unwrap_err();
    assert!(matches!(e, Error::Format { .. }), "{e}");
    // Corrupted storage bytes: CRC mismatch.
    let mut bad = good.clone();
    let at = bad.len() / 2;
    bad[at] ^= 0x55;
    let e = load_bytes(&bad).unwrap_err();
    assert!(matches!(e, Error::Format { .. }), "{e}");
    // Truncated safetensors.
    let p = tmp("trunc.safetensors");
    generate_weights(&cfg16(), 2).save_safetensors(&p).unwrap();
    let st = std::fs::read(&p).unwrap();
    for cut in [4usize, 100, st.len() - 10] {
        let e = load_bytes(&st[..cut]).unwrap_err();
        assert!(matches!(e, Error::Format { .. }), "cut {cut}: {e}");
    }
    // A header declaring far more data than the file holds: refused
    // without allocating the declared size.
    let hdr = br#"{"w":{"dtype":"F32","shape":[1000000000],"data_offsets":[0,4000000000]}}"#;
    let mut lie = (hdr.len() as u64).to_le_bytes().to_vec();
    lie.extend_from_slice(hdr);
    lie.extend_from_slice(&[0u8; 16]);
    let e = load_bytes(&lie).unwrap_err();
    assert!(matches!(e, Error::Format { .. }), "{e}");
    // A float64 tensor where the state dict needs float32.
    let p64 = tmp("f64.safetensors");
    focalpose::resnet::weights::write_safetensors(
        &p64,
        &[("pose_fc.bias".into(), AnyTensor::F64(Tensor::zeros(&[9])))],
    )
    .unwrap();
    let e = StateDict::load(&p64).unwrap_err();
    assert!(e.to_string().contains("pose_fc.bias"), "{e}");
    // Not a file.
    let e = StateDict::load(Path::new("/nonexistent/w.safetensors")).unwrap_err();
    assert!(matches!(e, Error::Io { .. }), "{e}");
    // A zip without data.pkl.
    let z = make_zip(&[("a/b.txt", b"x")]);
    let e = load_bytes(&z).unwrap_err();
    assert!(e.to_string().contains("data.pkl"), "{e}");
}

#[test]
fn hand_written_pickles() {
    // A valid non-contiguous (transposed) 2x2 tensor.
    let data: Vec<u8> = [1f32, 2., 3., 4.]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let z = make_zip(&[
        ("ck/data.pkl", &tensor_pickle("w", 4, &[2, 2], &[1, 2])),
        ("ck/data/0", &data),
    ]);
    let sd = load_bytes(&z).unwrap();
    assert_eq!(sd.get("w").unwrap().data(), &[1., 3., 2., 4.]);
    // Declared storage far larger than the entry: refused, no allocation.
    let z = make_zip(&[
        ("ck/data.pkl", &tensor_pickle("w", i32::MAX, &[4], &[1])),
        ("ck/data/0", &data),
    ]);
    let e = load_bytes(&z).unwrap_err();
    assert!(e.to_string().contains("declares"), "{e}");
    // View past the end of its storage.
    let z = make_zip(&[
        ("ck/data.pkl", &tensor_pickle("w", 4, &[3, 2], &[2, 1])),
        ("ck/data/0", &data),
    ]);
    let e = load_bytes(&z).unwrap_err();
    assert!(e.to_string().contains("addresses element"), "{e}");
    // Missing storage entry.
    let z = make_zip(&[("ck/data.pkl", &tensor_pickle("w", 4, &[4], &[1]))]);
    let e = load_bytes(&z).unwrap_err();
    assert!(e.to_string().contains("ck/data/0"), "{e}");
    // Unexpected global (code execution attempt) in the real checkpoint's
    // pickle.
    let good = std::fs::read(ckpt_path()).unwrap();
    let mut zr = zip::ZipArchive::new(std::io::Cursor::new(&good[..])).unwrap();
    let name = (0..zr.len())
        .map(|i| zr.name_for_index(i).unwrap().unwrap().to_string())
        .find(|n| n.ends_with("/data.pkl"))
        .unwrap();
    let mut pkl = Vec::new();
    std::io::Read::read_to_end(&mut zr.by_name(&name).unwrap(), &mut pkl).unwrap();
    let needle = b"collections\nOrderedDict\n";
    let pos = pkl
        .windows(needle.len())
        .position(|w| w == needle)
        .expect("OrderedDict global");
    let mut evil = pkl[..pos].to_vec();
    evil.extend(b"os\nsystem\n");
    evil.extend(&pkl[pos + needle.len()..]);
    let z = make_zip(&[("ck/data.pkl", &evil)]);
    let e = load_bytes(&z).unwrap_err();
    assert!(e.to_string().contains("unexpected global os.system"), "{e}");
    // Unexpected opcode (0xfe) right after PROTO.
    let mut odd = pkl[..2].to_vec();
    odd.push(0xfe);
    odd.extend(&pkl[2..]);
    let z = make_zip(&[("ck/data.pkl", &odd)]);
    let e = load_bytes(&z).unwrap_err();
    assert!(e.to_string().contains("opcode 0xfe"), "{e}");
    // Truncated pickle.
    let z = make_zip(&[("ck/data.pkl", &pkl[..pkl.len() / 3])]);
    assert!(matches!(load_bytes(&z).unwrap_err(), Error::Format { .. }));
    // A pickle whose top level is not a dict.
    let z = make_zip(&[("ck/data.pkl", b"\x80\x02K\x05.")]);
    let e = load_bytes(&z).unwrap_err();
    assert!(e.to_string().contains("expected a dict"), "{e}");
}
