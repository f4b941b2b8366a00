//! The fast path for the PNGs a sensor camera writes: 8- or 16-bit greyscale, not interlaced.
//!
//! Such a file is its chunks (each checked against its CRC), one zlib stream across its IDAT
//! chunks, and one filter byte before each row. The stream is inflated by libdeflate into a
//! buffer of exactly the size the header declares, and each row is unfiltered and turned into
//! grey levels in one pass: 7.6 ms against the `image` crate's 9.1 ms for a noisy Mitsuba LED
//! image on this VM (libdeflate inflates it in 3.3 ms, the png crate's inflater in 6.9 ms; the
//! rest is the unfiltering, whose Average and Paeth filters are a chain through every byte).
//!
//! Anything else — colour, palettes, other depths, interlacing, or a file this path finds
//! wrong in any way — is left to the general decoder ([`decode_gray`] answers `None`), which
//! then reads it or says precisely what is wrong with it.

use super::image::Gray;

const SIGNATURE: &[u8; 8] = b"\x89PNG\r\n\x1a\n";

/// The greyscale image of PNG `bytes`, when it is an 8- or 16-bit greyscale PNG without
/// interlacing, intact, and of at most `max_pixels` pixels; `None` otherwise.
pub fn decode_gray(bytes: &[u8], max_pixels: u64) -> Option<Gray> {
    let rest = bytes.strip_prefix(SIGNATURE)?;
    let chunks = Chunks::read(rest, max_pixels)?;
    let header = chunks.header;
    let (width, height) = (header.width as usize, header.height as usize);
    let bytes_per_pixel = usize::from(header.bit_depth / 8);
    let row_bytes = width.checked_mul(bytes_per_pixel)?;
    let expected = height.checked_mul(row_bytes.checked_add(1)?)?;
    let mut raw = vec![0u8; expected];
    let mut inflater = libdeflater::Decompressor::new();
    let inflated = inflater.zlib_decompress(&chunks.data, &mut raw).ok()?;
    if inflated != expected {
        return None;
    }
    let mut data = Vec::with_capacity(width * height);
    let mut previous = vec![0u8; row_bytes];
    for row in raw.chunks_exact_mut(row_bytes + 1) {
        let (filter, line) = row.split_first_mut()?;
        unfilter(*filter, line, &previous, bytes_per_pixel)?;
        if bytes_per_pixel == 1 {
            data.extend(line.iter().map(|&v| f32::from(v)));
        } else {
            data.extend(line.chunks_exact(2).map(|v| f32::from(u16::from_be_bytes([v[0], v[1]]))));
        }
        previous.copy_from_slice(line);
    }
    let full_scale = if bytes_per_pixel == 1 { 255.0 } else { 65535.0 };
    Some(Gray { width, height, data, full_scale })
}

/// The fields of IHDR this path reads.
#[derive(Debug, Clone, Copy)]
struct Header {
    width: u32,
    height: u32,
    bit_depth: u8,
}

/// The header and the concatenated IDAT data of a PNG's chunks.
struct Chunks<'a> {
    header: Header,
    data: std::borrow::Cow<'a, [u8]>,
}

impl<'a> Chunks<'a> {
    /// Reads the chunks after the signature up to IEND, checking each one's CRC; `None` when
    /// a chunk is cut or corrupt, the header is not the first chunk or not the only one, the
    /// IDAT chunks are not consecutive, a critical chunk is one this path does not know, or
    /// the image is not one for this path (greyscale, 8 or 16 bit, not interlaced, at most
    /// `max_pixels` pixels: checked at the header, before any data is gathered).
    fn read(mut rest: &'a [u8], max_pixels: u64) -> Option<Self> {
        let mut header: Option<Header> = None;
        let mut parts: Vec<&'a [u8]> = Vec::new();
        let mut idat_ended = false;
        loop {
            let length = u32::from_be_bytes(rest.get(..4)?.try_into().ok()?) as usize;
            let typed = rest.get(4..8usize.checked_add(length)?)?;
            let crc = u32::from_be_bytes(rest.get(8 + length..12 + length)?.try_into().ok()?);
            if crc32fast::hash(typed) != crc {
                return None;
            }
            let (kind, body) = typed.split_at(4);
            match (kind, header.is_some()) {
                (b"IHDR", false) => {
                    let h = Self::header(body)?;
                    if u64::from(h.width) * u64::from(h.height) > max_pixels {
                        return None;
                    }
                    header = Some(h);
                }
                (_, false) | (b"IHDR", true) => return None,
                (b"IDAT", true) if !idat_ended => parts.push(body),
                (b"IDAT", true) => return None,
                (b"IEND", true) => break,
                // Ancillary chunks (a lower-case first letter) may be skipped; critical ones
                // this path does not know (a palette, say) may not.
                (_, true) if kind[0].is_ascii_lowercase() => idat_ended |= !parts.is_empty(),
                _ => return None,
            }
            rest = &rest[12 + length..];
        }
        let header = header?;
        let data = match parts.as_slice() {
            [] => return None,
            [one] => std::borrow::Cow::Borrowed(*one),
            many => std::borrow::Cow::Owned(many.concat()),
        };
        Some(Self { header, data })
    }

    /// Width, height and depth of an 8- or 16-bit greyscale, non-interlaced IHDR.
    fn header(body: &[u8]) -> Option<Header> {
        let &[w0, w1, w2, w3, h0, h1, h2, h3, bit_depth, colour, compression, filter, interlace] = body else {
            return None;
        };
        let (width, height) = (u32::from_be_bytes([w0, w1, w2, w3]), u32::from_be_bytes([h0, h1, h2, h3]));
        let greyscale = colour == 0 && matches!(bit_depth, 8 | 16);
        (greyscale && compression == 0 && filter == 0 && interlace == 0 && width > 0 && height > 0).then_some(Header {
            width,
            height,
            bit_depth,
        })
    }
}

/// Undoes a row's filter in place (PNG specification, section 9), `previous` being the row
/// above unfiltered (zeros for the first); `None` for an unknown filter type. Sub, Average and
/// Paeth depend on the byte `bpp` to the left: one running value per byte of a pixel, so that
/// the loops carry no index arithmetic or bounds checks.
fn unfilter(filter: u8, line: &mut [u8], previous: &[u8], bpp: usize) -> Option<()> {
    match (filter, bpp) {
        (0, _) => {}
        (2, _) => {
            for (x, &up) in line.iter_mut().zip(previous) {
                *x = x.wrapping_add(up);
            }
        }
        (1, 1) => unfilter_with_left::<1, 1>(line, previous),
        (3, 1) => unfilter_with_left::<1, 3>(line, previous),
        (4, 1) => unfilter_with_left::<1, 4>(line, previous),
        (1, 2) => unfilter_with_left::<2, 1>(line, previous),
        (3, 2) => unfilter_with_left::<2, 3>(line, previous),
        (4, 2) => unfilter_with_left::<2, 4>(line, previous),
        _ => return None,
    }
    Some(())
}

/// Sub (`FILTER` 1), Average (3) or Paeth (4) of pixels of `BPP` bytes: one loop per filter
/// (the filter chosen once a row, not once a byte; a row of a noisy image is mostly Paeth,
/// whose byte depends on the one left of it).
fn unfilter_with_left<const BPP: usize, const FILTER: u8>(line: &mut [u8], previous: &[u8]) {
    let (mut left, mut upper_left) = ([0u8; BPP], [0u8; BPP]);
    for (x, up) in line.chunks_exact_mut(BPP).zip(previous.chunks_exact(BPP)) {
        for k in 0..BPP {
            let predicted = match FILTER {
                1 => left[k],
                3 => ((u16::from(left[k]) + u16::from(up[k])) / 2) as u8,
                _ => paeth(left[k], up[k], upper_left[k]),
            };
            x[k] = x[k].wrapping_add(predicted);
            left[k] = x[k];
            upper_left[k] = up[k];
        }
    }
}

/// The Paeth predictor of the left `a`, upper `b` and upper-left `c` bytes, without branches
/// (on a noisy image the choice is a coin toss a branch predictor loses): with
/// `p = a + b - c`, `|p - a| = |b - c|`, `|p - b| = |a - c|`, `|p - c| = |a + b - 2 c|`.
#[inline]
fn paeth(a: u8, b: u8, c: u8) -> u8 {
    let (ia, ib, ic) = (i16::from(a), i16::from(b), i16::from(c));
    let (pa, pb, pc) = ((ib - ic).abs(), (ia - ic).abs(), (ia + ib - 2 * ic).abs());
    let b_or_c = if pb <= pc { b } else { c };
    if (pa <= pb) & (pa <= pc) { a } else { b_or_c }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numeric::rng::SplitMix64;

    /// Noisy greyscale with structure (a gradient, a disc), so that the encoder's adaptive
    /// filtering picks every filter type.
    fn noisy(width: u32, height: u32, full_scale: u32, seed: u64) -> Vec<u32> {
        let mut rng = SplitMix64::new(seed);
        (0..width * height)
            .map(|i| {
                let (u, v) = (i % width, i / width);
                let disc = (u as i64 - 40).pow(2) + (v as i64 - 30).pow(2) < 400;
                let base = if disc { full_scale / 20 } else { full_scale / 3 + u * full_scale / (3 * width) };
                (base + rng.below(full_scale as usize / 10) as u32).min(full_scale)
            })
            .collect()
    }

    fn encode(
        width: u32,
        height: u32,
        values: &[u32],
        sixteen: bool,
        filter: image::codecs::png::FilterType,
    ) -> Vec<u8> {
        use image::ImageEncoder;
        let mut out = Vec::new();
        let encoder = image::codecs::png::PngEncoder::new_with_quality(
            &mut out,
            image::codecs::png::CompressionType::Default,
            filter,
        );
        if sixteen {
            // `image` takes 16-bit samples in native byte order.
            let bytes: Vec<u8> = values.iter().flat_map(|&v| (v as u16).to_ne_bytes()).collect();
            encoder.write_image(&bytes, width, height, image::ExtendedColorType::L16).unwrap();
        } else {
            let bytes: Vec<u8> = values.iter().map(|&v| v as u8).collect();
            encoder.write_image(&bytes, width, height, image::ExtendedColorType::L8).unwrap();
        }
        out
    }

    #[test]
    fn every_filter_and_both_depths_decode_to_the_pixels_written() {
        use image::codecs::png::FilterType;
        let (w, h) = (97, 61);
        for filter in [
            FilterType::NoFilter,
            FilterType::Sub,
            FilterType::Up,
            FilterType::Avg,
            FilterType::Paeth,
            FilterType::Adaptive,
        ] {
            for (sixteen, full_scale) in [(false, 255), (true, 65535)] {
                let values = noisy(w, h, full_scale, 11);
                let png = encode(w, h, &values, sixteen, filter);
                let img = decode_gray(&png, 1 << 20).unwrap_or_else(|| panic!("{filter:?}, 16-bit {sixteen}"));
                assert_eq!((img.width, img.height, img.full_scale), (97, 61, full_scale as f32));
                assert!(img.data.iter().zip(&values).all(|(&a, &b)| a == b as f32), "{filter:?}, 16-bit {sixteen}");
            }
        }
    }

    #[test]
    fn the_fast_path_and_the_general_decoder_agree_on_a_mitsuba_capture() {
        let root =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/datasets/sample-mitsuba/sensor/images");
        let Ok(png) = std::fs::read(root.join("S05-01-led.png")) else {
            eprintln!("SKIPPED: no Mitsuba sample");
            return;
        };
        let fast = decode_gray(&png, 1 << 24).expect("an 8-bit greyscale PNG");
        let general = image::load_from_memory(&png).unwrap().into_luma8();
        assert_eq!((fast.width, fast.height), (1300, 1030));
        assert!(fast.data.iter().zip(general.as_raw()).all(|(&a, &b)| a == f32::from(b)));
    }

    #[test]
    fn the_paeth_predictor_is_the_specification_s() {
        let reference = |a: u8, b: u8, c: u8| {
            let p = i16::from(a) + i16::from(b) - i16::from(c);
            let (pa, pb, pc) = ((p - i16::from(a)).abs(), (p - i16::from(b)).abs(), (p - i16::from(c)).abs());
            if pa <= pb && pa <= pc {
                a
            } else if pb <= pc {
                b
            } else {
                c
            }
        };
        for a in (0..=255).step_by(5) {
            for b in (0..=255).step_by(3) {
                for c in 0..=255 {
                    assert_eq!(paeth(a, b, c), reference(a, b, c), "{a} {b} {c}");
                }
            }
        }
    }

    /// A chunk: length, type, data, CRC.
    fn chunk(kind: &[u8; 4], data: &[u8]) -> Vec<u8> {
        let mut c = (data.len() as u32).to_be_bytes().to_vec();
        c.extend_from_slice(kind);
        c.extend_from_slice(data);
        c.extend_from_slice(&crc32fast::hash(&c[4..]).to_be_bytes());
        c
    }

    /// `png` with a one-byte chunk of `kind` inserted at byte `at`.
    fn with_chunk_in(png: &[u8], at: usize, kind: &[u8; 4]) -> Vec<u8> {
        [&png[..at], &chunk(kind, &[7])[..], &png[at..]].concat()
    }

    #[test]
    fn other_kinds_and_damaged_files_are_left_to_the_general_decoder() {
        let values = noisy(32, 24, 255, 3);
        let png = encode(32, 24, &values, false, image::codecs::png::FilterType::Adaptive);
        assert!(decode_gray(&png, 1 << 20).is_some());
        // Too many pixels, a flipped bit in the data, a cut file, and not a PNG.
        assert!(decode_gray(&png, 32 * 24 - 1).is_none());
        let mut flipped = png.clone();
        let at = png.windows(4).position(|w| w == b"IDAT").unwrap() + 10;
        flipped[at] ^= 0x10;
        assert!(decode_gray(&flipped, 1 << 20).is_none());
        assert!(decode_gray(&png[..png.len() - 20], 1 << 20).is_none());
        assert!(decode_gray(b"GIF89a", 1 << 20).is_none());
        // A chunk inserted after the header: an unknown ancillary one is skipped, an unknown
        // critical one, a second header, or one between the data chunks is not for this path.
        let with_chunk = |at: usize, kind: &[u8; 4]| with_chunk_in(&png, at, kind);
        let after_header = 8 + 12 + 13;
        assert!(decode_gray(&with_chunk(after_header, b"teXt"), 1 << 20).is_some());
        assert!(decode_gray(&with_chunk(after_header, b"ABCD"), 1 << 20).is_none());
        let header = &png[8..after_header];
        assert!(decode_gray(&[&png[..after_header], header, &png[after_header..]].concat(), 1 << 20).is_none());
        let two_idat = {
            // The data split into two chunks decodes; a chunk between them does not.
            let at = png.windows(4).position(|w| w == b"IDAT").unwrap() - 4;
            let len = u32::from_be_bytes(png[at..at + 4].try_into().unwrap()) as usize;
            let data = &png[at + 8..at + 8 + len];
            let (a, b) = data.split_at(len / 2);
            let (a, b) = (chunk(b"IDAT", a), chunk(b"IDAT", b));
            ([&png[..at], &a[..], &b[..], &png[at + 12 + len..]].concat(), at + a.len())
        };
        assert!(decode_gray(&two_idat.0, 1 << 20).is_some());
        let split = with_chunk_in(&two_idat.0, two_idat.1, b"teXt");
        assert!(decode_gray(&split, 1 << 20).is_none());
        // An RGB image.
        let mut rgb = Vec::new();
        image::RgbImage::new(8, 8).write_to(&mut std::io::Cursor::new(&mut rgb), image::ImageFormat::Png).unwrap();
        assert!(decode_gray(&rgb, 1 << 20).is_none());
    }
}
