//! The one result shape of a measured capture, shared by the CLI, replay and the service: the
//! measurement object (the hole in the sensor frame and, with a robot pose, in the base frame,
//! with the diagnostics), and `measure_capture`, which decodes, measures and maps.

use super::{Diagnostics, ErrorKind, MeasureError, MeasureOptions, Method, SensorMeasurement, Stage, Timings, measure};
use crate::calib::SensorCalibration;
use crate::robot::{Robot, RobotFrames, RobotPose, pose::to_matrix_rows};
use crate::vision::{Gray, ImageRole};
use serde::{Deserialize, Serialize};

/// The measurement object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MeasurementRecord {
    /// `robust` or `paper`.
    pub method: Method,
    /// Centre of the top rim, sensor frame, mm.
    pub center_in_sensor_mm: [f64; 3],
    /// Unit normal towards the sensor, sensor frame.
    pub normal_in_sensor: [f64; 3],
    /// Diameter of the top rim, mm.
    pub diameter_mm: f64,
    /// Centre in the robot base frame, mm (with a robot pose).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub center_in_base_mm: Option<[f64; 3]>,
    /// Normal in the robot base frame (with a robot pose).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normal_in_base: Option<[f64; 3]>,
    /// `base_from_sensor`, 4 x 4 row-major, translation in mm (with a robot pose).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base_from_sensor: Option<[[f64; 4]; 4]>,
    /// What the measurement saw.
    pub diagnostics: Diagnostics,
    /// Time per stage, ms (left out where results must compare equal, as in replay reports).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timings: Option<Timings>,
}

/// Decoding limits.
pub const DEFAULT_MAX_PIXELS: u64 = 40_000_000;

/// A measured capture.
#[derive(Debug, Clone, PartialEq)]
pub struct Captured {
    /// The measurement object (in the base frame too when the robot's frames were given).
    pub record: MeasurementRecord,
    /// The measurement in the sensor frame, with its observations (for overlays).
    pub measurement: SensorMeasurement,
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
    let started = std::time::Instant::now();
    let laser = Gray::decode(laser, ImageRole::Laser, max_pixels)?;
    let led = Gray::decode(led, ImageRole::Led, max_pixels)?;
    let decode_ms = started.elapsed().as_secs_f64() * 1000.0;
    let measurement = measure(calib, &laser, &led, options)?;
    let record = record_of(&measurement, frames, decode_ms);
    Ok(Captured { record, measurement, laser, led })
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

/// The measurement object of a measurement, with the hole mapped into the base frame when
/// the robot's frames are given.
pub fn record_of(m: &SensorMeasurement, frames: Option<&RobotFrames>, decode_ms: f64) -> MeasurementRecord {
    let mut timings = m.timings.clone();
    timings.decode_ms = decode_ms;
    let c = m.hole.center_in_sensor;
    let n = m.hole.normal_in_sensor;
    let mut record = MeasurementRecord {
        method: m.method,
        center_in_sensor_mm: [c.x, c.y, c.z],
        normal_in_sensor: [n.x, n.y, n.z],
        diameter_mm: m.hole.diameter_mm,
        center_in_base_mm: None,
        normal_in_base: None,
        base_from_sensor: None,
        diagnostics: m.diagnostics.clone(),
        timings: Some(timings),
    };
    if let Some(frames) = frames {
        let t = frames.base_from_sensor;
        let cb = t * c;
        let nb = t.rotation * n.into_inner();
        record.center_in_base_mm = Some([cb.x, cb.y, cb.z]);
        record.normal_in_base = Some([nb.x, nb.y, nb.z]);
        record.base_from_sensor = Some(to_matrix_rows(&t));
    }
    record
}
