//! One measured capture as the CLI, replay and the service get it: `measure_capture` decodes,
//! measures and maps the hole into the base frame; its wire form (the measurement object) is
//! `wire::MeasurementRecord`.

use super::{ErrorKind, MeasureError, MeasureOptions, SensorMeasurement, Stage, measure};
use crate::calib::SensorCalibration;
use crate::robot::{Robot, RobotFrames, RobotPose};
use crate::vision::{Gray, ImageRole};
use nalgebra::{Isometry3, Point3, Unit, Vector3};

/// Decoding limits.
pub const DEFAULT_MAX_PIXELS: u64 = 40_000_000;

/// A measured capture.
#[derive(Debug, Clone, PartialEq)]
pub struct Captured {
    /// The measurement in the sensor frame, with its observations (for overlays); its
    /// timings include the decoding.
    pub measurement: SensorMeasurement,
    /// The hole in the robot base frame (when the robot's frames were given).
    pub in_base: Option<HoleInBase>,
    /// The decoded laser image.
    pub laser: Gray,
    /// The decoded LED image.
    pub led: Gray,
}

/// Decodes both image files (PNG or TIFF, at most `max_pixels` pixels each; sizes that
/// differ from the calibration are refused), measures, and maps the hole into the base frame
/// through `frames` when given (`base_from_sensor` of the capture's robot pose).
///
/// # Errors
/// A [`MeasureError`] naming the image or stage.
pub fn measure_capture(
    calib: &SensorCalibration,
    frames: Option<&RobotFrames>,
    laser: &[u8],
    led: &[u8],
    options: &MeasureOptions,
    max_pixels: u64,
) -> Result<Captured, MeasureError> {
    let decoded = decode_capture(laser, led, max_pixels)?;
    measure_decoded(calib, frames, decoded, options)
}

/// Both images of a capture decoded, with the time it took.
pub struct Decoded {
    /// The laser image.
    pub laser: Gray,
    /// The LED image.
    pub led: Gray,
    /// Decoding both, ms.
    pub decode_ms: f64,
}

impl Decoded {
    /// Refuses images whose size differs from the calibration's ([`crate::measure::check_sizes`],
    /// as [`measure`] does first).
    ///
    /// # Errors
    /// A [`MeasureError`] of [`crate::measure::Stage::Decode`] naming the image.
    pub fn check_size(&self, camera: &crate::geometry::Camera) -> Result<(), MeasureError> {
        crate::measure::check_sizes(camera, &self.laser, &self.led)
    }
}

/// Decodes both image files of a capture (the first half of [`measure_capture`]).
///
/// # Errors
/// A [`MeasureError`] of [`crate::measure::Stage::Decode`] naming the image.
pub fn decode_capture(laser: &[u8], led: &[u8], max_pixels: u64) -> Result<Decoded, MeasureError> {
    let started = std::time::Instant::now();
    // The two decodes are independent: side by side where a core is free (rayon's pool).
    let (laser, led) = rayon::join(
        || Gray::decode(laser, ImageRole::Laser, max_pixels),
        || Gray::decode(led, ImageRole::Led, max_pixels),
    );
    let (laser, led) = (laser?, led?);
    Ok(Decoded { laser, led, decode_ms: started.elapsed().as_secs_f64() * 1000.0 })
}

/// Measures a decoded capture (the second half of [`measure_capture`]).
///
/// # Errors
/// A [`MeasureError`] naming the image or stage.
pub fn measure_decoded(
    calib: &SensorCalibration,
    frames: Option<&RobotFrames>,
    decoded: Decoded,
    options: &MeasureOptions,
) -> Result<Captured, MeasureError> {
    let Decoded { laser, led, decode_ms } = decoded;
    let mut measurement = measure(calib, &laser, &led, options)?;
    measurement.timings.decode_ms = decode_ms;
    let in_base = frames.map(|f| HoleInBase::of(&measurement, f));
    Ok(Captured { measurement, in_base, laser, led })
}

/// The robot's frames at a pose, when both are given; a pose the robot cannot reach is a
/// refusal of the robot stage.
///
/// # Errors
/// [`ErrorKind::BadPose`] naming the joint or the flange pose's fault.
pub fn frames_at(robot: Option<&Robot>, pose: Option<&RobotPose>) -> Result<Option<RobotFrames>, MeasureError> {
    match (robot, pose) {
        (Some(robot), Some(pose)) => {
            robot.frames(pose).map(Some).map_err(|e| MeasureError::new(Stage::Robot, ErrorKind::BadPose, e.to_string()))
        }
        _ => Ok(None),
    }
}

/// The hole of a measurement carried into the robot base frame.
#[derive(Debug, Clone, PartialEq)]
pub struct HoleInBase {
    /// Centre of the top rim, base frame, mm.
    pub center_in_base: Point3<f64>,
    /// Unit normal, base frame.
    pub normal_in_base: Unit<Vector3<f64>>,
    /// The sensor pose of the capture (translation in mm).
    pub base_from_sensor: Isometry3<f64>,
    /// What the robot's calibration states of that pose.
    pub pose_uncertainty: Option<crate::robot::PoseUncertainty>,
    /// The configured flange link seen from the sensor, when the mount is rigid.
    pub sensor_from_flange: Option<Isometry3<f64>>,
    /// The pose's rotation convention (for the suggested flange pose).
    pub convention: crate::robot::RotationConvention,
}

impl HoleInBase {
    /// The pose of the configured flange link (base frame) that puts the sensor at
    /// `sensor_from_target` from where it was: `base_from_sensor · sensor_from_target ·
    /// sensor_from_flange`.
    pub fn flange_pose_for(&self, sensor_from_target: &Isometry3<f64>) -> Option<Isometry3<f64>> {
        Some(self.base_from_sensor * sensor_from_target * self.sensor_from_flange?)
    }
}

impl HoleInBase {
    /// The hole of `m` through the robot's frames at the capture's pose.
    pub fn of(m: &SensorMeasurement, frames: &RobotFrames) -> Self {
        let t = frames.base_from_sensor;
        Self {
            center_in_base: t * m.hole.center_in_sensor,
            normal_in_base: t.rotation * m.hole.normal_in_sensor,
            base_from_sensor: t,
            pose_uncertainty: frames.pose_uncertainty,
            sensor_from_flange: frames.sensor_from_flange,
            convention: frames.convention,
        }
    }
}
