//! Captures for the unit tests of the stages: the default calibration, the taught case
//! rendered once per test binary, and hand-made images.

use crate::calib::SensorCalibration;
use crate::synth::plate::{RenderOptions, RenderedCapture, render};
use crate::synth::{PlateParams, scene_from_params};
use crate::vision::Gray;
use nalgebra::Point3;
use std::sync::OnceLock;

/// `calib/sensor.toml`: 1300 x 1030 px, fx = fy = 5209 px, principal point (649.5, 514.5).
pub fn calib() -> &'static SensorCalibration {
    static CALIB: OnceLock<SensorCalibration> = OnceLock::new();
    CALIB.get_or_init(|| {
        SensorCalibration::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("calib/sensor.toml"))
            .expect("calib/sensor.toml")
    })
}

/// The taught case: an 8 mm hole at 100 mm, tilted 10°, both laser lines across it.
pub fn taught_params() -> PlateParams {
    PlateParams::taught()
}

/// The centre of the taught hole, mm, sensor frame.
pub fn taught_center_in_sensor() -> Point3<f64> {
    scene_from_params(calib(), &taught_params()).center_in_sensor()
}

/// The taught case, rendered once.
pub fn taught() -> &'static RenderedCapture {
    static CAPTURE: OnceLock<RenderedCapture> = OnceLock::new();
    CAPTURE.get_or_init(|| render(calib(), &scene_from_params(calib(), &taught_params()), &RenderOptions::default()))
}

/// The taught case with the robot moved 0.25 mm between the laser and the LED shot, rendered once.
pub fn moved() -> &'static RenderedCapture {
    static CAPTURE: OnceLock<RenderedCapture> = OnceLock::new();
    CAPTURE.get_or_init(|| {
        let options = RenderOptions { led_shift_mm: [0.25, 0.1, 0.0], ..RenderOptions::default() };
        render(calib(), &scene_from_params(calib(), &taught_params()), &options)
    })
}

/// A 1300 x 1030 LED image: lit at 200 DN with a dark (20 DN) disc of radius `r` px about
/// (`cu`, `cv`) px, each pixel the area fraction from 8 x 8 samples.
pub fn disc_led(cu: f64, cv: f64, r: f64) -> Gray {
    let (w, h) = (1300, 1030);
    let mut img = Gray::new(w, h, 200.0, 255.0);
    let (v0, v1) = ((cv - r - 2.0).max(0.0) as usize, ((cv + r + 2.0) as usize).min(h - 1));
    let (u0, u1) = ((cu - r - 2.0).max(0.0) as usize, ((cu + r + 2.0) as usize).min(w - 1));
    for v in v0..=v1 {
        for u in u0..=u1 {
            let mut inside = 0;
            for sy in 0..8 {
                for sx in 0..8 {
                    let x = u as f64 - 0.5 + (sx as f64 + 0.5) / 8.0;
                    let y = v as f64 - 0.5 + (sy as f64 + 0.5) / 8.0;
                    if (x - cu).powi(2) + (y - cv).powi(2) < r * r {
                        inside += 1;
                    }
                }
            }
            img.data[v * w + u] = 200.0 - 180.0 * inside as f32 / 64.0;
        }
    }
    img
}
