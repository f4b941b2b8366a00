//! Stage 6b: the two images must agree. Where a laser line crosses the hole, its stripe on
//! the surface must stop at the rim seen in the LED image: no stripe centre on the surface
//! plane can lie inside the hole. A robot that moved between the shots shifts the LED rim
//! against the laser gap, and one end of the gap then lies inside it. (Stripe centres on the
//! inner wall within the plane tolerance lie within a pixel of the rim; where the two
//! stripes cross, near the other line, nothing is judged.)

use super::laser_stage::{LaserLine, LaserLines};
use super::plane_stage::SurfacePlane;
use super::rim_stage::RimShape;
use super::{Diagnostics, ErrorKind, MeasureError, QualityGates, Stage};
use crate::calib::LaserId;
use crate::geometry::Plane;
use crate::vision::laser::LineRun;
use nalgebra::Point2;

/// How deep inside the fitted rim (`fitted_rim`, px) the deepest on-plane stripe centre of
/// each line ([`LaserId::index`]) lies, px (0 when none does); `None` for a line that does
/// not cross the hole, or whose stripe near the hole is not a line.
pub fn gap_mismatches(lines: &LaserLines, surface: &SurfacePlane, fitted_rim: &RimShape) -> [Option<f64>; 2] {
    let stripes = lines.lines.each_ref().map(|l| on_plane_stripe(l, &surface.plane, surface.rms_um / 1000.0));
    let reach = 3.0 * fitted_rim.max_radius_px();
    let image_lines: [Option<ImageLine>; 2] =
        std::array::from_fn(|k| ImageLine::fit(lines.lines[k].run, &stripes[k], &fitted_rim.center_px, reach));
    std::array::from_fn(|k| {
        image_lines[k].as_ref().and_then(|il| gap_mismatch(&stripes[k], il, image_lines[1 - k].as_ref(), fitted_rim))
    })
}

/// Refuses a capture where a laser line lies on the surface more than
/// `gates.max_gap_mismatch_px` inside the hole's rim (line x first).
///
/// # Errors
/// [`ErrorKind::RobotMoved`] at [`Stage::Consistency`], naming the line.
pub fn check_gap_mismatches(diag: &Diagnostics, gates: &QualityGates) -> Result<(), MeasureError> {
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
    Ok(())
}

/// A laser line near the hole as a straight line in the image:
/// `across = mc + slope (along - ma)`, px, in its scan coordinates.
#[derive(Debug, Clone, Copy)]
struct ImageLine {
    run: LineRun,
    ma: f64,
    mc: f64,
    slope: f64,
}

impl ImageLine {
    /// (along, across) of a pixel for a line that runs along `run`.
    fn split(run: LineRun, p: &Point2<f64>) -> (f64, f64) {
        match run {
            LineRun::AlongU => (p.x, p.y),
            LineRun::AlongV => (p.y, p.x),
        }
    }

    /// The pixel of (along, across) coordinates.
    fn unsplit(run: LineRun, (along, across): (f64, f64)) -> Point2<f64> {
        match run {
            LineRun::AlongU => Point2::new(along, across),
            LineRun::AlongV => Point2::new(across, along),
        }
    }

    fn distance(&self, p: &Point2<f64>) -> f64 {
        let (a, c) = Self::split(self.run, p);
        (c - self.mc - self.slope * (a - self.ma)).abs() / (1.0 + self.slope * self.slope).sqrt()
    }

    fn point_at(&self, along: f64) -> Point2<f64> {
        Self::unsplit(self.run, (along, self.mc + self.slope * (along - self.ma)))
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

/// The on-plane stripe centres of a line (within 4 plane RMS, at least 20 µm), as (along,
/// across) in its scan coordinates, px.
fn on_plane_stripe(line: &LaserLine, plane: &Plane, plane_rms_mm: f64) -> Vec<(f64, f64)> {
    let on_plane_tol = (4.0 * plane_rms_mm).max(0.02);
    line.points_in_sensor
        .iter()
        .zip(&line.pixels)
        .filter(|(p, _)| plane.signed_distance(p).abs() < on_plane_tol)
        .map(|(_, px)| ImageLine::split(line.run, px))
        .collect()
}

/// How deep inside the rim the deepest on-plane stripe centre lies, px (0 when none), or
/// `None` when the line does not pass through the rim over more than 8 px.
fn gap_mismatch(on_plane: &[(f64, f64)], line: &ImageLine, other: Option<&ImageLine>, rim: &RimShape) -> Option<f64> {
    let r_max = rim.max_radius_px();
    let (ca, _) = ImageLine::split(line.run, &rim.center_px);
    // Does the predicted line pass through the LED rim over more than 8 px? (Known once 8 px
    // inside are counted.)
    let mut a = ca - 1.2 * r_max;
    let mut inside_len = 0.0;
    while a <= ca + 1.2 * r_max && inside_len < 8.0 {
        let (d, r) = rim.polar(&line.point_at(a));
        if d < r {
            inside_len += 0.25;
        }
        a += 0.25;
    }
    if inside_len < 8.0 {
        return None;
    }
    // Where the two stripes cross, neither is resolved: no judgement within 12 px of the other.
    Some(
        on_plane
            .iter()
            .map(|&ac| ImageLine::unsplit(line.run, ac))
            .filter(|p| other.is_none_or(|o| o.distance(p) > 12.0))
            .map(|p| {
                let (d, r) = rim.polar(&p);
                (r - d).max(0.0)
            })
            .fold(0.0, f64::max),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A round rim of radius 50 px about (200, 200) px.
    fn rim() -> RimShape {
        let ring: Vec<Point2<f64>> = (0..360)
            .map(|k| (k as f64 + 0.5).to_radians())
            .map(|a| Point2::new(200.0 + 50.0 * a.cos(), 200.0 + 50.0 * a.sin()))
            .collect();
        RimShape::from_polyline(Point2::new(200.0, 200.0), &ring)
    }

    /// (along, across) of a line along u at row `v`, every 1 px, outside the rim.
    fn stripe(v: f64, extra_u: &[f64]) -> Vec<(f64, f64)> {
        (60..=140).chain(260..=340).map(f64::from).chain(extra_u.iter().copied()).map(|u| (u, v)).collect()
    }

    #[test]
    fn a_line_is_fitted_through_its_points_near_the_centre() {
        let points: Vec<(f64, f64)> = (0..100).map(|a| (f64::from(a), 3.0 + 0.5 * f64::from(a))).collect();
        let line = ImageLine::fit(LineRun::AlongV, &points, &Point2::new(30.0, 50.0), 60.0).unwrap();
        assert!((line.slope - 0.5).abs() < 1e-12);
        // Along v: the pixel (across, along); (23, 40) is on it, (23 + 5, 40) is 5 / sqrt(1.25) off.
        assert!(line.distance(&Point2::new(23.0, 40.0)) < 1e-12);
        assert!((line.distance(&Point2::new(28.0, 40.0)) - 5.0 / 1.25f64.sqrt()).abs() < 1e-12);
        assert!((line.point_at(40.0) - Point2::new(23.0, 40.0)).norm() < 1e-12);
        assert!(ImageLine::fit(LineRun::AlongV, &points[..9], &Point2::new(0.0, 0.0), 60.0).is_none());
    }

    #[test]
    fn the_gap_mismatch_is_the_depth_of_the_deepest_surface_point_inside_the_rim() {
        let rim = rim();
        let on_plane = stripe(200.0, &[]);
        let line = ImageLine::fit(LineRun::AlongU, &on_plane, &rim.center_px, 150.0).unwrap();
        assert_eq!(gap_mismatch(&on_plane, &line, None, &rim), Some(0.0));
        // A surface point 5 px inside the rim, then one near the other line: not judged.
        let shifted = stripe(200.0, &[155.0]);
        let m = gap_mismatch(&shifted, &line, None, &rim).unwrap();
        assert!((m - 5.0).abs() < 1e-9, "{m}");
        let other = ImageLine::fit(LineRun::AlongV, &stripe(150.0, &[]), &rim.center_px, 150.0).unwrap();
        assert!(other.distance(&Point2::new(155.0, 200.0)) < 12.0);
        assert_eq!(gap_mismatch(&shifted, &line, Some(&other), &rim), Some(0.0));
        // A line 60 px from the centre does not cross the hole.
        let away = stripe(260.0, &[]);
        let line = ImageLine::fit(LineRun::AlongU, &away, &rim.center_px, 150.0).unwrap();
        assert_eq!(gap_mismatch(&away, &line, None, &rim), None);
    }

    #[test]
    fn a_line_on_the_surface_inside_the_rim_means_the_robot_moved() {
        let gates = QualityGates::default();
        let mut diag = Diagnostics::default();
        diag.laser_x.gap_mismatch_px = Some(4.0);
        diag.laser_y.gap_mismatch_px = None;
        check_gap_mismatches(&diag, &gates).unwrap();
        diag.laser_y.gap_mismatch_px = Some(4.3);
        let err = check_gap_mismatches(&diag, &gates).unwrap_err();
        assert_eq!((err.stage, err.kind), (Stage::Consistency, ErrorKind::RobotMoved));
        assert_eq!(
            err.message,
            "laser line y lies on the surface 4.3 px inside the hole's rim seen in the LED image (at most 4.0 px): the robot moved between the shots"
        );
    }
}
