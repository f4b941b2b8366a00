//! Stage 5: the rim edgels back-projected onto the surface plane, and the hole fitted to
//! them: a robust bore (the top rim a circle in the plane's own coordinates, the outline of
//! what is seen through the hole its top or bottom rim, `geometry::bore`), then a second rim
//! pass across the edges along the fitted rims' normals and the bore again (robust method), or
//! the paper's conic on the X-Y projection with its centre lifted onto the plane.

use super::rim_stage::{RimShape, TopRim};
use super::{ErrorKind, MeasureError, MeasureOptions, Method, SensorHole, Stage};
use crate::calib::SensorCalibration;
use crate::geometry::Plane;
use crate::geometry::bore::{
    Bore, BoreFit, RimBranch, RimKind, RimRay, fit_bore_robust, rim_ray, worst_sector_offset_mm,
};
use crate::geometry::circle::CircleFitOptions;
use crate::geometry::conic::fit_ellipse_paper;
use crate::numeric::{degrees_in_turn, rms};
use crate::vision::Gray;
use crate::vision::rim::{RimEdgeKind, RimEdgel, SAME_EDGE_PX, edgel_at, subpixel_rise};
use nalgebra::{Point2, Point3, Vector2, Vector3};

/// The hole fitted to the rim, with the rim points it was fitted to.
#[derive(Debug, Clone, PartialEq)]
pub struct FittedHole {
    /// The hole, sensor frame.
    pub hole: SensorHole,
    /// The rim points fitted: edgels back-projected onto the plane (or, for the bottom rim,
    /// onto the plane the bore's depth below it), mm, sensor frame.
    pub rim_in_sensor: Vec<Point3<f64>>,
    /// Their edgels, px.
    pub rim_px: Vec<Point2<f64>>,
    /// Per rim point: used by the fit.
    pub inliers: Vec<bool>,
    /// Per rim point: the rim it was fitted to (all top for the paper's method).
    pub branches: Vec<RimBranch>,
    /// Depth of the bottom rim below the surface, mm, when the fit used it.
    pub depth_mm: Option<f64>,
    /// RMS of the used rim points about the circle (conic: about the rim), mm.
    pub rms_mm: f64,
    /// Fraction of 10° sectors around the centre (in the plane) holding used rim points.
    pub rim_coverage: f64,
    /// Fraction of 10° sectors where the edge the tracer found lies off the rim fitted to it
    /// as a whole, left out by the first pass's fit ([`BoreFit::hidden_sectors`]): something on
    /// the surface (a dark film, dirt) hid the rim there (0 for the paper's method).
    pub rim_hidden_fraction: f64,
    /// The largest offset of such a sector from the fitted rim, µm (signed: outside positive).
    pub rim_hidden_offset_um: f64,
    /// Angle between the hole normal and the line of sight to its centre, deg.
    pub view_angle_deg: f64,
    /// The fitted rim projected into the image, px (closed polyline of 180 points).
    pub fitted_rim_px: Vec<Point2<f64>>,
    /// The centre projected into the image, px.
    pub center_px: Option<Point2<f64>>,
}

/// A fit of the hole to rim points: the hole, per point used and its rim, the bore's depth
/// and the RMS, mm.
struct RimFit {
    hole: SensorHole,
    inliers: Vec<bool>,
    branches: Vec<RimBranch>,
    depth_mm: Option<f64>,
    rms_mm: f64,
}

/// The plane's own 2D coordinates: the foot of the perpendicular from the sensor origin and
/// two in-plane axes.
#[derive(Debug, Clone, Copy)]
pub struct PlaneFrame {
    /// The plane.
    pub plane: Plane,
    /// The origin of the coordinates, mm, sensor frame.
    pub origin: Point3<f64>,
    /// The in-plane axes.
    pub e1: Vector3<f64>,
    /// The second in-plane axis.
    pub e2: Vector3<f64>,
}

impl PlaneFrame {
    /// The coordinates of `plane`, `e1` along the sensor's x axis projected into it.
    pub fn of(plane: &Plane) -> Self {
        Self::about(plane, &Point3::from(plane.normal.into_inner() * plane.offset_mm), &Vector3::x())
    }

    /// The coordinates of `plane` about the foot of `point` on it, `e1` along `hint`
    /// projected into it.
    pub fn about(plane: &Plane, point: &Point3<f64>, hint: &Vector3<f64>) -> Self {
        let (e1, e2) = plane.basis(hint);
        Self { plane: *plane, origin: plane.project(point), e1, e2 }
    }

    /// The ray along `direction` (sensor frame, from the origin) in these coordinates.
    pub fn ray(&self, direction: &Vector3<f64>, kind: RimKind) -> Option<RimRay> {
        rim_ray(direction, kind, &self.plane, (&self.origin, &self.e1, &self.e2))
    }

    /// The point of plane coordinates `p` at `depth_mm` below the plane, mm, sensor frame.
    pub fn point(&self, p: &Point2<f64>, depth_mm: f64) -> Point3<f64> {
        self.origin + self.e1 * p.x + self.e2 * p.y - self.plane.normal.into_inner() * depth_mm
    }

    /// The point where `ray` meets the rim `branch` of `bore`, mm, sensor frame.
    pub fn on_branch(&self, ray: &RimRay, branch: RimBranch, bore: &Bore) -> Point3<f64> {
        match (branch, bore.depth_mm) {
            (RimBranch::Bottom, Some(depth)) => self.point(&ray.at_depth(depth), depth),
            _ => self.point(&ray.on_top, 0.0),
        }
    }
}

/// Fits the hole to the `rim` (px) back-projected onto the surface `plane` (sensor frame), by
/// the method of `options`; the robust method then traces the rim again in the LED image
/// along the fitted rims' normals and fits again.
///
/// # Errors
/// [`ErrorKind::FitFailed`] at [`Stage::Fit`] when the fit does not converge or the conic
/// is not an ellipse.
pub fn fit_hole(
    calib: &SensorCalibration,
    led: &Gray,
    plane: &Plane,
    rim: &TopRim,
    options: &MeasureOptions,
) -> Result<FittedHole, MeasureError> {
    let fit_failed = |why: &str| MeasureError::new(Stage::Fit, ErrorKind::FitFailed, why.to_string());
    let frame = PlaneFrame::of(plane);
    let (rim_in_sensor, rim_px, fit, off) = match options.method {
        Method::Robust => {
            let (rays, pixels) = rim_rays(calib, &frame, &rim.edgels);
            let first = fit_bore_robust(&rays, &CircleFitOptions::default(), None)
                .ok_or_else(|| fit_failed("the rim circle fit did not converge"))?;
            // What the tracer found off the rim, as a whole sector: the first pass's own trace.
            let hidden = first.hidden_sectors as f64 / 36.0;
            let off = (hidden, if hidden > 0.0 { worst_sector_offset_mm(&rays, &first.bore) } else { 0.0 });
            // Second pass: the rims again, across the edges along the normals of the fitted
            // rims, then the bore again.
            let (refined, angles_found) = refine_bore(calib, led, &frame, &first.bore, rim.span_dn, options);
            let (rays2, pixels2) = rim_rays(calib, &frame, &refined);
            let second = (angles_found * 2 >= options.rim.refine_points)
                .then(|| fit_bore_robust(&rays2, &CircleFitOptions::default(), Some(first.bore)))
                .flatten();
            let (rays, pixels, fit) = match second {
                Some(second) => (rays2, pixels2, second),
                None => (rays, pixels, first),
            };
            let points = rays.iter().zip(&fit.branches).map(|(r, b)| frame.on_branch(r, *b, &fit.bore)).collect();
            (points, pixels, rim_fit(&frame, fit), Some(off))
        }
        Method::Paper => {
            let (points, pixels) = back_project(calib, plane, &rim.outermost());
            let fit = fit_hole_paper(plane, &points).ok_or_else(|| fit_failed("the rim conic is not an ellipse"))?;
            (points, pixels, fit, None)
        }
    };
    let RimFit { hole, inliers, branches, depth_mm, rms_mm } = fit;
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
        branches,
        depth_mm,
        rms_mm,
        rim_coverage,
        rim_hidden_fraction: off.map_or(0.0, |o| o.0),
        rim_hidden_offset_um: off.map_or(0.0, |o| 1000.0 * o.1),
        view_angle_deg,
        fitted_rim_px,
        center_px,
    })
}

/// The top rim's shape in the image from a bore fitted on `plane` (the first plane), when
/// that bore's bottom rim was seen; `None` when it was not (the traced rim is then the top
/// rim all round) or the fit fails.
pub fn top_rim_shape(calib: &SensorCalibration, plane: &Plane, rim: &TopRim) -> Option<RimShape> {
    let frame = PlaneFrame::of(plane);
    let (rays, _) = rim_rays(calib, &frame, &rim.edgels);
    let fit = fit_bore_robust(&rays, &CircleFitOptions::default(), None)?;
    fit.bore.depth_mm?;
    let hole = rim_fit(&frame, fit).hole;
    let outline = project_circle(calib, plane, &hole, 360);
    Some(RimShape::from_polyline(calib.camera.project(&hole.center_in_sensor)?, &outline))
}

/// The edgels' rays in the plane's coordinates, with their pixels (faint top-rim edgels, and
/// edgels whose rays miss the plane, left out).
fn rim_rays(calib: &SensorCalibration, frame: &PlaneFrame, edgels: &[RimEdgel]) -> (Vec<RimRay>, Vec<Point2<f64>>) {
    edgels
        .iter()
        .filter_map(|e| {
            let kind = match e.kind {
                RimEdgeKind::Outline => RimKind::Outline,
                RimEdgeKind::Top => RimKind::Top,
                RimEdgeKind::FaintTop => return None,
            };
            let ray = calib.camera.ray_in_sensor(e.pixel).and_then(|d| frame.ray(&d, kind))?;
            Some((ray, e.pixel))
        })
        .unzip()
}

/// The hole of a bore fit.
fn rim_fit(frame: &PlaneFrame, fit: BoreFit) -> RimFit {
    let BoreFit { bore, inliers, branches, rms_mm, .. } = fit;
    RimFit {
        hole: SensorHole {
            center_in_sensor: frame.point(&bore.circle.center, 0.0),
            normal_in_sensor: frame.plane.normal,
            diameter_mm: 2.0 * bore.circle.radius_mm,
        },
        inliers,
        branches,
        depth_mm: bore.depth_mm,
        rms_mm,
    }
}

/// The second rim pass: the rims of `bore` projected into the LED image at
/// `options.rim.refine_points` angles, and the rise across each edge along its normal. A top
/// rim point whose ray passes through the bottom disc is on the outline; elsewhere a wall lies
/// inside it, and the top rim is taken within half the wall's width and only where its step
/// from the wall is more than faint (`options.rim.top_contrast_fraction` of `span_dn`), and
/// the bottom rim, where its ray passes through the top disc, within half that width outwards.
/// Returns the edgels and the number of angles that gave one.
fn refine_bore(
    calib: &SensorCalibration,
    led: &Gray,
    frame: &PlaneFrame,
    bore: &Bore,
    span_dn: f32,
    options: &MeasureOptions,
) -> (Vec<RimEdgel>, usize) {
    let n = options.rim.refine_points;
    let depth = bore.depth_mm;
    let at = |k: usize| {
        let a = std::f64::consts::TAU * k as f64 / n as f64;
        bore.circle.center + Vector2::new(a.cos(), a.sin()) * bore.circle.radius_mm
    };
    let project = |p: &Point3<f64>| calib.camera.project(p);
    // The two rims' points, then each half of the angles, on two threads where a core is free
    // (every angle is on its own; the edgels come in angle order either way).
    let (top_px, bottom_px): (Polyline, Polyline) = rayon::join(
        || (0..n).map(|k| project(&frame.point(&at(k), 0.0))).collect(),
        || (0..n).map(|k| depth.and_then(|d| project(&frame.point(&at(k), d)))).collect(),
    );
    let (top_centroid, bottom_centroid) = (centroid(&top_px), centroid(&bottom_px));
    let pass =
        SecondPass { calib, led, frame, bore, span_dn, options, top_px, bottom_px, top_centroid, bottom_centroid };
    let ((mut edgels, found), (rest, found_rest)) = rayon::join(|| pass.angles(0..n / 2), || pass.angles(n / 2..n));
    edgels.extend(rest);
    (edgels, found + found_rest)
}

/// A rim's points in the image, px, one per angle (`None` where it does not project).
type Polyline = Vec<Option<Point2<f64>>>;

/// What the second rim pass reads: the fitted bore, its rims' points in the image per angle
/// (px) and their centroids.
struct SecondPass<'a> {
    calib: &'a SensorCalibration,
    led: &'a Gray,
    frame: &'a PlaneFrame,
    bore: &'a Bore,
    span_dn: f32,
    options: &'a MeasureOptions,
    top_px: Polyline,
    bottom_px: Polyline,
    top_centroid: Vector2<f64>,
    bottom_centroid: Vector2<f64>,
}

impl SecondPass<'_> {
    /// [`refine_bore`] at the angles numbered `angles`: their edgels and how many gave one.
    fn angles(&self, angles: std::ops::Range<usize>) -> (Vec<RimEdgel>, usize) {
        const REACH_PX: f64 = 2.5;
        let SecondPass { calib, led, frame, bore, span_dn, options, top_px, bottom_px, top_centroid, bottom_centroid } =
            self;
        let (span_dn, top_centroid, bottom_centroid) = (*span_dn, *top_centroid, *bottom_centroid);
        let clip = led.full_scale - 0.5;
        let depth = bore.depth_mm;
        let inside = |p: Point2<f64>| (p - bore.circle.center).norm() < bore.circle.radius_mm;
        let mut edgels = Vec::with_capacity(2 * angles.len());
        let mut angles_found = 0;
        for k in angles {
            let before = edgels.len();
            'angle: {
                let (Some(top), Some(normal)) = (top_px[k], outward_normal(top_px, k, top_centroid)) else {
                    break 'angle;
                };
                let rise = |from: &Point2<f64>, dir: Vector2<f64>, lo: f64, hi: f64| {
                    subpixel_rise(led, *from, dir, lo, hi, options.rim.fine_step_px)
                };
                let edgel = |from: &Point2<f64>, dir: Vector2<f64>, r: f64, kind| {
                    edgel_at(led, *from, dir, r, dir.y.atan2(dir.x), clip, kind)
                };
                // The top point's ray at the bottom rim's depth: inside the bottom disc, no wall is
                // in view there and the top rim is the outline.
                let ray = calib.camera.ray_in_sensor(top).and_then(|d| frame.ray(&d, RimKind::Outline));
                let wall_px = match (depth, bottom_px[k], ray) {
                    (Some(d), Some(bottom), Some(ray)) if !inside(ray.at_depth(d)) => (bottom - top).dot(&normal).abs(),
                    _ => 0.0,
                };
                if wall_px < SAME_EDGE_PX {
                    if let Some(r) = rise(&top, normal, -REACH_PX, REACH_PX) {
                        edgels.push(edgel(&top, normal, r, RimEdgeKind::Outline));
                    }
                    break 'angle;
                }
                let half = (wall_px / 2.0).min(REACH_PX);
                if let Some(r) = rise(&top, normal, -half, REACH_PX) {
                    let e = edgel(&top, normal, r, RimEdgeKind::Top);
                    let wall = led.sample(top + normal * (r - wall_px / 2.0)).unwrap_or(0.0);
                    if e.outer_level - wall >= options.rim.top_contrast_fraction * span_dn {
                        edgels.push(e);
                    }
                }
                // The bottom rim where it is the outline: its ray crosses the surface inside the top disc.
                let (Some(bottom), Some(bottom_normal)) = (bottom_px[k], outward_normal(bottom_px, k, bottom_centroid))
                else {
                    break 'angle;
                };
                let bottom_ray = calib.camera.ray_in_sensor(bottom).and_then(|d| frame.ray(&d, RimKind::Outline));
                if bottom_ray.is_some_and(|r| inside(r.on_top)) {
                    if let Some(r) = rise(&bottom, bottom_normal, -REACH_PX, half) {
                        edgels.push(edgel(&bottom, bottom_normal, r, RimEdgeKind::Outline));
                    }
                }
            }
            angles_found += usize::from(edgels.len() > before);
        }
        (edgels, angles_found)
    }
}

/// The centroid of a polyline's points, px (the origin without points).
fn centroid(polyline: &[Option<Point2<f64>>]) -> Vector2<f64> {
    let (sum, count) = polyline.iter().flatten().fold((Vector2::zeros(), 0usize), |(s, c), p| (s + p.coords, c + 1));
    sum / count.max(1) as f64
}

/// The outward unit normal at point `k` of a closed polyline (away from its `centroid`), from
/// its neighbours; `None` where a neighbour is missing.
fn outward_normal(polyline: &[Option<Point2<f64>>], k: usize, centroid: Vector2<f64>) -> Option<Vector2<f64>> {
    let n = polyline.len();
    let (prev, next, here) = (polyline[(k + n - 1) % n]?, polyline[(k + 1) % n]?, polyline[k]?);
    let tangent = next - prev;
    let normal = Vector2::new(tangent.y, -tangent.x).try_normalize(1e-12)?;
    Some(if normal.dot(&(here.coords - centroid)) < 0.0 { -normal } else { normal })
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
        branches: vec![RimBranch::Top; rim.len()],
        depth_mm: None,
        rms_mm: rms(rim.iter().map(|p| (p - center).norm() - r)),
    })
}

/// Fraction of 10° sectors around the centre (in the plane) holding at least one used point.
fn sector_coverage(plane: &Plane, center: &Point3<f64>, rim: &[Point3<f64>], used: &[bool]) -> f64 {
    let (e1, e2) = plane.basis(&Vector3::x());
    let mut sectors = [false; 36];
    for (p, _) in rim.iter().zip(used).filter(|(_, u)| **u) {
        let d = p - center;
        let a = degrees_in_turn(d.dot(&e2).atan2(d.dot(&e1)));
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
                RimEdgel {
                    pixel,
                    angle_rad: a,
                    outer_level: 200.0,
                    inner_level: 20.0,
                    outer_clipped: false,
                    kind: RimEdgeKind::Outline,
                }
            })
            .collect()
    }

    /// The first pass's rim of `edgels`, one per ray.
    fn traced(edgels: Vec<RimEdgel>) -> TopRim {
        TopRim { rays: edgels.len(), edgels, rays_leaving_image: 0, span_dn: 180.0 }
    }

    #[test]
    fn both_methods_recover_an_exact_circle_in_a_tilted_plane() {
        let plane = tilted();
        // No second pass (it would trace the rim in the LED image, which has none here).
        let led = Gray::new(1300, 1030, 100.0, 255.0);
        let rim = RimOptions { refine_points: 0, ..RimOptions::default() };
        for method in [Method::Robust, Method::Paper] {
            let options = MeasureOptions { method, rim, ..MeasureOptions::default() };
            let fitted = fit_hole(calib(), &led, &plane, &traced(exact_edgels(&plane, 360)), &options).unwrap();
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
        let edgels = traced(exact_edgels(&plane, 2));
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
