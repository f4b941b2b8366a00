//! The measurement pipeline: a laser image, an LED image and the sensor calibration become
//! the hole in the sensor frame (centre, normal, diameter) with its diagnostics.
//!
//! Stages (`shared/spec/method.md`):
//! 1. laser stripes → sub-pixel centres → rays → points on the calibrated laser sheets;
//! 2. a first robust plane through all laser points, which predicts the hole's size and
//!    shape in the image;
//! 3. the hole in the LED image (blob analysis, FCCSP), then its top rim, sub-pixel;
//! 4. the surface plane from the laser points around the hole and outside it
//!    (robust total least squares, or the paper's `A X + B Y + C Z = 1`);
//! 5. the rim back-projected onto the plane, then the circle fitted in the plane's own
//!    coordinates (or the paper's conic on the X-Y projection);
//! 6. quality gates, and the consistency of the laser gap with the LED rim.

pub mod error;
pub mod overlay;
pub mod record;

use crate::calib::{LaserId, SensorCalibration};
use crate::geometry::Plane;
use crate::geometry::circle::{CircleFitOptions, fit_circle_robust};
use crate::geometry::conic::fit_ellipse_paper;
use crate::geometry::plane::{RobustPlaneOptions, fit_plane_paper, fit_plane_robust};
use crate::numeric::{median, median_of};
use crate::vision::Gray;
use crate::vision::hole::{Blob, fccsp_center, find_dark_blobs};
use crate::vision::laser::{LineRun, StripeOptions, StripePoint, background_level, keep_continuous, scan_stripe};
use crate::vision::rim::{RimEdgel, RimOptions, RimSearch, refine_along_normals, trace_rim};
pub use error::{ErrorKind, MeasureError, Seen, Stage};
use nalgebra::{Point2, Point3, Unit, Vector2, Vector3};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Which algorithm turns observations into the hole.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Robust total-least-squares plane and geometric circle fit in the plane (default).
    #[default]
    Robust,
    /// The reference paper: OLS plane `A X + B Y + C Z = 1`, conic on the X-Y projection.
    Paper,
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "robust" => Ok(Method::Robust),
            "paper" => Ok(Method::Paper),
            other => Err(format!("unknown method {other:?} (robust or paper)")),
        }
    }
}

impl Method {
    /// The name used in files and JSON.
    pub fn name(self) -> &'static str {
        match self {
            Method::Robust => "robust",
            Method::Paper => "paper",
        }
    }
}

/// Limits that turn a doubtful capture into a refusal with its reason.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QualityGates {
    /// Largest RMS of the laser points about the surface plane, µm.
    pub max_plane_rms_um: f64,
    /// Largest RMS of the rim points about the fitted circle, µm.
    pub max_circle_rms_um: f64,
    /// Smallest fraction of the rim (10° sectors) holding rim points used by the fit.
    pub min_rim_coverage: f64,
    /// Largest fraction of rim edgels whose outer side is clipped in the LED image.
    pub max_rim_clipped_fraction: f64,
    /// Smallest rim contrast (surface minus hole level), as a fraction of full scale.
    pub min_rim_contrast_fraction: f64,
    /// Deepest a laser stripe centre on the surface may lie inside the LED rim, px.
    pub max_gap_mismatch_px: f64,
    /// Fewest laser points per line on the surface plane.
    pub min_points_per_line: usize,
}

impl Default for QualityGates {
    fn default() -> Self {
        Self {
            max_plane_rms_um: 25.0,
            max_circle_rms_um: 25.0,
            min_rim_coverage: 0.6,
            max_rim_clipped_fraction: 0.25,
            min_rim_contrast_fraction: 0.06,
            max_gap_mismatch_px: 4.0,
            min_points_per_line: 30,
        }
    }
}

/// Options of one measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct MeasureOptions {
    /// The algorithm.
    pub method: Method,
    /// Where the hole is expected in the image, px; the principal point when `None`.
    pub expected_px: Option<Point2<f64>>,
    /// The nominal diameter, mm, when known (it narrows the blob filter).
    pub nominal_diameter_mm: Option<f64>,
    /// Quality gates.
    pub gates: QualityGates,
    /// Stripe detector options.
    pub stripe: StripeOptions,
    /// Rim tracer options.
    pub rim: RimOptions,
    /// Laser points farther from the rim than this factor times the rim radius are not used
    /// for the plane (the surface around the hole is what matters).
    pub plane_radius_factor: f64,
    /// Laser points closer to the rim than this (outside) are not used for the plane, px.
    pub rim_margin_px: f64,
}

impl Default for MeasureOptions {
    fn default() -> Self {
        Self {
            method: Method::Robust,
            expected_px: None,
            nominal_diameter_mm: None,
            gates: QualityGates::default(),
            stripe: StripeOptions::default(),
            rim: RimOptions::default(),
            plane_radius_factor: 3.5,
            rim_margin_px: 6.0,
        }
    }
}

/// Per-laser-line diagnostics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct LineDiagnostics {
    /// Stripe centres detected.
    pub points_detected: usize,
    /// Points used by the final plane fit.
    pub points_used: usize,
    /// Median peak level of the stripe, grey levels.
    pub peak_level_dn: f64,
    /// Clipped pixels in the detected stripe runs.
    pub clipped_px: usize,
    /// How deep inside the LED rim the deepest stripe centre on the surface plane lies, px
    /// (the ends of the line's gap over the hole must lie on the rim); `None` when the line
    /// does not cross the hole.
    pub gap_mismatch_px: Option<f64>,
}

/// Timings per stage, ms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Timings {
    /// Decoding both images (when the caller decoded them).
    pub decode_ms: f64,
    /// Stripe detection and triangulation.
    pub laser_ms: f64,
    /// Blob analysis and FCCSP.
    pub hole_ms: f64,
    /// Rim tracing.
    pub rim_ms: f64,
    /// Plane fits.
    pub plane_ms: f64,
    /// Back-projection and circle fit.
    pub fit_ms: f64,
    /// The whole measurement, decoding excluded.
    pub total_ms: f64,
}

/// What the measurement saw, for people and gates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Diagnostics {
    /// Laser line x.
    pub laser_x: LineDiagnostics,
    /// Laser line y.
    pub laser_y: LineDiagnostics,
    /// Clipped pixels in the whole laser image.
    pub laser_clipped_px: usize,
    /// RMS of the used laser points about the plane, µm.
    pub plane_rms_um: f64,
    /// Rays traced for the rim.
    pub rim_rays: usize,
    /// Rim edgels found.
    pub rim_points: usize,
    /// Rim edgels used by the fit.
    pub rim_points_used: usize,
    /// Fraction of the rim (10° sectors around the centre) holding used edgels.
    pub rim_coverage: f64,
    /// RMS of the used rim points about the circle (conic: about the rim), µm.
    pub fit_rms_um: f64,
    /// Median rim contrast in the LED image (surface minus inside), grey levels.
    pub rim_contrast_dn: f64,
    /// Fraction of rim edgels whose outer side is clipped.
    pub rim_clipped_fraction: f64,
    /// Full-scale level of the images (255 or 65535).
    pub full_scale_dn: f64,
    /// The hole in the image: centre of the fitted rim, px.
    pub hole_center_px: [f64; 2],
    /// Other hole-like blobs in the LED image, centroids px.
    pub other_holes_px: Vec<[f64; 2]>,
    /// Angle between the hole normal and the line of sight to its centre, deg.
    pub view_angle_deg: f64,
    /// Warnings (nothing refused, but worth a look).
    pub warnings: Vec<String>,
}

/// The hole in the sensor frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorHole {
    /// Centre of the top-rim circle, mm, sensor frame.
    pub center_in_sensor: Point3<f64>,
    /// Unit surface normal, out of the material towards the sensor.
    pub normal_in_sensor: Unit<Vector3<f64>>,
    /// Diameter of the top-rim circle, mm.
    pub diameter_mm: f64,
}

/// Observations kept for overlays and consistency checks.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Observations {
    /// Stripe centres per line, px; with a flag: used by the plane fit.
    pub laser_px: [Vec<(Point2<f64>, bool)>; 2],
    /// Rim edgels, px; with a flag: used by the fit.
    pub rim_px: Vec<(Point2<f64>, bool)>,
    /// The fitted rim projected into the image, px (closed polyline).
    pub fitted_rim_px: Vec<Point2<f64>>,
    /// The centre projected into the image, px.
    pub center_px: Option<Point2<f64>>,
}

/// A successful measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorMeasurement {
    /// The method used.
    pub method: Method,
    /// The hole.
    pub hole: SensorHole,
    /// The surface plane (normal towards the sensor).
    pub plane: Plane,
    /// Diagnostics.
    pub diagnostics: Diagnostics,
    /// Time per stage.
    pub timings: Timings,
    /// Observations in pixels.
    pub observations: Observations,
}

struct LineObservation {
    id: LaserId,
    points: Vec<Point3<f64>>,
    pixels: Vec<Point2<f64>>,
}

/// Measures one capture.
///
/// # Errors
/// A [`MeasureError`] naming the stage and the reason; quality gates included.
pub fn measure(
    calib: &SensorCalibration,
    laser: &Gray,
    led: &Gray,
    options: &MeasureOptions,
) -> Result<SensorMeasurement, MeasureError> {
    use crate::vision::ImageRole;
    let started = Instant::now();
    let cam = &calib.camera;
    laser.check_size(ImageRole::Laser, cam.width, cam.height)?;
    led.check_size(ImageRole::Led, cam.width, cam.height)?;
    let mut diag = Diagnostics { full_scale_dn: f64::from(laser.full_scale), ..Default::default() };
    let mut timings = Timings::default();

    // 1. Laser stripes.
    let t = Instant::now();
    let bg = background_level(laser);
    diag.laser_clipped_px = bg.clipped_pixels;
    let detect_level = bg.median
        + (options.stripe.min_peak_fraction * laser.full_scale).max(options.stripe.min_peak_sigmas * bg.sigma);
    if bg.max < detect_level {
        return Err(MeasureError::new(
            Stage::LaserLines,
            ErrorKind::LaserImageBlack,
            format!(
                "laser image is black: brightest pixel {:.0} DN, background {:.1} DN, a stripe needs {:.0} DN",
                bg.max, bg.median, detect_level
            ),
        ));
    }
    // Both scans first: a steep piece of one line (its arc on a hole's wall) also shows in
    // the other line's scan, and what both scans found belongs to neither line.
    let raw: Vec<Vec<StripePoint>> =
        LaserId::BOTH.iter().map(|&id| scan_stripe(laser, line_run(calib, id), &bg, &options.stripe)).collect();
    let raw = drop_shared_detections(raw);
    let mut lines = Vec::with_capacity(2);
    for (id, raw) in LaserId::BOTH.into_iter().zip(raw) {
        let run = line_run(calib, id);
        let stripe = keep_continuous(raw, run, options.stripe.continuity_px);
        let mut points = Vec::with_capacity(stripe.len());
        let mut pixels = Vec::with_capacity(stripe.len());
        let mut kept = Vec::with_capacity(stripe.len());
        for s in &stripe {
            if let Some(p) = cam.ray_in_sensor(s.pixel).and_then(|ray| calib.laser(id).intersect_ray(&ray)) {
                points.push(p);
                pixels.push(s.pixel);
                kept.push(*s);
            }
        }
        let (axis, along) = match run {
            LineRun::AlongU => ("columns", "rows"),
            LineRun::AlongV => ("rows", "columns"),
        };
        if points.len() < options.gates.min_points_per_line {
            return Err(MeasureError::new(
                Stage::LaserLines,
                ErrorKind::LaserLineMissing,
                format!(
                    "laser line {id} not found in the laser image: {} stripe centres in the {axis} scanned across {along} (at least {} needed above {:.0} DN)",
                    points.len(),
                    options.gates.min_points_per_line,
                    detect_level
                ),
            ));
        }
        let d = line_diag_mut(&mut diag, id);
        d.points_detected = points.len();
        d.peak_level_dn = median_of(kept.iter().map(|s| f64::from(s.peak)).collect());
        d.clipped_px = kept.iter().map(|s| usize::from(s.clipped)).sum();
        lines.push(LineObservation { id, points, pixels });
    }
    timings.laser_ms = ms(t);

    // 2. First plane: all laser points, robust.
    let t = Instant::now();
    let all_points: Vec<Point3<f64>> = lines.iter().flat_map(|l| l.points.iter().copied()).collect();
    let all_groups: Vec<usize> = lines.iter().flat_map(|l| std::iter::repeat_n(l.id.index(), l.points.len())).collect();
    let first_plane = fit_plane_robust(&all_points, Some(&all_groups), &RobustPlaneOptions::default())
        .ok_or_else(|| {
            MeasureError::new(
                Stage::SurfacePlane,
                ErrorKind::PlaneUndetermined,
                "the laser points of both lines are collinear: the surface plane is undetermined",
            )
        })?
        .plane
        .facing_origin();
    timings.plane_ms = ms(t);

    // 3. The hole in the LED image.
    let t = Instant::now();
    let expected_px = options.expected_px.unwrap_or(Point2::new(cam.cx, cam.cy));
    let (blob, search, others) = locate_hole(calib, led, &first_plane, expected_px, options)?;
    diag.other_holes_px = others.iter().map(|b| b.centroid_px).collect();
    timings.hole_ms = ms(t);

    let t = Instant::now();
    let trace = trace_rim(led, &search, &options.rim);
    diag.rim_rays = options.rim.rays;
    diag.rim_points = trace.edgels.len();
    timings.rim_ms = ms(t);
    if trace.rays_leaving_image * 20 > options.rim.rays {
        return Err(MeasureError::new(
            Stage::HoleLocation,
            ErrorKind::HoleCutByBorder,
            format!(
                "the hole near ({:.0}, {:.0}) px is cut by the LED image border: {} of {} rim rays leave the image",
                blob.centroid_px[0], blob.centroid_px[1], trace.rays_leaving_image, options.rim.rays
            ),
        ));
    }
    let edgels = trace.edgels;
    if edgels.len() * 2 < options.rim.rays {
        return Err(MeasureError::new(
            Stage::Rim,
            ErrorKind::RimCoverageLow,
            format!("top rim found on only {} of {} rays", edgels.len(), options.rim.rays),
        ));
    }
    diag.rim_contrast_dn = median_of(edgels.iter().map(|e| f64::from(e.outer_level - e.inner_level)).collect());
    diag.rim_clipped_fraction = edgels.iter().filter(|e| e.outer_clipped).count() as f64 / edgels.len() as f64;
    let rim = RimShape::new(search.inside_px, &edgels);

    // 4. Surface plane from the laser points around the hole.
    let t = Instant::now();
    let mut candidates: Vec<(usize, usize)> = Vec::new(); // (line index, point index)
    for (li, line) in lines.iter().enumerate() {
        for (pi, pixel) in line.pixels.iter().enumerate() {
            let (dist, r_rim) = rim.polar(pixel);
            if dist > r_rim + options.rim_margin_px && dist < r_rim * options.plane_radius_factor {
                candidates.push((li, pi));
            }
        }
    }
    let selected: Vec<Point3<f64>> = candidates.iter().map(|&(li, pi)| lines[li].points[pi]).collect();
    let selected_groups: Vec<usize> = candidates.iter().map(|&(li, _)| lines[li].id.index()).collect();
    let undetermined = |why: String| MeasureError::new(Stage::SurfacePlane, ErrorKind::PlaneUndetermined, why);
    let (plane, used) = match options.method {
        Method::Robust => {
            let fit = fit_plane_robust(&selected, Some(&selected_groups), &RobustPlaneOptions::default())
                .ok_or_else(|| undetermined("the laser points around the hole do not determine a plane".into()))?;
            (fit.plane, fit.inliers)
        }
        Method::Paper => {
            let plane =
                fit_plane_paper(&selected).ok_or_else(|| undetermined("the paper's plane fit is singular".into()))?;
            (plane, vec![true; selected.len()])
        }
    };
    let plane = plane.facing_origin();
    let mut used_per_line = [0usize; 2];
    let mut sum_sq = 0.0;
    let mut n_used = 0usize;
    let mut laser_px: [Vec<(Point2<f64>, bool)>; 2] = [Vec::new(), Vec::new()];
    for line in &lines {
        laser_px[line.id.index()] = line.pixels.iter().map(|p| (*p, false)).collect();
    }
    for (k, &(li, pi)) in candidates.iter().enumerate() {
        if used[k] {
            let id = lines[li].id;
            used_per_line[id.index()] += 1;
            sum_sq += plane.signed_distance(&lines[li].points[pi]).powi(2);
            n_used += 1;
            laser_px[id.index()][pi].1 = true;
        }
    }
    diag.plane_rms_um = 1000.0 * (sum_sq / n_used.max(1) as f64).sqrt();
    for id in LaserId::BOTH {
        line_diag_mut(&mut diag, id).points_used = used_per_line[id.index()];
    }
    // The plane must be the surface the hole is in: the laser points nearest to the rim
    // must lie on it. Otherwise the lines lie on different surfaces (a plate edge, a step),
    // and the fit found another one.
    let mut by_rim_distance: Vec<(f64, usize, usize)> = candidates
        .iter()
        .map(|&(li, pi)| {
            let (d, r) = rim.polar(&lines[li].pixels[pi]);
            (d - r, li, pi)
        })
        .collect();
    by_rim_distance.sort_by(|a, b| a.0.total_cmp(&b.0));
    let anchor_tol = (4.0 * diag.plane_rms_um / 1000.0).max(0.02);
    let nearest = &by_rim_distance[..by_rim_distance.len().min(20)];
    let on_plane =
        nearest.iter().filter(|(_, li, pi)| plane.signed_distance(&lines[*li].points[*pi]).abs() < anchor_tol).count();
    if on_plane * 2 < nearest.len() {
        let anchor = lines[nearest[0].1].id;
        return Err(undetermined(format!(
            "only laser line {anchor} lies on the surface around the hole: the laser points nearest to the rim are {:.0} µm off the plane of both lines",
            1000.0 * plane.signed_distance(&lines[nearest[0].1].points[nearest[0].2]).abs()
        )));
    }
    for id in LaserId::BOTH {
        if used_per_line[id.index()] < options.gates.min_points_per_line {
            let other = LaserId::BOTH[1 - id.index()];
            return Err(undetermined(format!(
                "only laser line {other} lies on the surface around the hole: line {id} has {} points on it (at least {} needed)",
                used_per_line[id.index()],
                options.gates.min_points_per_line
            )));
        }
    }
    timings.plane_ms += ms(t);

    // 5. Back-projection and fit.
    let t = Instant::now();
    let back_project = |edgels: &[RimEdgel]| -> (Vec<Point3<f64>>, Vec<Point2<f64>>) {
        edgels
            .iter()
            .filter_map(|e| cam.ray_in_sensor(e.pixel).and_then(|ray| plane.intersect_ray(&ray)).map(|p| (p, e.pixel)))
            .unzip()
    };
    let (mut rim_points, mut rim_pixels) = back_project(&edgels);
    let fit_failed = |why: &str| MeasureError::new(Stage::Fit, ErrorKind::FitFailed, why.to_string());
    let (mut hole, mut inliers, mut fit_rms_mm) = match options.method {
        Method::Robust => {
            fit_hole_robust(&plane, &rim_points).ok_or_else(|| fit_failed("the rim circle fit did not converge"))?
        }
        Method::Paper => {
            fit_hole_paper(&plane, &rim_points).ok_or_else(|| fit_failed("the rim conic is not an ellipse"))?
        }
    };
    if options.method == Method::Robust {
        // Second pass: the rim again, across the edge along the normals of the fitted rim,
        // then the circle again.
        let predicted = project_circle(calib, &plane, &hole, options.rim.refine_points);
        let refined = refine_along_normals(led, &predicted, 2.5, &options.rim);
        if refined.len() * 2 >= options.rim.refine_points {
            let (points, pixels) = back_project(&refined);
            if let Some(fit) = fit_hole_robust(&plane, &points) {
                (hole, inliers, fit_rms_mm) = fit;
                (rim_points, rim_pixels) = (points, pixels);
            }
        }
    }
    timings.fit_ms = ms(t);
    diag.rim_points_used = inliers.iter().filter(|k| **k).count();
    diag.fit_rms_um = fit_rms_mm * 1000.0;
    diag.rim_coverage = sector_coverage(&plane, &hole.center_in_sensor, &rim_points, &inliers);
    let line_of_sight = -hole.center_in_sensor.coords.normalize();
    diag.view_angle_deg = hole.normal_in_sensor.dot(&line_of_sight).clamp(-1.0, 1.0).acos().to_degrees();

    let observations = Observations {
        laser_px,
        rim_px: rim_pixels.iter().copied().zip(inliers.iter().copied()).collect(),
        fitted_rim_px: project_circle(calib, &plane, &hole, 180),
        center_px: cam.project(&hole.center_in_sensor),
    };
    if let Some(c) = observations.center_px {
        diag.hole_center_px = [c.x, c.y];
    }

    // 6. Consistency of the two images and quality gates.
    let fitted_rim =
        RimShape::from_polyline(observations.center_px.unwrap_or(search.inside_px), &observations.fitted_rim_px);
    let stripes: Vec<(LineRun, Vec<(f64, f64)>)> = lines
        .iter()
        .map(|l| {
            let run = line_run(calib, l.id);
            (run, on_plane_stripe(l, run, &plane, diag.plane_rms_um / 1000.0))
        })
        .collect();
    let reach = 3.0 * fitted_rim.radius_by_degree.iter().copied().fold(0.0, f64::max);
    let image_lines: Vec<Option<ImageLine>> =
        stripes.iter().map(|(run, pts)| ImageLine::fit(*run, pts, &fitted_rim.center, reach)).collect();
    for (k, line) in lines.iter().enumerate() {
        let mismatch = image_lines[k]
            .as_ref()
            .and_then(|il| gap_mismatch(&stripes[k].1, il, image_lines[1 - k].as_ref(), &fitted_rim));
        line_diag_mut(&mut diag, line.id).gap_mismatch_px = mismatch;
    }
    timings.total_ms = ms(started);
    check_gates(&diag, laser.full_scale, &options.gates)?;
    Ok(SensorMeasurement { method: options.method, hole, plane, diagnostics: diag, timings, observations })
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1000.0
}

fn line_diag_mut(diag: &mut Diagnostics, id: LaserId) -> &mut LineDiagnostics {
    match id {
        LaserId::X => &mut diag.laser_x,
        LaserId::Y => &mut diag.laser_y,
    }
}

/// Drops the stripe centres that both scans found (within 2 px of each other).
fn drop_shared_detections(raw: Vec<Vec<StripePoint>>) -> Vec<Vec<StripePoint>> {
    const CELL: f64 = 2.0;
    let key = |p: &Point2<f64>| ((p.x / CELL).floor() as i64, (p.y / CELL).floor() as i64);
    let cells: Vec<std::collections::HashSet<(i64, i64)>> =
        raw.iter().map(|l| l.iter().map(|s| key(&s.pixel)).collect()).collect();
    raw.into_iter()
        .enumerate()
        .map(|(k, line)| {
            line.into_iter()
                .filter(|s| {
                    let (cx, cy) = key(&s.pixel);
                    !cells
                        .iter()
                        .enumerate()
                        .any(|(j, c)| j != k && (-1..=1).any(|dx| (-1..=1).any(|dy| c.contains(&(cx + dx, cy + dy)))))
                })
                .collect()
        })
        .collect()
}

/// Along which image axis a laser line runs: the direction of the sheet's intersection
/// with a frontal plane, seen in the image.
pub fn line_run(calib: &SensorCalibration, id: LaserId) -> LineRun {
    let dir = calib.laser(id).normal.cross(&Vector3::z());
    if (dir.x * calib.camera.fx).abs() >= (dir.y * calib.camera.fy).abs() { LineRun::AlongU } else { LineRun::AlongV }
}

/// The rim as a polar function around a point inside it, for "inside / near the rim"
/// tests of pixels.
struct RimShape {
    center: Point2<f64>,
    /// Rim radius per 1° bin, px.
    radius_by_degree: Vec<f64>,
}

impl RimShape {
    fn new(center: Point2<f64>, edgels: &[RimEdgel]) -> Self {
        Self::from_polyline(center, &edgels.iter().map(|e| e.pixel).collect::<Vec<_>>())
    }

    fn from_polyline(center: Point2<f64>, points: &[Point2<f64>]) -> Self {
        let mut bins: Vec<Vec<f64>> = vec![Vec::new(); 360];
        for p in points {
            let d = p - center;
            let deg = (d.y.atan2(d.x).to_degrees().rem_euclid(360.0) as usize).min(359);
            bins[deg].push(d.norm());
        }
        let mut radius: Vec<f64> =
            bins.into_iter().map(|b| if b.is_empty() { f64::NAN } else { median_of(b) }).collect();
        // Fill empty bins from the nearest filled ones.
        let filled: Vec<usize> = (0..360).filter(|&i| radius[i].is_finite()).collect();
        if !filled.is_empty() {
            for i in 0..360 {
                if !radius[i].is_finite() {
                    let nearest = filled
                        .iter()
                        .min_by_key(|&&j| {
                            let d = (i as i64 - j as i64).rem_euclid(360);
                            d.min(360 - d)
                        })
                        .copied()
                        .unwrap_or(0);
                    radius[i] = radius[nearest];
                }
            }
        } else {
            radius.iter_mut().for_each(|r| *r = 0.0);
        }
        Self { center, radius_by_degree: radius }
    }

    /// Distance of a pixel from the centre, and the rim radius in its direction, px.
    fn polar(&self, pixel: &Point2<f64>) -> (f64, f64) {
        let d = pixel - self.center;
        let deg = d.y.atan2(d.x).to_degrees().rem_euclid(360.0);
        let i = (deg as usize).min(359);
        let j = (i + 1) % 360;
        let f = deg - i as f64;
        (d.norm(), self.radius_by_degree[i] * (1.0 - f) + self.radius_by_degree[j] * f)
    }
}

/// Finds the blob of the hole and sets up the rim search.
fn locate_hole(
    calib: &SensorCalibration,
    led: &Gray,
    plane: &Plane,
    expected_px: Point2<f64>,
    options: &MeasureOptions,
) -> Result<(Blob, RimSearch, Vec<Blob>), MeasureError> {
    let cam = &calib.camera;
    let clip = led.full_scale - 0.5;
    // Saturation of the whole image, from every fourth pixel.
    let sampled = led.data.len().div_ceil(4);
    let clipped = led.data.iter().step_by(4).filter(|&&v| v >= clip).count();
    if clipped * 2 > sampled {
        return Err(MeasureError::new(
            Stage::HoleLocation,
            ErrorKind::LedSaturated,
            format!(
                "LED image is saturated: {:.0} % of its pixels are at full scale, the rim has no usable contrast",
                100.0 * clipped as f64 / sampled as f64
            ),
        ));
    }
    // The hole's expected size in the image, from the plane at the expected position.
    let depth_mm = cam
        .ray_in_sensor(expected_px)
        .and_then(|ray| plane.intersect_ray(&ray))
        .map(|p| p.coords.norm())
        .unwrap_or(100.0);
    let px_per_mm = (cam.fx + cam.fy) / 2.0 / depth_mm;
    let (d_min, d_max) = match options.nominal_diameter_mm {
        Some(d) => (0.6 * d, 1.4 * d),
        None => (1.5, 40.0),
    };
    // A tilted hole shows an ellipse, with the wall crescent cut out of the dark part.
    let view_cos = plane.normal.dot(&-Vector3::z()).abs().max(0.3);
    let min_area = std::f64::consts::PI / 4.0 * (d_min * px_per_mm).powi(2) * view_cos * 0.35;
    let max_area = std::f64::consts::PI / 4.0 * (d_max * px_per_mm).powi(2) * 1.1;
    let analysis = find_dark_blobs(led, min_area * 0.5);
    let contrast = analysis.lit_level - analysis.dark_level;
    let mut holes: Vec<Blob> = analysis
        .blobs
        .iter()
        .filter(|b| b.area_px2 >= min_area && b.area_px2 <= max_area && b.aspect() >= 0.25 * view_cos)
        .cloned()
        .collect();
    if holes.is_empty() {
        let seen = analysis
            .blobs
            .iter()
            .take(3)
            .map(|b| format!("{:.0} px² at ({:.0}, {:.0})", b.area_px2, b.centroid_px[0], b.centroid_px[1]))
            .collect::<Vec<_>>()
            .join(", ");
        return Err(MeasureError::new(
            Stage::HoleLocation,
            ErrorKind::NoHole,
            format!(
                "no hole in the LED image: no dark blob of {:.0} to {:.0} px² (diameter {d_min:.1} to {d_max:.1} mm at {depth_mm:.1} mm){}",
                min_area,
                max_area,
                if seen.is_empty() { String::new() } else { format!("; blobs seen: {seen}") }
            ),
        ));
    }
    holes.sort_by(|a, b| (a.centroid() - expected_px).norm().total_cmp(&(b.centroid() - expected_px).norm()));
    let blob = holes.remove(0);
    if blob.touches_border {
        return Err(MeasureError::new(
            Stage::HoleLocation,
            ErrorKind::HoleCutByBorder,
            format!(
                "the hole at ({:.0}, {:.0}) px is cut by the LED image border (bounding box {:.0}..{:.0} x {:.0}..{:.0} px)",
                blob.centroid_px[0],
                blob.centroid_px[1],
                blob.bbox_px[0],
                blob.bbox_px[2],
                blob.bbox_px[1],
                blob.bbox_px[3]
            ),
        ));
    }
    let inside = fccsp_center(led, blob.bbox_px, analysis.threshold)
        .filter(|c| (c - blob.centroid()).norm() < blob.semi_axes_px[1])
        .unwrap_or_else(|| blob.centroid());
    // The lit level around this hole: a ring outside it.
    let ring_radius = blob.semi_axes_px[0] * 1.8 + 8.0;
    let mut ring: Vec<f64> = (0..96)
        .filter_map(|k| {
            let a = std::f64::consts::TAU * k as f64 / 96.0;
            led.sample(inside + Vector2::new(a.cos(), a.sin()) * ring_radius).map(f64::from)
        })
        .collect();
    let surface_level = if ring.len() >= 24 { median(&mut ring) as f32 } else { analysis.lit_level };
    let dark_level =
        led.sample(inside).unwrap_or(analysis.dark_level).min(analysis.dark_level.max(0.0) + 0.5 * contrast);
    if surface_level >= clip {
        return Err(MeasureError::new(
            Stage::HoleLocation,
            ErrorKind::LedSaturated,
            format!(
                "LED image is saturated around the hole: the surface is at full scale ({:.0} DN), the rim has no usable contrast",
                surface_level
            ),
        ));
    }
    let min_contrast = options.gates.min_rim_contrast_fraction as f32 * led.full_scale;
    if surface_level - dark_level < min_contrast {
        return Err(MeasureError::new(
            Stage::HoleLocation,
            ErrorKind::RimContrastLow,
            format!(
                "LED image: rim contrast {:.1} DN (surface {:.1}, hole {:.1}) is below {:.1} DN",
                surface_level - dark_level,
                surface_level,
                dark_level,
                min_contrast
            ),
        ));
    }
    let search = RimSearch {
        inside_px: inside,
        min_radius_px: 0.3 * blob.semi_axes_px[1],
        max_radius_px: 1.8 * blob.semi_axes_px[0] + 6.0,
        surface_level,
        dark_level,
    };
    Ok((blob, search, holes))
}

/// Robust method: circle in the plane's own coordinates.
fn fit_hole_robust(plane: &Plane, rim: &[Point3<f64>]) -> Option<(SensorHole, Vec<bool>, f64)> {
    let origin = plane.project(&Point3::from(plane.normal.into_inner() * plane.offset_mm));
    let (e1, e2) = plane.basis(&Vector3::x());
    let local: Vec<Point2<f64>> =
        rim.iter().map(|p| Point2::new((p - origin).dot(&e1), (p - origin).dot(&e2))).collect();
    let fit = fit_circle_robust(&local, &CircleFitOptions::default())?;
    let c = fit.circle.center;
    let center = origin + e1 * c.x + e2 * c.y;
    Some((
        SensorHole {
            center_in_sensor: center,
            normal_in_sensor: plane.normal,
            diameter_mm: 2.0 * fit.circle.radius_mm,
        },
        fit.inliers,
        fit.rms_mm,
    ))
}

/// The paper's method: conic on the X-Y projection, centre lifted onto the plane.
fn fit_hole_paper(plane: &Plane, rim: &[Point3<f64>]) -> Option<(SensorHole, Vec<bool>, f64)> {
    let xy: Vec<Point2<f64>> = rim.iter().map(|p| Point2::new(p.x, p.y)).collect();
    let ellipse = fit_ellipse_paper(&xy)?;
    let n = plane.normal;
    if n.z.abs() < 1e-9 {
        return None;
    }
    let (x0, y0) = (ellipse.center.x, ellipse.center.y);
    let z0 = (plane.offset_mm - n.x * x0 - n.y * y0) / n.z;
    let center = Point3::new(x0, y0, z0);
    // The residual of each rim point about the circle of that centre and diameter, in 3D.
    let r = ellipse.semi_major;
    let rms = (rim.iter().map(|p| ((p - center).norm() - r).powi(2)).sum::<f64>() / rim.len() as f64).sqrt();
    Some((
        SensorHole { center_in_sensor: center, normal_in_sensor: plane.normal, diameter_mm: 2.0 * r },
        vec![true; rim.len()],
        rms,
    ))
}

/// Fraction of 10° sectors around the centre (in the plane) holding at least one used point.
fn sector_coverage(plane: &Plane, center: &Point3<f64>, rim: &[Point3<f64>], used: &[bool]) -> f64 {
    let (e1, e2) = plane.basis(&Vector3::x());
    let mut sectors = [false; 36];
    for (p, _) in rim.iter().zip(used).filter(|(_, u)| **u) {
        let d = p - center;
        let a = d.dot(&e2).atan2(d.dot(&e1)).to_degrees().rem_euclid(360.0);
        sectors[((a / 10.0) as usize).min(35)] = true;
    }
    sectors.iter().filter(|s| **s).count() as f64 / 36.0
}

/// The fitted rim circle projected into the image, at `points` angles.
fn project_circle(calib: &SensorCalibration, plane: &Plane, hole: &SensorHole, points: usize) -> Vec<Point2<f64>> {
    let (e1, e2) = plane.basis(&Vector3::x());
    let r = hole.diameter_mm / 2.0;
    (0..points)
        .filter_map(|k| {
            let a = std::f64::consts::TAU * k as f64 / points as f64;
            calib.camera.project(&(hole.center_in_sensor + (e1 * a.cos() + e2 * a.sin()) * r))
        })
        .collect()
}

/// A laser line near the hole as a straight line in the image: `across = mc + slope (along - ma)`.
#[derive(Debug, Clone, Copy)]
struct ImageLine {
    run: LineRun,
    ma: f64,
    mc: f64,
    slope: f64,
}

impl ImageLine {
    fn split(run: LineRun, p: &Point2<f64>) -> (f64, f64) {
        match run {
            LineRun::AlongU => (p.x, p.y),
            LineRun::AlongV => (p.y, p.x),
        }
    }

    fn distance(&self, p: &Point2<f64>) -> f64 {
        let (a, c) = Self::split(self.run, p);
        (c - self.mc - self.slope * (a - self.ma)).abs() / (1.0 + self.slope * self.slope).sqrt()
    }

    fn point_at(&self, along: f64) -> Point2<f64> {
        let across = self.mc + self.slope * (along - self.ma);
        match self.run {
            LineRun::AlongU => Point2::new(along, across),
            LineRun::AlongV => Point2::new(across, along),
        }
    }

    /// Least-squares line through the points within `reach` px of `center`.
    fn fit(run: LineRun, points: &[(f64, f64)], center: &Point2<f64>, reach: f64) -> Option<Self> {
        let (ca, cc) = Self::split(run, center);
        let near: Vec<(f64, f64)> =
            points.iter().copied().filter(|(a, c)| (a - ca).abs() < reach && (c - cc).abs() < reach).collect();
        if near.len() < 10 {
            return None;
        }
        let n = near.len() as f64;
        let (ma, mc) = near.iter().fold((0.0, 0.0), |(sa, sc), (a, c)| (sa + a / n, sc + c / n));
        let (saa, sac) =
            near.iter().fold((0.0, 0.0), |(saa, sac), (a, c)| (saa + (a - ma).powi(2), sac + (a - ma) * (c - mc)));
        (saa > 0.0).then(|| Self { run, ma, mc, slope: sac / saa })
    }
}

/// The on-plane stripe centres of a line, as (along, across) in its scan coordinates.
fn on_plane_stripe(line: &LineObservation, run: LineRun, plane: &Plane, plane_rms_mm: f64) -> Vec<(f64, f64)> {
    let on_plane_tol = (4.0 * plane_rms_mm).max(0.02);
    line.points
        .iter()
        .zip(&line.pixels)
        .filter(|(p, _)| plane.signed_distance(p).abs() < on_plane_tol)
        .map(|(_, px)| ImageLine::split(run, px))
        .collect()
}

/// Where a laser line crosses the hole, its stripe on the surface must stop at the rim seen
/// in the LED image: no stripe centre on the surface plane can lie inside the hole. Returns
/// how deep inside the LED rim the deepest on-plane stripe centre lies, px (0 when none),
/// or `None` when the line does not cross the hole. A robot that moved between the shots
/// shifts the LED rim against the laser gap, and one end of the gap then lies inside it.
/// (Stripe centres on the inner wall within the plane tolerance lie within a pixel of the
/// rim; where the two stripes cross, near the other line, nothing is judged.)
fn gap_mismatch(on_plane: &[(f64, f64)], line: &ImageLine, other: Option<&ImageLine>, rim: &RimShape) -> Option<f64> {
    let r_max = rim.radius_by_degree.iter().copied().fold(0.0, f64::max);
    let (ca, _) = ImageLine::split(line.run, &rim.center);
    // Does the predicted line pass through the LED rim over more than 8 px?
    let mut a = ca - 1.2 * r_max;
    let mut inside_len = 0.0;
    while a <= ca + 1.2 * r_max {
        let (d, r) = rim.polar(&line.point_at(a));
        if d < r {
            inside_len += 0.25;
        }
        a += 0.25;
    }
    if inside_len < 8.0 {
        return None;
    }
    let unsplit = |(a, c): (f64, f64)| match line.run {
        LineRun::AlongU => Point2::new(a, c),
        LineRun::AlongV => Point2::new(c, a),
    };
    // Where the two stripes cross, neither is resolved: no judgement within 12 px of the other.
    Some(
        on_plane
            .iter()
            .filter(|&&ac| other.is_none_or(|o| o.distance(&unsplit(ac)) > 12.0))
            .map(|&ac| {
                let (d, r) = rim.polar(&unsplit(ac));
                (r - d).max(0.0)
            })
            .fold(0.0, f64::max),
    )
}

fn check_gates(diag: &Diagnostics, full_scale: f32, gates: &QualityGates) -> Result<(), MeasureError> {
    let gate = |kind, message: String| Err(MeasureError::new(Stage::QualityGate, kind, message));
    for (id, line) in [(LaserId::X, &diag.laser_x), (LaserId::Y, &diag.laser_y)] {
        if let Some(m) = line.gap_mismatch_px {
            if m > gates.max_gap_mismatch_px {
                return Err(MeasureError::new(
                    Stage::Consistency,
                    ErrorKind::RobotMoved,
                    format!(
                        "laser line {id} lies on the surface {m:.1} px inside the hole's rim seen in the LED image (at most {:.1} px): the robot moved between the shots",
                        gates.max_gap_mismatch_px
                    ),
                ));
            }
        }
    }
    if diag.plane_rms_um > gates.max_plane_rms_um {
        return gate(
            ErrorKind::PlaneResidualHigh,
            format!(
                "laser points scatter {:.1} µm RMS about the surface plane (at most {:.1} µm)",
                diag.plane_rms_um, gates.max_plane_rms_um
            ),
        );
    }
    if diag.rim_clipped_fraction > gates.max_rim_clipped_fraction {
        return gate(
            ErrorKind::RimClipped,
            format!(
                "LED image: {:.0} % of the rim is clipped on its lit side (at most {:.0} %)",
                100.0 * diag.rim_clipped_fraction,
                100.0 * gates.max_rim_clipped_fraction
            ),
        );
    }
    if diag.rim_contrast_dn < gates.min_rim_contrast_fraction * f64::from(full_scale) {
        return gate(
            ErrorKind::RimContrastLow,
            format!(
                "LED image: rim contrast {:.1} DN is below {:.1} DN",
                diag.rim_contrast_dn,
                gates.min_rim_contrast_fraction * f64::from(full_scale)
            ),
        );
    }
    if diag.rim_coverage < gates.min_rim_coverage {
        return gate(
            ErrorKind::RimCoverageLow,
            format!(
                "the rim points used cover {:.0} % of the rim (at least {:.0} %)",
                100.0 * diag.rim_coverage,
                100.0 * gates.min_rim_coverage
            ),
        );
    }
    if diag.fit_rms_um > gates.max_circle_rms_um {
        return gate(
            ErrorKind::CircleResidualHigh,
            format!(
                "rim points scatter {:.1} µm RMS about the fitted circle (at most {:.1} µm)",
                diag.fit_rms_um, gates.max_circle_rms_um
            ),
        );
    }
    Ok(())
}
