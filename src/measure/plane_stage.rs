//! Stages 2 and 4: the planes through the laser points.
//!
//! The first plane goes through all laser points (robust, grouped by line so that one line
//! cannot win alone); it only predicts the hole's size in the image. The surface plane goes
//! through the laser points around the hole, outside its rim: the surface the hole is in.
//! The laser points nearest the rim must lie on it; otherwise the lines lie on different
//! surfaces (a plate edge, a step) and the fit found another one.

use super::laser_stage::LaserLines;
use super::rim_stage::RimShape;
use super::{ErrorKind, MeasureError, MeasureOptions, Method, Stage};
use crate::calib::LaserId;
use crate::geometry::Plane;
use crate::geometry::plane::{RobustPlaneOptions, fit_plane_paper, fit_plane_robust};

/// The first plane through all laser points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FirstPlane {
    /// The plane, sensor frame, its normal towards the sensor.
    pub plane: Plane,
}

/// Fits the first plane: all laser points, robust, grouped by line.
///
/// # Errors
/// [`ErrorKind::PlaneUndetermined`] at [`Stage::SurfacePlane`] when the points of both
/// lines are collinear.
pub fn fit_first_plane(lines: &LaserLines) -> Result<FirstPlane, MeasureError> {
    let (points, groups) = lines.points_with_groups();
    let fit = fit_plane_robust(&points, Some(&groups), &RobustPlaneOptions::default()).ok_or_else(|| {
        MeasureError::new(
            Stage::SurfacePlane,
            ErrorKind::PlaneUndetermined,
            "the laser points of both lines are collinear: the surface plane is undetermined",
        )
    })?;
    Ok(FirstPlane { plane: fit.plane.facing_origin() })
}

/// The surface plane around the hole, with the part each laser point had in it.
#[derive(Debug, Clone, PartialEq)]
pub struct SurfacePlane {
    /// The plane, sensor frame, its normal towards the sensor.
    pub plane: Plane,
    /// Per line ([`LaserId::index`]) and stripe centre: around the hole (beyond the rim
    /// margin and within the plane radius), so offered to the fit.
    pub near_hole: [Vec<bool>; 2],
    /// Per line and stripe centre: used by the fit (a subset of `near_hole`).
    pub used: [Vec<bool>; 2],
    /// Points used per line.
    pub points_used: [usize; 2],
    /// RMS of the used points about the plane, µm.
    pub rms_um: f64,
}

/// Fits the surface plane through the laser points around the hole (`rim`, px): those
/// beyond `options.rim_margin_px` outside the rim and within `options.plane_radius_factor`
/// rim radii, by the method of `options`.
///
/// # Errors
/// [`ErrorKind::PlaneUndetermined`] at [`Stage::SurfacePlane`] when the fit is degenerate.
pub fn fit_surface_plane(
    lines: &LaserLines,
    rim: &RimShape,
    options: &MeasureOptions,
) -> Result<SurfacePlane, MeasureError> {
    let near_hole = lines.lines.each_ref().map(|line| {
        line.pixels
            .iter()
            .map(|pixel| {
                let (dist, r_rim) = rim.polar(pixel);
                dist > r_rim + options.rim_margin_px && dist < r_rim * options.plane_radius_factor
            })
            .collect::<Vec<bool>>()
    });
    let mut selected = Vec::new();
    let mut groups = Vec::new();
    for (line, near) in lines.lines.iter().zip(&near_hole) {
        for (p, _) in line.points_in_sensor.iter().zip(near).filter(|(_, n)| **n) {
            selected.push(*p);
            groups.push(line.id.index());
        }
    }
    let (plane, used_selected) = match options.method {
        Method::Robust => {
            let fit = fit_plane_robust(&selected, Some(&groups), &RobustPlaneOptions::default())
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
    // Spread the fit's flags (over the selected points, line x first) back over the lines.
    let mut flags = used_selected.into_iter();
    let used: [Vec<bool>; 2] =
        near_hole.each_ref().map(|near| near.iter().map(|&n| n && flags.next().unwrap_or(false)).collect());
    let mut sum_sq = 0.0;
    let mut n_used = 0usize;
    let mut points_used = [0usize; 2];
    for (line, line_used) in lines.lines.iter().zip(&used) {
        for (p, _) in line.points_in_sensor.iter().zip(line_used).filter(|(_, u)| **u) {
            points_used[line.id.index()] += 1;
            sum_sq += plane.signed_distance(p).powi(2);
            n_used += 1;
        }
    }
    let rms_um = 1000.0 * (sum_sq / n_used.max(1) as f64).sqrt();
    Ok(SurfacePlane { plane, near_hole, used, points_used, rms_um })
}

impl SurfacePlane {
    /// Refuses a plane that is not the surface the hole is in: fewer than half of the 20
    /// laser points nearest the rim (px) lie on it, or a line has fewer than
    /// `min_points_per_line` points on it.
    ///
    /// # Errors
    /// [`ErrorKind::PlaneUndetermined`] at [`Stage::SurfacePlane`], naming the line.
    pub fn check_on_surface(
        &self,
        lines: &LaserLines,
        rim: &RimShape,
        min_points_per_line: usize,
    ) -> Result<(), MeasureError> {
        // (distance outside the rim px, line, point), line x first, then sorted (stably).
        let mut by_rim_distance: Vec<(f64, usize, usize)> = Vec::new();
        for (li, (line, near)) in lines.lines.iter().zip(&self.near_hole).enumerate() {
            for (pi, (pixel, _)) in line.pixels.iter().zip(near).enumerate().filter(|(_, (_, n))| **n) {
                let (d, r) = rim.polar(pixel);
                by_rim_distance.push((d - r, li, pi));
            }
        }
        by_rim_distance.sort_by(|a, b| a.0.total_cmp(&b.0));
        let point = |li: usize, pi: usize| &lines.lines[li].points_in_sensor[pi];
        let anchor_tol = (4.0 * self.rms_um / 1000.0).max(0.02);
        let nearest = &by_rim_distance[..by_rim_distance.len().min(20)];
        let on_plane =
            nearest.iter().filter(|(_, li, pi)| self.plane.signed_distance(point(*li, *pi)).abs() < anchor_tol).count();
        if on_plane * 2 < nearest.len() {
            let (_, li, pi) = nearest[0];
            return Err(undetermined(format!(
                "only laser line {} lies on the surface around the hole: the laser points nearest to the rim are {:.0} µm off the plane of both lines",
                lines.lines[li].id,
                1000.0 * self.plane.signed_distance(point(li, pi)).abs()
            )));
        }
        for id in LaserId::BOTH {
            if self.points_used[id.index()] < min_points_per_line {
                let other = LaserId::BOTH[1 - id.index()];
                return Err(undetermined(format!(
                    "only laser line {other} lies on the surface around the hole: line {id} has {} points on it (at least {} needed)",
                    self.points_used[id.index()],
                    min_points_per_line
                )));
            }
        }
        Ok(())
    }
}

fn undetermined(why: String) -> MeasureError {
    MeasureError::new(Stage::SurfacePlane, ErrorKind::PlaneUndetermined, why)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::measure::laser_stage::LaserLine;
    use crate::vision::laser::LineRun;
    use nalgebra::{Point2, Point3, Unit, Vector3};

    /// Line x along u through (650, 515) px, line y along v, every 2 px; each pixel's point on
    /// the plane z = 100 + 0.1 x (mm; 0.02 mm per px in x and y).
    fn cross_on_tilted_plane() -> LaserLines {
        let z = |x: f64| 100.0 + 0.1 * x;
        let line = |id: LaserId, run: LineRun| {
            let pixels: Vec<Point2<f64>> = (0..650)
                .map(|k| 2.0 * k as f64)
                .map(|s| {
                    if run == LineRun::AlongU { Point2::new(s, 515.0) } else { Point2::new(650.0, s * 1030.0 / 1300.0) }
                })
                .collect();
            let points_in_sensor = pixels
                .iter()
                .map(|p| {
                    let (x, y) = ((p.x - 650.0) * 0.02, (p.y - 515.0) * 0.02);
                    Point3::new(x, y, z(x))
                })
                .collect();
            LaserLine { id, run, points_in_sensor, pixels, peak_level_dn: 200.0, clipped_px: 0 }
        };
        LaserLines {
            lines: [line(LaserId::X, LineRun::AlongU), line(LaserId::Y, LineRun::AlongV)],
            image_clipped_px: 0,
            detect_level_dn: 30.0,
        }
    }

    fn truth() -> Plane {
        Plane::through(&Point3::new(0.0, 0.0, 100.0), Unit::new_normalize(Vector3::new(0.1, 0.0, -1.0)))
    }

    /// A round rim of radius 50.3 px about (650, 515) px.
    fn rim() -> RimShape {
        let ring: Vec<Point2<f64>> = (0..360)
            .map(|k| (k as f64 + 0.5).to_radians())
            .map(|a| Point2::new(650.0 + 50.3 * a.cos(), 515.0 + 50.3 * a.sin()))
            .collect();
        RimShape::from_polyline(Point2::new(650.0, 515.0), &ring)
    }

    #[test]
    fn the_first_plane_is_the_plane_of_both_lines_facing_the_sensor() {
        let first = fit_first_plane(&cross_on_tilted_plane()).unwrap();
        assert!(first.plane.angle_to(&truth()) < 1e-9);
        assert!(first.plane.offset_mm < 0.0, "the normal points towards the sensor");
        assert!((first.plane.signed_distance(&Point3::new(0.0, 0.0, 100.0))).abs() < 1e-9);
    }

    #[test]
    fn collinear_laser_points_determine_no_first_plane() {
        let mut lines = cross_on_tilted_plane();
        lines.lines[1] = LaserLine { id: LaserId::Y, ..lines.lines[0].clone() };
        let err = fit_first_plane(&lines).unwrap_err();
        assert_eq!((err.stage, err.kind), (Stage::SurfacePlane, ErrorKind::PlaneUndetermined));
    }

    #[test]
    fn the_surface_plane_uses_the_points_between_the_rim_margin_and_the_plane_radius() {
        let lines = cross_on_tilted_plane();
        for method in [Method::Robust, Method::Paper] {
            let options = MeasureOptions { method, ..MeasureOptions::default() };
            let surface = fit_surface_plane(&lines, &rim(), &options).unwrap();
            assert!(surface.plane.angle_to(&truth()) < 1e-9, "{method:?}");
            assert!(surface.rms_um < 1e-6);
            // Line x: 50.3 + 6 < |u - 650| < 3.5 x 50.3 px on even u, so u = 474..=592 and
            // 708..=826: 2 x 60 points.
            assert_eq!(surface.near_hole[0].iter().filter(|n| **n).count(), 120);
            assert!(surface.near_hole[0][237] && !surface.near_hole[0][236] && !surface.near_hole[0][297]);
            assert_eq!(surface.used, surface.near_hole, "{method:?}: every point near the hole is on the plane");
            assert_eq!(surface.points_used[0], 120);
            surface.check_on_surface(&lines, &rim(), 30).unwrap();
        }
    }

    #[test]
    fn a_line_with_too_few_points_on_the_surface_plane_is_refused_naming_the_other() {
        let lines = cross_on_tilted_plane();
        let surface = fit_surface_plane(&lines, &rim(), &MeasureOptions::default()).unwrap();
        let err = surface.check_on_surface(&lines, &rim(), 121).unwrap_err();
        assert_eq!((err.stage, err.kind), (Stage::SurfacePlane, ErrorKind::PlaneUndetermined));
        assert_eq!(
            err.message,
            "only laser line y lies on the surface around the hole: line x has 120 points on it (at least 121 needed)"
        );
    }

    #[test]
    fn a_plane_away_from_the_points_nearest_the_rim_is_refused() {
        // Both lines 0.5 mm behind the plane within 80 px of the hole's centre (a counterbore
        // seen as the surface): the 20 points nearest the rim are off the fitted plane.
        let mut lines = cross_on_tilted_plane();
        for line in &mut lines.lines {
            for (p, px) in line.points_in_sensor.iter_mut().zip(&line.pixels) {
                if (px - Point2::new(650.0, 515.0)).norm() < 80.0 {
                    p.z += 0.5;
                }
            }
        }
        let surface = fit_surface_plane(&lines, &rim(), &MeasureOptions::default()).unwrap();
        let err = surface.check_on_surface(&lines, &rim(), 30).unwrap_err();
        assert_eq!((err.stage, err.kind), (Stage::SurfacePlane, ErrorKind::PlaneUndetermined));
        assert!(err.message.starts_with("only laser line "), "{err}");
        assert!(err.message.ends_with(" µm off the plane of both lines"), "{err}");
    }
}
