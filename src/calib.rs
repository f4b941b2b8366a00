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
    /// The `[uncertainty]` table states no usable covariance.
    #[error("sensor calibration {path}: uncertainty: {message}")]
    Uncertainty {
        /// The file.
        path: String,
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
    /// What a calibration says of its own result (written by `holesight calibrate sensor`):
    /// the measurement propagates it into every hole's uncertainty.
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
    /// The parameters `covariance` is over, by [`CalibParameter::name`] (empty: the σ above,
    /// uncorrelated).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub parameters: Vec<String>,
    /// Their covariance, row by row, in the units of [`CalibParameter::unit`].
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub covariance: Vec<Vec<f64>>,
}

/// A parameter of the calibration as an increment from its stated value: what a stated
/// covariance is over, and what [`SensorCalibration::stepped`] steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CalibParameter {
    /// An intrinsic, by its index in `fx, fy, cx, cy, k1, k2, p1, p2, k3`.
    Intrinsic(usize),
    /// A sheet's normal tilted about the first (0) or second (1) axis of
    /// [`Plane::tilt_basis`], rad.
    SheetTilt(LaserId, usize),
    /// A sheet's offset from the sensor origin, mm.
    SheetOffset(LaserId),
}

/// The intrinsics' names, in [`CalibParameter::Intrinsic`] order.
pub const INTRINSIC_NAMES: [&str; 9] = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"];

impl CalibParameter {
    /// Every parameter, intrinsics first, then per sheet its two tilts and its offset.
    pub fn all() -> Vec<Self> {
        let mut out: Vec<Self> = (0..9).map(Self::Intrinsic).collect();
        for id in LaserId::BOTH {
            out.extend([Self::SheetTilt(id, 0), Self::SheetTilt(id, 1), Self::SheetOffset(id)]);
        }
        out
    }

    /// The name in files: `fx` ... `k3`, `laser_x_tilt_a`, `laser_x_tilt_b`, `laser_x_offset`.
    pub fn name(self) -> String {
        match self {
            Self::Intrinsic(i) => INTRINSIC_NAMES[i].to_string(),
            Self::SheetTilt(id, axis) => format!("laser_{id}_tilt_{}", ["a", "b"][axis]),
            Self::SheetOffset(id) => format!("laser_{id}_offset"),
        }
    }

    /// The unit of its increment (and of its covariance entries).
    pub fn unit(self) -> &'static str {
        match self {
            Self::Intrinsic(i) if i < 4 => "px",
            Self::Intrinsic(_) => "1",
            Self::SheetTilt(..) => "rad",
            Self::SheetOffset(_) => "mm",
        }
    }

    /// The parameter of a name.
    pub fn parse(name: &str) -> Option<Self> {
        Self::all().into_iter().find(|p| p.name() == name)
    }
}

/// Refuses a σ that is not a number, negative, or beyond what any calibration could mean (a
/// tenth of a focal length, an image's width, a distortion coefficient of 1, 0.1 rad of tilt,
/// 10 mm of offset): such a value would only break the propagation.
fn check_sigma(p: CalibParameter, sigma: f64) -> Result<(), String> {
    let most = match p {
        CalibParameter::Intrinsic(0 | 1) => 500.0,
        CalibParameter::Intrinsic(2 | 3) => 2000.0,
        CalibParameter::Intrinsic(_) => 1.0,
        CalibParameter::SheetTilt(..) => 0.1,
        CalibParameter::SheetOffset(_) => 10.0,
    };
    if sigma.is_finite() && (0.0..=most).contains(&sigma) {
        Ok(())
    } else {
        let shown = if sigma.abs() >= 1e6 { format!("{sigma:e}") } else { sigma.to_string() };
        Err(format!("σ of {} is {shown}, not a number from 0 to {most} {}", p.name(), p.unit()))
    }
}

/// The stated uncertainty of a calibration: the covariance of its parameters' increments.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibCovariance {
    /// The parameters, in the covariance's order.
    pub parameters: Vec<CalibParameter>,
    /// Their covariance, in the units of [`CalibParameter::unit`].
    pub covariance: nalgebra::DMatrix<f64>,
}

impl CalibCovariance {
    /// From the file's table: its `covariance` when given, otherwise its σ, uncorrelated (a
    /// sheet's normal σ is its whole tilt, so each of the two tilts gets `σ / √2`); the
    /// parameters held fixed (σ = 0) are left out.
    fn from_file(u: &UncertaintyFile) -> Result<Self, String> {
        if u.parameters.is_empty() && u.covariance.is_empty() {
            return Self::from_sigmas(u);
        }
        let parameters = u
            .parameters
            .iter()
            .map(|name| CalibParameter::parse(name).ok_or_else(|| format!("unknown parameter {name:?}")))
            .collect::<Result<Vec<_>, _>>()?;
        let n = parameters.len();
        if u.covariance.len() != n || u.covariance.iter().any(|row| row.len() != n) {
            return Err(format!("covariance must be {n} x {n}, one row and column per parameter"));
        }
        if let Some((k, p)) = parameters.iter().enumerate().find(|(k, p)| parameters[..*k].contains(p)) {
            return Err(format!("parameter {} is named twice (at {k})", p.name()));
        }
        let covariance = nalgebra::DMatrix::from_fn(n, n, |i, j| u.covariance[i][j]);
        for i in 0..n {
            for j in 0..n {
                let (a, b) = (covariance[(i, j)], covariance[(j, i)]);
                if !a.is_finite() || (a - b).abs() > 1e-9 * (a.abs() + b.abs()) {
                    return Err(format!("covariance is not finite and symmetric at ({i}, {j})"));
                }
            }
        }
        for (k, p) in parameters.iter().enumerate() {
            check_sigma(*p, covariance[(k, k)].sqrt())?;
        }
        // Positive semi-definite, judged on the correlations (the units differ by many orders).
        let d: Vec<f64> = (0..n).map(|k| covariance[(k, k)].sqrt()).collect();
        let correlation = nalgebra::DMatrix::from_fn(n, n, |i, j| {
            if d[i] > 0.0 && d[j] > 0.0 { covariance[(i, j)] / (d[i] * d[j]) } else { f64::from(u8::from(i == j)) }
        });
        if n > 0 && nalgebra::SymmetricEigen::new(correlation).eigenvalues.min() < -1e-9 {
            return Err("covariance is not positive semi-definite".into());
        }
        Ok(Self { parameters, covariance })
    }

    fn from_sigmas(u: &UncertaintyFile) -> Result<Self, String> {
        let intrinsics = [u.fx_px, u.fy_px, u.cx_px, u.cy_px];
        let mut sigmas: Vec<(CalibParameter, f64)> = Vec::new();
        for (i, sigma) in intrinsics.iter().chain(&u.distortion).enumerate() {
            sigmas.push((CalibParameter::Intrinsic(i), *sigma));
        }
        for (id, tilt_deg, offset_um) in [
            (LaserId::X, u.laser_x_normal_deg, u.laser_x_offset_um),
            (LaserId::Y, u.laser_y_normal_deg, u.laser_y_offset_um),
        ] {
            let axis = tilt_deg.to_radians() / std::f64::consts::SQRT_2;
            sigmas.extend([
                (CalibParameter::SheetTilt(id, 0), axis),
                (CalibParameter::SheetTilt(id, 1), axis),
                (CalibParameter::SheetOffset(id), offset_um / 1000.0),
            ]);
        }
        for (p, s) in &sigmas {
            check_sigma(*p, *s)?;
        }
        sigmas.retain(|(_, s)| *s > 0.0);
        let covariance = nalgebra::DMatrix::from_diagonal(&nalgebra::DVector::from_iterator(
            sigmas.len(),
            sigmas.iter().map(|(_, s)| s * s),
        ));
        Ok(Self { parameters: sigmas.into_iter().map(|(p, _)| p).collect(), covariance })
    }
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
    /// The covariance its `[uncertainty]` table states, when it has one.
    pub covariance: Option<CalibCovariance>,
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
        let covariance = file
            .uncertainty
            .as_ref()
            .map(CalibCovariance::from_file)
            .transpose()
            .map_err(|message| CalibError::Uncertainty { path, message })?;
        let mut warnings = warnings;
        if file.uncertainty.as_ref().is_some_and(|u| u.covariance.is_empty()) {
            warnings.push(
                "[uncertainty] states σ without their covariance: the calibration's share of every hole's uncertainty is propagated as if the parameters were uncorrelated, which overstates it where they are correlated (calibrate again to state the covariance)".into(),
            );
        }
        Ok(Self { serial: file.serial.clone(), camera, lasers: [x, y], warnings, covariance })
    }

    /// The calibration with one parameter stepped by `delta` (in its unit); `None` when the
    /// step leaves no camera.
    pub fn stepped(&self, parameter: CalibParameter, delta: f64) -> Option<Self> {
        let mut out = self.clone();
        match parameter {
            CalibParameter::Intrinsic(i) => {
                let c = &self.camera;
                let mut v = [
                    c.fx,
                    c.fy,
                    c.cx,
                    c.cy,
                    c.distortion[0],
                    c.distortion[1],
                    c.distortion[2],
                    c.distortion[3],
                    c.distortion[4],
                ];
                v[i] += delta;
                out.camera =
                    Camera::try_new(c.width, c.height, v[0], v[1], v[2], v[3], [v[4], v[5], v[6], v[7], v[8]]).ok()?;
            }
            CalibParameter::SheetTilt(id, axis) => {
                let (a, b) = if axis == 0 { (delta, 0.0) } else { (0.0, delta) };
                out.lasers[id.index()] = self.laser(id).tilted(a, b);
            }
            CalibParameter::SheetOffset(id) => out.lasers[id.index()].offset_mm += delta,
        }
        Some(out)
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
        "parameters",
        "covariance",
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

    const SIGMAS: &str = r#"
[uncertainty]
date = "2026-12-17"
dataset = "d"
fx_px = 0.2
fy_px = 0.2
cx_px = 0.4
cy_px = 0.0
distortion = [0.001, 0.1, 0.0, 0.0, 0.0]
laser_x_normal_deg = 0.005
laser_x_offset_um = 1.5
laser_y_normal_deg = 0.005
laser_y_offset_um = 1.5
hole_center_um = 12.0
"#;

    #[test]
    fn a_calibrated_file_states_its_covariance_and_sigmas_alone_give_an_uncorrelated_one() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/sensor-calibrated.toml");
        let calibrated = SensorCalibration::load(&path).unwrap();
        assert!(calibrated.warnings.is_empty(), "{:?}", calibrated.warnings);
        let c = calibrated.covariance.expect("the calibrated file states its covariance");
        assert_eq!(c.parameters.len(), 14, "8 free intrinsics (k3 held), 3 per sheet");
        assert_eq!(
            (c.parameters[0], c.parameters[13]),
            (CalibParameter::Intrinsic(0), CalibParameter::SheetOffset(LaserId::Y))
        );
        assert!(
            c.covariance[(0, 1)] / (c.covariance[(0, 0)] * c.covariance[(1, 1)]).sqrt() > 0.9,
            "fx and fy go together"
        );
        // σ only: the held-fixed cy and the zero distortion terms are left out; a sheet's whole
        // tilt σ is split over its two axes.
        let text = format!("{SPEC_EXAMPLE}{SIGMAS}");
        let read = SensorCalibration::from_toml(&text, "f").unwrap();
        assert!(read.warnings.iter().any(|w| w.contains("without their covariance")), "{:?}", read.warnings);
        let c = read.covariance.unwrap();
        assert_eq!(c.parameters.len(), 3 + 2 + 6);
        let i = c.parameters.iter().position(|p| *p == CalibParameter::SheetTilt(LaserId::X, 1)).unwrap();
        assert!((c.covariance[(i, i)].sqrt() - 0.005f64.to_radians() / 2f64.sqrt()).abs() < 1e-15);
        assert_eq!(c.covariance[(0, 1)], 0.0);
        assert!(SensorCalibration::from_toml(SPEC_EXAMPLE, "f").unwrap().covariance.is_none());
    }

    #[test]
    fn a_covariance_that_is_no_covariance_is_refused_by_name() {
        let with = |extra: &str| format!("{SPEC_EXAMPLE}{SIGMAS}{extra}");
        let refused = |text: String| SensorCalibration::from_toml(&text, "f").unwrap_err().to_string();
        let cases = [
            ("parameters = [\"fx\", \"fz\"]\ncovariance = [[1.0, 0.0], [0.0, 1.0]]", "unknown parameter \"fz\""),
            ("parameters = [\"fx\", \"fy\"]\ncovariance = [[1.0, 0.0]]", "covariance must be 2 x 2"),
            (
                "parameters = [\"fx\", \"fy\"]\ncovariance = [[1.0, 0.5], [0.4, 1.0]]",
                "not finite and symmetric at (0, 1)",
            ),
            ("parameters = [\"fx\", \"fy\"]\ncovariance = [[1.0, nan], [nan, 1.0]]", "not finite and symmetric"),
            ("parameters = [\"fx\", \"fy\"]\ncovariance = [[1.0, 2.0], [2.0, 1.0]]", "not positive semi-definite"),
        ];
        for (extra, expected) in cases {
            let e = refused(with(extra));
            assert!(e.starts_with("sensor calibration f: uncertainty: ") && e.contains(expected), "{e}");
        }
        let e = refused(format!("{SPEC_EXAMPLE}{}", SIGMAS.replace("fx_px = 0.2", "fx_px = -0.2")));
        assert!(e.contains("σ of fx is -0.2, not a number from 0 to 500 px"), "{e}");
        let e = refused(format!("{SPEC_EXAMPLE}{}", SIGMAS.replace("fx_px = 0.2", "fx_px = 1e200")));
        assert!(e.contains("σ of fx is 1e200"), "{e}");
        let e = refused(with("parameters = [\"fx\", \"fx\"]\ncovariance = [[1.0, 1.0], [1.0, 1.0]]"));
        assert!(e.contains("parameter fx is named twice"), "{e}");
        let e = refused(with("parameters = [\"laser_x_tilt_a\"]\ncovariance = [[1.0]]"));
        assert!(e.contains("σ of laser_x_tilt_a is 1, not a number from 0 to 0.1 rad"), "{e}");
        // A tiny negative eigenvalue in the small-unit block is found on the correlations.
        let e = refused(with(
            "parameters = [\"fx\", \"laser_x_tilt_a\", \"laser_x_tilt_b\"]\ncovariance = [[1.0, 0.0, 0.0], [0.0, 1e-8, 2e-8], [0.0, 2e-8, 1e-8]]",
        ));
        assert!(e.contains("not positive semi-definite"), "{e}");
    }
}
