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
