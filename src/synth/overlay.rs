//! Overlay pictures (tiny-skia): the rendering blended over the image, the
//! silhouette contour, the boxes, and the paper-style panel
//! input | ground truth | prediction. Pictures are for people; nothing here
//! feeds the oracle's numbers.

use tiny_skia::{Color, IntSize, Mask, Paint, PathBuilder, PixmapPaint, Rect, Stroke, Transform};

use crate::io::picture::Picture;
use crate::stages::render::{RenderOutput, RenderParams, Renderer};
use crate::{BBox, Error, Intrinsics, Pose, Result};

/// Colours used by the overlays.
pub mod colors {
    /// Silhouette contour.
    pub const CONTOUR: [u8; 3] = [0, 255, 0];
    /// Detection / GT box.
    pub const BOX_INPUT: [u8; 3] = [255, 200, 0];
    /// Crop box.
    pub const BOX_CROP: [u8; 3] = [0, 160, 255];
}

/// The rendering blended over `image` (opacity `alpha` inside the mask),
/// its silhouette contour, and the given boxes with their colours.
pub fn overlay(
    image: &Picture,
    render: &RenderOutput,
    alpha: f32,
    boxes: &[(BBox<f64>, [u8; 3])],
) -> Result<Picture> {
    if render.width != image.width || render.height != image.height {
        return Err(Error::shape(
            "overlay render",
            format!("{} x {}", image.height, image.width),
            format!("{} x {}", render.height, render.width),
        ));
    }
    let (w, h) = (image.width, image.height);
    let mut base = image.to_pixmap()?;
    let rend = render.image.to_pixmap()?;
    let size =
        IntSize::from_wh(w as u32, h as u32).ok_or_else(|| Error::invalid("size", "zero"))?;
    let mask_bytes: Vec<u8> = render
        .mask
        .iter()
        .map(|&m| if m { 255 } else { 0 })
        .collect();
    let mask =
        Mask::from_vec(mask_bytes, size).ok_or_else(|| Error::invalid("mask", "bad size"))?;
    let paint = PixmapPaint {
        opacity: alpha.clamp(0.0, 1.0),
        ..PixmapPaint::default()
    };
    base.draw_pixmap(
        0,
        0,
        rend.as_ref(),
        &paint,
        Transform::identity(),
        Some(&mask),
    );
    // Contour: mask pixels with a 4-neighbour outside the mask.
    let mut out = Picture::from_pixmap(&base);
    let m = &render.mask;
    for r in 0..h {
        for c in 0..w {
            let i = r * w + c;
            if !m[i] {
                continue;
            }
            let edge = r == 0
                || c == 0
                || r + 1 == h
                || c + 1 == w
                || !m[i - 1]
                || !m[i + 1]
                || !m[i - w]
                || !m[i + w];
            if edge {
                out.rgb[3 * i..3 * i + 3].copy_from_slice(&colors::CONTOUR);
            }
        }
    }
    let mut pm = out.to_pixmap()?;
    for (b, col) in boxes {
        let v = [b.x1, b.y1, b.x2, b.y2];
        if v.iter().any(|x| !x.is_finite()) {
            return Err(Error::non_finite("overlay box"));
        }
        if let Some(rect) = Rect::from_ltrb(b.x1 as f32, b.y1 as f32, b.x2 as f32, b.y2 as f32) {
            let path = PathBuilder::from_rect(rect);
            let mut paint = Paint::default();
            paint.set_color(Color::from_rgba8(col[0], col[1], col[2], 255));
            paint.anti_alias = false;
            let stroke = Stroke {
                width: 2.0,
                ..Stroke::default()
            };
            pm.stroke_path(&path, &paint, &stroke, Transform::identity(), None);
        }
    }
    Ok(Picture::from_pixmap(&pm))
}

/// Pictures of equal height side by side with a 4-pixel white gap.
pub fn panel(pictures: &[Picture]) -> Result<Picture> {
    let first = pictures
        .first()
        .ok_or_else(|| Error::invalid("panel", "no pictures"))?;
    let h = first.height;
    if pictures.iter().any(|p| p.height != h) {
        return Err(Error::invalid("panel", "pictures of different heights"));
    }
    let gap = 4;
    let w: usize = pictures.iter().map(|p| p.width).sum::<usize>() + gap * (pictures.len() - 1);
    let mut rgb = vec![255u8; 3 * w * h];
    let mut x0 = 0;
    for p in pictures {
        for r in 0..h {
            let src = &p.rgb[3 * r * p.width..3 * (r + 1) * p.width];
            let dst = 3 * (r * w + x0);
            rgb[dst..dst + src.len()].copy_from_slice(src);
        }
        x0 += p.width + gap;
    }
    Picture::new(w, h, rgb)
}

/// The paper-style panel of a run, everything in `picture`'s frame: the
/// picture, then for the ground truth (when given) and the prediction the
/// render at that `(TCO, K)` (pixel offset `offset`) blended over the
/// picture at opacity 0.6 with its contour and `bbox`:
/// input | ground truth | prediction, or input | prediction.
pub fn prediction_panel(
    picture: &Picture,
    renderer: &Renderer,
    offset: [f64; 2],
    bbox: &BBox<f64>,
    gt: Option<(Pose<f64>, Intrinsics<f64>)>,
    pred: (Pose<f64>, Intrinsics<f64>),
) -> Result<Picture> {
    let draw = |pose: Pose<f64>, k: Intrinsics<f64>| -> Result<Picture> {
        let rend = renderer.render(&RenderParams {
            height: picture.height,
            width: picture.width,
            k,
            pose,
            offset,
            supersample: 1,
        })?;
        overlay(picture, &rend, 0.6, &[(*bbox, colors::BOX_INPUT)])
    };
    let mut panels = vec![picture.clone()];
    if let Some((p, k)) = gt {
        panels.push(draw(p, k)?);
    }
    panels.push(draw(pred.0, pred.1)?);
    panel(&panels)
}
