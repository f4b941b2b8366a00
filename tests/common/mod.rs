//! Helpers shared by the integration tests.
#![allow(dead_code)]

pub mod captures;
pub mod client;
pub mod http;
pub mod openapi;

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
