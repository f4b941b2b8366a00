//! The standard uncertainty (k = 1) of a measured hole: its centre in the surface plane and
//! along the normal, its diameter and its normal, from three independent sources, each a
//! covariance of the same six quantities and propagated to first order:
//! - the **laser plane**: the covariance of the plane through the used laser points (its
//!   tilt and its offset at their centroid, from their residuals), moved into the hole by the
//!   Jacobian of the back-projection and the circle fit (central differences, the rim's rays
//!   and inliers held);
//! - the **rim**: the covariance of the geometric fit in the plane (the circle, or the bore
//!   with its depth where the bottom rim was used), from the rim points' residuals;
//! - the **calibration**, where its file states a covariance (`[uncertainty]`): the Jacobian of
//!   the whole geometry (pixels → rays → laser points → plane → rim → circle, on a subsample
//!   of the pixels) by central differences at ± one σ of each parameter;
//! - the **method**: what the residuals cannot see — the sub-pixel bias of the rim edge and of
//!   the stripe centres, which moves a whole rim or line at once — a type B evaluation from
//!   the method's validation ([`METHOD`], growing beyond 35° of view angle: [`method_at`]).
//!
//! Residuals next to each other along a laser line or around the rim share pixels and blur,
//! so they are not independent; each source's variance is scaled by `(1 + ρ) / (1 - ρ)`, with
//! `ρ` the lag-one autocorrelation of its residuals in their order along the line or rim (0
//! when negative, at most 0.9): the effective number of independent points.

use super::fit_stage::{FittedHole, PlaneFrame};
use super::laser_stage::LaserLines;
use super::plane_stage::SurfacePlane;
use crate::calib::{CalibParameter, SensorCalibration};
use crate::geometry::Plane;
use crate::geometry::bore::{Bore, RimBranch, RimKind, RimRay, circle_covariance, fit_bore_fixed, residual_gradient};
use crate::geometry::circle::Circle;
use crate::geometry::plane::fit_plane_tls;
use nalgebra::{Matrix2, Matrix3, Point2, Point3, SMatrix, SVector, Unit, Vector3};

/// Standard uncertainties (k = 1) of a hole.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HoleUncertainty {
    /// Of the centre, per in-plane coordinate (the root of the mean of the two in-plane
    /// variances), µm.
    pub center_inplane_um: f64,
    /// Of the centre along the normal, µm.
    pub center_along_normal_um: f64,
    /// Of the diameter, µm.
    pub diameter_um: f64,
    /// Of the normal's direction, per axis (the root of the mean of its two tilt variances),
    /// degrees.
    pub normal_deg: f64,
}

/// The method's own error with an exact calibration: the RMS errors on the independent renders
/// it is validated on, rounded up — the seeded set of `tests/accuracy.rs` (44 captures): 0.11 µm
/// per in-plane coordinate, 0.07 µm along the normal, 0.19 µm in diameter, 0.0004° per normal
/// axis; `synth plate --count 40 --seed 3`: 0.13, 0.05 and 0.32 µm; the Mitsuba renders: 0.11,
/// 0.12, 0.13 µm and 0.0011°. `tests/accuracy.rs` fails when the errors there outgrow it.
pub const METHOD: HoleUncertainty =
    HoleUncertainty { center_inplane_um: 0.15, center_along_normal_um: 0.15, diameter_um: 0.4, normal_deg: 0.002 };

/// The view angle up to which [`METHOD`] was validated, deg.
pub const METHOD_VALIDATED_TO_DEG: f64 = 35.0;

/// The method's type B uncertainty at a view angle: [`METHOD`] up to
/// [`METHOD_VALIDATED_TO_DEG`], beyond it growing by 15 % per degree. Steeper views of thick
/// plates fit the far side to the bottom rim, and the rim edges are foreshortened: on the
/// steep set of `tests/accuracy.rs` (38-45°, 2.5-3 mm plates) the diameter comes out
/// +0.06 ... +1.3 µm large, the centre within 0.51 µm; that test fails when the errors there
/// outgrow this.
pub fn method_at(view_angle_deg: f64) -> HoleUncertainty {
    let f = 1.0 + 0.15 * (view_angle_deg - METHOD_VALIDATED_TO_DEG).max(0.0);
    let m = METHOD;
    HoleUncertainty {
        center_inplane_um: m.center_inplane_um * f,
        center_along_normal_um: m.center_along_normal_um * f,
        diameter_um: m.diameter_um * f,
        normal_deg: m.normal_deg * f,
    }
}

/// The uncertainty of a hole with its sources.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct UncertaintyBudget {
    /// All sources together.
    pub total: HoleUncertainty,
    /// The surface plane from the laser points.
    pub laser_plane: HoleUncertainty,
    /// The rim points about the fitted circle.
    pub rim: HoleUncertainty,
    /// The calibration's stated covariance; `None` when its file states none.
    pub calibration: Option<HoleUncertainty>,
    /// The method's validated residual error at the view angle ([`method_at`]).
    pub method: HoleUncertainty,
}

impl UncertaintyBudget {
    /// The random part: what repeats of the same view scatter by (laser plane and rim).
    pub fn random(&self) -> HoleUncertainty {
        let root = |a: f64, b: f64| a.hypot(b);
        let (p, r) = (&self.laser_plane, &self.rim);
        HoleUncertainty {
            center_inplane_um: root(p.center_inplane_um, r.center_inplane_um),
            center_along_normal_um: root(p.center_along_normal_um, r.center_along_normal_um),
            diameter_um: root(p.diameter_um, r.diameter_um),
            normal_deg: root(p.normal_deg, r.normal_deg),
        }
    }
}

/// The covariance of the six quantities for uncorrelated standard uncertainties `u`.
fn diagonal(u: &HoleUncertainty) -> Covariance6 {
    let (c, a, d, n) = (
        u.center_inplane_um / 1000.0,
        u.center_along_normal_um / 1000.0,
        u.diameter_um / 1000.0,
        u.normal_deg.to_radians(),
    );
    Covariance6::from_diagonal(&Quantities::from([c * c, c * c, a * a, d * d, n * n, n * n]))
}

/// The six quantities: the centre along `e1`, `e2` and the normal (mm), the diameter (mm),
/// the normal's tilt towards `e1` and `e2` (rad), all in the frame of the measured hole.
type Quantities = SVector<f64, 6>;
type Covariance6 = SMatrix<f64, 6, 6>;

/// The measured hole's frame: its centre, the plane's axes and normal.
struct HoleFrame {
    center: Point3<f64>,
    e1: Vector3<f64>,
    e2: Vector3<f64>,
    normal: Vector3<f64>,
}

impl HoleFrame {
    fn quantities(&self, center: &Point3<f64>, diameter_mm: f64, normal: &Vector3<f64>) -> Quantities {
        let d = center - self.center;
        Quantities::from([
            d.dot(&self.e1),
            d.dot(&self.e2),
            d.dot(&self.normal),
            diameter_mm,
            normal.dot(&self.e1),
            normal.dot(&self.e2),
        ])
    }
}

/// The hole's uncertainty budget from what the measurement fitted: the laser points the
/// surface plane used, the rim points the circle used, and the calibration's covariance; with
/// a warning for each share that could not be computed (left out of the total, and for the
/// calibration `None`, so that it is never taken for a share that is not there).
pub fn hole_uncertainty(
    calib: &SensorCalibration,
    lines: &LaserLines,
    surface: &SurfacePlane,
    fitted: &FittedHole,
) -> (UncertaintyBudget, Vec<String>) {
    let plane = &surface.plane;
    let (e1, e2) = plane.basis(&Vector3::x());
    let frame = HoleFrame { center: fitted.hole.center_in_sensor, e1, e2, normal: plane.normal.into_inner() };
    let held = HeldRim::of(fitted);
    let mut warnings = Vec::new();
    let mut share = |c: Option<Covariance6>, what: &str| match c.filter(|c| c.iter().all(|v| v.is_finite())) {
        Some(c) => Some(c),
        None => {
            warnings.push(format!("the uncertainty leaves out {what}: it could not be computed"));
            None
        }
    };
    let laser_plane = share(plane_covariance(&frame, plane, lines, surface, &held), "the laser plane's share");
    let rim_cov = share(rim_covariance(&frame, plane, &held), "the rim's share");
    let calibration = match calib.covariance {
        Some(_) => share(
            calibration_covariance(calib, &frame, lines, surface, fitted, &held),
            "the calibration's share (its stated covariance could not be propagated)",
        ),
        None => None,
    };
    let zero = Covariance6::zeros;
    let (laser_plane, rim_cov) = (laser_plane.unwrap_or_else(zero), rim_cov.unwrap_or_else(zero));
    let method = method_at(fitted.view_angle_deg);
    let total = laser_plane + rim_cov + calibration.unwrap_or_else(zero) + diagonal(&method);
    let budget = UncertaintyBudget {
        total: summarise(&total),
        laser_plane: summarise(&laser_plane),
        rim: summarise(&rim_cov),
        calibration: calibration.as_ref().map(summarise),
        method,
    };
    (budget, warnings)
}

fn summarise(c: &Covariance6) -> HoleUncertainty {
    let root = |v: f64| v.max(0.0).sqrt();
    HoleUncertainty {
        center_inplane_um: 1000.0 * root((c[(0, 0)] + c[(1, 1)]) / 2.0),
        center_along_normal_um: 1000.0 * root(c[(2, 2)]),
        diameter_um: 1000.0 * root(c[(3, 3)]),
        normal_deg: root((c[(4, 4)] + c[(5, 5)]) / 2.0).to_degrees(),
    }
}

/// `(1 + ρ) / (1 - ρ)` for the lag-one autocorrelation `ρ` of residual sequences (pairs
/// within each sequence only), `ρ` clamped to `[0, 0.9]`.
fn correlation_inflation<'a>(sequences: impl IntoIterator<Item = &'a [f64]>) -> f64 {
    let (mut lagged, mut squares) = (0.0, 0.0);
    for s in sequences {
        lagged += s.windows(2).map(|w| w[0] * w[1]).sum::<f64>();
        squares += s.iter().map(|r| r * r).sum::<f64>();
    }
    let rho = if squares > 0.0 { (lagged / squares).clamp(0.0, 0.9) } else { 0.0 };
    (1.0 + rho) / (1.0 - rho)
}

/// The plane's covariance moved into the hole: the tilts `(a, b)` along the plane's axes and
/// the offset at the used points' centroid, then the Jacobian of the hole on the held rim.
fn plane_covariance(
    frame: &HoleFrame,
    plane: &Plane,
    lines: &LaserLines,
    surface: &SurfacePlane,
    held: &HeldRim,
) -> Option<Covariance6> {
    let used: Vec<Vec<Point3<f64>>> = lines
        .lines
        .iter()
        .zip(&surface.used)
        .map(|(line, used)| line.points_in_sensor.iter().zip(used).filter(|(_, u)| **u).map(|(p, _)| *p).collect())
        .collect();
    let points: Vec<Point3<f64>> = used.iter().flatten().copied().collect();
    let n = points.len();
    if n < 4 || held.rays.len() < 3 {
        return None;
    }
    let residuals: Vec<Vec<f64>> =
        used.iter().map(|line| line.iter().map(|p| plane.signed_distance(p)).collect()).collect();
    let sum_sq: f64 = residuals.iter().flatten().map(|r| r * r).sum();
    let variance = sum_sq / (n - 3) as f64 * correlation_inflation(residuals.iter().map(Vec::as_slice));
    let centroid = Point3::from(points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n as f64);
    let mut spread = Matrix2::zeros();
    for p in &points {
        let d = p - centroid;
        let uv = nalgebra::Vector2::new(d.dot(&frame.e1), d.dot(&frame.e2));
        spread += uv * uv.transpose();
    }
    let tilt_cov = spread.try_inverse()?;
    let mut params = Matrix3::zeros();
    params.fixed_view_mut::<2, 2>(0, 0).copy_from(&(tilt_cov * variance));
    params[(2, 2)] = variance / n as f64;
    // The plane moved by (a, b, δ): its normal tilted by a, b along e1, e2, through the
    // centroid moved by δ along the normal.
    let moved = |a: f64, b: f64, delta: f64| {
        let normal = Unit::new_normalize(frame.normal + frame.e1 * a + frame.e2 * b);
        Plane::through(&(centroid + frame.normal * delta), normal)
    };
    let hole = |p: &Plane| hole_on_rays(frame, p, &held.rays, &held.branches, held.bore);
    let steps = [1e-6, 1e-6, 1e-5];
    let mut jacobian = SMatrix::<f64, 6, 3>::zeros();
    for (k, h) in steps.iter().enumerate() {
        let mut d = [0.0; 3];
        d[k] = *h;
        let plus = hole(&moved(d[0], d[1], d[2]));
        let minus = hole(&moved(-d[0], -d[1], -d[2]));
        let (plus, minus) = (plus?, minus?);
        jacobian.set_column(k, &((plus - minus) / (2.0 * h)));
    }
    Some(jacobian * params * jacobian.transpose())
}

/// The rim the fit used, held for the propagation: each used rim point's ray (its point,
/// whose ray starts at the sensor origin), the rim it was fitted to, and the bore in the hole
/// frame's coordinates (centre at the origin).
struct HeldRim {
    rays: Vec<Point3<f64>>,
    branches: Vec<RimBranch>,
    bore: Bore,
}

impl HeldRim {
    fn of(fitted: &FittedHole) -> Self {
        let used = |i: &usize| fitted.inliers[*i];
        let indices: Vec<usize> = (0..fitted.inliers.len()).filter(used).collect();
        Self {
            rays: indices.iter().map(|&i| fitted.rim_in_sensor[i]).collect(),
            branches: indices.iter().map(|&i| fitted.branches[i]).collect(),
            bore: Bore {
                circle: Circle { center: Point2::origin(), radius_mm: fitted.hole.diameter_mm / 2.0 },
                depth_mm: fitted.depth_mm,
            },
        }
    }
}

/// The rays in the coordinates of `plane` about the foot of `frame`'s centre on it.
fn rays_on(frame: &HoleFrame, plane: &Plane, rays: &[Point3<f64>]) -> Option<(Vec<RimRay>, PlaneFrame)> {
    let coords = PlaneFrame::about(plane, &frame.center, &frame.e1);
    let local = rays.iter().map(|r| coords.ray(&r.coords, RimKind::Outline)).collect::<Option<Vec<_>>>()?;
    Some((local, coords))
}

/// The hole the rays (points whose rays start at the sensor origin) give on `plane`: the
/// bore fitted in it with each ray on its rim of `branches` (Gauss-Newton from `start`), as
/// quantities in `frame`.
fn hole_on_rays(
    frame: &HoleFrame,
    plane: &Plane,
    rays: &[Point3<f64>],
    branches: &[RimBranch],
    start: Bore,
) -> Option<Quantities> {
    let (local, coords) = rays_on(frame, plane, rays)?;
    let bore = fit_bore_fixed(&local, branches, &vec![true; local.len()], start)?;
    let center = coords.point(&bore.circle.center, 0.0);
    Some(frame.quantities(&center, 2.0 * bore.circle.radius_mm, &plane.normal))
}

/// The rim fit's covariance in the plane: `s² (JᵀJ)⁻¹` of the centre and radius (the
/// bore's depth marginalised where it was fitted).
fn rim_covariance(frame: &HoleFrame, plane: &Plane, held: &HeldRim) -> Option<Covariance6> {
    let params = if held.bore.depth_mm.is_some() { 4 } else { 3 };
    if held.rays.len() <= params {
        return None;
    }
    let (local, _) = rays_on(frame, plane, &held.rays)?;
    // Residuals in their order around the rim, for the correlation.
    let mut by_angle: Vec<(f64, f64)> = local
        .iter()
        .zip(&held.branches)
        .map(|(r, b)| {
            let (residual, _) = residual_gradient(r, *b, &held.bore);
            (r.on_top.y.atan2(r.on_top.x), residual)
        })
        .collect();
    by_angle.sort_by(|a, b| a.0.total_cmp(&b.0));
    let residuals: Vec<f64> = by_angle.iter().map(|(_, r)| *r).collect();
    let dof = (residuals.len() - params) as f64;
    let variance = residuals.iter().map(|r| r * r).sum::<f64>() / dof * correlation_inflation([residuals.as_slice()]);
    let c3 = circle_covariance(&local, &held.branches, &vec![true; local.len()], &held.bore, variance)?;
    // (u, v, r) → (u, v, n, diameter = 2 r, tilts): the rim moves neither the plane nor its normal.
    let map = SMatrix::<f64, 6, 3>::from_row_slice(&[
        1.0, 0.0, 0.0, //
        0.0, 1.0, 0.0, //
        0.0, 0.0, 0.0, //
        0.0, 0.0, 2.0, //
        0.0, 0.0, 0.0, //
        0.0, 0.0, 0.0,
    ]);
    Some(map * c3 * map.transpose())
}

/// At most this many laser pixels per line and rim pixels enter the calibration's Jacobian:
/// it is a smooth function of where the points lie, not of each point's noise.
const CALIBRATION_LASER_POINTS: usize = 64;
const CALIBRATION_RIM_POINTS: usize = 72;

/// The calibration's covariance moved into the hole: the whole geometry through the
/// calibration stepped by ± one σ of each parameter (the stated covariance's diagonal), on
/// a subsample of the used pixels (each step at most [`linear_step`]).
fn calibration_covariance(
    calib: &SensorCalibration,
    frame: &HoleFrame,
    lines: &LaserLines,
    surface: &SurfacePlane,
    fitted: &FittedHole,
    held: &HeldRim,
) -> Option<Covariance6> {
    let stated = calib.covariance.as_ref()?;
    let laser: Vec<Vec<Point2<f64>>> = lines
        .lines
        .iter()
        .zip(&surface.used)
        .map(|(line, used)| {
            let px: Vec<Point2<f64>> = line.pixels.iter().zip(used).filter(|(_, u)| **u).map(|(p, _)| *p).collect();
            every_nth(&px, CALIBRATION_LASER_POINTS)
        })
        .collect();
    let rim_px: Vec<Point2<f64>> =
        fitted.rim_px.iter().zip(&fitted.inliers).filter(|(_, k)| **k).map(|(p, _)| *p).collect();
    let rim_px = every_nth(&rim_px, CALIBRATION_RIM_POINTS);
    let branches = every_nth(&held.branches, CALIBRATION_RIM_POINTS);
    let through = |c: &SensorCalibration| hole_through(c, frame, &laser, &rim_px, &branches, held.bore);
    let m = stated.parameters.len();
    let mut jacobian = nalgebra::DMatrix::<f64>::zeros(6, m);
    for (k, parameter) in stated.parameters.iter().enumerate() {
        // One σ, but no farther than the geometry stays linear over.
        let step = stated.covariance[(k, k)].max(0.0).sqrt().min(linear_step(*parameter));
        if step == 0.0 {
            continue;
        }
        let plus = through(&calib.stepped(*parameter, step)?)?;
        let minus = through(&calib.stepped(*parameter, -step)?)?;
        jacobian.set_column(k, &((plus - minus) / (2.0 * step)));
    }
    let c = &jacobian * &stated.covariance * jacobian.transpose();
    Some(Covariance6::from_fn(|i, j| c[(i, j)]))
}

/// The largest step of a parameter for the calibration's Jacobian: far below what would move
/// a hole by more than a few hundredths of a millimetre, where the geometry is linear.
fn linear_step(parameter: CalibParameter) -> f64 {
    match parameter {
        CalibParameter::Intrinsic(i) if i < 4 => 1.0,
        CalibParameter::Intrinsic(_) => 1e-3,
        CalibParameter::SheetTilt(..) => 1e-4,
        CalibParameter::SheetOffset(_) => 0.01,
    }
}

/// About `max` of `points`, evenly spaced in their order.
fn every_nth<T: Copy>(points: &[T], max: usize) -> Vec<T> {
    let stride = points.len().div_ceil(max).max(1);
    points.iter().step_by(stride).copied().collect()
}

/// The hole a calibration gives the pixels: the laser pixels' rays on their sheets, the plane
/// through them (total least squares), the rim pixels' rays on it, the bore fitted there
/// with each on its rim of `branches`.
fn hole_through(
    calib: &SensorCalibration,
    frame: &HoleFrame,
    laser: &[Vec<Point2<f64>>],
    rim_px: &[Point2<f64>],
    branches: &[RimBranch],
    start: Bore,
) -> Option<Quantities> {
    let cam = &calib.camera;
    let mut points = Vec::new();
    for (sheet, pixels) in calib.lasers.iter().zip(laser) {
        for px in pixels {
            points.push(sheet.intersect_ray(&cam.ray_in_sensor(*px)?)?);
        }
    }
    let (plane, _) = fit_plane_tls(&points)?;
    let plane = if plane.normal.dot(&frame.normal) < 0.0 {
        Plane { normal: -plane.normal, offset_mm: -plane.offset_mm }
    } else {
        plane
    };
    let rays: Vec<Point3<f64>> =
        rim_px.iter().map(|px| cam.ray_in_sensor(*px).map(Point3::from)).collect::<Option<_>>()?;
    hole_on_rays(frame, &plane, &rays, branches, start)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn independent_residuals_are_not_inflated_and_smooth_ones_are() {
        // Alternating signs: negative correlation, clamped to 0.
        let alternating: Vec<f64> = (0..100).map(|k| if k % 2 == 0 { 1.0 } else { -1.0 }).collect();
        assert_eq!(correlation_inflation([alternating.as_slice()]), 1.0);
        // A slow sine: ρ near 1, clamped to 0.9 → 19.
        let smooth: Vec<f64> = (0..400).map(|k| (k as f64 * 0.01).sin()).collect();
        assert!((correlation_inflation([smooth.as_slice()]) - 19.0).abs() < 1e-9);
        // Pairs are taken within each sequence only: two constant pairs of opposite sign give
        // ρ = 2 / 4 and (1 + ½) / (1 - ½) = 3 (across them, the pair (1, -1) would make it 5/3).
        let (a, b) = (vec![1.0; 2], vec![-1.0; 2]);
        assert!((correlation_inflation([a.as_slice(), b.as_slice()]) - 3.0).abs() < 1e-9);
        assert_eq!(correlation_inflation(std::iter::empty::<&[f64]>()), 1.0);
    }

    #[test]
    fn the_rim_covariance_is_the_textbook_one_for_evenly_spread_points() {
        // M points evenly around a circle with residuals ±s alternating: var(centre) = 2 s² / M
        // per axis and var(r) = s² / M (JᵀJ = diag(M/2, M/2, M)), times M / (M - 3).
        let frame = HoleFrame {
            center: Point3::new(0.0, 0.0, 100.0),
            e1: Vector3::x(),
            e2: Vector3::y(),
            normal: -Vector3::z(),
        };
        let (m, r, s) = (360usize, 4.0, 0.002);
        let rim: Vec<Point3<f64>> = (0..m)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / m as f64;
                let rr = r + if k % 2 == 0 { s } else { -s };
                Point3::new(rr * a.cos(), rr * a.sin(), 100.0)
            })
            .collect();
        let plane = Plane::through(&frame.center, -Vector3::z_axis());
        let held = HeldRim {
            branches: vec![RimBranch::Top; m],
            rays: rim,
            bore: Bore { circle: Circle { center: Point2::origin(), radius_mm: r }, depth_mm: None },
        };
        let c = rim_covariance(&frame, &plane, &held).unwrap();
        let scale = m as f64 / (m - 3) as f64;
        assert!((c[(0, 0)] / (2.0 * s * s / m as f64 * scale) - 1.0).abs() < 1e-6, "{}", c[(0, 0)]);
        assert!((c[(3, 3)] / (4.0 * s * s / m as f64 * scale) - 1.0).abs() < 1e-6, "{}", c[(3, 3)]);
        assert_eq!((c[(2, 2)], c[(4, 4)]), (0.0, 0.0));
    }
}
