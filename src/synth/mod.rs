//! Synthetic captures with known truth: a physically motivated renderer of a plate with a
//! through hole as the sensor sees it ([`plate`]), seeded sets of such captures, and the
//! writer of gauge datasets (`shared/spec/gauge-dataset.md`) with the truth in the sensor
//! frame.

pub mod board;
pub mod gauge;
pub mod plate;
pub mod surface;

use crate::calib::SensorCalibration;
use crate::dataset::{Capture, DATASET_FORMAT, Dataset, DatasetDir, Frame, Truth};
use crate::numeric::rng::SplitMix64;
use nalgebra::{Point2, Point3, Unit, Vector3};
use plate::{PlateScene, RenderOptions, RenderedCapture, render};
use rayon::prelude::*;
use std::path::Path;

/// One synthetic capture: the scene, the sensor behaviour, and a name.
#[derive(Debug, Clone, PartialEq)]
pub struct PlateCase {
    /// Capture id.
    pub id: String,
    /// The scene.
    pub scene: PlateScene,
    /// Render options (seeded noise).
    pub options: RenderOptions,
}

impl PlateCase {
    /// The truth of the measured hole, sensor frame.
    pub fn truth(&self) -> Truth {
        let c = self.scene.center_in_sensor();
        let n = self.scene.normal_in_sensor();
        Truth {
            frame: Frame::Sensor,
            center_mm: [c.x, c.y, c.z],
            normal: [n.x, n.y, n.z],
            diameter_mm: self.scene.diameter_mm,
        }
    }

    /// Renders the two images.
    pub fn render(&self, calib: &SensorCalibration) -> RenderedCapture {
        render(calib, &self.scene, &self.options)
    }
}

/// Parameters of one plate capture, as the CLI takes them.
#[derive(Debug, Clone, PartialEq)]
pub struct PlateParams {
    /// Hole diameter, mm.
    pub diameter_mm: f64,
    /// Plate thickness, mm.
    pub thickness_mm: f64,
    /// Angle between the hole normal and the optical axis (towards the sensor), deg.
    pub tilt_deg: f64,
    /// Direction of the tilt in the image, deg from +u.
    pub tilt_azimuth_deg: f64,
    /// Depth of the hole centre, mm.
    pub distance_mm: f64,
    /// Where the hole centre is seen, px from the principal point.
    pub offset_px: [f64; 2],
}

impl PlateParams {
    /// The taught case of the tests and examples: an 8 mm hole in a 2 mm plate at 100 mm,
    /// tilted 10° towards 30° in the image, on the optical axis, both laser lines across it.
    pub fn taught() -> Self {
        Self {
            diameter_mm: 8.0,
            thickness_mm: 2.0,
            tilt_deg: 10.0,
            tilt_azimuth_deg: 30.0,
            distance_mm: 100.0,
            offset_px: [0.0, 0.0],
        }
    }
}

/// A scene from plate parameters: the hole centre lies on the ray of the pixel at
/// `offset_px` from the principal point, at depth `distance_mm`.
pub fn scene_from_params(calib: &SensorCalibration, p: &PlateParams) -> PlateScene {
    let cam = &calib.camera;
    let pixel = Point2::new(cam.cx + p.offset_px[0], cam.cy + p.offset_px[1]);
    let ray = cam.ray_in_sensor(pixel).unwrap_or_else(Vector3::z);
    let center = Point3::from(ray * p.distance_mm);
    let (tilt, az) = (p.tilt_deg.to_radians(), p.tilt_azimuth_deg.to_radians());
    let normal = Unit::new_normalize(Vector3::new(tilt.sin() * az.cos(), tilt.sin() * az.sin(), -tilt.cos()));
    PlateScene::new(center, normal, p.diameter_mm, p.thickness_mm)
}

/// True when the whole top rim projects into the image with `margin_px` to spare.
pub fn rim_fits(calib: &SensorCalibration, scene: &PlateScene, margin_px: f64) -> bool {
    let c = scene.center_in_sensor();
    let rot = scene.sensor_from_plate.rotation;
    let r = scene.diameter_mm / 2.0;
    (0..72).all(|k| {
        let a = std::f64::consts::TAU * k as f64 / 72.0;
        let p = c + rot * Vector3::new(r * a.cos(), r * a.sin(), 0.0);
        calib.camera.project(&p).is_some_and(|px| {
            px.x >= margin_px
                && px.y >= margin_px
                && px.x <= calib.camera.width as f64 - 1.0 - margin_px
                && px.y <= calib.camera.height as f64 - 1.0 - margin_px
        })
    })
}

/// The ranges a seeded set is drawn from.
#[derive(Debug, Clone, PartialEq)]
pub struct SetSpec {
    /// Number of captures.
    pub count: usize,
    /// Seed of the draw and of the noise.
    pub seed: u64,
    /// Hole diameters, mm.
    pub diameter_mm: (f64, f64),
    /// Depths of the hole centre, mm.
    pub distance_mm: (f64, f64),
    /// Tilts, deg.
    pub tilt_deg: (f64, f64),
    /// Plate thicknesses, mm.
    pub thickness_mm: (f64, f64),
}

impl SetSpec {
    /// The core test set for the 100 mm sensor: diameters 5-16 mm, tilts 0-35°, distances
    /// 90-110 mm, plates 1-3 mm.
    pub fn wd100(count: usize, seed: u64) -> Self {
        Self {
            count,
            seed,
            diameter_mm: (5.0, 16.0),
            distance_mm: (90.0, 110.0),
            tilt_deg: (0.0, 35.0),
            thickness_mm: (1.0, 3.0),
        }
    }
}

/// A seeded set of plate captures with the noise of [`RenderOptions::default`]: mostly the
/// taught case (the hole within 40 px of the principal point), every fifth off-centre (up
/// to 250 px). Cases whose rim would not fit in the image with 30 px to spare are drawn again.
pub fn seeded_plate_set(calib: &SensorCalibration, count: usize, seed: u64) -> Vec<PlateCase> {
    seeded_plate_set_with(calib, &SetSpec::wd100(count, seed))
}

/// As [`seeded_plate_set`], with the ranges of `spec`.
pub fn seeded_plate_set_with(calib: &SensorCalibration, spec: &SetSpec) -> Vec<PlateCase> {
    let mut rng = SplitMix64::new(spec.seed);
    let mut cases = Vec::with_capacity(spec.count);
    let draw = |rng: &mut SplitMix64, (lo, hi): (f64, f64)| rng.range(lo, hi);
    while cases.len() < spec.count {
        let k = cases.len();
        let off_centre = k % 5 == 4;
        let reach = if off_centre { 250.0 } else { 40.0 };
        let params = PlateParams {
            diameter_mm: draw(&mut rng, spec.diameter_mm),
            thickness_mm: draw(&mut rng, spec.thickness_mm),
            tilt_deg: draw(&mut rng, spec.tilt_deg),
            tilt_azimuth_deg: rng.range(0.0, 360.0),
            distance_mm: draw(&mut rng, spec.distance_mm),
            offset_px: [rng.range(-reach, reach), rng.range(-reach, reach)],
        };
        let scene = scene_from_params(calib, &params);
        if !rim_fits(calib, &scene, 30.0) {
            continue;
        }
        let options = RenderOptions {
            seed: spec.seed.wrapping_mul(1000).wrapping_add(k as u64),
            focus_z_mm: 0.5 * (spec.distance_mm.0 + spec.distance_mm.1),
            ..RenderOptions::default()
        };
        cases.push(PlateCase { id: format!("P{:03}", k + 1), scene, options });
    }
    cases
}

/// Renders cases into a gauge dataset in `dir` (truth in the sensor frame), in parallel.
///
/// # Errors
/// I/O errors.
pub fn write_plate_dataset(
    dir: &Path,
    name: &str,
    calib: &SensorCalibration,
    cases: &[PlateCase],
) -> std::io::Result<Dataset> {
    std::fs::create_dir_all(dir.join("images"))?;
    std::fs::write(dir.join("sensor.toml"), calib.to_toml().map_err(std::io::Error::other)?)?;
    let captures = cases
        .par_iter()
        .map(|case| {
            let rendered = case.render(calib);
            let laser = format!("images/{}-laser.png", case.id);
            let led = format!("images/{}-led.png", case.id);
            std::fs::write(dir.join(&laser), rendered.laser.to_png_8bit())?;
            std::fs::write(dir.join(&led), rendered.led.to_png_8bit())?;
            Ok(Capture {
                id: case.id.clone(),
                feature: case.id.clone(),
                laser_image: laser,
                led_image: led,
                joints: None,
                flange_pose: None,
                truth: Some(case.truth()),
            })
        })
        .collect::<std::io::Result<Vec<_>>>()?;
    let dataset = Dataset {
        format: DATASET_FORMAT.into(),
        name: name.into(),
        sensor: "sensor.toml".into(),
        robot: None,
        captures,
    };
    DatasetDir::write_json(dir, &dataset)?;
    Ok(dataset)
}
