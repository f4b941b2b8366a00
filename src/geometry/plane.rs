//! Planes in the sensor frame and the two plane fits of `shared/spec/method.md`:
//! the paper's ordinary least squares of `A X + B Y + C Z = 1`, and a total-least-squares
//! fit (eigenvector of the smallest eigenvalue of the centred scatter) with robust
//! rejection of off-plane points (least-median-of-squares start, then iterative trimming).

use crate::numeric::rng::SplitMix64;
use crate::numeric::{median, median_at_least};
use nalgebra::{Matrix3, Point3, SymmetricEigen, Unit, Vector3};

/// A plane `normal . p = offset_mm`, with a unit normal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    /// Unit normal.
    pub normal: Unit<Vector3<f64>>,
    /// Signed distance of the plane from the origin along `normal`, mm.
    pub offset_mm: f64,
}

impl Plane {
    /// The plane through `point` with the given normal.
    pub fn through(point: &Point3<f64>, normal: Unit<Vector3<f64>>) -> Self {
        Self { normal, offset_mm: normal.dot(&point.coords) }
    }

    /// Signed distance of a point from the plane (mm), positive on the normal's side.
    pub fn signed_distance(&self, point: &Point3<f64>) -> f64 {
        self.normal.dot(&point.coords) - self.offset_mm
    }

    /// Intersection of the ray `t * direction` (t > 0, from the sensor origin) with the
    /// plane; `None` when the ray is parallel to the plane or the plane is behind.
    pub fn intersect_ray(&self, direction: &Vector3<f64>) -> Option<Point3<f64>> {
        let denom = self.normal.dot(direction);
        if denom.abs() < 1e-12 {
            return None;
        }
        let t = self.offset_mm / denom;
        (t > 0.0).then(|| Point3::from(direction * t))
    }

    /// The same plane with the normal pointing towards the sensor origin
    /// (`normal . p < 0` for points on the plane).
    pub fn facing_origin(self) -> Self {
        if self.offset_mm > 0.0 { Self { normal: -self.normal, offset_mm: -self.offset_mm } } else { self }
    }

    /// Orthogonal projection of a point onto the plane.
    pub fn project(&self, point: &Point3<f64>) -> Point3<f64> {
        point - self.normal.into_inner() * self.signed_distance(point)
    }

    /// Two unit in-plane axes `(e1, e2)` with `e1 x e2 = normal`; `e1` is the direction of
    /// `hint` projected into the plane (or any in-plane direction when `hint` is normal).
    pub fn basis(&self, hint: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        let n = self.normal.into_inner();
        let mut e1 = hint - n * n.dot(hint);
        if e1.norm() < 1e-9 {
            let other = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
            e1 = other - n * n.dot(&other);
        }
        let e1 = e1.normalize();
        (e1, n.cross(&e1))
    }

    /// Two unit vectors normal to the normal and to each other, fixed by the normal alone
    /// (so that a tilt means the same however the plane was reached): the axes of
    /// [`Plane::tilted`].
    pub fn tilt_basis(&self) -> (Vector3<f64>, Vector3<f64>) {
        let n = self.normal.into_inner();
        let hint = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        let e1 = n.cross(&hint).normalize();
        (e1, n.cross(&e1))
    }

    /// The plane with its normal tilted by `a` and `b` (rad, small) along the axes of
    /// [`Plane::tilt_basis`], its offset from the origin kept.
    #[must_use]
    pub fn tilted(&self, a: f64, b: f64) -> Self {
        if a == 0.0 && b == 0.0 {
            return *self;
        }
        let (e1, e2) = self.tilt_basis();
        Self { normal: Unit::new_normalize(self.normal.into_inner() + e1 * a + e2 * b), offset_mm: self.offset_mm }
    }

    /// Angle between the normals of two planes, ignoring orientation (rad).
    pub fn angle_to(&self, other: &Plane) -> f64 {
        self.normal.dot(&other.normal).abs().min(1.0).acos()
    }
}

/// The paper's fit: `A X + B Y + C Z = 1` by ordinary least squares,
/// `theta = (Phi^T Phi)^-1 Phi^T 1`. `None` with fewer than 3 points or a singular system
/// (for instance a plane through the origin).
pub fn fit_plane_paper(points: &[Point3<f64>]) -> Option<Plane> {
    if points.len() < 3 {
        return None;
    }
    let mut normal_matrix = Matrix3::zeros();
    let mut rhs = Vector3::zeros();
    for p in points {
        normal_matrix += p.coords * p.coords.transpose();
        rhs += p.coords;
    }
    let theta = normal_matrix.cholesky()?.solve(&rhs);
    let norm = theta.norm();
    if !norm.is_finite() || norm == 0.0 {
        return None;
    }
    Some(Plane { normal: Unit::new_unchecked(theta / norm), offset_mm: 1.0 / norm })
}

/// Total least squares: the plane through the centroid normal to the direction of least
/// scatter, and the RMS of the orthogonal residuals (mm). `None` with fewer than 3 points
/// or collinear points.
pub fn fit_plane_tls(points: &[Point3<f64>]) -> Option<(Plane, f64)> {
    fit_plane_tls_iter(points.iter())
}

fn fit_plane_tls_iter<'a>(points: impl Iterator<Item = &'a Point3<f64>> + Clone) -> Option<(Plane, f64)> {
    let n = points.clone().count();
    if n < 3 {
        return None;
    }
    let centroid = points.clone().fold(Vector3::zeros(), |acc, p| acc + p.coords) / n as f64;
    let mut scatter = Matrix3::zeros();
    for p in points {
        let d = p.coords - centroid;
        scatter += d * d.transpose();
    }
    let eigen = SymmetricEigen::new(scatter);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b]));
    let (smallest, middle) = (eigen.eigenvalues[order[0]], eigen.eigenvalues[order[1]]);
    // Collinear points leave two small eigenvalues: the plane is undetermined.
    if !(middle > 1e-9 * eigen.eigenvalues[order[2]].max(1e-300)) || middle <= smallest * 4.0 {
        return None;
    }
    let normal = Unit::new_normalize(eigen.eigenvectors.column(order[0]).into_owned());
    let plane = Plane { normal, offset_mm: normal.dot(&centroid) };
    Some((plane, (smallest.max(0.0) / n as f64).sqrt()))
}

/// Options of the robust plane fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobustPlaneOptions {
    /// Residuals beyond this many robust sigmas are rejected.
    pub reject_sigmas: f64,
    /// Never reject points closer than this to the plane (mm): the noise floor.
    pub min_threshold_mm: f64,
    /// Always reject points farther than this from the plane (mm): when half the points lie
    /// on another surface the robust sigma itself is large, and this keeps the two apart.
    pub max_threshold_mm: f64,
    /// Number of three-point candidates for the least-median start.
    pub candidates: usize,
}

impl Default for RobustPlaneOptions {
    fn default() -> Self {
        Self { reject_sigmas: 3.0, min_threshold_mm: 0.004, max_threshold_mm: 0.05, candidates: 256 }
    }
}

/// The result of a robust plane fit.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustPlaneFit {
    /// The fitted plane.
    pub plane: Plane,
    /// Per input point: kept for the final fit.
    pub inliers: Vec<bool>,
    /// RMS of the inliers' orthogonal residuals, mm.
    pub rms_mm: f64,
}

/// Total least squares with rejection of off-plane points: a least-median-of-squares start
/// over deterministic three-point samples, then trimming at `reject_sigmas` robust sigmas
/// until the inlier set is stable. `None` when no plane is determined.
///
/// `groups` labels points that come from one line (a laser line): a line is a degenerate
/// structure for a plane, and one holding most of the points would win a plain median on
/// its own. With groups, a candidate's score is the worst of its per-group medians, so the
/// start must fit every group.
pub fn fit_plane_robust(
    points: &[Point3<f64>],
    groups: Option<&[usize]>,
    options: &RobustPlaneOptions,
) -> Option<RobustPlaneFit> {
    if points.len() < 3 {
        return None;
    }
    let mut plane = least_median_start(points, groups, options.candidates)?;
    let mut inliers = vec![true; points.len()];
    let mut rms_mm = 0.0;
    for _ in 0..12 {
        let mut residuals: Vec<f64> = points.iter().map(|p| plane.signed_distance(p).abs()).collect();
        let sigma = 1.4826 * median(&mut residuals.clone());
        let threshold = (options.reject_sigmas * sigma)
            .clamp(options.min_threshold_mm, options.max_threshold_mm.max(options.min_threshold_mm));
        let next: Vec<bool> = residuals.iter_mut().map(|r| *r <= threshold).collect();
        let (fitted, rms) = fit_plane_tls_iter(points.iter().zip(&next).filter(|(_, k)| **k).map(|(p, _)| p))?;
        let stable = next == inliers;
        inliers = next;
        plane = fitted;
        rms_mm = rms;
        if stable {
            break;
        }
    }
    Some(RobustPlaneFit { plane, inliers, rms_mm })
}

fn least_median_start(points: &[Point3<f64>], groups: Option<&[usize]>, candidates: usize) -> Option<Plane> {
    let n = points.len();
    let labels: Vec<usize> = groups.map(<[usize]>::to_vec).unwrap_or_else(|| vec![0; n]);
    let group_count = labels.iter().copied().max().unwrap_or(0) + 1;
    // Score on at most ~300 points per group: the median needs no more.
    let mut scored: Vec<Vec<&Point3<f64>>> = vec![Vec::new(); group_count];
    for (p, &g) in points.iter().zip(&labels) {
        scored[g].push(p);
    }
    for group in &mut scored {
        let stride = (group.len() / 300).max(1);
        *group = group.iter().step_by(stride).copied().collect();
    }
    let scored: Vec<Vec<&Point3<f64>>> = scored.into_iter().filter(|g| !g.is_empty()).collect();
    let mut rng = SplitMix64::new(0x5eed_0f91_a7e0);
    let mut best: Option<(f64, Plane)> = None;
    let mut residuals = Vec::with_capacity(300);
    for _ in 0..candidates {
        let (a, b, c) = (rng.below(n), rng.below(n), rng.below(n));
        let (pa, pb, pc) = (points[a], points[b], points[c]);
        let normal = (pb - pa).cross(&(pc - pa));
        // Thin triangles (three points of one laser line) define no surface: require the
        // smallest height to be at least a tenth of the longest side.
        let longest2 = (pb - pa).norm_squared().max((pc - pa).norm_squared()).max((pc - pb).norm_squared());
        if !(longest2 > 0.0) || normal.norm() < 0.1 * longest2 {
            continue;
        }
        let candidate = Plane::through(&pa, Unit::new_normalize(normal));
        let mut score = 0f64;
        for group in &scored {
            residuals.clear();
            residuals.extend(group.iter().map(|p| candidate.signed_distance(p).abs()));
            // A median at least the best score loses, and needs no selection.
            if let Some((s, _)) = &best
                && median_at_least(&residuals, *s)
            {
                score = *s;
                break;
            }
            score = score.max(median(&mut residuals));
            if best.as_ref().is_some_and(|(s, _)| score >= *s) {
                break;
            }
        }
        if best.as_ref().is_none_or(|(s, _)| score < *s) {
            best = Some((score, candidate));
        }
    }
    best.map(|(_, plane)| plane)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tilted_points() -> (Plane, Vec<Point3<f64>>) {
        let truth = Plane::through(&Point3::new(1.0, -2.0, 100.0), Unit::new_normalize(Vector3::new(0.3, -0.2, -1.0)));
        let (e1, e2) = truth.basis(&Vector3::x());
        let origin = Point3::new(1.0, -2.0, 100.0);
        let points = (0..200)
            .map(|i| {
                let s = (i as f64 * 0.37).sin() * 10.0;
                let t = (i as f64 * 0.91).cos() * 10.0;
                origin + e1 * s + e2 * t
            })
            .collect();
        (truth, points)
    }

    #[test]
    fn all_fits_recover_an_exact_plane() {
        let (truth, points) = tilted_points();
        let paper = fit_plane_paper(&points).unwrap().facing_origin();
        let (tls, rms) = fit_plane_tls(&points).unwrap();
        let robust = fit_plane_robust(&points, None, &RobustPlaneOptions::default()).unwrap();
        for plane in [paper, tls.facing_origin(), robust.plane.facing_origin()] {
            assert!(plane.angle_to(&truth) < 1e-12);
            assert!((plane.offset_mm - truth.facing_origin().offset_mm).abs() < 1e-9);
        }
        assert!(rms < 1e-9);
    }

    #[test]
    fn robust_fit_rejects_points_off_the_plane() {
        let (truth, mut points) = tilted_points();
        // 30 % of the points fall 0.5 to 2 mm behind the surface, like a laser line on the hole wall.
        for (i, p) in points.iter_mut().enumerate().filter(|(i, _)| i % 10 < 3) {
            *p -= truth.normal.into_inner() * (0.5 + (i % 7) as f64 * 0.25);
        }
        let robust = fit_plane_robust(&points, None, &RobustPlaneOptions::default()).unwrap();
        assert!(robust.plane.angle_to(&truth) < 1e-9);
        assert_eq!(robust.inliers.iter().filter(|k| !**k).count(), 60);
        let (tls, _) = fit_plane_tls(&points).unwrap();
        assert!(tls.angle_to(&truth) > 1e-4, "the plain fit must be pulled by the outliers");
    }

    #[test]
    fn a_line_holding_most_points_does_not_win_the_start() {
        // Two lines on the plane z = 100 + 0.3 y; line a holds 60 % of the points, and 30 % of
        // line b lies 1 mm behind (the wall of a hole). A plain median start would take any
        // plane through line a.
        let mut points = Vec::new();
        let mut groups = Vec::new();
        for i in 0..600 {
            let x = -12.0 + 24.0 * i as f64 / 600.0;
            points.push(Point3::new(x, 0.5, 100.15));
            groups.push(0);
        }
        for i in 0..400 {
            let y = -10.0 + 20.0 * i as f64 / 400.0;
            let behind = if i % 10 < 3 { 1.0 } else { 0.0 };
            points.push(Point3::new(0.2, y, 100.0 + 0.3 * y + behind));
            groups.push(1);
        }
        let fit = fit_plane_robust(&points, Some(&groups), &RobustPlaneOptions::default()).unwrap();
        let truth = Plane::through(&Point3::new(0.0, 0.0, 100.0), Unit::new_normalize(Vector3::new(0.0, 0.3, -1.0)));
        assert!(fit.plane.angle_to(&truth) < 1e-9);
        assert_eq!(fit.inliers.iter().filter(|k| !**k).count(), 120);
    }

    #[test]
    fn collinear_points_determine_no_plane() {
        let points: Vec<_> = (0..50).map(|i| Point3::new(i as f64, 2.0 * i as f64, 100.0)).collect();
        assert!(fit_plane_tls(&points).is_none());
        assert!(fit_plane_robust(&points, None, &RobustPlaneOptions::default()).is_none());
    }

    #[test]
    fn ray_meets_plane_at_hand_computed_point() {
        // Laser plane x of the spec: n = (0, 2, 1)/sqrt 5, d = 100/sqrt 5; the optical axis
        // meets it at z = 100.
        let plane = Plane { normal: Unit::new_normalize(Vector3::new(0.0, 2.0, 1.0)), offset_mm: 100.0 / 5f64.sqrt() };
        let p = plane.intersect_ray(&Vector3::new(0.0, 0.0, 1.0)).unwrap();
        assert!((p.z - 100.0).abs() < 1e-12);
        let q = plane.intersect_ray(&Vector3::new(0.0, 0.1, 1.0)).unwrap();
        assert!((q.z - 100.0 / 1.2).abs() < 1e-12);
    }
}
