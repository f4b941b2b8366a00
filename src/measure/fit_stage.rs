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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::measure::test_support::calib;
    use crate::vision::rim::RimOptions;
    use nalgebra::Unit;

    /// A plane through (1, -2, 100) mm tilted 20° about an axis in x-y, normal towards the sensor.
    fn tilted() -> Plane {
        let normal =
            Unit::new_normalize(Vector3::new(20f64.to_radians().tan() * 0.6, 20f64.to_radians().tan() * 0.8, -1.0));
        Plane::through(&Point3::new(1.0, -2.0, 100.0), normal)
    }

    /// The edgels of a 6 mm circle about (1, -2, 100) mm in `plane`: exact projections, px.
    fn exact_edgels(plane: &Plane, count: usize) -> Vec<RimEdgel> {
        let (e1, e2) = plane.basis(&Vector3::y());
        (0..count)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / count as f64;
                let p = Point3::new(1.0, -2.0, 100.0) + (e1 * a.cos() + e2 * a.sin()) * 3.0;
                let pixel = calib().camera.project(&p).unwrap();
                RimEdgel { pixel, angle_rad: a, outer_level: 200.0, inner_level: 20.0, outer_clipped: false }
            })
            .collect()
    }

    #[test]
    fn both_methods_recover_an_exact_circle_in_a_tilted_plane() {
        let plane = tilted();
        // No second pass (it would trace the rim in the LED image, which has none here).
        let led = Gray::new(1300, 1030, 100.0, 255.0);
        let rim = RimOptions { refine_points: 0, ..RimOptions::default() };
        for method in [Method::Robust, Method::Paper] {
            let options = MeasureOptions { method, rim, ..MeasureOptions::default() };
            let fitted = fit_hole(calib(), &led, &plane, &exact_edgels(&plane, 360), &options).unwrap();
            let c = fitted.hole.center_in_sensor;
            assert!((c - Point3::new(1.0, -2.0, 100.0)).norm() < 1e-7, "{method:?}: {c}");
            assert!((fitted.hole.diameter_mm - 6.0).abs() < 1e-7, "{method:?}: {}", fitted.hole.diameter_mm);
            assert_eq!(fitted.hole.normal_in_sensor, plane.normal);
            assert!(fitted.rms_mm < 1e-7);
            assert_eq!((fitted.rim_px.len(), fitted.inliers.iter().filter(|k| **k).count()), (360, 360));
            assert_eq!(fitted.rim_coverage, 1.0);
            // Seen from the origin, the line of sight to (1, -2, 100) is 20.0° off the normal
            // to within the 1.3° of the offset.
            assert!((fitted.view_angle_deg - 20.0).abs() < 1.5, "{}", fitted.view_angle_deg);
            assert_eq!(fitted.fitted_rim_px.len(), 180);
            assert!((fitted.center_px.unwrap() - calib().camera.project(&c).unwrap()).norm() < 1e-9);
        }
    }

    #[test]
    fn two_rim_points_are_no_circle() {
        let plane = tilted();
        let led = Gray::new(1300, 1030, 100.0, 255.0);
        let edgels = exact_edgels(&plane, 2);
        let err = fit_hole(calib(), &led, &plane, &edgels, &MeasureOptions::default()).unwrap_err();
        assert_eq!(
            (err.stage, err.kind, err.message.as_str()),
            (Stage::Fit, ErrorKind::FitFailed, "the rim circle fit did not converge")
        );
        let paper = MeasureOptions { method: Method::Paper, ..MeasureOptions::default() };
        let err = fit_hole(calib(), &led, &plane, &edgels, &paper).unwrap_err();
        assert_eq!(
            (err.stage, err.kind, err.message.as_str()),
            (Stage::Fit, ErrorKind::FitFailed, "the rim conic is not an ellipse")
        );
    }

    #[test]
    fn coverage_counts_the_10_degree_sectors_holding_used_points() {
        let plane = Plane::through(&Point3::new(0.0, 0.0, 100.0), -Vector3::z_axis());
        let (e1, e2) = plane.basis(&Vector3::x());
        let center = Point3::new(0.0, 0.0, 100.0);
        // One point in the middle of each sector; the second half not used.
        let rim: Vec<Point3<f64>> = (0..36)
            .map(|k| (10.0 * k as f64 + 5.0).to_radians())
            .map(|a| center + (e1 * a.cos() + e2 * a.sin()) * 4.0)
            .collect();
        let used: Vec<bool> = (0..36).map(|k| k < 18).collect();
        assert_eq!(sector_coverage(&plane, &center, &rim, &used), 0.5);
        assert_eq!(sector_coverage(&plane, &center, &rim, &[true; 36]), 1.0);
    }
}
