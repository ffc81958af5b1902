//! RGB u8 pictures, the crate's one RGB image type: observations (loaded
//! from PNG/JPEG or preprocessed), the renderer's colour output
//! (`stages::render::RenderOutput::image`) and mesh textures
//! (`io::mesh::Material::texture`). Written once on it: PNG encoding (saved
//! atomically) and the HWC -> CHW conversion, to the `3 x H x W` float tensor
//! in [0, 1] the pipeline reads (SPEC 2: fed as `u8 / 255`) and to the u8
//! planes the dump records.

use std::path::Path;

use tiny_skia::{IntSize, Pixmap};

use crate::base::limits::Limits;
use crate::{Error, Real, Result, Tensor};

/// An RGB u8 picture, row-major, 3 bytes per pixel, row 0 at the top; no
/// colour-space conversion (a texel or pixel is used as `u8 / 255`).
#[derive(Debug, Clone, PartialEq)]
pub struct Picture {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `3 * width * height` bytes, row-major RGB.
    pub rgb: Vec<u8>,
}

impl Picture {
    /// From raw RGB bytes; the length must be `3 w h` (see
    /// [`Picture::validate`]).
    pub fn new(width: usize, height: usize, rgb: Vec<u8>) -> Result<Self> {
        let p = Picture { width, height, rgb };
        p.validate("picture")?;
        Ok(p)
    }

    /// Check `width, height > 0` and `rgb.len() == 3 width height` (the
    /// fields are public, so a stage given a picture checks it); the error
    /// names `what`.
    pub fn validate(&self, what: &str) -> Result<()> {
        let n = self
            .width
            .checked_mul(self.height)
            .and_then(|n| n.checked_mul(3));
        if self.width == 0 || self.height == 0 || n != Some(self.rgb.len()) {
            return Err(Error::shape(
                what,
                format!("3 x {} x {} bytes (non-empty)", self.width, self.height),
                self.rgb.len().to_string(),
            ));
        }
        Ok(())
    }

    pub(crate) fn to_pixmap(&self) -> Result<Pixmap> {
        let mut data = Vec::with_capacity(4 * self.width * self.height);
        for px in self.rgb.chunks_exact(3) {
            data.extend_from_slice(&[px[0], px[1], px[2], 255]);
        }
        let size = IntSize::from_wh(self.width as u32, self.height as u32)
            .ok_or_else(|| Error::invalid("picture size", "zero"))?;
        Pixmap::from_vec(data, size).ok_or_else(|| Error::invalid("picture", "bad size"))
    }

    pub(crate) fn from_pixmap(p: &Pixmap) -> Self {
        // Every pixel is opaque, so premultiplied equals straight RGB.
        let rgb = p
            .data()
            .chunks_exact(4)
            .flat_map(|c| [c[0], c[1], c[2]])
            .collect();
        Picture {
            width: p.width() as usize,
            height: p.height() as usize,
            rgb,
        }
    }

    /// Encode as an 8-bit RGB PNG and write atomically.
    pub fn save_png(&self, path: &Path) -> Result<()> {
        write_png(
            path,
            self.width,
            self.height,
            image::ExtendedColorType::Rgb8,
            &self.rgb,
        )
    }

    /// The 8-bit RGB PNG bytes (deterministic).
    pub fn png_bytes(&self) -> Result<Vec<u8>> {
        png_bytes(
            self.width,
            self.height,
            image::ExtendedColorType::Rgb8,
            &self.rgb,
        )
    }

    /// FNV-1a 64 of the size (`width`, `height` as little-endian u64) and
    /// the RGB bytes, as 16 hex digits: what a run's dump records as
    /// `image_fnv1a64`, and what a replay checks its image against.
    pub fn fnv1a64_hex(&self) -> String {
        let mut bytes = Vec::with_capacity(16 + self.rgb.len());
        bytes.extend_from_slice(&(self.width as u64).to_le_bytes());
        bytes.extend_from_slice(&(self.height as u64).to_le_bytes());
        bytes.extend_from_slice(&self.rgb);
        format!("{:016x}", crate::base::rng::fnv1a64(&bytes))
    }
}

/// Encode 8-bit pixels (`color` gives the channels) as PNG and write the
/// file atomically: the one PNG encoder of the crate.
pub fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    color: image::ExtendedColorType,
    data: &[u8],
) -> Result<()> {
    let bytes = png_bytes(width, height, color, data)
        .map_err(|e| Error::format(path.display().to_string(), e.to_string()))?;
    crate::io::fs::write_atomic(path, &bytes)
}

/// Encode 8-bit pixels as PNG bytes (deterministic: the same pixels give
/// the same bytes).
pub fn png_bytes(
    width: usize,
    height: usize,
    color: image::ExtendedColorType,
    data: &[u8],
) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    let enc = image::codecs::png::PngEncoder::new(&mut bytes);
    image::ImageEncoder::write_image(enc, data, width as u32, height as u32, color)
        .map_err(|e| Error::format("PNG encoder", e.to_string()))?;
    Ok(bytes)
}

/// Interleaved `H x W x C` u8 pixels to `C x H x W` planes of `f(u8)`: the
/// one HWC -> CHW conversion of the crate.
fn hwc_to_chw<U: Copy>(hwc: &[u8], plane: usize, channels: usize, f: impl Fn(u8) -> U) -> Vec<U> {
    let mut data = vec![f(0); channels * plane];
    for (i, px) in hwc.chunks_exact(channels).enumerate() {
        for c in 0..channels {
            data[c * plane + i] = f(px[c]);
        }
    }
    data
}

/// Interleaved `H x W x C` u8 pixels to a `C x H x W` tensor of `u8 / 255`
/// (divided in the working precision; SPEC 2).
pub fn hwc_u8_to_chw<T: Real>(
    hwc: &[u8],
    height: usize,
    width: usize,
    channels: usize,
) -> Tensor<T> {
    let s = T::from_f64(255.0);
    let data = hwc_to_chw(hwc, width * height, channels, |x| T::from_f64(x as f64) / s);
    Tensor::from_vec(&[channels, height, width], data).expect("shape matches by construction")
}

impl Picture {
    /// Load a PNG or JPEG (by content) as RGB; errors name the file. The
    /// file size and the pixel count are bounded by [`Limits::global`]
    /// (see [`Picture::from_bytes_limited`]).
    pub fn load(path: &Path) -> Result<Self> {
        let l = Limits::global();
        let bytes = crate::io::fs::read_file_bounded_by(path, l.max_file_bytes)?;
        Self::from_bytes_limited(&bytes, &path.display().to_string(), l.max_image_pixels, l)
    }

    /// Decode PNG or JPEG bytes (format by content) as RGB with the
    /// [`Limits::global`] image limits; `source` names the input in errors.
    pub fn from_bytes(bytes: &[u8], source: &str) -> Result<Self> {
        let l = Limits::global();
        Self::from_bytes_limited(bytes, source, l.max_image_pixels, l)
    }

    /// Bounded decode: the dimensions are read from the header first and
    /// `W * H > max_pixels` is an [`Error::Limit`] before any pixel buffer is
    /// allocated; the decoder itself runs under [`Limits::image_limits`].
    pub fn from_bytes_limited(
        bytes: &[u8],
        source: &str,
        max_pixels: u64,
        limits: &Limits,
    ) -> Result<Self> {
        // The header is read under the allocation cap only, so that a size
        // over `max_pixels` is reported as our typed limit; the decode runs
        // under the side caps too.
        let reader = |sides: bool| -> Result<image::ImageReader<std::io::Cursor<&[u8]>>> {
            let mut r = image::ImageReader::new(std::io::Cursor::new(bytes))
                .with_guessed_format()
                .map_err(|e| Error::format(source, format!("not a readable image: {e}")))?;
            let mut l = limits.image_limits(max_pixels);
            if !sides {
                l.max_image_width = None;
                l.max_image_height = None;
            }
            r.limits(l);
            Ok(r)
        };
        let (w, h) = reader(false)?
            .into_dimensions()
            .map_err(|e| Error::format(source, format!("not a readable image: {e}")))?;
        Limits::check(
            format!("{source}: image pixels"),
            max_pixels,
            (w as u64) * (h as u64),
        )?;
        if w == 0 || h == 0 {
            return Err(Error::format(source, format!("image of size {w}x{h}")));
        }
        let img = reader(true)?
            .decode()
            .map_err(|e| Error::format(source, format!("not a readable image: {e}")))?;
        let rgb = img.to_rgb8();
        Picture::new(rgb.width() as usize, rgb.height() as usize, rgb.into_raw())
            .map_err(|e| Error::format(source, e.to_string()))
    }

    /// `3 x H x W` tensor of `u8 / 255` (the network input; divided in the
    /// working precision, which for every u8 equals rounding the f64
    /// quotient).
    pub fn to_tensor<T: Real>(&self) -> Tensor<T> {
        hwc_u8_to_chw(&self.rgb, self.height, self.width, 3)
    }

    /// The bytes as `3 x H x W` u8 planes (the dump's `render` layout).
    pub fn to_planes(&self) -> Vec<u8> {
        hwc_to_chw(&self.rgb, self.width * self.height, 3, |x| x)
    }
}

#[cfg(test)]
mod tests {
    /// The renderer used to divide in f64 and round; the picture path
    /// divides in the working precision. They agree on every u8 value, so
    /// one conversion serves both.
    #[test]
    fn u8_over_255_same_in_f32_either_way() {
        for x in 0u8..=255 {
            assert_eq!((x as f32) / 255.0f32, ((x as f64) / 255.0) as f32, "{x}");
        }
    }
}
