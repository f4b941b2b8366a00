//! Grayscale images as the pipeline sees them: `f32` grey levels in the image's own digital
//! numbers (0..=255 for 8-bit, 0..=65535 for 16-bit), row-major, with the full-scale level.
//!
//! Decoding (PNG and TIFF through `image`) checks the declared dimensions against a limit
//! before the pixels are decoded, so a decompression bomb costs nothing.

use nalgebra::Point2;

/// Which of the two images of a capture; used to name the image in errors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageRole {
    /// The laser image (both laser lines on, LED off).
    Laser,
    /// The LED image (LED on, lasers off).
    Led,
}

impl std::fmt::Display for ImageRole {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ImageRole::Laser => "laser image",
            ImageRole::Led => "LED image",
        })
    }
}

/// Why an image could not be used.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum ImageError {
    /// Not a PNG or TIFF, truncated, or corrupt.
    #[error("{role}: cannot decode: {message}")]
    Decode {
        /// Which image.
        role: ImageRole,
        /// The decoder's message.
        message: String,
    },
    /// Declared dimensions beyond the limit (checked before decoding).
    #[error("{role}: declared size {width} x {height} px exceeds the limit of {max_pixels} pixels")]
    TooLarge {
        /// Which image.
        role: ImageRole,
        /// Declared width.
        width: u32,
        /// Declared height.
        height: u32,
        /// The limit.
        max_pixels: u64,
    },
    /// The image size differs from the calibration's.
    #[error(
        "{role}: size {width} x {height} px differs from the calibration's {expected_width} x {expected_height} px"
    )]
    SizeMismatch {
        /// Which image.
        role: ImageRole,
        /// Actual width.
        width: u32,
        /// Actual height.
        height: u32,
        /// Calibrated width.
        expected_width: u32,
        /// Calibrated height.
        expected_height: u32,
    },
}

/// A grayscale image in `f32` grey levels.
#[derive(Debug, Clone, PartialEq)]
pub struct Gray {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// Row-major grey levels.
    pub data: Vec<f32>,
    /// The full-scale level: 255 for 8-bit, 65535 for 16-bit images.
    pub full_scale: f32,
}

impl Gray {
    /// A constant image.
    pub fn new(width: usize, height: usize, value: f32, full_scale: f32) -> Self {
        Self { width, height, data: vec![value; width * height], full_scale }
    }

    /// Grey level at integer pixel `(u, v)`.
    #[inline]
    pub fn at(&self, u: usize, v: usize) -> f32 {
        self.data[v * self.width + u]
    }

    /// True when [`Gray::sample`] has a value at this position: within the image's pixel
    /// centres (false for NaN).
    #[inline(always)]
    pub fn can_sample(&self, pixel: Point2<f64>) -> bool {
        let (w, h) = (self.width as i32, self.height as i32);
        pixel.x >= 0.0 && pixel.y >= 0.0 && pixel.x <= f64::from(w - 1) && pixel.y <= f64::from(h - 1)
    }

    /// Bilinear interpolation at a sub-pixel position (pixel centres at integers); `None`
    /// outside the image's pixel centres.
    #[inline(always)]
    pub fn sample(&self, pixel: Point2<f64>) -> Option<f32> {
        if !self.can_sample(pixel) {
            return None;
        }
        Some(self.sample_inside(pixel))
    }

    /// [`Gray::sample`] at a position the caller knows [`Gray::can_sample`] (for the points
    /// between two that can be sampled: the image's rectangle is convex). Outside it, a grey
    /// level of some pixel nearby, or a panic on an index out of bounds: never undefined.
    #[inline(always)]
    pub fn sample_inside(&self, pixel: Point2<f64>) -> f32 {
        // Sizes as i32: its conversions to and from f64 are one instruction each, those of
        // usize are not (this runs some hundred thousand times a capture).
        let (w, h) = (self.width as i32, self.height as i32);
        let (x, y) = (pixel.x, pixel.y);
        // Both are within the image now: the truncation is the floor, clamped so that the
        // last row and column interpolate towards the one before.
        let (x0, y0) = (x.min(f64::from(w - 2)) as i32, y.min(f64::from(h - 2)) as i32);
        let (fx, fy) = ((x - f64::from(x0)) as f32, (y - f64::from(y0)) as f32);
        let i = y0 as usize * self.width + x0 as usize;
        let (a, b, c, d) = (self.data[i], self.data[i + 1], self.data[i + self.width], self.data[i + self.width + 1]);
        (a * (1.0 - fx) + b * fx) * (1.0 - fy) + (c * (1.0 - fx) + d * fx) * fy
    }

    /// Decodes PNG or TIFF bytes (8 or 16 bit; colour read as luminance). An 8- or 16-bit
    /// greyscale PNG, what a sensor camera writes, takes the fast path of [`super::png`].
    ///
    /// The decoder's allocations, the reading of the header included, are bounded by its limit
    /// of `16 * max_pixels` bytes (at least 1 MiB), before any pixel is decoded.
    ///
    /// # Errors
    /// Undecodable data, or declared dimensions over `max_pixels`.
    pub fn decode(bytes: &[u8], role: ImageRole, max_pixels: u64) -> Result<Self, ImageError> {
        if let Some(gray) = super::png::decode_gray(bytes, max_pixels) {
            return Ok(gray);
        }
        let decode_err = |message: String| ImageError::Decode { role, message };
        let budget = max_pixels.saturating_mul(16).max(1 << 20);
        let open = |size: Option<(u32, u32)>| {
            let mut reader = image::ImageReader::new(std::io::Cursor::new(bytes))
                .with_guessed_format()
                .map_err(|e| decode_err(e.to_string()))?;
            let mut limits = image::Limits::default();
            limits.max_image_width = size.map(|s| s.0);
            limits.max_image_height = size.map(|s| s.1);
            limits.max_alloc = Some(budget);
            reader.limits(limits);
            Ok(reader)
        };
        let reader = open(None)?;
        match reader.format() {
            Some(image::ImageFormat::Png) => {}
            Some(image::ImageFormat::Tiff) => {
                if let Some(problem) = tiff_header_problem(bytes, budget / TIFF_BYTES_PER_VALUE) {
                    return Err(decode_err(problem));
                }
            }
            Some(other) => {
                return Err(decode_err(format!("{other:?} is not supported (PNG or TIFF)")));
            }
            None => return Err(decode_err("not a PNG or TIFF file".into())),
        }
        let (width, height) = reader.into_dimensions().map_err(|e| decode_err(e.to_string()))?;
        if u64::from(width) * u64::from(height) > max_pixels {
            return Err(ImageError::TooLarge { role, width, height, max_pixels });
        }
        let decoded = open(Some((width, height)))?.decode().map_err(|e| decode_err(e.to_string()))?;
        Ok(Self::from_decoded(decoded))
    }

    /// The grey levels of a decoded image, in its own digital numbers.
    fn from_decoded(decoded: image::DynamicImage) -> Self {
        let sixteen = matches!(
            decoded.color(),
            image::ColorType::L16 | image::ColorType::La16 | image::ColorType::Rgb16 | image::ColorType::Rgba16
        );
        let (width, height) = (decoded.width() as usize, decoded.height() as usize);
        if sixteen {
            let data = decoded.into_luma16().into_raw().into_iter().map(f32::from).collect();
            Self { width, height, data, full_scale: 65535.0 }
        } else {
            let data = decoded.into_luma8().into_raw().into_iter().map(f32::from).collect();
            Self { width, height, data, full_scale: 255.0 }
        }
    }

    /// Checks the size against the calibration.
    ///
    /// # Errors
    /// [`ImageError::SizeMismatch`].
    pub fn check_size(&self, role: ImageRole, width: u32, height: u32) -> Result<(), ImageError> {
        if self.width as u32 == width && self.height as u32 == height {
            Ok(())
        } else {
            Err(ImageError::SizeMismatch {
                role,
                width: self.width as u32,
                height: self.height as u32,
                expected_width: width,
                expected_height: height,
            })
        }
    }

    /// Rounds to 8-bit PNG bytes (clipping at 0 and 255).
    pub fn to_png_8bit(&self) -> Vec<u8> {
        let raw: Vec<u8> = self.data.iter().map(|&v| v.round().clamp(0.0, 255.0) as u8).collect();
        let img = image::GrayImage::from_raw(self.width as u32, self.height as u32, raw).expect("buffer size");
        let mut out = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png).expect("PNG encoding to memory");
        out
    }
}

/// The TIFF decoder reserves this many bytes for each value a tag of the header declares,
/// before it reads them and before `image`'s limits apply to it; with four such tags the
/// header may not take more than the budget of the whole decoding.
const TIFF_BYTES_PER_VALUE: u64 = 4 * 32;

/// Why the first directory of a TIFF file is refused before the decoder reads it: a tag that
/// declares more than `max_values` values (a 600-byte file could otherwise make the decoder
/// reserve 256 MiB). `None` when it is fine, or not a TIFF at all (the decoder then says why).
fn tiff_header_problem(bytes: &[u8], max_values: u64) -> Option<String> {
    let big = match bytes.get(..4)? {
        b"II*\0" | b"MM\0*" => false,
        b"II+\0" | b"MM\0+" => true,
        _ => return None,
    };
    let uint = |at: u64, len: usize| -> Option<u64> {
        let at = usize::try_from(at).ok()?;
        let field = bytes.get(at..at.checked_add(len)?)?;
        let fold = |v: u64, &b: &u8| v << 8 | u64::from(b);
        Some(if bytes[0] == b'I' { field.iter().rev().fold(0, fold) } else { field.iter().fold(0, fold) })
    };
    // Classic TIFF: 2-byte entry count, 12-byte entries with a 4-byte count; BigTIFF: 8, 20, 8.
    let (ifd, count_len, entry_len, value_count_len) =
        if big { (uint(8, 8)?, 8, 20, 8) } else { (uint(4, 4)?, 2, 12, 4) };
    let entries = uint(ifd, count_len)?;
    for i in 0..entries.min(1 << 16) {
        let at = ifd.checked_add(count_len as u64 + i * entry_len)?;
        let (tag, count) = (uint(at, 2)?, uint(at + 4, value_count_len)?);
        if count > max_values {
            return Some(format!("TIFF tag {tag} declares {count} values, more than the {max_values} allowed"));
        }
    }
    None
}

/// An 8-bit RGB image, row-major.
pub struct Rgb {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// `3 * width * height` bytes.
    pub data: Vec<u8>,
}

impl Rgb {
    /// Sets the pixel nearest to `p` (px), when inside the image.
    pub fn set(&mut self, p: nalgebra::Point2<f64>, colour: [u8; 3]) {
        let (u, v) = (p.x.round(), p.y.round());
        if u >= 0.0 && v >= 0.0 && (u as usize) < self.width && (v as usize) < self.height {
            let i = 3 * (v as usize * self.width + u as usize);
            self.data[i..i + 3].copy_from_slice(&colour);
        }
    }

    /// PNG bytes.
    pub fn to_png(&self) -> Vec<u8> {
        let img =
            image::RgbImage::from_raw(self.width as u32, self.height as u32, self.data.clone()).expect("buffer size");
        let mut out = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png).expect("PNG encoding to memory");
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trip_and_bilinear_sampling() {
        let mut img = Gray::new(4, 3, 0.0, 255.0);
        img.data[5] = 200.0; // (u, v) = (1, 1)
        let png = img.to_png_8bit();
        let back = Gray::decode(&png, ImageRole::Led, 1 << 20).unwrap();
        assert_eq!(back, img);
        assert_eq!(back.sample(Point2::new(1.5, 1.0)), Some(100.0));
        assert_eq!(back.sample(Point2::new(1.0, 0.5)), Some(100.0));
        assert_eq!(back.sample(Point2::new(3.5, 1.0)), None);
    }

    #[test]
    fn refuses_truncated_and_oversized_images() {
        let png = Gray::new(64, 64, 10.0, 255.0).to_png_8bit();
        let err = Gray::decode(&png[..png.len() / 2], ImageRole::Laser, 1 << 20).unwrap_err();
        assert!(matches!(err, ImageError::Decode { role: ImageRole::Laser, .. }), "{err}");
        let err = Gray::decode(&png, ImageRole::Led, 1000).unwrap_err();
        assert!(matches!(err, ImageError::TooLarge { width: 64, height: 64, .. }));
        let err = Gray::decode(b"not an image at all", ImageRole::Led, 1000).unwrap_err();
        assert_eq!(err.to_string(), "LED image: cannot decode: not a PNG or TIFF file");
    }
}
