//! Helpers shared by the integration tests.
#![allow(dead_code)]

pub mod browser;
pub mod captures;
pub mod client;
pub mod http;
pub mod openapi;
pub mod postgres;

use holesight::calib::SensorCalibration;
use std::path::{Path, PathBuf};

/// The project root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The default calibration of `calib/`.
pub fn calib(name: &str) -> SensorCalibration {
    SensorCalibration::load(&root().join("calib").join(name)).expect("calibration in calib/")
}

/// `../shared` beside the checkout: `None` (with a message) when absent, a failure under CI.
pub fn shared(sub: &str) -> Option<PathBuf> {
    let dir = root().join("..").join("shared").join(sub);
    if dir.exists() {
        return Some(dir);
    }
    if std::env::var_os("CI").is_some() {
        panic!("{} is missing: under CI the shared data must be present", dir.display());
    }
    eprintln!("SKIPPED: {} is absent", dir.display());
    None
}

/// A fresh temporary folder under `target/`.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = root().join("target").join("test-tmp").join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// Angle between two unit vectors, deg.
pub fn angle_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
    let dot: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
    dot.clamp(-1.0, 1.0).acos().to_degrees()
}

/// Euclidean distance, in µm, of two points in mm.
pub fn dist_um(a: [f64; 3], b: [f64; 3]) -> f64 {
    1000.0 * a.iter().zip(&b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt()
}

/// Reads a file, panicking with its name.
pub fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The eight bytes that open every PNG file.
pub const PNG_SIGNATURE: &[u8; 8] = b"\x89PNG\r\n\x1a\n";

/// CRC-32 as PNG uses it (ISO-HDLC, reflected, polynomial 0xedb88320).
pub fn crc32(data: &[u8]) -> u32 {
    let mut crc = 0xffff_ffffu32;
    for &b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 { (crc >> 1) ^ 0xedb8_8320 } else { crc >> 1 };
        }
    }
    !crc
}

/// One PNG chunk: length, type, data and CRC.
pub fn png_chunk(kind: &[u8; 4], data: &[u8]) -> Vec<u8> {
    let mut typed = kind.to_vec();
    typed.extend_from_slice(data);
    let mut chunk = (data.len() as u32).to_be_bytes().to_vec();
    chunk.extend_from_slice(&typed);
    chunk.extend_from_slice(&crc32(&typed).to_be_bytes());
    chunk
}

/// The same image in other bytes: a `tEXt` chunk with `text` after the header chunk.
pub fn png_with_text(png: &[u8], text: &str) -> Vec<u8> {
    // Signature (8) and IHDR (4 length + 4 type + 13 data + 4 CRC).
    let (head, rest) = png.split_at(8 + 25);
    let mut data = b"Comment\0".to_vec();
    data.extend_from_slice(text.as_bytes());
    [head, &png_chunk(b"tEXt", &data), rest].concat()
}

/// SplitMix64: a seeded, dependency-free generator for the tests' random choices.
pub struct SplitMix(pub u64);

impl SplitMix {
    /// The next 64 random bits.
    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// A number in `from..to`.
    pub fn below(&mut self, from: u64, to: u64) -> u64 {
        from + self.next() % (to - from)
    }

    /// One of the items.
    pub fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[self.next() as usize % items.len()]
    }

    /// `n` random bytes.
    pub fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.next() as u8).collect()
    }
}
