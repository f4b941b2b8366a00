//! Recorded inspection datasets, `gauge-dataset/1` (`shared/spec/gauge-dataset.md`):
//! reading exactly the interchange format (unknown fields ignored) and writing it.

use crate::measure::{ErrorKind, MeasureError, Stage};
use crate::wire::MeasurementRecord;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The dataset format this code reads and writes.
pub const DATASET_FORMAT: &str = "gauge-dataset/1";

/// Why a dataset cannot be read as a whole.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// `dataset.json` is missing or unreadable.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// `dataset.json` is not valid JSON of the format.
    #[error("{path}: {message}")]
    Json {
        /// The file.
        path: String,
        /// Where and what.
        message: String,
    },
    /// A field has a value the format does not allow.
    #[error("{path}: field {field}: {message}")]
    Field {
        /// The file.
        path: String,
        /// The field, as a JSON path.
        field: String,
        /// What is wrong.
        message: String,
    },
}

/// `DIR/dataset.json` parsed as `T`, with the file's path for messages (shared by the
/// dataset formats).
pub(crate) fn read_dataset_json<T: serde::de::DeserializeOwned>(dir: &Path) -> Result<(T, String), DatasetError> {
    let path = dir.join("dataset.json");
    let p = path.display().to_string();
    let text = std::fs::read_to_string(&path).map_err(|source| DatasetError::Io { path: p.clone(), source })?;
    let value =
        serde_json::from_str(&text).map_err(|e| DatasetError::Json { path: p.clone(), message: e.to_string() })?;
    Ok((value, p))
}

/// Refuses a `format` other than the one this build reads.
pub(crate) fn check_format(path: &str, found: &str, expected: &str) -> Result<(), DatasetError> {
    if found == expected {
        return Ok(());
    }
    Err(DatasetError::Field {
        path: path.into(),
        field: "format".into(),
        message: format!("unknown format {found:?} (this build reads {expected:?})"),
    })
}

/// Refuses the first id of `list` (`what` ids) that repeats an earlier one.
pub(crate) fn check_unique_ids<'a>(
    path: &str,
    list: &str,
    what: &str,
    ids: impl Iterator<Item = &'a str>,
) -> Result<(), DatasetError> {
    let mut seen = std::collections::BTreeSet::new();
    for (i, id) in ids.enumerate() {
        if !seen.insert(id) {
            return Err(DatasetError::Field {
                path: path.into(),
                field: format!("{list}[{i}].id"),
                message: format!("{what} id {id:?} is not unique"),
            });
        }
    }
    Ok(())
}

/// The frame of a truth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Frame {
    /// The robot base frame (`base_link` of the URDF, or the configured base).
    Base,
    /// The sensor (camera optical) frame.
    Sensor,
}

/// The true hole of a capture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    /// Frame of `center_mm` and `normal`.
    pub frame: Frame,
    /// Centre of the top rim, mm.
    pub center_mm: [f64; 3],
    /// Unit normal, out of the material towards the sensor.
    pub normal: [f64; 3],
    /// Diameter of the top rim, mm.
    pub diameter_mm: f64,
}

/// The robot block of `dataset.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotRef {
    /// URDF path relative to the dataset folder.
    pub urdf: String,
    /// Base link name.
    #[serde(default = "default_base_link")]
    pub base_link: String,
    /// Sensor link name.
    #[serde(default = "default_sensor_link")]
    pub sensor_link: String,
}

fn default_base_link() -> String {
    crate::robot::LinkNames::BASE.into()
}

fn default_sensor_link() -> String {
    crate::robot::LinkNames::SENSOR.into()
}

pub use crate::wire::FlangePoseJson;

/// One recorded capture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Capture {
    /// Unique id in the dataset.
    pub id: String,
    /// The hole's name (a label).
    pub feature: String,
    /// Laser image path, relative to the dataset folder.
    pub laser_image: String,
    /// LED image path, relative to the dataset folder.
    pub led_image: String,
    /// Joint positions by name (rad; mm for prismatic joints).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joints: Option<BTreeMap<String, f64>>,
    /// Flange pose instead of joints.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub flange_pose: Option<FlangePoseJson>,
    /// The true hole, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth: Option<Truth>,
}

/// `dataset.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Dataset {
    /// `gauge-dataset/1`.
    pub format: String,
    /// Dataset name.
    pub name: String,
    /// Sensor calibration path, relative to the dataset folder.
    pub sensor: String,
    /// Robot, when the captures carry poses.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<RobotRef>,
    /// The captures.
    pub captures: Vec<Capture>,
}

/// A dataset with the folder it was read from.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetDir {
    /// The folder.
    pub dir: PathBuf,
    /// Its `dataset.json`.
    pub dataset: Dataset,
}

impl DatasetDir {
    /// Reads `DIR/dataset.json` and checks what concerns the dataset as a whole: the format
    /// version, unique capture ids, and that the sensor file (and URDF) exist.
    ///
    /// # Errors
    /// A [`DatasetError`] naming the file and field.
    pub fn open(dir: &Path) -> Result<Self, DatasetError> {
        let (dataset, p): (Dataset, String) = read_dataset_json(dir)?;
        check_format(&p, &dataset.format, DATASET_FORMAT)?;
        let field =
            |field: &str, message: String| DatasetError::Field { path: p.clone(), field: field.into(), message };
        let sensor = dir.join(&dataset.sensor);
        if !sensor.is_file() {
            return Err(field("sensor", format!("sensor calibration {} not found", sensor.display())));
        }
        if let Some(robot) = &dataset.robot {
            let urdf = dir.join(&robot.urdf);
            if !urdf.is_file() {
                return Err(field("robot.urdf", format!("URDF {} not found", urdf.display())));
            }
        }
        check_unique_ids(&p, "captures", "capture", dataset.captures.iter().map(|c| c.id.as_str()))?;
        Ok(Self { dir: dir.to_path_buf(), dataset })
    }

    /// Path of a file named in the dataset.
    pub fn path(&self, relative: &str) -> PathBuf {
        self.dir.join(relative)
    }

    /// Writes `dataset.json` (pretty-printed) into `dir`.
    ///
    /// # Errors
    /// I/O errors.
    pub fn write_json(dir: &Path, dataset: &Dataset) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(dataset).map_err(std::io::Error::other)?;
        std::fs::write(dir.join("dataset.json"), text + "\n")
    }
}

/// One capture's outcome in the replay-report shape, plus the measurement object.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CaptureOutcome {
    /// Measured.
    pub ok: bool,
    /// Frame of `center_mm` and `normal`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frame: Option<Frame>,
    /// Centre, mm.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub center_mm: Option<[f64; 3]>,
    /// Unit normal.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub normal: Option<[f64; 3]>,
    /// Diameter, mm.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub diameter_mm: Option<f64>,
    /// Why it was not measured.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// The stage that failed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stage: Option<Stage>,
    /// What happened, for programs.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kind: Option<ErrorKind>,
    /// The measurement object.
    #[serde(skip_serializing_if = "Option::is_none")]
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

/// The pose uncertainty a robot calibration report (`calibration-report/1` of kind `robot`, as
/// `holesight calibrate robot --report` writes it) states: per base-frame coordinate, the
/// held-out poses' centre error (`validation.center_err_um_rms`, a 3D RMS, over √3), or
/// without held-out poses the fit's `residuals.sigma_center_um`; per normal axis
/// `residuals.sigma_normal_deg`.
///
/// # Errors
/// The file, and what in it is missing or not a robot calibration that succeeded.
pub fn read_pose_uncertainty(path: &Path) -> Result<crate::robot::PoseUncertainty, String> {
    let name = path.display();
    let text = std::fs::read_to_string(path).map_err(|e| format!("robot calibration report {name}: {e}"))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("robot calibration report {name}: {e}"))?;
    let fail = |what: &str| format!("robot calibration report {name}: {what}");
    if v["format"] != "calibration-report/1" || v["kind"] != "robot" {
        return Err(fail("not a calibration-report/1 of kind robot"));
    }
    if v["ok"] != true {
        return Err(fail("the calibration was refused (ok is not true): it states no pose uncertainty"));
    }
    let number = |value: &serde_json::Value, field: &str| {
        value
            .as_f64()
            .filter(|x| x.is_finite() && *x >= 0.0)
            .ok_or_else(|| fail(&format!("{field} is not a non-negative number")))
    };
    let center_um = match v["validation"]["center_err_um_rms"].as_f64() {
        Some(_) => number(&v["validation"]["center_err_um_rms"], "validation.center_err_um_rms")? / 3f64.sqrt(),
        None => number(&v["residuals"]["sigma_center_um"], "residuals.sigma_center_um")?,
    };
    let normal_deg = number(&v["residuals"]["sigma_normal_deg"], "residuals.sigma_normal_deg")?;
    Ok(crate::robot::PoseUncertainty { center_um, normal_deg })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str) -> Result<crate::robot::PoseUncertainty, String> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("report.json");
        std::fs::write(&path, text).unwrap();
        read_pose_uncertainty(&path).map_err(|e| e.replace(&path.display().to_string(), "R"))
    }

    #[test]
    fn a_robot_report_states_the_held_out_error_per_coordinate_or_the_fit_sigma() {
        let held_out = r#"{"format": "calibration-report/1", "kind": "robot", "ok": true,
            "residuals": {"sigma_center_um": 2.0, "sigma_normal_deg": 0.01},
            "validation": {"center_err_um_rms": 12.0}}"#;
        let p = read(held_out).unwrap();
        assert!((p.center_um - 12.0 / 3f64.sqrt()).abs() < 1e-12 && p.normal_deg == 0.01);
        let fit_only = r#"{"format": "calibration-report/1", "kind": "robot", "ok": true,
            "residuals": {"sigma_center_um": 2.5, "sigma_normal_deg": 0.02}, "validation": null}"#;
        assert_eq!(read(fit_only).unwrap(), crate::robot::PoseUncertainty { center_um: 2.5, normal_deg: 0.02 });
    }

    #[test]
    fn a_refused_foreign_or_incomplete_report_is_refused_by_name() {
        let cases = [
            (
                r#"{"format": "calibration-report/1", "kind": "sensor", "ok": true}"#,
                "not a calibration-report/1 of kind robot",
            ),
            (r#"{"format": "calibration-report/1", "kind": "robot", "ok": false}"#, "the calibration was refused"),
            (
                r#"{"format": "calibration-report/1", "kind": "robot", "ok": true, "residuals": {"sigma_center_um": -1}}"#,
                "residuals.sigma_center_um is not a non-negative number",
            ),
            ("{", "robot calibration report R: EOF"),
        ];
        for (text, expected) in cases {
            let e = read(text).unwrap_err();
            assert!(e.starts_with("robot calibration report R") && e.contains(expected), "{e}");
        }
    }
}
