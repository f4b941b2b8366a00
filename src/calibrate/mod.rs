//! Sensor calibration from images of a checkerboard (`calib-dataset/1`,
//! `../shared/spec/calib-dataset.md`): the camera's intrinsics and both laser sheets, with
//! their uncertainties, a validation, and the refusals of data that cannot determine them.
//!
//! The steps: corners in every LED image (`vision::checkerboard`), a homography per view and
//! Zhang's closed form for a start (`zhang`), a bundle adjustment of the camera and every
//! view's pose (`bundle`), the stripe centres of the laser views met with their views' target
//! planes for a start of the sheets (`sheets`), then one joint adjustment of the camera, the
//! poses and the sheets. What the result is worth is said where it is used: the uncertainty
//! of hole centres over the working volume (`holes`), and the difference between the
//! calibrations of the odd and the even views against what the uncertainties predict.

pub mod bundle;
pub mod holes;
pub mod model;
pub mod report;
pub mod robot;
pub mod robot_report;
pub mod sheets;
pub mod zhang;

use crate::calib::{CalibCovariance, CalibParameter, LaserId, SensorCalibration};
use crate::geometry::Camera;
use crate::vision::Gray;
use crate::vision::checkerboard::find_checkerboard;
use bundle::{LaserSeen, Observed, Solution, adjust};
use model::{CornerSeen, INTRINSIC_NAMES, INTRINSIC_UNITS, Model};
use nalgebra::{DMatrix, Isometry3, Matrix2, Point2, Point3};
use rayon::prelude::*;

/// Fewest target views the method accepts: the closed form needs three, and the distortion
/// four more parameters than the pinhole.
pub const MIN_VIEWS: usize = 4;
/// Fewest laser views: two lines per sheet at different tilts.
pub const MIN_LASER_VIEWS: usize = 2;
/// A view counts as tilted beyond this, degrees.
pub const MIN_TILT_DEG: f64 = 10.0;

/// The checkerboard.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Board {
    /// Inner corners along a row (x).
    pub cols: usize,
    /// Inner corners along a column (y).
    pub rows: usize,
    /// Side of a square, mm.
    pub square_mm: f64,
}

impl Board {
    /// Corner k on the target, mm (OpenCV's object-point order).
    pub fn corner_mm(&self, k: usize) -> Point2<f64> {
        Point2::new(self.square_mm * (k % self.cols) as f64, self.square_mm * (k / self.cols) as f64)
    }
}

/// One view's images.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewImages {
    /// View id.
    pub id: String,
    /// The target, LED lit.
    pub led: Gray,
    /// The laser lines on the plain surface at the same pose.
    pub laser: Option<Gray>,
    /// The surface's offset along the target's z, mm.
    pub surface_offset_mm: f64,
}

/// What a calibration starts from.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationInput {
    /// Dataset name.
    pub name: String,
    /// The design values (image size, rough camera and sheets; the sheets tell the lines apart).
    pub nominal: SensorCalibration,
    /// The target.
    pub board: Board,
    /// The views.
    pub views: Vec<ViewImages>,
}

/// Options of a sensor calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorOptions {
    /// Solve for k3 too (it is fixed at 0 otherwise: the narrow field hardly sees it).
    pub k3: bool,
    /// Calibrate the odd and the even views separately and compare.
    pub validate: bool,
    /// Refuse above this reprojection RMS, px.
    pub max_reprojection_rms_px: f64,
    /// Refuse above this laser-point RMS about a sheet, µm.
    pub max_laser_rms_um: f64,
}

impl Default for SensorOptions {
    fn default() -> Self {
        Self { k3: false, validate: true, max_reprojection_rms_px: 0.5, max_laser_rms_um: 25.0 }
    }
}

/// Why a calibration refused to hand over a result (`kind` in the report).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RefusalKind {
    /// Too few target views with the whole board.
    TooFewViews,
    /// Too few laser views.
    TooFewLaserViews,
    /// The boards face the camera, or tilt about one axis only.
    TooLittleTilt,
    /// A line runs the same way in every laser view.
    LaserStripesParallel,
    /// The corners do not fit the camera model.
    ReprojectionResidualHigh,
    /// The stripe points do not fit their sheet.
    LaserResidualHigh,
    /// The data leave a parameter undetermined.
    NotDetermined,
    /// Too few captures with a base-frame truth (robot calibration).
    TooFewCaptures,
    /// The captures are of one robot configuration (robot calibration).
    TooLittleSpread,
    /// The fit did not converge (robot calibration).
    NotConverged,
    /// The calibrated robot is no better than the nominal one on the held-out poses.
    NoImprovement,
}

impl RefusalKind {
    /// The snake_case name of the report.
    pub fn name(self) -> &'static str {
        match self {
            RefusalKind::TooFewViews => "too_few_views",
            RefusalKind::TooFewLaserViews => "too_few_laser_views",
            RefusalKind::TooLittleTilt => "too_little_tilt",
            RefusalKind::LaserStripesParallel => "laser_stripes_parallel",
            RefusalKind::ReprojectionResidualHigh => "reprojection_residual_high",
            RefusalKind::LaserResidualHigh => "laser_residual_high",
            RefusalKind::NotDetermined => "not_determined",
            RefusalKind::TooFewCaptures => "too_few_captures",
            RefusalKind::TooLittleSpread => "too_little_spread",
            RefusalKind::NotConverged => "not_converged",
            RefusalKind::NoImprovement => "no_improvement",
        }
    }
}

/// A refusal: its kind and a sentence with the numbers.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}: {message}", kind.name())]
pub struct Refusal {
    /// What kind.
    pub kind: RefusalKind,
    /// What was found.
    pub message: String,
}

fn refuse(kind: RefusalKind, message: impl Into<String>) -> Refusal {
    Refusal { kind, message: message.into() }
}

/// One view as the calibration used it (an entry of the report's `per_view`).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct ViewOutcome {
    /// View id.
    pub id: String,
    /// Used by the solve.
    pub used: bool,
    /// Reprojection RMS, px.
    pub rms_px: Option<f64>,
    /// Largest reprojection residual, px.
    pub max_px: Option<f64>,
    /// Corners beyond the outlier limit.
    pub outliers: usize,
    /// Stripe centres used per line (laser views).
    pub laser_points: Option<[usize; 2]>,
    /// Why it was dropped, or what is odd about it.
    pub note: Option<String>,
}

/// A solved parameter (an entry of the report's `parameters`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Parameter {
    /// Name (`fx`, `k1`, `laser_x_normal`, `laser_x_offset`, ...).
    pub name: String,
    /// Value (for a normal: the angle to the nominal, degrees).
    pub value: f64,
    /// Standard uncertainty, same unit.
    pub sigma: f64,
    /// Unit.
    pub unit: &'static str,
}

/// The uncertainty where it matters.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WorkingUncertainty {
    /// Of the projection of a point at 100 mm over the image (intrinsics alone), µm, RMS.
    pub projection_um_rms: f64,
    /// The same, largest.
    pub projection_um_max: f64,
    /// Of hole centres over the working volume (camera and sheets), µm, RMS.
    pub hole_center_um_rms: f64,
    /// The same, largest.
    pub hole_center_um_max: f64,
}

/// The odd/even cross-validation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Validation {
    /// Difference of hole centres over the working volume between the two halves, µm RMS.
    pub center_diff_um_rms: f64,
    /// The same, largest.
    pub center_diff_um_max: f64,
    /// What the halves' uncertainties predict for that difference, µm RMS.
    pub predicted_um_rms: f64,
    /// The difference after the best rigid motion of the sensor frame, µm RMS.
    pub after_rigid_um_rms: f64,
}

/// A finished sensor calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorCalibrated {
    /// The calibration.
    pub calibration: SensorCalibration,
    /// Every parameter with its σ.
    pub parameters: Vec<Parameter>,
    /// Pairs of camera parameters correlated beyond ±0.9.
    pub correlations: Vec<(String, String, f64)>,
    /// Reprojection RMS, px.
    pub reprojection_rms_px: f64,
    /// RMS of the stripe points about each sheet, µm.
    pub laser_rms_um: [f64; 2],
    /// The uncertainty at the working distance.
    pub uncertainty: WorkingUncertainty,
    /// The cross-validation, when there were views enough.
    pub validation: Option<Validation>,
    /// Per view.
    pub per_view: Vec<ViewOutcome>,
    /// What a metrologist should know.
    pub warnings: Vec<String>,
    /// How the camera was started: `zhang` or `nominal`.
    pub start: &'static str,
    /// Solver iterations.
    pub iterations: usize,
}

/// A refused calibration with what was seen.
#[derive(Debug, Clone, PartialEq)]
pub struct Refused {
    /// Why.
    pub refusal: Refusal,
    /// Per view, as far as it got.
    pub per_view: Vec<ViewOutcome>,
    /// Warnings so far.
    pub warnings: Vec<String>,
}

/// Stripe centres of lines x and y, px.
type Stripes = [Vec<Point2<f64>>; 2];

/// What the images showed, per view of the input.
struct Seen {
    corners: Vec<Option<Vec<CornerSeen>>>,
    stripes: Vec<Option<Stripes>>,
}

/// Calibrates the camera and both laser sheets.
///
/// # Errors
/// [`Refused`] with its kind when the data cannot determine the calibration.
pub fn calibrate_sensor(input: &CalibrationInput, options: &SensorOptions) -> Result<SensorCalibrated, Box<Refused>> {
    let mut per_view: Vec<ViewOutcome> =
        input.views.iter().map(|v| ViewOutcome { id: v.id.clone(), ..ViewOutcome::default() }).collect();
    let mut warnings = Vec::new();
    let seen = look(input, &mut per_view, &mut warnings);
    let all: Vec<usize> = (0..input.views.len()).filter(|&i| seen.corners[i].is_some()).collect();
    let solved = match solve(input, &seen, &all, options) {
        Ok(s) => s,
        Err(refusal) => return Err(Box::new(Refused { refusal, per_view, warnings })),
    };
    warnings.extend(solved.warnings.iter().cloned());
    let check = check_residuals(&solved, options);
    if let Err(refusal) = check {
        fill_views(&solved, &seen, &mut per_view);
        return Err(Box::new(Refused { refusal, per_view, warnings }));
    }
    fill_views(&solved, &seen, &mut per_view);
    let mut calibration = match solved.calibration(&input.nominal) {
        Ok(c) => c,
        Err(refusal) => return Err(Box::new(Refused { refusal, per_view, warnings })),
    };
    calibration.covariance = Some(stated_covariance(&solved.solution));
    let parameters = parameters_of(&solved, &input.nominal);
    let uncertainty = working_uncertainty(&solved, &calibration);
    let validation = if options.validate { cross_validate(input, &seen, &all, options, &mut warnings) } else { None };
    Ok(SensorCalibrated {
        parameters,
        correlations: strong_correlations(&solved.solution),
        reprojection_rms_px: solved.reprojection_rms_px(),
        laser_rms_um: solved.laser_rms_um(),
        uncertainty,
        validation,
        per_view,
        warnings,
        start: solved.start,
        iterations: solved.solution.iterations,
        calibration,
    })
}

/// Corners in every LED image and stripes in every laser image, in parallel.
fn look(input: &CalibrationInput, per_view: &mut [ViewOutcome], warnings: &mut Vec<String>) -> Seen {
    let board = input.board;
    type Found = (Result<Vec<CornerSeen>, String>, Option<Result<Stripes, String>>);
    let found: Vec<Found> = input
        .views
        .par_iter()
        .map(|v| {
            let corners = find_checkerboard(&v.led, board.cols, board.rows)
                .map(|b| {
                    b.corners_px
                        .iter()
                        .enumerate()
                        .map(|(k, &pixel)| CornerSeen { target_mm: board.corner_mm(k), pixel })
                        .collect()
                })
                .map_err(|e| e.to_string());
            let stripes = v.laser.as_ref().map(|img| sheets::stripe_pixels(&input.nominal, img));
            (corners, stripes)
        })
        .collect();
    let mut seen = Seen { corners: Vec::new(), stripes: Vec::new() };
    for ((corners, stripes), outcome) in found.into_iter().zip(per_view.iter_mut()) {
        match corners {
            Ok(c) => seen.corners.push(Some(c)),
            Err(e) => {
                warnings.push(format!("view {}: board not found whole, view dropped: {e}", outcome.id));
                outcome.note = Some(format!("board not found whole: {e}"));
                seen.corners.push(None);
            }
        }
        match stripes {
            Some(Ok(s)) => seen.stripes.push(Some(s)),
            Some(Err(e)) => {
                warnings.push(format!("view {}: laser image not used: {e}", outcome.id));
                outcome.note.get_or_insert(format!("laser image not used: {e}"));
                seen.stripes.push(None);
            }
            None => seen.stripes.push(None),
        }
    }
    seen
}

/// A solve of a subset of the views.
struct Solved {
    solution: Solution,
    /// Input index of each model view.
    views: Vec<usize>,
    /// Laser views: input index.
    laser_views: Vec<usize>,
    start: &'static str,
    warnings: Vec<String>,
}

impl Solved {
    fn reprojection_rms_px(&self) -> f64 {
        let all: Vec<f64> =
            self.solution.corner_residuals.iter().flatten().map(|r| r[0] * r[0] + r[1] * r[1]).collect();
        (all.iter().sum::<f64>() / all.len().max(1) as f64).sqrt()
    }

    fn laser_rms_um(&self) -> [f64; 2] {
        std::array::from_fn(|k| {
            let all: Vec<f64> = self.solution.laser_residuals.iter().flat_map(|l| l[k].iter().copied()).collect();
            1000.0 * crate::numeric::rms(all)
        })
    }

    /// The calibration solved for, on the nominal file's serial.
    ///
    /// # Errors
    /// `not_determined` when the solved intrinsics are no camera (the solver accepts only
    /// steps that project, so this would be a defect, and it is said rather than hidden).
    fn calibration(&self, nominal: &SensorCalibration) -> Result<SensorCalibration, Refusal> {
        let mut calib =
            self.solution.model.calibration(nominal).ok_or_else(|| {
                refuse(RefusalKind::NotDetermined, "the solved intrinsics do not make a valid camera")
            })?;
        calib.warnings.clear();
        Ok(calib)
    }
}

// Long: the method's steps in order, each with its refusal; splitting it would scatter them.
fn solve(input: &CalibrationInput, seen: &Seen, views: &[usize], options: &SensorOptions) -> Result<Solved, Refusal> {
    if views.len() < MIN_VIEWS {
        return Err(refuse(
            RefusalKind::TooFewViews,
            format!(
                "{} of {} views show the whole board; the method needs at least {MIN_VIEWS} (better 10 or more, tilted 20-35° about different axes)",
                views.len(),
                input.views.len()
            ),
        ));
    }
    let corners: Vec<Vec<CornerSeen>> = views.iter().filter_map(|&i| seen.corners[i].clone()).collect();
    let mut warnings = Vec::new();
    // 1. Homographies and the closed form, else the nominal camera.
    let homographies: Vec<_> = corners
        .iter()
        .map(|c| {
            let target: Vec<Point2<f64>> = c.iter().map(|c| c.target_mm).collect();
            let pixels: Vec<Point2<f64>> = c.iter().map(|c| c.pixel).collect();
            zhang::homography(&target, &pixels)
        })
        .collect::<Option<Vec<_>>>()
        .ok_or_else(|| refuse(RefusalKind::NotDetermined, "a view's corners do not determine its homography"))?;
    let cam = &input.nominal.camera;
    let nominal = zhang::PinholeStart { fx: cam.fx, fy: cam.fy, cx: cam.cx, cy: cam.cy };
    let (start_k, start) = match zhang::zhang_intrinsics(&homographies, cam.width, cam.height) {
        Some(k) if plausible(&k, &nominal, cam.width, cam.height) => (k, "zhang"),
        other => {
            warnings.push(match other {
                Some(k) => format!(
                    "the closed form gave fx {:.0}, fy {:.0}, cx {:.1}, cy {:.1} px, far from the nominal camera: the bundle starts from the nominal one (the field is narrow, so the closed form is weakly determined)",
                    k.fx, k.fy, k.cx, k.cy
                ),
                None => "the closed form found no camera: the bundle starts from the nominal one".into(),
            });
            (nominal, "nominal")
        }
    };
    let poses: Vec<Isometry3<f64>> =
        homographies.iter().map(|h| zhang::pose_from_homography(h, &start_k)).collect::<Option<Vec<_>>>().ok_or_else(
            || refuse(RefusalKind::NotDetermined, "a view's pose cannot be recovered from its homography"),
        )?;
    check_tilts(&poses)?;
    // 2. The camera and the poses.
    let free: Vec<usize> = (0..if options.k3 { 9 } else { 8 }).collect();
    let start_model = Model {
        intrinsics: [start_k.fx, start_k.fy, start_k.cx, start_k.cy, 0.0, 0.0, 0.0, 0.0, 0.0],
        size: (cam.width, cam.height),
        poses,
        sheets: input.nominal.lasers,
    };
    let camera_only = Observed { corners: corners.clone(), laser: Vec::new() };
    let first = adjust(&start_model, &camera_only, free.clone(), false)
        .map_err(|e| refuse(RefusalKind::NotDetermined, e.to_string()))?;
    // 3. The sheets: a start from the laser views, then everything together.
    let laser_views: Vec<usize> = views.iter().copied().filter(|&i| seen.stripes[i].is_some()).collect();
    if laser_views.len() < MIN_LASER_VIEWS {
        return Err(refuse(
            RefusalKind::TooFewLaserViews,
            format!(
                "{} laser view(s) with the whole board and both lines; the laser sheets need at least {MIN_LASER_VIEWS}, at different tilts",
                laser_views.len()
            ),
        ));
    }
    let camera = first.model.camera().ok_or_else(|| refuse(RefusalKind::NotDetermined, "no camera"))?;
    let mut laser = Vec::new();
    let mut sheet_points: [Vec<Vec<Point3<f64>>>; 2] = [Vec::new(), Vec::new()];
    // Model view `view` is input view `i`; the laser views are those with stripes.
    for (view, i, pixels) in views.iter().enumerate().filter_map(|(view, &i)| Some((view, i, seen.stripes[i].clone()?)))
    {
        let offset = input.views[i].surface_offset_mm;
        for k in 0..2 {
            sheet_points[k].push(sheets::triangulate(&camera, &first.model.poses[view], offset, &pixels[k]));
        }
        laser.push(LaserSeen { view, pixels, surface_offset_mm: offset });
    }
    let mut start_sheets = input.nominal.lasers;
    for id in LaserId::BOTH {
        start_sheets[id.index()] = sheets::start_sheet(id, &sheet_points[id.index()]).map_err(|e| {
            let kind = match e {
                sheets::SheetError::Parallel { .. } => RefusalKind::LaserStripesParallel,
                sheets::SheetError::TooFewViews { .. } => RefusalKind::TooFewLaserViews,
                sheets::SheetError::Degenerate { .. } => RefusalKind::NotDetermined,
            };
            refuse(kind, e.to_string())
        })?;
    }
    let joint_start = Model { sheets: start_sheets, ..first.model.clone() };
    let observed = Observed { corners, laser };
    let solution =
        adjust(&joint_start, &observed, free, true).map_err(|e| refuse(RefusalKind::NotDetermined, e.to_string()))?;
    let outliers: usize = solution
        .corner_residuals
        .iter()
        .flatten()
        .filter(|r| (r[0] * r[0] + r[1] * r[1]).sqrt() > bundle::OUTLIER_SIGMAS * solution.sigma_px)
        .count();
    if outliers > 0 {
        warnings.push(format!(
            "{outliers} corner(s) lie beyond {} σ ({:.3} px) of the model and were weighted down",
            bundle::OUTLIER_SIGMAS,
            bundle::OUTLIER_SIGMAS * solution.sigma_px
        ));
    }
    Ok(Solved { solution, views: views.to_vec(), laser_views, start, warnings })
}

fn plausible(k: &zhang::PinholeStart, nominal: &zhang::PinholeStart, width: u32, height: u32) -> bool {
    let near = |a: f64, b: f64, rel: f64| (a / b - 1.0).abs() < rel;
    near(k.fx, nominal.fx, 0.1)
        && near(k.fy, nominal.fy, 0.1)
        && (k.cx - nominal.cx).abs() < 0.1 * f64::from(width)
        && (k.cy - nominal.cy).abs() < 0.1 * f64::from(height)
}

/// Refuses boards that all face the camera, or tilt about one axis only: then the focal
/// length and the distance trade against each other.
fn check_tilts(poses: &[Isometry3<f64>]) -> Result<(), Refusal> {
    // The board normal's lateral part (sin of the tilt, towards its azimuth) per view.
    let lateral: Vec<nalgebra::Vector2<f64>> = poses
        .iter()
        .map(|p| {
            let n = p.rotation * nalgebra::Vector3::z();
            nalgebra::Vector2::new(n.x, n.y)
        })
        .collect();
    let tilted = lateral.iter().filter(|l| l.norm() > MIN_TILT_DEG.to_radians().sin()).count();
    let scatter = lateral.iter().fold(Matrix2::zeros(), |a, l| a + l * l.transpose()) / lateral.len() as f64;
    let spread = scatter.symmetric_eigenvalues().min().max(0.0).sqrt().asin().to_degrees();
    if tilted < 2 || spread < 5.0 {
        return Err(refuse(
            RefusalKind::TooLittleTilt,
            format!(
                "{tilted} of {} views tilt the board beyond {MIN_TILT_DEG}° and the tilts spread {spread:.1}° about the least tilted axis (5° needed): focal length and distance cannot be told apart; tilt the board 20-35° about different axes",
                poses.len()
            ),
        ));
    }
    Ok(())
}

fn check_residuals(solved: &Solved, options: &SensorOptions) -> Result<(), Refusal> {
    let rms = solved.reprojection_rms_px();
    if rms > options.max_reprojection_rms_px {
        return Err(refuse(
            RefusalKind::ReprojectionResidualHigh,
            format!(
                "the corners lie {rms:.3} px RMS from the model (limit {} px): the board or the images are not what the model assumes",
                options.max_reprojection_rms_px
            ),
        ));
    }
    for (k, rms) in solved.laser_rms_um().iter().enumerate() {
        if *rms > options.max_laser_rms_um {
            return Err(refuse(
                RefusalKind::LaserResidualHigh,
                format!(
                    "the stripe points of laser line {} lie {rms:.1} µm RMS from its sheet (limit {} µm)",
                    LaserId::BOTH[k],
                    options.max_laser_rms_um
                ),
            ));
        }
    }
    Ok(())
}

fn fill_views(solved: &Solved, seen: &Seen, per_view: &mut [ViewOutcome]) {
    let s = &solved.solution;
    for (m, &i) in solved.views.iter().enumerate() {
        let r: Vec<f64> = s.corner_residuals[m].iter().map(|r| (r[0] * r[0] + r[1] * r[1]).sqrt()).collect();
        let v = &mut per_view[i];
        v.used = true;
        v.rms_px = Some(crate::numeric::rms(r.iter().copied()));
        v.max_px = Some(r.iter().copied().fold(0.0, f64::max));
        v.outliers = r.iter().filter(|&&d| d > bundle::OUTLIER_SIGMAS * s.sigma_px).count();
        if solved.laser_views.contains(&i) {
            v.laser_points = seen.stripes[i].as_ref().map(|p| [p[0].len(), p[1].len()]);
        }
    }
}

/// σ of a flat parameter of the solution's covariance.
fn sigma(s: &Solution, i: usize) -> f64 {
    s.covariance[(i, i)].max(0.0).sqrt()
}

fn parameters_of(solved: &Solved, nominal: &SensorCalibration) -> Vec<Parameter> {
    let s = &solved.solution;
    let m = &s.model;
    let mut out = Vec::new();
    for i in 0..9 {
        let k = s.layout.free_intrinsics.iter().position(|&f| f == i);
        out.push(Parameter {
            name: INTRINSIC_NAMES[i].into(),
            value: m.intrinsics[i],
            sigma: k.map_or(0.0, |k| sigma(s, k)),
            unit: INTRINSIC_UNITS[i],
        });
    }
    if let Some(start) = s.layout.sheets {
        for id in LaserId::BOTH {
            let j = start + 3 * id.index();
            let tilt = (s.covariance[(j, j)] + s.covariance[(j + 1, j + 1)]).max(0.0).sqrt();
            let sheet = &m.sheets[id.index()];
            out.push(Parameter {
                name: format!("laser_{id}_normal"),
                value: sheet.normal.angle(&nominal.laser(id).normal).to_degrees(),
                sigma: tilt.to_degrees(),
                unit: "deg from nominal",
            });
            out.push(Parameter {
                name: format!("laser_{id}_offset"),
                value: sheet.offset_mm,
                sigma: sigma(s, j + 2) * 1000.0,
                unit: "mm (sigma µm)",
            });
        }
    }
    out
}

fn strong_correlations(s: &Solution) -> Vec<(String, String, f64)> {
    let n = s.layout.free_intrinsics.len();
    let mut out = Vec::new();
    for i in 0..n {
        for j in i + 1..n {
            let rho = s.covariance[(i, j)] / (sigma(s, i) * sigma(s, j)).max(1e-300);
            if rho.abs() > 0.9 {
                let name = |k: usize| INTRINSIC_NAMES[s.layout.free_intrinsics[k]].to_string();
                out.push((name(i), name(j), rho));
            }
        }
    }
    out
}

/// The marginal covariance of the camera and the sheets (free intrinsics, then `[a, b, c]`
/// per sheet) and their central-difference steps.
fn camera_and_sheets(s: &Solution) -> (DMatrix<f64>, Vec<f64>) {
    let mut index: Vec<usize> = (0..s.layout.free_intrinsics.len()).collect();
    if let Some(start) = s.layout.sheets {
        index.extend(start..start + 6);
    }
    let steps = s.layout.steps();
    let cov = DMatrix::from_fn(index.len(), index.len(), |i, j| s.covariance[(index[i], index[j])]);
    (cov, index.iter().map(|&i| steps[i]).collect())
}

/// The covariance the calibrated file states: the camera's free intrinsics and, when solved
/// for, the sheets' increments (the tilts about [`crate::geometry::Plane::tilt_basis`] and the
/// offsets), the views' poses marginalised.
fn stated_covariance(s: &Solution) -> CalibCovariance {
    let mut parameters: Vec<CalibParameter> =
        s.layout.free_intrinsics.iter().map(|&i| CalibParameter::Intrinsic(i)).collect();
    if s.layout.sheets.is_some() {
        for id in LaserId::BOTH {
            parameters.extend([
                CalibParameter::SheetTilt(id, 0),
                CalibParameter::SheetTilt(id, 1),
                CalibParameter::SheetOffset(id),
            ]);
        }
    }
    let covariance = camera_and_sheets(s).0;
    // Exactly symmetric, so that it reads back as written.
    CalibCovariance { parameters, covariance: (&covariance + covariance.transpose()) / 2.0 }
}

/// The calibration moved by increments of its camera and sheets (in [`camera_and_sheets`]
/// order; the sheets' part may be left out).
fn stepped_calibration(base: &SensorCalibration, s: &Solution, delta: &[f64]) -> Option<SensorCalibration> {
    let mut model = s.model.clone();
    let n = s.layout.free_intrinsics.len();
    for (k, &i) in s.layout.free_intrinsics.iter().enumerate() {
        model.step_intrinsic(i, delta[k]);
    }
    if delta.len() >= n + 6 {
        model.step_sheet(0, &delta[n..n + 3]);
        model.step_sheet(1, &delta[n + 3..n + 6]);
    }
    model.calibration(base)
}

/// σ of the centres of `volume`'s holes measured through `calib`, the calibration of `s`.
fn hole_sigmas_um(s: &Solution, calib: &SensorCalibration, volume: &[holes::WorkingHole]) -> Vec<Option<f64>> {
    let (cov, steps) = camera_and_sheets(s);
    let step = |delta: &[f64]| stepped_calibration(calib, s, delta);
    holes::center_sigmas_um(calib, volume, &cov, &steps, &step)
}

fn working_uncertainty(solved: &Solved, calibration: &SensorCalibration) -> WorkingUncertainty {
    let s = &solved.solution;
    let volume = holes::working_volume(calibration);
    let holes: Vec<f64> = hole_sigmas_um(s, calibration, &volume).into_iter().flatten().collect();
    let projection = projection_sigmas_um(calibration, s);
    WorkingUncertainty {
        projection_um_rms: crate::numeric::rms(projection.iter().copied()),
        projection_um_max: projection.iter().copied().fold(0.0, f64::max),
        hole_center_um_rms: crate::numeric::rms(holes.iter().copied()),
        hole_center_um_max: holes.iter().copied().fold(0.0, f64::max),
    }
}

/// σ (µm at 100 mm) of the projection of points at 100 mm on a 5 x 5 grid over the image,
/// from the intrinsics' covariance.
fn projection_sigmas_um(calibration: &SensorCalibration, s: &Solution) -> Vec<f64> {
    let (cov, steps) = camera_and_sheets(s);
    let n = s.layout.free_intrinsics.len();
    let cam = &calibration.camera;
    // The camera stepped by plus and minus each intrinsic's step, once for the whole grid.
    let stepped: Vec<Option<(Camera, Camera)>> = (0..n)
        .map(|i| {
            let mut delta = vec![0.0; n];
            delta[i] = steps[i];
            let plus = stepped_calibration(calibration, s, &delta)?.camera;
            delta[i] = -steps[i];
            Some((plus, stepped_calibration(calibration, s, &delta)?.camera))
        })
        .collect();
    let mut out = Vec::new();
    for gu in 0..5 {
        for gv in 0..5 {
            let px = Point2::new(
                f64::from(cam.width - 1) * f64::from(gu) / 4.0,
                f64::from(cam.height - 1) * f64::from(gv) / 4.0,
            );
            let Some(ray) = cam.ray_in_sensor(px) else { continue };
            let point = Point3::from(ray * (100.0 / ray.z));
            let mut jac = DMatrix::<f64>::zeros(2, n);
            let mut ok = true;
            for (i, cameras) in stepped.iter().enumerate() {
                let (plus, minus) = match cameras {
                    Some((p, m)) => (p.project(&point), m.project(&point)),
                    None => (None, None),
                };
                match (plus, minus) {
                    (Some(p), Some(m)) => jac.set_column(i, &((p - m) / (2.0 * steps[i]))),
                    _ => ok = false,
                }
            }
            if ok {
                let c = &jac * cov.view((0, 0), (n, n)) * jac.transpose();
                out.push(c.trace().max(0.0).sqrt() * cam.mm_per_px_at(100.0) * 1000.0);
            }
        }
    }
    out
}

/// Calibrates the odd and the even views apart and compares their hole centres over the
/// working volume with what their uncertainties predict.
fn cross_validate(
    input: &CalibrationInput,
    seen: &Seen,
    views: &[usize],
    options: &SensorOptions,
    warnings: &mut Vec<String>,
) -> Option<Validation> {
    // Split target views and laser views each by parity, so both halves get laser views.
    let (laser, target): (Vec<usize>, Vec<usize>) = views.iter().partition(|&&i| seen.stripes[i].is_some());
    let half = |parity: usize| -> Vec<usize> {
        let mut v: Vec<usize> =
            target.iter().skip(parity).step_by(2).chain(laser.iter().skip(parity).step_by(2)).copied().collect();
        v.sort_unstable();
        v
    };
    let halves = [half(0), half(1)];
    let solved: Vec<Solved> = match halves.iter().map(|h| solve(input, seen, h, options)).collect::<Result<Vec<_>, _>>()
    {
        Ok(s) => s,
        Err(e) => {
            warnings.push(format!("no odd/even cross-validation: a half cannot be calibrated alone ({e})"));
            return None;
        }
    };
    let calibs: Vec<SensorCalibration> =
        match solved.iter().map(|s| s.calibration(&input.nominal)).collect::<Result<Vec<_>, _>>() {
            Ok(c) => c,
            Err(e) => {
                warnings.push(format!("no odd/even cross-validation: {e}"));
                return None;
            }
        };
    // The holes of the working volume as the first half sees them, measured by both.
    let volume = holes::working_volume(&calibs[0]);
    let sigmas: Vec<Vec<Option<f64>>> =
        solved.iter().zip(&calibs).map(|(s, c)| hole_sigmas_um(&s.solution, c, &volume)).collect();
    let errors = holes::center_errors_um(&calibs[0], &calibs[1]);
    let mut diffs = Vec::new();
    let mut predicted = Vec::new();
    for (k, e) in errors.iter().enumerate() {
        if let (Some(e), Some(sa), Some(sb)) = (e, sigmas[0][k], sigmas[1][k]) {
            diffs.push(e.norm());
            predicted.push((sa * sa + sb * sb).sqrt());
        }
    }
    if diffs.is_empty() {
        return None;
    }
    let (_, after) = holes::rigid_rms_um(&volume, &errors)?;
    let v = Validation {
        center_diff_um_rms: crate::numeric::rms(diffs.iter().copied()),
        center_diff_um_max: diffs.iter().copied().fold(0.0, f64::max),
        predicted_um_rms: crate::numeric::rms(predicted.iter().copied()),
        after_rigid_um_rms: after,
    };
    if v.center_diff_um_rms > 2.0 * v.predicted_um_rms {
        warnings.push(format!(
            "the odd and even views' calibrations differ by {:.2} µm RMS over the working volume, more than twice the {:.2} µm their uncertainties predict: the model does not fit the data (distortion model, a moved board, a bad view)",
            v.center_diff_um_rms, v.predicted_um_rms
        ));
    }
    Some(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refusal_kinds_have_stable_names() {
        let kinds = [
            RefusalKind::TooFewViews,
            RefusalKind::TooFewLaserViews,
            RefusalKind::TooLittleTilt,
            RefusalKind::LaserStripesParallel,
            RefusalKind::ReprojectionResidualHigh,
            RefusalKind::LaserResidualHigh,
            RefusalKind::NotDetermined,
        ];
        let names: std::collections::BTreeSet<&str> = kinds.iter().map(|k| k.name()).collect();
        assert_eq!(names.len(), kinds.len());
        assert_eq!(refuse(RefusalKind::TooLittleTilt, "x").to_string(), "too_little_tilt: x");
    }

    /// Corners that do not determine a homography (a view whose corners all lie on a line)
    /// leave the calibration undetermined: refused as `not_determined`, not solved.
    #[test]
    fn undetermined_data_are_refused_as_not_determined() {
        let calib =
            SensorCalibration::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("calib/sensor.toml"))
                .unwrap();
        let board = Board { cols: 9, rows: 7, square_mm: 2.0 };
        let view = |axis: [f64; 3], deg: f64| {
            let pose = Isometry3::from_parts(
                nalgebra::Translation3::new(-8.0, -6.0, 100.0),
                nalgebra::UnitQuaternion::from_axis_angle(
                    &nalgebra::Unit::new_normalize(nalgebra::Vector3::from(axis)),
                    deg.to_radians(),
                ),
            );
            (0..63)
                .map(|k| {
                    let t = board.corner_mm(k);
                    CornerSeen {
                        target_mm: t,
                        pixel: calib.camera.project(&(pose * Point3::new(t.x, t.y, 0.0))).unwrap(),
                    }
                })
                .collect::<Vec<_>>()
        };
        let mut corners: Vec<Option<Vec<CornerSeen>>> =
            [([1.0, 0.0, 0.0], 25.0), ([0.0, 1.0, 0.0], 25.0), ([1.0, 1.0, 0.0], -25.0), ([1.0, -1.0, 0.0], 30.0)]
                .iter()
                .map(|(a, d)| Some(view(*a, *d)))
                .collect();
        let mut collinear = view([1.0, 0.0, 0.0], 20.0);
        for c in &mut collinear {
            c.pixel.y = 500.0;
        }
        corners.push(Some(collinear));
        let seen = Seen { stripes: vec![None; corners.len()], corners };
        let input = CalibrationInput { name: "t".into(), nominal: calib.clone(), board, views: Vec::new() };
        let err = solve(&input, &seen, &[0, 1, 2, 3, 4], &SensorOptions::default()).err().unwrap();
        assert_eq!(err.kind, RefusalKind::NotDetermined, "{err}");
    }

    #[test]
    fn boards_that_face_the_camera_or_tilt_about_one_axis_are_refused() {
        let tilt = |axis: [f64; 3], deg: f64| {
            Isometry3::from_parts(
                nalgebra::Translation3::new(0.0, 0.0, 100.0),
                nalgebra::UnitQuaternion::from_axis_angle(
                    &nalgebra::Unit::new_normalize(nalgebra::Vector3::from(axis)),
                    deg.to_radians(),
                ),
            )
        };
        let facing = vec![tilt([1.0, 0.0, 0.0], 3.0); 6];
        assert_eq!(check_tilts(&facing).unwrap_err().kind, RefusalKind::TooLittleTilt);
        let one_axis: Vec<_> = [-30.0, -20.0, 20.0, 30.0, 25.0].iter().map(|&d| tilt([1.0, 0.0, 0.0], d)).collect();
        let err = check_tilts(&one_axis).unwrap_err();
        assert!(err.message.contains("spread 0.0°"), "{err}");
        let good: Vec<_> = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [1.0, -1.0, 0.0]]
            .iter()
            .map(|&a| tilt(a, 25.0))
            .collect();
        assert!(check_tilts(&good).is_ok());
    }
}
