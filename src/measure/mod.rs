//! The measurement pipeline: a laser image, an LED image and the sensor calibration become
//! the hole in the sensor frame (centre, normal, diameter) with its diagnostics.
//!
//! Stages (`shared/spec/method.md`), one file each, each a function from the typed results
//! of the stages before it to its own (so that a stage can be tested, timed and replaced on
//! its own); [`measure`] composes them and times each:
//! 1. [`laser_stage`]: laser stripes → sub-pixel centres → rays → points on the calibrated
//!    laser sheets ([`LaserLines`]);
//! 2. [`plane_stage`]: a first robust plane through all laser points ([`FirstPlane`]),
//!    which predicts the hole's size and shape in the image;
//! 3. [`hole_stage`]: the hole in the LED image (blob analysis, FCCSP) and where to search
//!    its rim ([`HoleCandidate`]); [`rim_stage`]: its top rim, sub-pixel ([`TopRim`]);
//! 4. [`plane_stage`]: the surface plane from the laser points around the hole and outside
//!    it (robust total least squares, or the paper's `A X + B Y + C Z = 1`)
//!    ([`SurfacePlane`]);
//! 5. [`fit_stage`]: the rim back-projected onto the plane, then the circle fitted in the
//!    plane's own coordinates (or the paper's conic on the X-Y projection), and a second rim
//!    pass along the fitted rim's normals ([`FittedHole`]);
//! 6. [`gates`]: the quality gates; [`consistency`]: the laser gap against the LED rim.
//!
//! A refusal carries what was seen up to the failing stage ([`MeasureError::seen`]), so
//! that it can be drawn ([`overlay::draw_refusal`]).

pub mod consistency;
pub mod error;
pub mod fit_stage;
pub mod gates;
pub mod hole_stage;
pub mod laser_stage;
pub mod overlay;
pub mod plane_stage;
pub mod reaim;
pub mod record;
pub mod rim_stage;
pub mod uncertainty;

use crate::calib::{LaserId, SensorCalibration};
use crate::geometry::Plane;
use crate::vision::laser::StripeOptions;
use crate::vision::rim::RimOptions;
use crate::vision::{Gray, ImageRole};
pub use error::{ErrorKind, MeasureError, Seen, Stage};
pub use fit_stage::FittedHole;
pub use hole_stage::HoleCandidate;
pub use laser_stage::{LaserLine, LaserLines, line_run};
use nalgebra::{Point2, Point3, Unit, Vector3};
pub use plane_stage::{FirstPlane, SurfacePlane};
pub use reaim::ReAim;
pub use rim_stage::{RimShape, TopRim};
use std::time::Instant;
pub use uncertainty::{HoleUncertainty, UncertaintyBudget};

/// Which algorithm turns observations into the hole.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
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

/// Limits that turn a doubtful capture into a refusal with its reason (the settings file's
/// `[gates]` table is its wire form, `settings::GatesFile`).
#[derive(Debug, Clone, Copy, PartialEq)]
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
#[derive(Debug, Clone, PartialEq, Default)]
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
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Timings {
    /// Decoding both images (when the caller decoded them).
    pub decode_ms: f64,
    /// Stripe detection and triangulation.
    pub laser_ms: f64,
    /// Blob analysis and FCCSP.
    pub hole_ms: f64,
    /// Rim tracing, and the bore on the first plane where the wall hides the top rim.
    pub rim_ms: f64,
    /// Plane fits.
    pub plane_ms: f64,
    /// Back-projection and circle fit.
    pub fit_ms: f64,
    /// The uncertainty's propagation.
    pub uncertainty_ms: f64,
    /// The whole measurement, decoding excluded.
    pub total_ms: f64,
}

/// What the measurement saw, for people and gates.
#[derive(Debug, Clone, PartialEq, Default)]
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
    /// Rays of the first pass that found the rim (the outline of the see-through region).
    pub rim_points: usize,
    /// Rim edgels used by the fit.
    pub rim_points_used: usize,
    /// Fraction of the rim (10° sectors around the centre) holding used edgels.
    pub rim_coverage: f64,
    /// Fraction of the rim (10° sectors) where the edge traced lies off the rim fitted to it as
    /// a whole: not the rim, which something on the surface (a dark film, dirt) hides there.
    pub rim_hidden_fraction: f64,
    /// The largest offset of such a sector from the fitted rim, µm (outside positive).
    pub rim_hidden_offset_um: f64,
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
    /// Stripe centres per line (index [`LaserId::index`]), px; with a flag: used by the
    /// surface plane fit (all `false` before that fit).
    pub laser_px: [Vec<(Point2<f64>, bool)>; 2],
    /// Rim edgels, px; with a flag: used by the fit (all `false` before the fit).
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
    /// The hole's standard uncertainty, with its sources.
    pub uncertainty: UncertaintyBudget,
    /// Where the sensor would see the hole best.
    pub reaim: ReAim,
    /// Diagnostics.
    pub diagnostics: Diagnostics,
    /// Time per stage.
    pub timings: Timings,
    /// Observations in pixels.
    pub observations: Observations,
}

/// Measures one capture: the stages of the module documentation, in order, each timed.
///
/// `laser` and `led` are the two images of the capture, grey levels, in the calibration's
/// image size; the result is in the sensor frame, mm.
///
/// # Errors
/// A [`MeasureError`] naming the stage and the reason, quality gates included; past the
/// size checks it carries what was seen up to the failing stage ([`MeasureError::seen`]).
pub fn measure(
    calib: &SensorCalibration,
    laser: &Gray,
    led: &Gray,
    options: &MeasureOptions,
) -> Result<SensorMeasurement, MeasureError> {
    let started = Instant::now();
    let cam = &calib.camera;
    check_sizes(cam, laser, led)?;
    let mut seen = Seen::new(laser.full_scale);

    // 1. Laser stripes → points on the laser sheets.
    let (lines, laser_ms) = timed(|| laser_stage::find_laser_lines(calib, laser, &options.stripe));
    let lines = lines.map_err(|e| seen.refusal(e))?;
    seen.note_laser_lines(&lines);
    lines.check_points_per_line(options.gates.min_points_per_line).map_err(|e| seen.refusal(e))?;

    // 2. First plane: all laser points, robust.
    let (first, first_plane_ms) = timed(|| plane_stage::fit_first_plane(&lines));
    let first = first.map_err(|e| seen.refusal(e))?;

    // 3. The hole in the LED image, then its top rim.
    let expected_px = options.expected_px.unwrap_or(Point2::new(cam.cx, cam.cy));
    let (hole, hole_ms) = timed(|| hole_stage::locate_hole(calib, led, &first.plane, expected_px, options));
    let hole = hole.map_err(|e| seen.refusal(e))?;
    seen.note_hole(&hole, calib, &first.plane);
    let (rim, rim_ms) = timed(|| rim_stage::trace_top_rim(led, &hole, &options.rim));
    seen.note_rim(&rim);
    rim.check(&hole).map_err(|e| seen.refusal(e))?;
    seen.note_rim_levels(&rim);
    // Where a wall hides the top rim from the tracer, the shape is the top rim of the bore
    // fitted on the first plane.
    let (rim_shape, shape_ms) =
        timed(|| fit_stage::top_rim_shape(calib, &first.plane, &rim).unwrap_or_else(|| rim.shape(&hole)));

    // 4. Surface plane from the laser points around the hole.
    let (surface, surface_ms) = timed(|| plane_stage::fit_surface_plane(&lines, &rim_shape, options));
    let surface = surface.map_err(|e| seen.refusal(e))?;
    seen.note_surface_plane(&surface);
    surface.check_on_surface(&lines, &rim_shape, options.gates.min_points_per_line).map_err(|e| seen.refusal(e))?;

    // 5. Back-projection and fit.
    let (fitted, fit_ms) = timed(|| fit_stage::fit_hole(calib, led, &surface.plane, &rim, options));
    let fitted = fitted.map_err(|e| seen.refusal(e))?;
    seen.note_fit(&fitted);
    let reaim = reaim::re_aim(calib, &fitted.hole.center_in_sensor, &fitted.hole.normal_in_sensor);
    seen.reaim = Some(reaim);
    let ((uncertainty, warnings), uncertainty_ms) =
        timed(|| uncertainty::hole_uncertainty(calib, &lines, &surface, &fitted));
    seen.diagnostics.warnings.extend(warnings);

    // 6. The quality gates, then the consistency of the two images.
    let fitted_rim = RimShape::from_polyline(fitted.center_px.unwrap_or(hole.search.inside_px), &fitted.fitted_rim_px);
    seen.note_gap_mismatches(consistency::gap_mismatches(&lines, &surface, &fitted_rim));
    let timings = Timings {
        decode_ms: 0.0,
        laser_ms,
        hole_ms,
        rim_ms: rim_ms + shape_ms,
        plane_ms: first_plane_ms + surface_ms,
        fit_ms,
        uncertainty_ms,
        total_ms: ms(started),
    };
    // Gates first: a rim a film hides disagrees with the laser gap too; it is refused for its rim.
    gates::check_quality_gates(&seen.diagnostics, &options.gates)
        .and_then(|()| consistency::check_gap_mismatches(&seen.diagnostics, &options.gates))
        .map_err(|e| seen.refusal(e))?;
    let Seen { diagnostics, observations, .. } = seen;
    Ok(SensorMeasurement {
        method: options.method,
        hole: fitted.hole,
        plane: surface.plane,
        uncertainty,
        reaim,
        diagnostics,
        timings,
        observations,
    })
}

/// Refuses a laser or LED image whose size differs from the camera's.
///
/// # Errors
/// A [`MeasureError`] of [`Stage::Decode`] ([`ErrorKind::SizeMismatch`]) naming the image.
pub fn check_sizes(camera: &crate::geometry::Camera, laser: &Gray, led: &Gray) -> Result<(), MeasureError> {
    laser.check_size(ImageRole::Laser, camera.width, camera.height)?;
    led.check_size(ImageRole::Led, camera.width, camera.height)?;
    Ok(())
}

/// Runs `f` and returns its result with its duration, ms.
fn timed<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let t = Instant::now();
    let out = f();
    (out, ms(t))
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1000.0
}

/// How the result of each stage enters the diagnostics and observations: what a refusal
/// carries, and what a measurement returns.
impl Seen {
    fn new(full_scale: f32) -> Self {
        Self {
            diagnostics: Diagnostics { full_scale_dn: f64::from(full_scale), ..Default::default() },
            observations: Observations::default(),
            reaim: None,
        }
    }

    /// `e` with a copy of what was seen so far.
    fn refusal(&self, e: MeasureError) -> MeasureError {
        let mut e = e.with_seen(self.diagnostics.clone(), self.observations.clone());
        if let Some(seen) = e.seen.as_mut() {
            seen.reaim = self.reaim;
        }
        e
    }

    fn line_mut(&mut self, id: LaserId) -> &mut LineDiagnostics {
        match id {
            LaserId::X => &mut self.diagnostics.laser_x,
            LaserId::Y => &mut self.diagnostics.laser_y,
        }
    }

    fn note_laser_lines(&mut self, lines: &LaserLines) {
        self.diagnostics.laser_clipped_px = lines.image_clipped_px;
        for line in &lines.lines {
            let d = self.line_mut(line.id);
            d.points_detected = line.pixels.len();
            d.peak_level_dn = line.peak_level_dn;
            d.clipped_px = line.clipped_px;
            self.observations.laser_px[line.id.index()] = line.pixels.iter().map(|p| (*p, false)).collect();
        }
    }

    /// The other blobs, and a first re-aim hint: the blob's centre on the first plane.
    fn note_hole(&mut self, hole: &HoleCandidate, calib: &SensorCalibration, first_plane: &Plane) {
        self.diagnostics.other_holes_px = hole.other_holes.iter().map(|b| b.centroid_px).collect();
        let [u, v] = hole.blob.centroid_px;
        let center = calib.camera.ray_in_sensor(Point2::new(u, v)).and_then(|ray| first_plane.intersect_ray(&ray));
        self.reaim = center.map(|c| reaim::re_aim(calib, &c, &first_plane.normal));
    }

    fn note_rim(&mut self, rim: &TopRim) {
        self.diagnostics.rim_rays = rim.rays;
        self.diagnostics.rim_points = rim.outline().count();
        self.observations.rim_px = rim.edgels.iter().map(|e| (e.pixel, false)).collect();
    }

    fn note_rim_levels(&mut self, rim: &TopRim) {
        self.diagnostics.rim_contrast_dn = rim.contrast_dn();
        self.diagnostics.rim_clipped_fraction = rim.clipped_fraction();
    }

    fn note_surface_plane(&mut self, surface: &SurfacePlane) {
        self.diagnostics.plane_rms_um = surface.rms_um;
        for id in LaserId::BOTH {
            self.line_mut(id).points_used = surface.points_used[id.index()];
            for (px, used) in self.observations.laser_px[id.index()].iter_mut().zip(&surface.used[id.index()]) {
                px.1 = *used;
            }
        }
    }

    fn note_fit(&mut self, fitted: &FittedHole) {
        let d = &mut self.diagnostics;
        d.rim_points_used = fitted.inliers.iter().filter(|k| **k).count();
        d.fit_rms_um = fitted.rms_mm * 1000.0;
        d.rim_coverage = fitted.rim_coverage;
        d.rim_hidden_fraction = fitted.rim_hidden_fraction;
        d.rim_hidden_offset_um = fitted.rim_hidden_offset_um;
        d.view_angle_deg = fitted.view_angle_deg;
        let o = &mut self.observations;
        o.rim_px = fitted.rim_px.iter().copied().zip(fitted.inliers.iter().copied()).collect();
        o.fitted_rim_px.clone_from(&fitted.fitted_rim_px);
        o.center_px = fitted.center_px;
        if let Some(c) = fitted.center_px {
            d.hole_center_px = [c.x, c.y];
        }
    }

    fn note_gap_mismatches(&mut self, mismatch_px: [Option<f64>; 2]) {
        for id in LaserId::BOTH {
            self.line_mut(id).gap_mismatch_px = mismatch_px[id.index()];
        }
    }
}

#[cfg(test)]
mod test_support;

#[cfg(test)]
mod tests {
    use super::*;
    use test_support::{calib, moved, taught, taught_center_in_sensor};

    #[test]
    fn the_taught_case_measures_through_every_stage() {
        let m = measure(calib(), &taught().laser, &taught().led, &MeasureOptions::default()).unwrap();
        assert!((m.hole.center_in_sensor - taught_center_in_sensor()).norm() < 0.002);
        assert!((m.hole.diameter_mm - 8.0).abs() < 0.002);
        let t = &m.timings;
        assert!(t.laser_ms > 0.0 && t.hole_ms > 0.0 && t.rim_ms > 0.0 && t.plane_ms > 0.0 && t.fit_ms > 0.0);
        assert!(t.total_ms >= t.laser_ms + t.hole_ms + t.rim_ms + t.plane_ms + t.fit_ms);
        let o = &m.observations;
        assert!(o.laser_px.iter().all(|l| l.iter().any(|(_, used)| *used)));
        assert_eq!(m.diagnostics.laser_x.points_used, o.laser_px[0].iter().filter(|(_, used)| *used).count());
        assert_eq!(m.diagnostics.rim_points_used, o.rim_px.iter().filter(|(_, used)| *used).count());
    }

    #[test]
    fn a_late_refusal_carries_what_was_seen_and_can_be_drawn() {
        // The robot moved between the shots: refused by the last check, after the fit.
        let (laser, led) = (&moved().laser, &moved().led);
        let err = measure(calib(), laser, led, &MeasureOptions::default()).unwrap_err();
        assert_eq!((err.stage, err.kind), (Stage::Consistency, ErrorKind::RobotMoved));
        let seen = err.seen.as_deref().expect("a refusal after decoding carries what was seen");
        let o = &seen.observations;
        assert!(o.laser_px.iter().all(|l| l.len() > 100 && l.iter().any(|(_, used)| *used)));
        assert!(o.rim_px.len() > 300 && o.fitted_rim_px.len() == 180 && o.center_px.is_some());
        let d = &seen.diagnostics;
        assert!(d.plane_rms_um > 0.0 && d.fit_rms_um > 0.0 && d.rim_coverage > 0.9);
        // The hole was located and fitted: the re-aim hint is the fitted hole's.
        let reaim = seen.reaim.expect("a re-aim hint once the hole is located");
        assert!(
            (reaim.offset_px
                - (Point2::from(d.hole_center_px) - Point2::new(calib().camera.cx, calib().camera.cy)).norm())
            .abs()
                < 1.0
        );
        let max_gap_px = QualityGates::default().max_gap_mismatch_px;
        assert!([d.laser_x.gap_mismatch_px, d.laser_y.gap_mismatch_px].iter().flatten().any(|m| *m > max_gap_px));
        let rgb = overlay::draw_refusal(laser, led, &err).expect("an overlay of the refusal");
        assert_eq!((rgb.width, rgb.height, rgb.data.len()), (1300, 1030, 3 * 1300 * 1030));
        let (p, _) = o.laser_px[0].iter().find(|(_, used)| *used).unwrap();
        let i = 3 * (p.y.round() as usize * rgb.width + p.x.round() as usize);
        assert_eq!(&rgb.data[i..i + 3], &[0, 255, 0], "a used stripe centre is drawn green");
    }

    #[test]
    fn a_gate_refusal_carries_exactly_what_the_measurement_would_return() {
        let (laser, led) = (&taught().laser, &taught().led);
        let m = measure(calib(), laser, led, &MeasureOptions::default()).unwrap();
        let gates = QualityGates { max_circle_rms_um: 0.0, ..QualityGates::default() };
        let err = measure(calib(), laser, led, &MeasureOptions { gates, ..MeasureOptions::default() }).unwrap_err();
        assert_eq!((err.stage, err.kind), (Stage::QualityGate, ErrorKind::CircleResidualHigh));
        assert_eq!(
            err.seen.as_deref(),
            Some(&Seen { diagnostics: m.diagnostics, observations: m.observations, reaim: Some(m.reaim) })
        );
    }

    #[test]
    fn an_early_refusal_carries_the_stages_before_it() {
        let (laser, led) = (&taught().laser, &taught().led);
        let gates = QualityGates { min_rim_contrast_fraction: 1.01, ..QualityGates::default() };
        let err = measure(calib(), laser, led, &MeasureOptions { gates, ..MeasureOptions::default() }).unwrap_err();
        assert_eq!((err.stage, err.kind), (Stage::HoleLocation, ErrorKind::RimContrastLow));
        let seen = err.seen.as_deref().unwrap();
        assert!(seen.diagnostics.laser_x.points_detected > 100 && seen.diagnostics.laser_y.points_detected > 100);
        assert_eq!(seen.observations.laser_px[1].len(), seen.diagnostics.laser_y.points_detected);
        assert!(seen.observations.laser_px.iter().flatten().all(|(_, used)| !used), "no plane fitted yet");
        assert!(seen.observations.rim_px.is_empty() && seen.observations.fitted_rim_px.is_empty());
        assert!(seen.reaim.is_none(), "refused before the hole was located: no hint");
        assert_eq!(seen.diagnostics.full_scale_dn, 255.0);
        assert!(overlay::draw_refusal(laser, led, &err).is_some());
    }

    #[test]
    fn a_size_refusal_has_nothing_seen() {
        let small = Gray::new(640, 480, 0.0, 255.0);
        let err = measure(calib(), &small, &taught().led, &MeasureOptions::default()).unwrap_err();
        assert_eq!((err.stage, err.kind, err.seen.is_none()), (Stage::Decode, ErrorKind::SizeMismatch, true));
        assert!(overlay::draw_refusal(&small, &taught().led, &err).is_none());
    }

    #[test]
    fn the_equality_of_a_refusal_ignores_what_was_seen() {
        let plain = MeasureError::new(Stage::Rim, ErrorKind::RimCoverageLow, "top rim found on only 3 of 360 rays");
        let with_seen =
            plain.clone().with_seen(Diagnostics { rim_points: 3, ..Diagnostics::default() }, Observations::default());
        assert_eq!(plain, with_seen);
        assert_ne!(plain, MeasureError::new(Stage::Rim, ErrorKind::RimCoverageLow, "top rim found on 4 of 360 rays"));
    }
}
