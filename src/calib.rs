//! The sensor calibration file (`shared/spec/sensor-model.md`, format `sensor-calibration/1`):
//! read, checked once, and turned into the validated [`SensorCalibration`].
//!
//! Unknown fields are accepted (the format grows) but reported as warnings, so that a
//! misspelt `distortion` does not silently become zero distortion.

use crate::geometry::Plane;
use crate::geometry::camera::{Camera, CameraError};
use nalgebra::{Unit, Vector3};
use serde::{Deserialize, Serialize};

/// The calibration format this code reads.
pub const SENSOR_FORMAT: &str = "sensor-calibration/1";

/// Why a calibration file was refused.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    /// The TOML does not parse or a field has the wrong type.
    #[error("sensor calibration {path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// What the parser said.
        message: String,
    },
    /// The file declares a format this code does not read.
    #[error("sensor calibration {path}: unknown format {format:?} (this build reads {SENSOR_FORMAT:?})")]
    Format {
        /// The file.
        path: String,
        /// The declared format.
        format: String,
    },
    /// The camera block is not usable.
    #[error("sensor calibration {path}: {source}")]
    Camera {
        /// The file.
        path: String,
        /// The camera problem.
        #[source]
        source: CameraError,
    },
    /// The laser planes are not the two named `x` and `y`, or one is degenerate.
    #[error("sensor calibration {path}: laser {name:?}: {message}")]
    Laser {
        /// The file.
        path: String,
        /// The laser's name.
        name: String,
        /// What is wrong.
        message: String,
    },
    /// The file could not be read.
    #[error("sensor calibration {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
}

/// The file's structure, as written (serde).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SensorFile {
    /// `sensor-calibration/1`; absent means this version.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub format: Option<String>,
    /// Sensor serial number.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub serial: Option<String>,
    /// Intrinsics.
    pub camera: CameraFile,
    /// The laser sheets.
    pub laser: Vec<LaserFile>,
    /// What a calibration says of its own result (written by `holesight calibrate sensor`;
    /// carried for people and tools, not used by the measurement).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uncertainty: Option<UncertaintyFile>,
}

/// `[uncertainty]` of a calibrated file: standard uncertainties of the parameters, and where
/// they come from.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct UncertaintyFile {
    /// When it was calibrated, RFC 3339.
    pub date: String,
    /// The calibration dataset's name.
    pub dataset: String,
    /// σ of fx, px.
    pub fx_px: f64,
    /// σ of fy, px.
    pub fy_px: f64,
    /// σ of cx, px.
    pub cx_px: f64,
    /// σ of cy, px.
    pub cy_px: f64,
    /// σ of k1, k2, p1, p2, k3 (0 for a coefficient held fixed).
    pub distortion: [f64; 5],
    /// σ of laser sheet x's normal, degrees.
    pub laser_x_normal_deg: f64,
    /// σ of laser sheet x's offset, µm.
    pub laser_x_offset_um: f64,
    /// σ of laser sheet y's normal, degrees.
    pub laser_y_normal_deg: f64,
    /// σ of laser sheet y's offset, µm.
    pub laser_y_offset_um: f64,
    /// σ of a hole centre over the working volume from these uncertainties, µm RMS.
    pub hole_center_um: f64,
}

/// `[camera]` of the calibration file.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CameraFile {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Focal length along u, px.
    pub fx: f64,
    /// Focal length along v, px.
    pub fy: f64,
    /// Principal point column, px.
    pub cx: f64,
    /// Principal point row, px.
    pub cy: f64,
    /// `[k1, k2, p1, p2, k3]`.
    pub distortion: [f64; 5],
}

/// `[[laser]]` of the calibration file.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct LaserFile {
    /// `x` or `y`.
    pub name: String,
    /// Unit normal of the sheet in the sensor frame, pointing away from the camera.
    pub normal: [f64; 3],
    /// Distance of the sheet from the camera centre, mm (`n . p = offset_mm`).
    pub offset_mm: f64,
}

/// Which of the two laser lines.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "lowercase")]
pub enum LaserId {
    /// The `x` line (its sheet contains the sensor x direction in the paper's sensor).
    X,
    /// The `y` line.
    Y,
}

impl LaserId {
    /// Both lines, in order.
    pub const BOTH: [LaserId; 2] = [LaserId::X, LaserId::Y];

    /// The name used in files and messages.
    pub fn name(self) -> &'static str {
        match self {
            LaserId::X => "x",
            LaserId::Y => "y",
        }
    }

    /// Index into per-line arrays.
    pub fn index(self) -> usize {
        self as usize
    }
}

impl std::fmt::Display for LaserId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A validated sensor calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorCalibration {
    /// Serial number, when given.
    pub serial: Option<String>,
    /// Camera intrinsics.
    pub camera: Camera,
    /// Laser sheets in the sensor frame, indexed by [`LaserId::index`].
    pub lasers: [Plane; 2],
    /// Warnings found while reading (unknown fields).
    pub warnings: Vec<String>,
}

impl SensorCalibration {
    /// The sheet of one laser.
    pub fn laser(&self, id: LaserId) -> &Plane {
        &self.lasers[id.index()]
    }

    /// Reads and validates a calibration file.
    ///
    /// # Errors
    /// I/O, parse, format and validation errors, naming the file.
    pub fn load(path: &std::path::Path) -> Result<Self, CalibError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| CalibError::Io { path: path.display().to_string(), source })?;
        Self::from_toml(&text, &path.display().to_string())
    }

    /// Parses and validates calibration text; `origin` names it in messages.
    ///
    /// # Errors
    /// Parse, format and validation errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, CalibError> {
        let path = origin.to_string();
        let parse = |message: String| CalibError::Parse { path: path.clone(), message };
        let value: toml::Table = text.parse().map_err(|e: toml::de::Error| parse(e.message().to_string()))?;
        let warnings = unknown_fields(&value);
        let file: SensorFile = toml::from_str(text).map_err(|e| parse(e.message().to_string()))?;
        Self::from_file(&file, origin, warnings)
    }

    /// Validates a parsed file.
    ///
    /// # Errors
    /// Format and validation errors.
    pub fn from_file(file: &SensorFile, origin: &str, warnings: Vec<String>) -> Result<Self, CalibError> {
        let path = origin.to_string();
        if let Some(format) = &file.format {
            if format != SENSOR_FORMAT {
                return Err(CalibError::Format { path, format: format.clone() });
            }
        }
        let c = &file.camera;
        let camera = Camera::try_new(c.width, c.height, c.fx, c.fy, c.cx, c.cy, c.distortion)
            .map_err(|source| CalibError::Camera { path: path.clone(), source })?;
        let mut lasers: [Option<Plane>; 2] = [None, None];
        for laser in &file.laser {
            let err = |message: String| CalibError::Laser { path: path.clone(), name: laser.name.clone(), message };
            let id = match laser.name.as_str() {
                "x" => LaserId::X,
                "y" => LaserId::Y,
                _ => return Err(err("the lasers are named \"x\" and \"y\"".into())),
            };
            let n = Vector3::from(laser.normal);
            let norm = n.norm();
            if !(norm.is_finite() && (norm - 1.0).abs() < 1e-4) {
                return Err(err(format!("normal {:?} is not a unit vector (norm {norm})", laser.normal)));
            }
            if !(laser.offset_mm.is_finite() && laser.offset_mm > 0.0) {
                return Err(err(format!("offset_mm = {} must be positive", laser.offset_mm)));
            }
            // Divided by a norm just below 1, the largest finite offset is no longer finite.
            let offset_mm = laser.offset_mm / norm;
            if !offset_mm.is_finite() {
                return Err(err(format!("offset_mm = {:e} is too large", laser.offset_mm)));
            }
            if lasers[id.index()].is_some() {
                return Err(err("given twice".into()));
            }
            lasers[id.index()] = Some(Plane { normal: Unit::new_normalize(n), offset_mm });
        }
        let [Some(x), Some(y)] = lasers else {
            let missing = if lasers[0].is_none() { "x" } else { "y" };
            return Err(CalibError::Laser { path, name: missing.into(), message: "missing".into() });
        };
        if x.angle_to(&y) < 5f64.to_radians() {
            return Err(CalibError::Laser {
                path,
                name: "y".into(),
                message: "sheet is nearly parallel to laser x: the surface would be undetermined".into(),
            });
        }
        Ok(Self { serial: file.serial.clone(), camera, lasers: [x, y], warnings })
    }

    /// The file structure for this calibration (for writing datasets).
    pub fn to_file(&self) -> SensorFile {
        let c = &self.camera;
        SensorFile {
            format: Some(SENSOR_FORMAT.into()),
            serial: self.serial.clone(),
            camera: CameraFile {
                width: c.width,
                height: c.height,
                fx: c.fx,
                fy: c.fy,
                cx: c.cx,
                cy: c.cy,
                distortion: c.distortion,
            },
            laser: LaserId::BOTH
                .iter()
                .map(|&id| LaserFile {
                    name: id.name().into(),
                    normal: self.laser(id).normal.into_inner().into(),
                    offset_mm: self.laser(id).offset_mm,
                })
                .collect(),
            uncertainty: None,
        }
    }

    /// The calibration as TOML text.
    ///
    /// # Errors
    /// The TOML serialiser's error (it cannot write a non-finite number).
    pub fn to_toml(&self) -> Result<String, String> {
        toml::to_string(&self.to_file()).map_err(|e| format!("sensor calibration as TOML: {e}"))
    }
}

fn unknown_fields(value: &toml::Table) -> Vec<String> {
    const TOP: &[&str] = &["format", "serial", "camera", "laser", "uncertainty"];
    const UNCERTAINTY: &[&str] = &[
        "date",
        "dataset",
        "fx_px",
        "fy_px",
        "cx_px",
        "cy_px",
        "distortion",
        "laser_x_normal_deg",
        "laser_x_offset_um",
        "laser_y_normal_deg",
        "laser_y_offset_um",
        "hole_center_um",
    ];
    const CAMERA: &[&str] = &["width", "height", "fx", "fy", "cx", "cy", "distortion"];
    const LASER: &[&str] = &["name", "normal", "offset_mm"];
    let mut warnings = Vec::new();
    let mut check = |table: &toml::Table, known: &[&str], prefix: &str| {
        for key in table.keys().filter(|k| !known.contains(&k.as_str())) {
            warnings.push(format!("unknown field {prefix}{key} ignored"));
        }
    };
    check(value, TOP, "");
    if let Some(toml::Value::Table(camera)) = value.get("camera") {
        check(camera, CAMERA, "camera.");
    }
    if let Some(toml::Value::Table(uncertainty)) = value.get("uncertainty") {
        check(uncertainty, UNCERTAINTY, "uncertainty.");
    }
    if let Some(toml::Value::Array(lasers)) = value.get("laser") {
        for laser in lasers.iter().filter_map(|l| l.as_table()) {
            check(laser, LASER, "laser.");
        }
    }
    warnings
}

#[cfg(test)]
mod tests {
    use super::*;

    const SPEC_EXAMPLE: &str = r#"
format = "sensor-calibration/1"
serial = "HS-0001"
[camera]
width = 1300
height = 1030
fx = 5209.0
fy = 5209.0
cx = 649.5
cy = 514.5
distortion = [0.0, 0.0, 0.0, 0.0, 0.0]
[[laser]]
name = "x"
normal = [0.0, 0.8944272, 0.4472136]
offset_mm = 44.72136
[[laser]]
name = "y"
normal = [0.8944272, 0.0, 0.4472136]
offset_mm = 44.72136
"#;

    #[test]
    fn reads_the_spec_example() {
        let calib = SensorCalibration::from_toml(SPEC_EXAMPLE, "example").unwrap();
        assert_eq!(calib.camera.width, 1300);
        assert!(calib.warnings.is_empty());
        let axis_hit = calib.laser(LaserId::X).intersect_ray(&Vector3::z()).unwrap();
        assert!((axis_hit.z - 100.0).abs() < 1e-4);
    }

    #[test]
    fn warns_of_a_misspelt_field() {
        let text = SPEC_EXAMPLE.replace("distortion =", "distorsion =");
        // Without `distortion` the camera block is incomplete: a hard error, not zero distortion.
        assert!(matches!(SensorCalibration::from_toml(&text, "f"), Err(CalibError::Parse { .. })));
        let text = SPEC_EXAMPLE.replace("serial = \"HS-0001\"", "serial = \"HS-0001\"\nbit_depth = 8");
        let calib = SensorCalibration::from_toml(&text, "f").unwrap();
        assert_eq!(calib.warnings, vec!["unknown field bit_depth ignored".to_string()]);
    }

    #[test]
    fn refuses_a_missing_laser_and_a_bad_normal() {
        let one = SPEC_EXAMPLE.split("[[laser]]").take(2).collect::<Vec<_>>().join("[[laser]]");
        let err = SensorCalibration::from_toml(&one, "f").unwrap_err().to_string();
        assert_eq!(err, "sensor calibration f: laser \"y\": missing");
        let bad = SPEC_EXAMPLE.replace("[0.8944272, 0.0, 0.4472136]", "[1.0, 0.0, 1.0]");
        assert!(SensorCalibration::from_toml(&bad, "f").unwrap_err().to_string().contains("not a unit vector"));
    }
}
