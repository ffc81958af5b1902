//! Determinism of the network F (SPEC 0): outputs, features and stage taps
//! are bitwise identical for 1, 2 and 4 rayon threads, across repeated
//! runs, and for a sample alone versus inside a batch (any position), in
//! f32 and f64.

use focalpose::resnet::{generate_input, generate_weights, Conv3x3, FocalPoseNet, ResNetConfig};
use focalpose::{Real, Tensor};

fn bits<T: Real>(t: &Tensor<T>) -> Vec<u64> {
    t.data().iter().map(|v| v.to_f64().to_bits()).collect()
}

fn all_bits<T: Real>(o: &focalpose::resnet::ForwardOutput<T>) -> Vec<Vec<u64>> {
    let mut v = vec![bits(&o.outputs), bits(&o.features)];
    v.extend(o.taps.iter().map(|(_, t)| bits(t)));
    v
}

fn in_pool<R: Send>(n: usize, f: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .unwrap()
        .install(f)
}

fn check<T: Real>(cfg: &ResNetConfig, shape: &[usize]) {
    check_with::<T>(cfg, shape, Conv3x3::Direct)
}

fn check_with<T: Real>(cfg: &ResNetConfig, shape: &[usize], algo: Conv3x3) {
    let mut net = FocalPoseNet::<T>::from_state_dict(cfg, &generate_weights(cfg, 11)).unwrap();
    net.set_conv3x3(algo);
    let x: Tensor<T> = generate_input(11, "det", shape).cast();
    let reference = in_pool(1, || all_bits(&net.forward(&x, true).unwrap()));
    for n in [2, 4, 1] {
        let got = in_pool(n, || all_bits(&net.forward(&x, true).unwrap()));
        assert!(got == reference, "{n} threads differ from 1 thread");
    }
    // Each sample alone equals its row of the batch.
    let per: usize = shape[1..].iter().product();
    let batch = in_pool(2, || net.forward(&x, false).unwrap());
    let no = cfg.n_outputs();
    for i in 0..shape[0] {
        let xi = Tensor::from_vec(
            &[1, shape[1], shape[2], shape[3]],
            x.data()[i * per..(i + 1) * per].to_vec(),
        )
        .unwrap();
        let alone = in_pool(2, || net.forward(&xi, false).unwrap());
        let a: Vec<u64> = bits(&alone.outputs);
        let b: Vec<u64> = batch.outputs.data()[i * no..(i + 1) * no]
            .iter()
            .map(|v| v.to_f64().to_bits())
            .collect();
        assert_eq!(a, b, "sample {i} alone differs from the batch");
    }
    // A different batch order: reversed samples give reversed rows.
    let mut rev = Vec::with_capacity(x.len());
    for i in (0..shape[0]).rev() {
        rev.extend_from_slice(&x.data()[i * per..(i + 1) * per]);
    }
    let xr = Tensor::from_vec(shape, rev).unwrap();
    let r = in_pool(4, || net.forward(&xr, false).unwrap());
    for i in 0..shape[0] {
        let j = shape[0] - 1 - i;
        assert_eq!(
            &r.outputs.data()[j * no..(j + 1) * no],
            &batch.outputs.data()[i * no..(i + 1) * no]
        );
    }
}

#[test]
fn resnet50_bitwise_across_threads_and_batch_f32() {
    check::<f32>(&ResNetConfig::resnet50(), &[3, 6, 112, 160]);
}

#[test]
fn resnet50_bitwise_across_threads_and_batch_f64() {
    check::<f64>(&ResNetConfig::resnet50(), &[2, 6, 64, 96]);
}

#[test]
fn tiny_inputs_resnet34_bitwise() {
    // 1x1 spatial maps in layer3/4 (mat-vec shaped GEMMs).
    check::<f32>(&ResNetConfig::resnet34().scaled(4), &[2, 6, 20, 33]);
}

#[test]
fn tiled_paths_bitwise_240x320() {
    // At 240x320 the stem, layer1 3x3/1x1 and layer2 1x1 convolutions take
    // the task-tiled path (fixed tiles, sequential GEMMs); width/4 keeps it
    // cheap.
    check::<f32>(&ResNetConfig::resnet50().scaled(4), &[2, 6, 240, 320]);
}

#[test]
fn winograd_bitwise_across_threads_and_batch() {
    // 240x320 at width/4: layer1's 3x3 convolutions run as several tile
    // blocks, layer3/4's as one; tiny inputs: tiles cut by the border.
    // `Winograd` mixes both per layer (F(4x4) on layer1/2 at 240x320).
    for algo in [Conv3x3::Winograd2, Conv3x3::Winograd4, Conv3x3::Winograd] {
        check_with::<f32>(&ResNetConfig::resnet50().scaled(4), &[2, 6, 240, 320], algo);
        check_with::<f64>(&ResNetConfig::resnet34().scaled(4), &[2, 6, 20, 33], algo);
    }
}
