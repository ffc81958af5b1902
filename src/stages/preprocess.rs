//! Release preprocessing of a full observation to the network's full-image
//! size (SPEC 6, last bullet: "Release preprocessing to the full input size").
//!
//! Behaviour of the released focalpose code, translated:
//!
//! 1. If the image is already `target_hw`, nothing changes (K and the
//!    annotation box are kept; [`Preprocessed::bbox`] is then `None`).
//! 2. Otherwise the image becomes float32 `u8 / 255`. If `W/H` is not
//!    `numpy.isclose` to the target aspect `W_t/H_t`, a centred box is cut
//!    with `torchvision.ops.roi_pool` semantics ([`roi_pool`]: box corners
//!    rounded, `H_box+1` by `W_box+1` source pixels max-pooled into
//!    `int(H_box)` by `int(W_box)` bins, bins outside the image give 0) and K
//!    goes through `get_K_crop_resize` (SPEC 4.3).
//!    The box is ([`CropRule`]):
//!    - [`CropRule::ToAspect`] (`CropResizeToAspectAugmentation`, the one the
//!      released `PoseDataset` runs, hence [`release_preprocess`]): the full
//!      image width `W` by `W / aspect`;
//!    - [`CropRule::TargetSize`] (the released `CenterCrop` class, which no
//!      released script uses): `W_t` by `H_t` pixels.
//! 3. `F.interpolate(bilinear, align_corners=False)` to the target size
//!    ([`resize_bilinear`], float32, the CPU kernel's operation order) and
//!    `nearest` for the mask ([`resize_nearest`]); K through
//!    `get_K_crop_resize` again with the box `[0, 0, W, H]`-like centred box
//!    of the code.
//! 4. Back to u8 by truncation `(x * 255) as u8` (so `u8 / 255 * 255` can lose
//!    one level: the release does too), the box recomputed from the resized
//!    mask (inclusive integer min/max of the nonzero pixels, as
//!    `make_detections_from_segmentation` for the object's label).
//!
//! Even a resize between equal sizes goes through `get_K_crop_resize`, whose
//! formula moves the principal point by -0.5 px at scale 1 (the release
//! does this; the goldens confirm it).
//!
//! Cars images are first resized to width 300 with Pillow's Lanczos
//! (`ANTIALIAS`) filter by the released readers: [`cars_resize`] /
//! [`resize_lanczos_pil`] reproduce Pillow bit for bit.
//!
//! The release treats a target `(a, b)` as `(min, max)`, i.e. landscape; a
//! target with `H > W` is rejected here instead of silently swapped.

#![warn(missing_docs)]

use rayon::prelude::*;

use crate::io::picture::Picture;
use crate::{BBox, Error, Intrinsics, Result};

/// Which centred crop box step 2 uses (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CropRule {
    /// `CropResizeToAspectAugmentation`: box = full width x `width / aspect`.
    ToAspect,
    /// `CenterCrop`: box = target width x target height, in source pixels.
    TargetSize,
}

/// Options of [`preprocess`]; the default is the release.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PreprocessOptions {
    /// Crop box rule (release: [`CropRule::ToAspect`]).
    pub rule: CropRule,
    /// Reproduce torch running on one thread (release: `true`, since the
    /// released evaluation preprocesses inside DataLoader workers, where
    /// torch sets one thread); this selects the bilinear kernel
    /// ([`BilinearKernel::torch_choice`]).
    pub torch_single_thread: bool,
}

impl Default for PreprocessOptions {
    fn default() -> Self {
        PreprocessOptions {
            rule: CropRule::ToAspect,
            torch_single_thread: true,
        }
    }
}

/// Result of [`release_preprocess`].
#[derive(Debug, Clone, PartialEq)]
pub struct Preprocessed {
    /// The image at the target size (unchanged when it already was).
    pub image: Picture,
    /// The mask at the target size (`H * W`, values as given), when given.
    pub mask: Option<Vec<u8>>,
    /// Updated intrinsics (float32 values of the code, widened), or the
    /// input K unchanged when the image already had the target size.
    pub k: Intrinsics<f64>,
    /// Box `[x1, y1, x2, y2]` (inclusive integer min/max) of the nonzero
    /// mask pixels after resizing; `None` when no mask was given or when the
    /// image already had the target size (the release keeps the annotation).
    pub bbox: Option<BBox<f64>>,
}

/// The released preprocessing (`CropResizeToAspectAugmentation`, what the
/// released `PoseDataset` applies) of `image` (+ optional label mask, `H*W`)
/// with intrinsics `k` to `target_hw = (H, W)`: Pix3D `(640, 640)`, cars
/// `(200, 300)`.
pub fn release_preprocess(
    image: &Picture,
    mask: Option<&[u8]>,
    k: &Intrinsics<f64>,
    target_hw: (usize, usize),
) -> Result<Preprocessed> {
    preprocess(&PreprocessOptions::default(), image, mask, k, target_hw)
}

/// [`release_preprocess`] with explicit options ([`CropRule::TargetSize`]
/// reproduces the released `CenterCrop` class; `torch_single_thread =
/// false` the same code run in a multi-threaded torch main process).
pub fn preprocess(
    opts: &PreprocessOptions,
    image: &Picture,
    mask: Option<&[u8]>,
    k: &Intrinsics<f64>,
    target_hw: (usize, usize),
) -> Result<Preprocessed> {
    let (h, w) = (image.height, image.width);
    image.validate("preprocess image")?;
    let (image, mask, k, bbox) = run(opts, Some(image), (h, w), mask, k, target_hw)?;
    Ok(Preprocessed {
        image: image.expect("an image was given"),
        mask,
        k,
        bbox,
    })
}

/// The geometry of [`release_preprocess`] without the pixels: the K and
/// the box (from the resized `mask`, `H*W`) that the released
/// `CropResizeToAspectAugmentation` gives an image of size `hw = (H, W)`,
/// bit for bit those of [`release_preprocess`] on any image of that size.
/// The box is `None` when no mask is given or when `hw` already is
/// `target_hw` (the release then keeps the annotation box and K).
pub fn release_frame(
    hw: (usize, usize),
    mask: Option<&[u8]>,
    k: &Intrinsics<f64>,
    target_hw: (usize, usize),
) -> Result<(Intrinsics<f64>, Option<BBox<f64>>)> {
    if hw.0 == 0 || hw.1 == 0 {
        return Err(Error::invalid(
            "release frame: image size",
            format!("{hw:?} (must be non-empty)"),
        ));
    }
    let (_, _, k, bbox) = run(&PreprocessOptions::default(), None, hw, mask, k, target_hw)?;
    Ok((k, bbox))
}

/// Image (when given), mask, K and box of the preprocessing of an `h x w`
/// observation (see [`preprocess`]).
#[allow(clippy::type_complexity)]
fn run(
    opts: &PreprocessOptions,
    image: Option<&Picture>,
    (h, w): (usize, usize),
    mask: Option<&[u8]>,
    k: &Intrinsics<f64>,
    target_hw: (usize, usize),
) -> Result<(
    Option<Picture>,
    Option<Vec<u8>>,
    Intrinsics<f64>,
    Option<BBox<f64>>,
)> {
    let (th, tw) = target_hw;
    if th == 0 || tw == 0 || th > tw {
        return Err(Error::invalid(
            "preprocess target (H, W)",
            format!("({th}, {tw}): both must be > 0 and H <= W (the release assumes landscape)"),
        ));
    }
    if let Some(m) = mask {
        if m.len() != h * w {
            return Err(Error::shape(
                "preprocess mask",
                format!("{h} x {w} = {} bytes", h * w),
                m.len().to_string(),
            ));
        }
    }
    crate::base::error::ensure_finite("preprocess K", &[k.fx, k.fy, k.cx, k.cy])?;
    if (h, w) == (th, tw) {
        return Ok((image.cloned(), mask.map(|m| m.to_vec()), *k, None));
    }

    // u8 -> f32 / 255, channel-first (C, H, W).
    let mut img: Option<Vec<f32>> = image.map(|image| image.to_tensor::<f32>().into_vec());
    let mut msk: Option<Vec<f32>> = mask.map(|m| m.iter().map(|&v| v as f32).collect());
    let mut kk = [k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32];
    let (mut ch, mut cw) = (h, w);

    let aspect = tw as f64 / th as f64;
    let ratio = w as f64 / h as f64;
    // numpy.isclose(ratio, aspect): |a - b| <= 1e-8 + 1e-5 |b|
    if (ratio - aspect).abs() > 1e-8 + 1e-5 * aspect.abs() {
        let (x0, y0) = (w as f64 / 2.0, h as f64 / 2.0);
        let (bh, bw) = match opts.rule {
            CropRule::ToAspect => {
                let bw = w as f64;
                let bh = bw * 1.0 / aspect;
                (bh.min(bw), bh.max(bw))
            }
            CropRule::TargetSize => (th as f64, tw as f64),
        };
        let bx = [
            (x0 - bw / 2.0) as f32,
            (y0 - bh / 2.0) as f32,
            (x0 + bw / 2.0) as f32,
            (y0 + bh / 2.0) as f32,
        ];
        let ow_f = bx[2] - bx[0];
        let oh_f = bx[3] - bx[1];
        // roi_pool's output size is `int()` of these float32 differences.
        let (oh, ow) = (oh_f as usize, ow_f as usize);
        if oh == 0 || ow == 0 {
            return Err(Error::invalid(
                "preprocess crop",
                format!("image {h}x{w} gives an empty {oh_f}x{ow_f} aspect crop"),
            ));
        }
        img = img.map(|i| roi_pool(&i, 3, h, w, bx, oh, ow));
        msk = msk.map(|m| roi_pool(&m, 1, h, w, bx, oh, ow));
        kk = k_crop_resize_release_f32(kk, bx, (oh_f, ow_f));
        ch = oh;
        cw = ow;
    }

    // Resize the (cropped) image to the target size.
    let (x0, y0) = (cw as f64 / 2.0, ch as f64 / 2.0);
    let (bh, bw) = (ch.min(cw) as f64, ch.max(cw) as f64);
    let bx = [
        (x0 - bw / 2.0) as f32,
        (y0 - bh / 2.0) as f32,
        (x0 + bw / 2.0) as f32,
        (y0 + bh / 2.0) as f32,
    ];
    let msk = msk.map(|m| resize_nearest(&m, 1, ch, cw, th, tw));
    kk = k_crop_resize_release_f32(kk, bx, (th as f32, tw as f32));

    let picture = match img {
        Some(img) => {
            let kernel = BilinearKernel::torch_choice(3, th, tw, opts.torch_single_thread);
            let img = resize_bilinear(&img, 3, ch, cw, th, tw, kernel);
            let mut rgb = vec![0u8; 3 * th * tw];
            for (p, px) in rgb.chunks_exact_mut(3).enumerate() {
                for c in 0..3 {
                    // float -> uint8 cast truncates (values are in [0, 255]).
                    px[c] = (img[c * th * tw + p] * 255.0) as u8;
                }
            }
            Some(Picture::new(tw, th, rgb)?)
        }
        None => None,
    };
    let mask_u8 = msk.map(|m| m.iter().map(|&v| v as u8).collect::<Vec<u8>>());
    let bbox = match &mask_u8 {
        Some(m) => Some(mask_bbox(m, th, tw).ok_or_else(|| {
            Error::invalid(
                "preprocess mask",
                "no object (nonzero) pixel left after crop and resize",
            )
        })?),
        None => None,
    };
    let k_out = Intrinsics {
        fx: kk[0] as f64,
        fy: kk[1] as f64,
        cx: kk[2] as f64,
        cy: kk[3] as f64,
    };
    crate::base::error::ensure_finite("preprocessed K", &[k_out.fx, k_out.fy, k_out.cx, k_out.cy])?;
    Ok((picture, mask_u8, k_out, bbox))
}

/// Box `[x1, y1, x2, y2]` (inclusive integer min/max of column and row) of
/// the nonzero pixels of an `h x w` mask; `None` when there is none.
pub fn mask_bbox(mask: &[u8], h: usize, w: usize) -> Option<BBox<f64>> {
    let (mut x1, mut y1, mut x2, mut y2) = (usize::MAX, usize::MAX, 0usize, 0usize);
    for r in 0..h {
        for c in 0..w {
            if mask[r * w + c] != 0 {
                x1 = x1.min(c);
                y1 = y1.min(r);
                x2 = x2.max(c);
                y2 = y2.max(r);
            }
        }
    }
    (x1 != usize::MAX).then_some(BBox {
        x1: x1 as f64,
        y1: y1 as f64,
        x2: x2 as f64,
        y2: y2 as f64,
    })
}

/// The label mask the released cars readers build from a box
/// (`make_masks_from_det` of the box clipped at 0): ones on rows
/// `int(y1)..int(y2)` and columns `int(x1)..int(x2)` (exclusive ends,
/// truncated, clipped to the image), zero elsewhere.
pub fn mask_from_box(b: &BBox<f64>, h: usize, w: usize) -> Result<Vec<u8>> {
    crate::base::error::ensure_finite("mask_from_box box", &[b.x1, b.y1, b.x2, b.y2])?;
    let t = |v: f64, n: usize| (v.max(0.0).trunc() as usize).min(n);
    let (c1, c2) = (t(b.x1, w), t(b.x2, w));
    let (r1, r2) = (t(b.y1, h), t(b.y2, h));
    let mut m = vec![0u8; h * w];
    for r in r1..r2 {
        for c in c1..c2 {
            m[r * w + c] = 1;
        }
    }
    Ok(m)
}

/// `torchvision.ops.roi_pool` (CPU kernel, float32, `spatial_scale = 1`) of
/// one box over a `c x h x w` tensor into `c x oh x ow`: corners rounded half
/// away from zero, `roi = max(end - start + 1, 1)` pixels, bin `b` covers
/// `floor(b * roi / o) .. ceil((b + 1) * roi / o)` (float32) offset by the
/// start and clamped to the image; an empty bin gives 0, others their max.
pub fn roi_pool(
    src: &[f32],
    c: usize,
    h: usize,
    w: usize,
    bx: [f32; 4],
    oh: usize,
    ow: usize,
) -> Vec<f32> {
    let sw = bx[0].round() as i64;
    let sh = bx[1].round() as i64;
    let ew = bx[2].round() as i64;
    let eh = bx[3].round() as i64;
    let roi_w = (ew - sw + 1).max(1);
    let roi_h = (eh - sh + 1).max(1);
    let bin_h = roi_h as f32 / oh as f32;
    let bin_w = roi_w as f32 / ow as f32;
    let range = |b: usize, bin: f32, start: i64, n: usize| {
        let lo = ((b as f32 * bin).floor() as i64 + start).clamp(0, n as i64) as usize;
        let hi = (((b + 1) as f32 * bin).ceil() as i64 + start).clamp(0, n as i64) as usize;
        (lo, hi)
    };
    let cols: Vec<(usize, usize)> = (0..ow).map(|pw| range(pw, bin_w, sw, w)).collect();
    let mut out = vec![0f32; c * oh * ow];
    out.par_chunks_mut(ow).enumerate().for_each(|(row, o)| {
        let (ci, ph) = (row / oh, row % oh);
        let (h0, h1) = range(ph, bin_h, sh, h);
        let plane = &src[ci * h * w..(ci + 1) * h * w];
        for (pw, v) in o.iter_mut().enumerate() {
            let (w0, w1) = cols[pw];
            if h1 <= h0 || w1 <= w0 {
                *v = 0.0;
                continue;
            }
            let mut m = f32::MIN;
            for y in h0..h1 {
                for x in w0..w1 {
                    let s = plane[y * w + x];
                    if s > m {
                        m = s;
                    }
                }
            }
            *v = m;
        }
    });
    out
}

/// IEEE fused multiply-add `a * b + c` of f32 with a single rounding,
/// bit-identical to `f32::mul_add`, but fast without a hardware FMA target
/// feature: the product of two f32 is exact in f64; the f64 sum rounded to
/// f32 is correct unless that sum was inexact and lies exactly halfway
/// between two f32 (or is below the f32 normal range), where it falls back
/// to `mul_add` (the musl `fmaf` method).
#[inline]
pub fn fma32(a: f32, b: f32, c: f32) -> f32 {
    let xy = a as f64 * b as f64;
    let z = c as f64;
    let r = xy + z;
    let bits = r.to_bits();
    let halfway = bits & 0x1fff_ffff == 0x1000_0000;
    let tiny = r != 0.0 && r.abs() < f32::MIN_POSITIVE as f64;
    if (!halfway || (r - xy == z && r - z == xy)) && !tiny && r.is_finite() {
        r as f32
    } else {
        a.mul_add(b, c)
    }
}

/// Per output index of one axis: the two source indices and weights of
/// PyTorch's CPU `upsample_bilinear2d` with `align_corners=False` and no
/// scale factor (float32: `scale = in / out`, `src = scale (d + 0.5) - 0.5`
/// clamped at 0, `i0 = min(floor(src), in - 1)`, `l1 = clamp(src - i0, 0, 1)`,
/// `l0 = 1 - l1`, `i1 = i0 + 1` unless `i0` is the last index).
/// With `fused`, `src = fma(scale, d + 0.5, -0.5)` (the channels-last
/// kernel, where the compiler contracts it).
fn linear_taps(n_in: usize, n_out: usize, fused: bool) -> Vec<(usize, usize, f32, f32)> {
    let scale = n_in as f32 / n_out as f32;
    (0..n_out)
        .map(|d| {
            let mut s = if fused {
                fma32(scale, d as f32 + 0.5, -0.5)
            } else {
                scale * (d as f32 + 0.5) - 0.5
            };
            if s < 0.0 {
                s = 0.0;
            }
            let i0 = (s.floor() as i64).min(n_in as i64 - 1) as usize;
            let l1 = (s - i0 as f32).clamp(0.0, 1.0);
            let l0 = 1.0 - l1;
            let i1 = if i0 < n_in - 1 { i0 + 1 } else { i0 };
            (i0, i1, l0, l1)
        })
        .collect()
}

/// Which of PyTorch's two float32 CPU bilinear kernels to reproduce (they
/// round differently; the choice is PyTorch's, made at run time).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BilinearKernel {
    /// `upsample_generic_Nd_kernel_impl`: per axis `src = scale (d + 0.5) -
    /// 0.5` (not fused), then `t0 = fma(x00, w0, x01 w1)`,
    /// `t1 = fma(x10, w0, x11 w1)`, `out = fma(t0, h0, t1 h1)`.
    Generic,
    /// `cpu_upsample_linear_channels_last` (scalar tail, C < 8):
    /// `src = fma(scale, d + 0.5, -0.5)`, `wij = hi wj`, then
    /// `out = fma(x11, w11, fma(x10, w10, fma(x00, w00, x01 w01)))`.
    ChannelsLast,
}

impl BilinearKernel {
    /// PyTorch's selection (`upsample_bilinear2d_kernel_impl_float`) for an
    /// NCHW-contiguous float input with `c` channels resized to `oh x ow`:
    /// channels-last when `oh + ow <= 128`, or when torch runs on one
    /// thread (as in DataLoader workers) and `c == 3`; generic otherwise.
    pub fn torch_choice(c: usize, oh: usize, ow: usize, torch_single_thread: bool) -> Self {
        if oh + ow <= 128 || (torch_single_thread && c == 3) {
            BilinearKernel::ChannelsLast
        } else {
            BilinearKernel::Generic
        }
    }
}

/// `F.interpolate(x, size=(oh, ow), mode='bilinear', align_corners=False)`
/// of a `c x h x w` float32 tensor with the arithmetic of `kernel`. The
/// fused multiply-adds are what the compiler emits for PyTorch's AVX2/AVX512
/// CPU kernels (measured bit-exact against torch 2.15 on such a CPU); Rust's
/// `mul_add` is IEEE fma, so the result is portable.
pub fn resize_bilinear(
    src: &[f32],
    c: usize,
    h: usize,
    w: usize,
    oh: usize,
    ow: usize,
    kernel: BilinearKernel,
) -> Vec<f32> {
    let fused = kernel == BilinearKernel::ChannelsLast;
    let ty = linear_taps(h, oh, fused);
    let tx = linear_taps(w, ow, fused);
    let mut out = vec![0f32; c * oh * ow];
    out.par_chunks_mut(ow).enumerate().for_each(|(row, o)| {
        let (ci, y) = (row / oh, row % oh);
        let (y0, y1, hy0, hy1) = ty[y];
        let plane = &src[ci * h * w..(ci + 1) * h * w];
        let (r0, r1) = (&plane[y0 * w..(y0 + 1) * w], &plane[y1 * w..(y1 + 1) * w]);
        for (x, v) in o.iter_mut().enumerate() {
            let (x0, x1, wx0, wx1) = tx[x];
            *v = match kernel {
                BilinearKernel::Generic => {
                    let t0 = fma32(r0[x0], wx0, r0[x1] * wx1);
                    let t1 = fma32(r1[x0], wx0, r1[x1] * wx1);
                    fma32(t0, hy0, t1 * hy1)
                }
                BilinearKernel::ChannelsLast => {
                    let (w00, w01) = (hy0 * wx0, hy0 * wx1);
                    let (w10, w11) = (hy1 * wx0, hy1 * wx1);
                    let s = fma32(r0[x0], w00, r0[x1] * w01);
                    let s = fma32(r1[x0], w10, s);
                    fma32(r1[x1], w11, s)
                }
            };
        }
    });
    out
}

/// Source index of PyTorch's `nearest` interpolation (legacy mode):
/// identity when sizes agree, `d >> 1` when doubling, else
/// `min(floor(d * (in / out)), in - 1)` in float32.
fn nearest_index(d: usize, n_in: usize, n_out: usize) -> usize {
    if n_in == n_out {
        d
    } else if n_out == 2 * n_in {
        d >> 1
    } else {
        let scale = n_in as f32 / n_out as f32;
        ((d as f32 * scale).floor() as usize).min(n_in - 1)
    }
}

/// `F.interpolate(x, size=(oh, ow), mode='nearest')` of a `c x h x w` tensor.
pub fn resize_nearest(src: &[f32], c: usize, h: usize, w: usize, oh: usize, ow: usize) -> Vec<f32> {
    let xs: Vec<usize> = (0..ow).map(|x| nearest_index(x, w, ow)).collect();
    let mut out = vec![0f32; c * oh * ow];
    for ci in 0..c {
        for y in 0..oh {
            let sy = nearest_index(y, h, oh);
            for x in 0..ow {
                out[(ci * oh + y) * ow + x] = src[(ci * h + sy) * w + xs[x]];
            }
        }
    }
    out
}

/// Local copy of cosypose `get_K_crop_resize` (SPEC 4.3) in float32 with the
/// released operation order, for this module only; to be replaced by
/// `crate::stages::crop::k_crop` once that lands. `k = [fx, fy, cx, cy]`, `bx` the
/// crop box, `crop_resize` the (H, W) it is resized to (the code takes
/// `max` as the final width and `min` as the final height).
fn k_crop_resize_release_f32(k: [f32; 4], bx: [f32; 4], crop_resize: (f32, f32)) -> [f32; 4] {
    let (a, b) = crop_resize;
    let (fw, fh) = (a.max(b), a.min(b));
    let cw = bx[2] - bx[0];
    let ch = bx[3] - bx[1];
    let cj = (bx[0] + bx[2]) / 2.0;
    let ci = (bx[1] + bx[3]) / 2.0;
    let cx = k[2] + (cw - 1.0) / 2.0 - cj;
    let cy = k[3] + (ch - 1.0) / 2.0 - ci;
    let dx = cx - (cw - 1.0) / 2.0;
    let dy = cy - (ch - 1.0) / 2.0;
    let sx = fw / cw;
    let sy = fh / ch;
    [
        sx * k[0],
        sy * k[1],
        (fw - 1.0) / 2.0 + sx * dx,
        (fh - 1.0) / 2.0 + sy * dy,
    ]
}

/// Fixed-point precision of Pillow's 8-bit resampling (`32 - 8 - 2`).
const PIL_PRECISION_BITS: u32 = 22;

fn pil_sinc(x: f64) -> f64 {
    if x == 0.0 {
        1.0
    } else {
        let x = x * std::f64::consts::PI;
        libm::sin(x) / x
    }
}

fn pil_lanczos(x: f64) -> f64 {
    if (-3.0..3.0).contains(&x) {
        pil_sinc(x) * pil_sinc(x / 3.0)
    } else {
        0.0
    }
}

/// Pillow's `precompute_coeffs` + `normalize_coeffs_8bpc` for the Lanczos
/// filter (support 3) over one axis: per output index the first source
/// index, the tap count and the fixed-point weights.
fn pil_coeffs(n_in: usize, n_out: usize) -> Vec<(usize, Vec<i32>)> {
    let scale = n_in as f64 / n_out as f64;
    let filterscale = scale.max(1.0);
    let support = 3.0 * filterscale;
    (0..n_out)
        .map(|xx| {
            let center = (xx as f64 + 0.5) * scale;
            let ss = 1.0 / filterscale;
            let xmin = ((center - support + 0.5) as i64).max(0) as usize;
            let xmax = ((center + support + 0.5) as i64).min(n_in as i64) as usize;
            let taps = xmax.saturating_sub(xmin);
            let mut k: Vec<f64> = (0..taps)
                .map(|x| pil_lanczos((x as f64 + xmin as f64 - center + 0.5) * ss))
                .collect();
            let ww: f64 = k.iter().fold(0.0, |a, &b| a + b);
            if ww != 0.0 {
                for v in &mut k {
                    *v /= ww;
                }
            }
            let one = (1u32 << PIL_PRECISION_BITS) as f64;
            let fixed = k
                .iter()
                .map(|&v| {
                    if v < 0.0 {
                        (-0.5 + v * one) as i32
                    } else {
                        (0.5 + v * one) as i32
                    }
                })
                .collect();
            (xmin, fixed)
        })
        .collect()
}

fn pil_clip8(acc: i32) -> u8 {
    (acc >> PIL_PRECISION_BITS).clamp(0, 255) as u8
}

/// Pillow `Image.resize((w, h), Image.LANCZOS)` (= the removed
/// `Image.ANTIALIAS` the released cars readers use) of an RGB picture, with
/// Pillow's two passes (horizontal over the source rows the vertical pass
/// needs, then vertical), double-precision coefficients rounded to 22-bit
/// fixed point and integer accumulation (bit-exact with Pillow's C code,
/// not its SIMD fork). A pass is skipped when its size is unchanged.
pub fn resize_lanczos_pil(image: &Picture, out_hw: (usize, usize)) -> Result<Picture> {
    let (oh, ow) = out_hw;
    let (h, w) = (image.height, image.width);
    if oh == 0 || ow == 0 || h == 0 || w == 0 || image.rgb.len() != 3 * h * w {
        return Err(Error::invalid(
            "lanczos resize",
            format!("{h}x{w} picture ({} bytes) to {oh}x{ow}", image.rgb.len()),
        ));
    }
    let half = 1i32 << (PIL_PRECISION_BITS - 1);
    let cv = pil_coeffs(h, oh);
    let (mut src, mut row0) = (image.rgb.clone(), 0usize);
    if ow != w {
        // Rows the vertical pass reads.
        let first = cv[0].0;
        let last = cv[oh - 1].0 + cv[oh - 1].1.len();
        let ch = pil_coeffs(w, ow);
        let rows = last - first;
        let mut tmp = vec![0u8; rows * ow * 3];
        tmp.par_chunks_mut(ow * 3).enumerate().for_each(|(r, out)| {
            let line = &image.rgb[(r + first) * w * 3..(r + first + 1) * w * 3];
            for (xx, (xmin, k)) in ch.iter().enumerate() {
                let mut ss = [half; 3];
                for (x, &kx) in k.iter().enumerate() {
                    let p = &line[(xmin + x) * 3..(xmin + x) * 3 + 3];
                    for c in 0..3 {
                        ss[c] += p[c] as i32 * kx;
                    }
                }
                for c in 0..3 {
                    out[xx * 3 + c] = pil_clip8(ss[c]);
                }
            }
        });
        src = tmp;
        row0 = first;
    }
    let cur_w = ow;
    if oh == h {
        // No vertical pass: the horizontal pass covered every row.
        return Picture::new(ow, oh, src);
    }
    let mut out = vec![0u8; oh * cur_w * 3];
    out.par_chunks_mut(cur_w * 3)
        .enumerate()
        .for_each(|(yy, o)| {
            let (ymin, k) = &cv[yy];
            for xx in 0..cur_w {
                let mut ss = [half; 3];
                for (y, &ky) in k.iter().enumerate() {
                    let r = ymin + y - row0;
                    let p = &src[(r * cur_w + xx) * 3..(r * cur_w + xx) * 3 + 3];
                    for c in 0..3 {
                        ss[c] += p[c] as i32 * ky;
                    }
                }
                for c in 0..3 {
                    o[xx * 3 + c] = pil_clip8(ss[c]);
                }
            }
        });
    Picture::new(cur_w, oh, out)
}

/// Width the released cars readers resize every image to.
pub const CARS_RESIZED_WIDTH: usize = 300;

/// The released cars readers' first step: resize to width 300,
/// `H = int(300 * h / w)`, with [`resize_lanczos_pil`].
pub fn cars_resize(image: &Picture) -> Result<Picture> {
    let w = CARS_RESIZED_WIDTH;
    let h = ((w * image.height) as f64 / image.width.max(1) as f64) as usize;
    resize_lanczos_pil(image, (h, w))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn k_crop_full_box_shifts_half_pixel() {
        // The released formula maps a full-image box at scale 1 to
        // `c - 0.5` (SPEC 4.3: `cx' = sx (cx - x1) - 0.5`).
        let k = [500.0f32, 400.0, 30.25, 20.5];
        let out = k_crop_resize_release_f32(k, [0.0, 0.0, 60.0, 40.0], (40.0, 60.0));
        assert_eq!(out, [500.0, 400.0, 29.75, 20.0]);
    }

    #[test]
    fn fma32_equals_mul_add() {
        // Random bit patterns over a wide exponent range, plus values of
        // the preprocessing's kind (u8/255 and weights in [0, 1]).
        let mut st = 0x1234_5678_9abc_def0u64;
        let mut next = || {
            st ^= st << 13;
            st ^= st >> 7;
            st ^= st << 17;
            st
        };
        for i in 0..2_000_000u32 {
            let r = next();
            let (a, b, c) = if i % 2 == 0 {
                let f = |x: u64| {
                    f32::from_bits(
                        ((x as u32) & 0x807f_ffff) | ((100 + (x >> 40) as u32 % 56) << 23),
                    )
                };
                (f(r), f(r >> 7), f(r >> 13))
            } else {
                (
                    (r % 256) as f32 / 255.0,
                    ((r >> 8) % 100_000) as f32 / 100_000.0,
                    ((r >> 30) % 256) as f32 / 255.0 * 0.37,
                )
            };
            let want = a.mul_add(b, c);
            assert_eq!(
                fma32(a, b, c).to_bits(),
                want.to_bits(),
                "{a:e} {b:e} {c:e}"
            );
        }
        // Halfway cases where one rounding differs from two.
        let a = 1.0f32 + f32::EPSILON;
        let b = 1.0f32 - f32::EPSILON / 2.0;
        for c in [1e-9f32, -1e-9, 0.5, -2.0, 1e-30] {
            assert_eq!(fma32(a, b, c).to_bits(), a.mul_add(b, c).to_bits());
        }
        // (1 + 2^-12)^2 + 2^-80: the f64 sum is an exact f32 halfway point
        // (naive double rounding gives 1 + 2^-11, the fma 1 + 2^-11 + 2^-23).
        let a = 1.0f32 + 2f32.powi(-12);
        let c = 2f32.powi(-80);
        let naive = ((a as f64) * (a as f64) + c as f64) as f32;
        assert_ne!(naive.to_bits(), a.mul_add(a, c).to_bits());
        assert_eq!(fma32(a, a, c).to_bits(), a.mul_add(a, c).to_bits());
    }

    #[test]
    fn nearest_and_taps_edges() {
        assert_eq!(nearest_index(5, 10, 10), 5);
        assert_eq!(nearest_index(5, 10, 20), 2);
        let t = linear_taps(3, 3, false);
        assert_eq!(t[2], (2, 2, 1.0, 0.0));
    }
}
