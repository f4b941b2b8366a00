//! The files of a calibration: its input read from a `calib-dataset/1` folder, the
//! `calibration-report/1` JSON (`../shared/spec/calib-dataset.md`) and the calibrated
//! `sensor-calibration/1` file with its `[uncertainty]` table.

use super::{Board, CalibrationInput, Parameter, Refused, SensorCalibrated, ViewImages, ViewOutcome};
use crate::calib::{LaserId, SensorCalibration, UncertaintyFile};
use crate::calib_dataset::CalibDatasetDir;
use crate::vision::{Gray, ImageRole};
use serde::Serialize;
use std::path::Path;

/// Decoding limit of calibration images, pixels.
const MAX_PIXELS: u64 = 40_000_000;

/// Reads a calibration folder: the dataset, its nominal sensor and every image.
///
/// # Errors
/// A sentence naming the file and what is wrong with it.
pub fn read_input(dir: &Path) -> Result<CalibrationInput, String> {
    let ds = CalibDatasetDir::open(dir).map_err(|e| e.to_string())?;
    let nominal = SensorCalibration::load(&ds.path(&ds.dataset.nominal)).map_err(|e| e.to_string())?;
    let t = &ds.dataset.target;
    let board = Board { cols: t.inner_corners[0], rows: t.inner_corners[1], square_mm: t.square_mm };
    let decode = |rel: &str, role: ImageRole| -> Result<Gray, String> {
        let path = ds.path(rel);
        let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        let img = Gray::decode(&bytes, role, MAX_PIXELS).map_err(|e| format!("{}: {e}", path.display()))?;
        let cam = &nominal.camera;
        img.check_size(role, cam.width, cam.height).map_err(|e| format!("{}: {e}", path.display()))?;
        Ok(img)
    };
    let views = ds
        .dataset
        .views
        .iter()
        .map(|v| {
            Ok(ViewImages {
                id: v.id.clone(),
                led: decode(&v.led_image, ImageRole::Led)?,
                laser: v.laser_image.as_deref().map(|l| decode(l, ImageRole::Laser)).transpose()?,
                surface_offset_mm: v.laser_surface_offset_mm.unwrap_or(0.0),
            })
        })
        .collect::<Result<Vec<_>, String>>()?;
    Ok(CalibrationInput { name: ds.dataset.name.clone(), nominal, board, views })
}

/// `calibration-report/1`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// `calibration-report/1`.
    pub format: &'static str,
    /// `sensor`.
    pub kind: &'static str,
    /// A calibration was handed over.
    pub ok: bool,
    /// The dataset's name.
    pub dataset: String,
    /// When, RFC 3339.
    pub date: String,
    /// Counts of the input.
    pub inputs: Inputs,
    /// Per view.
    pub per_view: Vec<ViewOutcome>,
    /// Every parameter with its σ.
    pub parameters: Vec<Parameter>,
    /// Camera parameters correlated beyond ±0.9.
    pub correlations: Vec<CorrelationJson>,
    /// Residuals.
    pub residuals: Option<Residuals>,
    /// The uncertainty where it matters.
    pub uncertainty: Option<UncertaintyJson>,
    /// The odd/even cross-validation.
    pub validation: Option<ValidationJson>,
    /// How the camera was started (`zhang` or `nominal`) and the solver's iterations.
    pub solver: Option<SolverJson>,
    /// What a metrologist should know.
    pub warnings: Vec<String>,
    /// Why nothing was handed over.
    pub refusal: Option<RefusalJson>,
    /// Time of the whole calibration, ms.
    pub elapsed_ms: f64,
}

/// `inputs`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Inputs {
    /// Views in the dataset.
    pub views: usize,
    /// Views used.
    pub views_used: usize,
    /// Views with a laser image.
    pub laser_views: usize,
    /// Laser views used.
    pub laser_views_used: usize,
}

/// One entry of `correlations`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CorrelationJson {
    /// First parameter.
    pub a: String,
    /// Second parameter.
    pub b: String,
    /// Correlation coefficient.
    pub rho: f64,
}

/// `residuals`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Residuals {
    /// Corners, px RMS.
    pub reprojection_rms_px: f64,
    /// Stripe points about sheet x, µm RMS.
    pub laser_x_rms_um: f64,
    /// Stripe points about sheet y, µm RMS.
    pub laser_y_rms_um: f64,
}

/// `uncertainty`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct UncertaintyJson {
    /// σ of the projection at 100 mm over the image, µm RMS.
    pub projection_um_rms: f64,
    /// The same, largest.
    pub projection_um_max: f64,
    /// σ of hole centres over the working volume, µm RMS.
    pub hole_center_um_rms: f64,
    /// The same, largest.
    pub hole_center_um_max: f64,
}

/// `validation`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ValidationJson {
    /// `odd/even`.
    pub method: &'static str,
    /// Difference of the halves' hole centres over the working volume, µm RMS.
    pub center_err_um_rms: f64,
    /// The same, largest.
    pub center_err_um_max: f64,
    /// What the halves' uncertainties predict, µm RMS.
    pub predicted_um_rms: f64,
    /// The difference after the best rigid motion of the sensor frame, µm RMS.
    pub after_rigid_um_rms: f64,
    /// The difference is within twice the prediction.
    pub model_fits: bool,
}

/// `solver`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SolverJson {
    /// `zhang` or `nominal`.
    pub start: &'static str,
    /// Iterations.
    pub iterations: usize,
}

/// `refusal`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RefusalJson {
    /// Stable kind.
    pub kind: &'static str,
    /// A sentence with the numbers.
    pub message: String,
}

fn inputs(input: &CalibrationInput, per_view: &[ViewOutcome]) -> Inputs {
    let laser = |v: &&ViewOutcome| v.laser_points.is_some();
    Inputs {
        views: input.views.len(),
        views_used: per_view.iter().filter(|v| v.used).count(),
        laser_views: input.views.iter().filter(|v| v.laser.is_some()).count(),
        laser_views_used: per_view.iter().filter(|v| v.used).filter(laser).count(),
    }
}

/// The report of a calibration.
pub fn report(
    input: &CalibrationInput,
    result: &Result<SensorCalibrated, Box<Refused>>,
    date: &str,
    elapsed_ms: f64,
) -> Report {
    let mut r = Report {
        format: "calibration-report/1",
        kind: "sensor",
        ok: result.is_ok(),
        dataset: input.name.clone(),
        date: date.into(),
        inputs: Inputs { views: input.views.len(), views_used: 0, laser_views: 0, laser_views_used: 0 },
        per_view: Vec::new(),
        parameters: Vec::new(),
        correlations: Vec::new(),
        residuals: None,
        uncertainty: None,
        validation: None,
        solver: None,
        warnings: Vec::new(),
        refusal: None,
        elapsed_ms,
    };
    match result {
        Ok(c) => {
            r.inputs = inputs(input, &c.per_view);
            r.per_view = c.per_view.clone();
            r.parameters = c.parameters.clone();
            r.correlations = c
                .correlations
                .iter()
                .map(|(a, b, rho)| CorrelationJson { a: a.clone(), b: b.clone(), rho: *rho })
                .collect();
            r.residuals = Some(Residuals {
                reprojection_rms_px: c.reprojection_rms_px,
                laser_x_rms_um: c.laser_rms_um[0],
                laser_y_rms_um: c.laser_rms_um[1],
            });
            let u = c.uncertainty;
            r.uncertainty = Some(UncertaintyJson {
                projection_um_rms: u.projection_um_rms,
                projection_um_max: u.projection_um_max,
                hole_center_um_rms: u.hole_center_um_rms,
                hole_center_um_max: u.hole_center_um_max,
            });
            r.validation = c.validation.map(|v| ValidationJson {
                method: "odd/even",
                center_err_um_rms: v.center_diff_um_rms,
                center_err_um_max: v.center_diff_um_max,
                predicted_um_rms: v.predicted_um_rms,
                after_rigid_um_rms: v.after_rigid_um_rms,
                model_fits: v.center_diff_um_rms <= 2.0 * v.predicted_um_rms,
            });
            r.solver = Some(SolverJson { start: c.start, iterations: c.iterations });
            r.warnings = c.warnings.clone();
        }
        Err(refused) => {
            r.inputs = inputs(input, &refused.per_view);
            r.per_view = refused.per_view.clone();
            r.warnings = refused.warnings.clone();
            r.refusal =
                Some(RefusalJson { kind: refused.refusal.kind.name(), message: refused.refusal.message.clone() });
        }
    }
    r
}

/// The calibrated file: the calibration with its `[uncertainty]` table, as TOML.
///
/// # Errors
/// The serialiser's message (a non-finite number).
pub fn calibration_toml(c: &SensorCalibrated, dataset: &str, date: &str) -> Result<String, String> {
    let sigma = |name: &str| c.parameters.iter().find(|p| p.name == name).map_or(0.0, |p| p.sigma);
    let mut file = c.calibration.to_file();
    file.uncertainty = Some(UncertaintyFile {
        date: date.into(),
        dataset: dataset.into(),
        fx_px: sigma("fx"),
        fy_px: sigma("fy"),
        cx_px: sigma("cx"),
        cy_px: sigma("cy"),
        distortion: [sigma("k1"), sigma("k2"), sigma("p1"), sigma("p2"), sigma("k3")],
        laser_x_normal_deg: sigma(&format!("laser_{}_normal", LaserId::X)),
        laser_x_offset_um: sigma(&format!("laser_{}_offset", LaserId::X)),
        laser_y_normal_deg: sigma(&format!("laser_{}_normal", LaserId::Y)),
        laser_y_offset_um: sigma(&format!("laser_{}_offset", LaserId::Y)),
        hole_center_um: c.uncertainty.hole_center_um_rms,
        parameters: c.calibration.covariance.iter().flat_map(|v| &v.parameters).map(|p| p.name()).collect(),
        covariance: c
            .calibration
            .covariance
            .iter()
            .flat_map(|v| v.covariance.row_iter().map(|row| row.iter().copied().collect()).collect::<Vec<_>>())
            .collect(),
    });
    let body = toml::to_string(&file).map_err(|e| format!("calibration as TOML: {e}"))?;
    Ok(format!(
        "# Calibrated by holesight calibrate sensor from {dataset} on {date}; conventions: shared/spec/sensor-model.md\n{body}"
    ))
}
