//! The one result shape of a measured capture, shared by the CLI, replay and the service:
//! the fields of a replay-report capture (`ok`, `frame`, `center_mm`, `normal`,
//! `diameter_mm`; `error`, `stage`, `kind` when not ok) and, beside them, the measurement
//! object (the hole in the sensor frame and, with a robot pose, in the base frame, with
//! the diagnostics).

use super::{Diagnostics, ErrorKind, MeasureError, MeasureOptions, Method, SensorMeasurement, Stage, Timings, measure};
use crate::calib::SensorCalibration;
use crate::dataset::Frame;
use crate::robot::{RobotFrames, RobotPose, pose::to_matrix_rows};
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

/// One capture's outcome in the replay-report shape, plus the measurement object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaptureOutcome {
    /// Measured.
    pub ok: bool,
    /// Frame of `center_mm` and `normal`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame: Option<Frame>,
    /// Centre, mm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub center_mm: Option<[f64; 3]>,
    /// Unit normal.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normal: Option<[f64; 3]>,
    /// Diameter, mm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diameter_mm: Option<f64>,
    /// Why it was not measured.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// The stage that failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stage: Option<Stage>,
    /// What happened, for programs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kind: Option<ErrorKind>,
    /// The measurement object.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub measurement: Option<MeasurementRecord>,
}

impl CaptureOutcome {
    /// The outcome of a measurement, with the result in `frame` (the base frame when
    /// asked and available, else the sensor frame).
    pub fn from_result(result: Result<MeasurementRecord, MeasureError>, frame: Frame) -> Self {
        match result {
            Ok(m) => {
                let (frame, center, normal) = match (frame, m.center_in_base_mm, m.normal_in_base) {
                    (Frame::Base, Some(c), Some(n)) => (Frame::Base, c, n),
                    _ => (Frame::Sensor, m.center_in_sensor_mm, m.normal_in_sensor),
                };
                Self {
                    ok: true,
                    frame: Some(frame),
                    center_mm: Some(center),
                    normal: Some(normal),
                    diameter_mm: Some(m.diameter_mm),
                    error: None,
                    stage: None,
                    kind: None,
                    measurement: Some(m),
                }
            }
            Err(e) => Self::failure(&e),
        }
    }

    /// A failed capture.
    pub fn failure(e: &MeasureError) -> Self {
        Self {
            ok: false,
            frame: None,
            center_mm: None,
            normal: None,
            diameter_mm: None,
            error: Some(e.to_string()),
            stage: Some(e.stage),
            kind: Some(e.kind),
            measurement: None,
        }
    }
}

/// A capture ready to measure: its two images as file bytes and its robot pose.
pub struct CaptureInput<'a> {
    /// The laser image file (PNG or TIFF).
    pub laser: &'a [u8],
    /// The LED image file.
    pub led: &'a [u8],
    /// The robot pose, when the result is wanted in the base frame.
    pub pose: Option<&'a RobotPose>,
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
