//! The DeepIM crop box (SPEC 4.2), the crop intrinsics `K_crop` (SPEC 4.3,
//! cosypose `get_K_crop_resize`) and `roi_align` resampling with
//! torchvision's semantics (`aligned=False`, SPEC 4.3).
//!
//! Float operation orders reproduce the release (and torchvision's CPU
//! kernel) so that `f32` results equal PyTorch float32 bit for bit.

use rayon::prelude::*;

use crate::base::error::{ensure_finite, Error, Result};
use crate::base::geometry::{
    bbox_from_points, check_bbox, check_intrinsics, check_points, check_pose, project_robust_with,
    projection_matrix, Vec3,
};
use crate::{BBox, Intrinsics, Pose, Real, Tensor};

/// The three boxes of SPEC 4.2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CropBox<T> {
    /// Min/max of the robustly projected points (also the observed box).
    pub render_box: BBox<T>,
    /// Robust projection `(xc, yc)` of the object origin.
    pub origin_uv: [T; 2],
    /// The DeepIM crop box `[xc - Wb/2, yc - Hb/2, xc + Wb/2, yc + Hb/2]`, unclamped.
    pub crop_box: BBox<T>,
}

/// DeepIM crop box (SPEC 4.2, release `deepim_crops_robust` with the observed
/// box equal to the render box): `dx = max(|x1-xc|, |x2-xc|)`,
/// `dy = max(|y1-yc|, |y2-yc|)`, `Wb = (max(dx, dy r) * 2) * lambda`,
/// `Hb = (max(dx / r, dy) * 2) * lambda`. `aspect` is `r` (SPEC 1; the caller
/// rounds it to `T` once). Errors: non-finite input, `f <= 0`, empty points,
/// `lambda <= 0`, `aspect <= 0`, or a degenerate (zero-area) crop box.
pub fn deepim_crop_box<T: Real>(
    k: &Intrinsics<T>,
    pose: &Pose<T>,
    points: &[Vec3<T>],
    lambda: T,
    aspect: T,
) -> Result<CropBox<T>> {
    check_intrinsics("deepim_crop_box: K", k)?;
    check_pose("deepim_crop_box: pose", pose)?;
    check_points("deepim_crop_box: points", points)?;
    ensure_finite("deepim_crop_box: lambda/aspect", &[lambda, aspect])?;
    if !(lambda > T::zero() && aspect > T::zero()) {
        return Err(Error::invalid(
            "deepim_crop_box: lambda/aspect",
            format!("must be > 0, got lambda={lambda} aspect={aspect}"),
        ));
    }
    let p = projection_matrix(k, pose);
    let uv = project_robust_with(&p, points);
    let render_box = bbox_from_points(&uv)?;
    let c = project_robust_with(&p, &[[T::zero(); 3]])[0];
    let (xc, yc) = (c[0], c[1]);
    let b = &render_box;
    // torch: max over [|lobs-xc|, |lrend-xc|, |robs-xc|, |rrend-xc|], obs == rend
    let xd = (b.x1 - xc).abs().max((b.x2 - xc).abs());
    let yd = (b.y1 - yc).abs().max((b.y2 - yc).abs());
    let two = T::from_f64(2.0);
    let width = xd.max(yd * aspect) * two * lambda;
    let height = (xd / aspect).max(yd) * two * lambda;
    let crop_box = BBox::new(
        xc - width / two,
        yc - height / two,
        xc + width / two,
        yc + height / two,
    );
    check_bbox("deepim_crop_box: crop box", &crop_box)?;
    Ok(CropBox {
        render_box,
        origin_uv: [xc, yc],
        crop_box,
    })
}

/// Crop-and-resize intrinsics (SPEC 4.3), cosypose `get_K_crop_resize`
/// operation order: with `cw = x2-x1`, `ch = y2-y1`,
/// `cx1 = (cx + (cw-1)/2) - (x1+x2)/2`, `dx = cx1 - (cw-1)/2`,
/// `sx = W/cw`, `fx' = sx fx`, `cx' = (W-1)/2 + sx dx` (same for y), where
/// `W = max(net_h, net_w)`, `H = min(net_h, net_w)` as the release takes them.
/// Errors: non-finite input, `f <= 0`, a zero-area box, a zero net size.
pub fn k_crop<T: Real>(
    k: &Intrinsics<T>,
    crop_box: &BBox<T>,
    net_h: usize,
    net_w: usize,
) -> Result<Intrinsics<T>> {
    check_intrinsics("k_crop: K", k)?;
    check_bbox("k_crop: crop box", crop_box)?;
    if net_h == 0 || net_w == 0 {
        return Err(Error::invalid(
            "k_crop: output size",
            format!("{net_h}x{net_w} has a zero side"),
        ));
    }
    let fw = T::from_usize(net_w.max(net_h));
    let fh = T::from_usize(net_w.min(net_h));
    let (one, two) = (T::one(), T::from_f64(2.0));
    let b = crop_box;
    let cw = b.x2 - b.x1;
    let ch = b.y2 - b.y1;
    let cj = (b.x1 + b.x2) / two;
    let ci = (b.y1 + b.y2) / two;
    let cx = k.cx + (cw - one) / two - cj;
    let cy = k.cy + (ch - one) / two - ci;
    let dx = cx - (cw - one) / two;
    let dy = cy - (ch - one) / two;
    let sx = fw / cw;
    let sy = fh / ch;
    let out = Intrinsics::new(
        sx * k.fx,
        sy * k.fy,
        (fw - one) / two + sx * dx,
        (fh - one) / two + sy * dy,
    );
    ensure_finite("k_crop: output", &[out.fx, out.fy, out.cx, out.cy])?;
    Ok(out)
}

/// Upper bound on the bilinear samples one [`roi_align`] call may take
/// (`C x out_h x out_w x grid_h x grid_w`), checked before any allocation.
pub const ROI_ALIGN_MAX_SAMPLES: u64 = 1 << 32;

/// `torchvision.ops.roi_align(image[None], [[0, x1, y1, x2, y2]],
/// (out_h, out_w), spatial_scale=1, sampling_ratio, aligned=False)` (SPEC 4.3).
///
/// `image` is `C x H x W`; the result is `C x out_h x out_w`. Per output bin
/// a `g_h x g_w` grid of bilinear samples (`g = sampling_ratio`, or
/// `ceil(roi_size / out_size)` when it is 0) at
/// `y = (y1 + ph bin_h) + ((iy + 0.5) bin_h) / g_h`, averaged. Boundary rule:
/// a sample with `y < -1`, `y > H`, `x < -1` or `x > W` contributes 0;
/// otherwise negative coordinates clamp to 0 and the last row/column reuse
/// the same pixel. Accumulation order as the CPU kernel:
/// `acc += ((w1 v1 + w2 v2) + w3 v3) + w4 v4` over `iy`, then `ix`; then
/// `acc / count`. Parallel over channels and output rows; bitwise identical
/// for any thread count. Errors: not `C x H x W`, empty, non-finite image or
/// box, zero output size, more than [`ROI_ALIGN_MAX_SAMPLES`] samples.
pub fn roi_align<T: Real>(
    image: &Tensor<T>,
    crop_box: &BBox<T>,
    out_h: usize,
    out_w: usize,
    sampling_ratio: usize,
) -> Result<Tensor<T>> {
    let s = image.shape();
    if s.len() != 3 || s.contains(&0) {
        return Err(Error::shape(
            "roi_align: image",
            "C x H x W, all > 0",
            format!("{s:?}"),
        ));
    }
    if out_h == 0 || out_w == 0 {
        return Err(Error::invalid(
            "roi_align: output size",
            format!("{out_h}x{out_w} has a zero side"),
        ));
    }
    ensure_finite("roi_align: box", &crop_box.to_array())?;
    image.ensure_finite("roi_align: image")?;
    let (c, h, w) = (s[0], s[1], s[2]);
    let one = T::one();
    let start_w = crop_box.x1;
    let start_h = crop_box.y1;
    let roi_w = (crop_box.x2 - start_w).max(one);
    let roi_h = (crop_box.y2 - start_h).max(one);
    let bin_h = roi_h / T::from_usize(out_h);
    let bin_w = roi_w / T::from_usize(out_w);
    let grid = |r: T, o: usize| -> usize {
        if sampling_ratio > 0 {
            sampling_ratio
        } else {
            // ceil(roi / pooled), computed in T as the kernel does
            (r / T::from_usize(o)).to_f64().ceil() as usize
        }
    };
    let gh = grid(roi_h, out_h);
    let gw = grid(roi_w, out_w);
    // adaptive sampling on a huge box could ask for billions of samples
    let samples = (c as u128) * (out_h as u128) * (out_w as u128) * (gh as u128) * (gw as u128);
    if samples > ROI_ALIGN_MAX_SAMPLES as u128 {
        return Err(Error::Limit {
            what: "roi_align: bilinear samples (C x out_h x out_w x grid_h x grid_w)".into(),
            limit: ROI_ALIGN_MAX_SAMPLES,
            got: samples.min(u64::MAX as u128) as u64,
        });
    }
    let count = T::from_usize((gh * gw).max(1));
    // Sample coordinates in the kernel's order: they depend on (ph, iy) and
    // (pw, ix) separately, so each axis is computed once.
    let coord = |start: T, p: usize, i: usize, bin: T, g: usize| -> T {
        start + T::from_usize(p) * bin + (T::from_f64(i as f64 + 0.5) * bin) / T::from_usize(g)
    };
    let ys: Vec<T> = (0..out_h)
        .flat_map(|ph| (0..gh).map(move |iy| (ph, iy)))
        .map(|(ph, iy)| coord(start_h, ph, iy, bin_h, gh))
        .collect();
    let xs: Vec<T> = (0..out_w)
        .flat_map(|pw| (0..gw).map(move |ix| (pw, ix)))
        .map(|(pw, ix)| coord(start_w, pw, ix, bin_w, gw))
        .collect();
    let (hf, wf) = (T::from_usize(h), T::from_usize(w));
    let neg1 = -one;
    // Per-axis (low, high, l) or None when out of range.
    let axis = |v: T, n: usize, nf: T| -> Option<(usize, usize, T)> {
        if v < neg1 || v > nf {
            return None;
        }
        let v = if v <= T::zero() { T::zero() } else { v };
        let lo = v.floor().to_f64() as usize;
        if lo >= n - 1 {
            Some((n - 1, n - 1, T::zero()))
        } else {
            Some((lo, lo + 1, v - T::from_usize(lo)))
        }
    };
    let (ytaps, ystart) = dense_taps(ys.iter().map(|&y| axis(y, h, hf)), gh, out_h);
    let (xtaps, xstart) = dense_taps(xs.iter().map(|&x| axis(x, w, wf)), gw, out_w);
    // An out-of-range sample adds `0 * img[0] + ... = 0` to a sum that
    // starts at `+0`, which leaves it unchanged: it is skipped (dense_taps
    // keeps the in-range samples only, in order).
    let data = image.data();
    let mut out = vec![T::zero(); c * out_h * out_w];
    out.par_chunks_mut(out_w)
        .enumerate()
        .for_each(|(row, dst)| {
            let ch = row / out_h;
            let ph = row % out_h;
            let img = &data[ch * h * w..(ch + 1) * h * w];
            let ys = &ytaps[ystart[ph] as usize..ystart[ph + 1] as usize];
            // SAFETY: the taps of `axis` satisfy `lo, hi < n` on their axis,
            // so `row * w + col < h * w = img.len()`.
            let v = |i: usize| unsafe { *img.get_unchecked(i) };
            let sample = |acc: &mut T, r0: usize, r1: usize, y: &Tap<T>, x: &Tap<T>| {
                let (x0, x1) = (x.lo as usize, x.hi as usize);
                *acc += (y.h * x.h) * v(r0 + x0)
                    + (y.h * x.l) * v(r0 + x1)
                    + (y.l * x.h) * v(r1 + x0)
                    + (y.l * x.l) * v(r1 + x1);
            };
            let xs = |pw: usize| &xtaps[xstart[pw] as usize..xstart[pw + 1] as usize];
            // Up to four neighbouring outputs with as many samples side by
            // side (independent sums, each in its own order: the same bits).
            let mut pw = 0;
            while pw < out_w {
                let n = xs(pw).len();
                let same = |k: usize| pw + k < out_w && xs(pw + k).len() == n;
                let k = if (1..4).all(same) {
                    4
                } else if same(1) {
                    2
                } else {
                    1
                };
                let acc: &[T] = match k {
                    4 => &roi_group::<T, 4>(pw, ys, xs, w, sample),
                    2 => &roi_group::<T, 2>(pw, ys, xs, w, sample),
                    _ => &roi_group::<T, 1>(pw, ys, xs, w, sample),
                };
                for (d, a) in dst[pw..pw + k].iter_mut().zip(acc) {
                    *d = *a / count;
                }
                pw += k;
            }
        });
    Tensor::from_vec(&[c, out_h, out_w], out)
}

/// The sums of `L` neighbouring outputs `pw..pw + L` of one [`roi_align`]
/// row, which have as many samples each: rows `ys` outer, samples inner,
/// `sample` adding one bilinear sample to a sum; the outputs side by side
/// (independent sums, each in the order of one output alone).
fn roi_group<'a, T: Real, const L: usize>(
    pw: usize,
    ys: &[Tap<T>],
    xs: impl Fn(usize) -> &'a [Tap<T>],
    w: usize,
    sample: impl Fn(&mut T, usize, usize, &Tap<T>, &Tap<T>),
) -> [T; L] {
    let xg: [&[Tap<T>]; L] = std::array::from_fn(|k| xs(pw + k));
    let mut acc = [T::zero(); L];
    for y in ys {
        let (r0, r1) = (y.lo as usize * w, y.hi as usize * w);
        for j in 0..xg[0].len() {
            for k in 0..L {
                sample(&mut acc[k], r0, r1, y, &xg[k][j]);
            }
        }
    }
    acc
}

/// One bilinear sample along an axis of [`roi_align`]: the two taps and
/// their weights `l` and `h = 1 - l`.
#[derive(Debug, Clone, Copy)]
struct Tap<T> {
    lo: u32,
    hi: u32,
    l: T,
    h: T,
}

/// The in-range samples of `g` per output (in order) as one dense list,
/// with `start[o]..start[o + 1]` those of output `o`.
fn dense_taps<T: Real>(
    samples: impl Iterator<Item = Option<(usize, usize, T)>>,
    g: usize,
    n_out: usize,
) -> (Vec<Tap<T>>, Vec<u32>) {
    let mut taps = Vec::with_capacity(g * n_out);
    let mut start = Vec::with_capacity(n_out + 1);
    start.push(0);
    for (i, s) in samples.enumerate() {
        if let Some((lo, hi, l)) = s {
            taps.push(Tap {
                lo: lo as u32,
                hi: hi as u32,
                l,
                h: T::one() - l,
            });
        }
        if (i + 1) % g == 0 {
            start.push(taps.len() as u32);
        }
    }
    (taps, start)
}

/// One iteration's crop geometry per the configuration (SPEC 4.2-4.3): the
/// DeepIM box with `lambda = cfg.lambda`, `r = cfg.crop_aspect_ratio(img_hw)`
/// (both rounded to `T` once), and `K_crop` for `cfg.net_h x cfg.net_w`.
/// `img_hw = (H, W)` of the full image.
pub fn crop_for_iteration<T: Real>(
    cfg: &crate::Config,
    k: &Intrinsics<T>,
    pose: &Pose<T>,
    points: &[Vec3<T>],
    img_hw: (usize, usize),
) -> Result<(CropBox<T>, Intrinsics<T>)> {
    if img_hw.0 == 0 || img_hw.1 == 0 {
        return Err(Error::invalid(
            "crop_for_iteration: image size",
            format!("{img_hw:?} has a zero side"),
        ));
    }
    let r = T::from_f64(cfg.crop_aspect_ratio(img_hw.0, img_hw.1));
    let c = deepim_crop_box(k, pose, points, T::from_f64(cfg.lambda), r)?;
    let kc = k_crop(k, &c.crop_box, cfg.net_h, cfg.net_w)?;
    Ok((c, kc))
}
