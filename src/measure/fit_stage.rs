//! Stage 5: the rim edgels back-projected onto the surface plane, and the hole fitted to
//! them: a robust geometric circle in the plane's own coordinates, then a second rim pass
//! across the edge along the fitted rim's normals and the circle again (robust method), or
//! the paper's conic on the X-Y projection with its centre lifted onto the plane.

use super::{ErrorKind, MeasureError, MeasureOptions, Method, SensorHole, Stage};
use crate::calib::SensorCalibration;
use crate::geometry::Plane;
use crate::geometry::circle::{CircleFitOptions, fit_circle_robust};
use crate::geometry::conic::fit_ellipse_paper;
use crate::numeric::rms;
use crate::vision::Gray;
use crate::vision::rim::{RimEdgel, refine_along_normals};
use nalgebra::{Point2, Point3, Vector3};

/// The hole fitted to the rim, with the rim points it was fitted to.
#[derive(Debug, Clone, PartialEq)]
pub struct FittedHole {
    /// The hole, sensor frame.
    pub hole: SensorHole,
    /// The rim points fitted: edgels back-projected onto the plane, mm, sensor frame.
    pub rim_in_sensor: Vec<Point3<f64>>,
    /// Their edgels, px.
    pub rim_px: Vec<Point2<f64>>,
    /// Per rim point: used by the fit.
    pub inliers: Vec<bool>,
    /// RMS of the used rim points about the circle (conic: about the rim), mm.
    pub rms_mm: f64,
    /// Fraction of 10° sectors around the centre (in the plane) holding used rim points.
    pub rim_coverage: f64,
    /// Angle between the hole normal and the line of sight to its centre, deg.
    pub view_angle_deg: f64,
    /// The fitted rim projected into the image, px (closed polyline of 180 points).
    pub fitted_rim_px: Vec<Point2<f64>>,
    /// The centre projected into the image, px.
    pub center_px: Option<Point2<f64>>,
}

/// A fit of the hole to rim points: the hole, per point used, and the RMS, mm.
struct RimFit {
    hole: SensorHole,
    inliers: Vec<bool>,
    rms_mm: f64,
}

/// Fits the hole to the rim `edgels` (px) back-projected onto the surface `plane` (sensor
/// frame), by the method of `options`; the robust method then traces the rim again in the
/// LED image along the fitted rim's normals and fits again.
///
/// # Errors
/// [`ErrorKind::FitFailed`] at [`Stage::Fit`] when the circle fit does not converge or the
/// conic is not an ellipse.
pub fn fit_hole(
    calib: &SensorCalibration,
    led: &Gray,
    plane: &Plane,
    edgels: &[RimEdgel],
    options: &MeasureOptions,
) -> Result<FittedHole, MeasureError> {
    let (mut rim_in_sensor, mut rim_px) = back_project(calib, plane, edgels);
    let fit_failed = |why: &str| MeasureError::new(Stage::Fit, ErrorKind::FitFailed, why.to_string());
    let mut fit = match options.method {
        Method::Robust => {
            fit_hole_robust(plane, &rim_in_sensor).ok_or_else(|| fit_failed("the rim circle fit did not converge"))?
        }
        Method::Paper => {
            fit_hole_paper(plane, &rim_in_sensor).ok_or_else(|| fit_failed("the rim conic is not an ellipse"))?
        }
    };
    if options.method == Method::Robust {
        // Second pass: the rim again, across the edge along the normals of the fitted rim,
        // then the circle again.
        let predicted = project_circle(calib, plane, &fit.hole, options.rim.refine_points);
        let refined = refine_along_normals(led, &predicted, 2.5, &options.rim);
        if refined.len() * 2 >= options.rim.refine_points {
            let (points, pixels) = back_project(calib, plane, &refined);
            if let Some(second) = fit_hole_robust(plane, &points) {
                fit = second;
                (rim_in_sensor, rim_px) = (points, pixels);
            }
        }
    }
    let RimFit { hole, inliers, rms_mm } = fit;
    let rim_coverage = sector_coverage(plane, &hole.center_in_sensor, &rim_in_sensor, &inliers);
    let line_of_sight = -hole.center_in_sensor.coords.normalize();
    let view_angle_deg = hole.normal_in_sensor.dot(&line_of_sight).clamp(-1.0, 1.0).acos().to_degrees();
    let fitted_rim_px = project_circle(calib, plane, &hole, 180);
    let center_px = calib.camera.project(&hole.center_in_sensor);
    Ok(FittedHole {
        hole,
        rim_in_sensor,
        rim_px,
        inliers,
        rms_mm,
        rim_coverage,
        view_angle_deg,
        fitted_rim_px,
        center_px,
    })
}

/// The edgels whose rays meet the plane: the points there (mm, sensor frame) and the edgels' pixels.
fn back_project(calib: &SensorCalibration, plane: &Plane, edgels: &[RimEdgel]) -> (Vec<Point3<f64>>, Vec<Point2<f64>>) {
    edgels
        .iter()
        .filter_map(|e| {
            calib.camera.ray_in_sensor(e.pixel).and_then(|ray| plane.intersect_ray(&ray)).map(|p| (p, e.pixel))
        })
        .unzip()
}

/// Robust method: circle in the plane's own coordinates.
fn fit_hole_robust(plane: &Plane, rim: &[Point3<f64>]) -> Option<RimFit> {
    let origin = plane.project(&Point3::from(plane.normal.into_inner() * plane.offset_mm));
    let (e1, e2) = plane.basis(&Vector3::x());
    let local: Vec<Point2<f64>> =
        rim.iter().map(|p| Point2::new((p - origin).dot(&e1), (p - origin).dot(&e2))).collect();
    let fit = fit_circle_robust(&local, &CircleFitOptions::default())?;
    let c = fit.circle.center;
    let center = origin + e1 * c.x + e2 * c.y;
    Some(RimFit {
        hole: SensorHole {
            center_in_sensor: center,
            normal_in_sensor: plane.normal,
            diameter_mm: 2.0 * fit.circle.radius_mm,
        },
        inliers: fit.inliers,
        rms_mm: fit.rms_mm,
    })
}

/// The paper's method: conic on the X-Y projection, centre lifted onto the plane.
fn fit_hole_paper(plane: &Plane, rim: &[Point3<f64>]) -> Option<RimFit> {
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
    Some(RimFit {
        hole: SensorHole { center_in_sensor: center, normal_in_sensor: plane.normal, diameter_mm: 2.0 * r },
        inliers: vec![true; rim.len()],
        rms_mm: rms(rim.iter().map(|p| (p - center).norm() - r)),
    })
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

/// The fitted rim circle projected into the image, at `points` angles, px.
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
