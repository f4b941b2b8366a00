//! The laser sheets: stripe centres of the laser views (the measurement's own stripe code),
//! their rays met with the view's target plane, a total-least-squares start per sheet, and
//! the checks that the views can fix a sheet at all.

use super::model::surface_plane;
use crate::calib::{LaserId, SensorCalibration};
use crate::geometry::Plane;
use crate::geometry::camera::Camera;
use crate::geometry::plane::fit_plane_tls;
use crate::measure::laser_stage::find_laser_lines;
use crate::vision::Gray;
use crate::vision::laser::StripeOptions;
use nalgebra::{Isometry3, Matrix3, Point2, Point3, SymmetricEigen, Vector3};

/// At most this many stripe centres per line and view enter the solve (evenly spaced):
/// neighbouring centres share their pixels' noise, so more would only feign precision.
pub const MAX_POINTS_PER_LINE: usize = 250;

/// A line needs this many centres in a view to count for its sheet.
pub const MIN_POINTS_PER_LINE: usize = 30;

/// The views' lines of one sheet must differ in direction by at least this much, degrees.
pub const MIN_LINE_SPREAD_DEG: f64 = 5.0;

/// The stripe centres of both lines in a laser image, told apart by the nominal sheets (the
/// stripe stage of the measurement, run with the nominal calibration), each thinned to at
/// most [`MAX_POINTS_PER_LINE`].
///
/// # Errors
/// The stripe stage's message (a black image, a line not found).
pub fn stripe_pixels(nominal: &SensorCalibration, laser: &Gray) -> Result<[Vec<Point2<f64>>; 2], String> {
    let lines = find_laser_lines(nominal, laser, &StripeOptions::default()).map_err(|e| e.message)?;
    Ok(LaserId::BOTH.map(|id| thin(&lines.line(id).pixels, MAX_POINTS_PER_LINE)))
}

fn thin(points: &[Point2<f64>], at_most: usize) -> Vec<Point2<f64>> {
    if points.len() <= at_most {
        return points.to_vec();
    }
    (0..at_most).map(|i| points[i * (points.len() - 1) / (at_most - 1)]).collect()
}

/// Stripe centres met with a view's surface, mm, sensor frame.
pub fn triangulate(camera: &Camera, pose: &Isometry3<f64>, offset_mm: f64, pixels: &[Point2<f64>]) -> Vec<Point3<f64>> {
    let surface = surface_plane(pose, offset_mm);
    pixels.iter().filter_map(|&px| surface.intersect_ray(&camera.ray_in_sensor(px)?)).collect()
}

/// Why the laser views cannot fix a sheet.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SheetError {
    /// Fewer than two views show the line.
    #[error(
        "laser line {line} is seen in {views} laser view(s) with at least {MIN_POINTS_PER_LINE} stripe centres; a sheet needs two views at different tilts"
    )]
    TooFewViews {
        /// The line.
        line: LaserId,
        /// Views that show it.
        views: usize,
    },
    /// The line runs the same way in every view.
    #[error(
        "laser line {line} runs within {spread_deg:.2}° of the same direction in all {views} laser views (at least {MIN_LINE_SPREAD_DEG}° needed): its sheet cannot be fixed; tilt the plate about another axis between the laser views"
    )]
    Parallel {
        /// The line.
        line: LaserId,
        /// The largest angle between two views' lines, degrees.
        spread_deg: f64,
        /// Views.
        views: usize,
    },
    /// The points do not determine a plane.
    #[error("laser line {line}: its points do not determine a plane")]
    Degenerate {
        /// The line.
        line: LaserId,
    },
}

/// The sheet through the points of one line over all views, by total least squares, facing
/// away from the camera; refused when the views' lines do not fix it.
///
/// # Errors
/// [`SheetError`] naming the line.
pub fn start_sheet(line: LaserId, per_view: &[Vec<Point3<f64>>]) -> Result<Plane, SheetError> {
    let used: Vec<&Vec<Point3<f64>>> = per_view.iter().filter(|p| p.len() >= MIN_POINTS_PER_LINE).collect();
    if used.len() < 2 {
        return Err(SheetError::TooFewViews { line, views: used.len() });
    }
    let directions: Vec<Vector3<f64>> = used.iter().filter_map(|p| direction_of(p)).collect();
    let mut spread: f64 = 0.0;
    for (i, a) in directions.iter().enumerate() {
        for b in &directions[i + 1..] {
            spread = spread.max(a.dot(b).abs().min(1.0).acos().to_degrees());
        }
    }
    if spread < MIN_LINE_SPREAD_DEG {
        return Err(SheetError::Parallel { line, spread_deg: spread, views: used.len() });
    }
    let all: Vec<Point3<f64>> = used.iter().flat_map(|p| p.iter().copied()).collect();
    let (plane, _) = fit_plane_tls(&all).ok_or(SheetError::Degenerate { line })?;
    Ok(if plane.offset_mm < 0.0 { Plane { normal: -plane.normal, offset_mm: -plane.offset_mm } } else { plane })
}

/// The principal direction of a set of points (a line's direction).
fn direction_of(points: &[Point3<f64>]) -> Option<Vector3<f64>> {
    let n = points.len() as f64;
    let centroid = points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let scatter = points.iter().fold(Matrix3::zeros(), |a, p| {
        let d = p.coords - centroid;
        a + d * d.transpose()
    });
    let eig = SymmetricEigen::new(scatter);
    let (i, _) = eig.eigenvalues.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?;
    Some(eig.eigenvectors.column(i).normalize())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Unit;

    fn line(point: [f64; 3], dir: [f64; 3]) -> Vec<Point3<f64>> {
        let (p, d) = (Point3::from(point), Vector3::from(dir).normalize());
        (0..50).map(|i| p + d * (0.2 * f64::from(i) - 5.0)).collect()
    }

    #[test]
    fn two_crossing_lines_fix_the_sheet_and_parallel_lines_are_refused() {
        // The sheet n . p = d with n = (0, 0.894, 0.447), d = 44.72: lines on it.
        let n = Unit::new_normalize(Vector3::new(0.0, 0.8944, 0.4472));
        let d = 44.72;
        let on = |x: f64, z: f64| [x, (d - n.z * z) / n.y, z];
        let along = n.cross(&Vector3::new(0.0, 0.0, 1.0));
        let tilted = n.cross(&Vector3::new(0.3, 0.0, 1.0));
        let a = line(on(0.0, 100.0), along.into());
        let b = line(on(1.0, 95.0), tilted.into());
        let plane = start_sheet(LaserId::X, &[a.clone(), b]).unwrap();
        assert!(plane.normal.angle(&n) < 1e-9 && (plane.offset_mm - d).abs() < 1e-9);
        let c = line(on(0.0, 105.0), along.into());
        let err = start_sheet(LaserId::X, &[a.clone(), c]).unwrap_err();
        assert!(matches!(err, SheetError::Parallel { spread_deg, views: 2, .. } if spread_deg < 1e-6), "{err}");
        assert_eq!(start_sheet(LaserId::Y, &[a]).unwrap_err(), SheetError::TooFewViews { line: LaserId::Y, views: 1 });
    }

    #[test]
    fn thinning_keeps_both_ends_and_spacing() {
        let points: Vec<Point2<f64>> = (0..1000).map(|i| Point2::new(f64::from(i), 0.0)).collect();
        let thinned = thin(&points, 250);
        assert_eq!((thinned.len(), thinned[0].x, thinned[249].x), (250, 0.0, 999.0));
        assert_eq!(thin(&points[..10], 250).len(), 10);
    }
}
