//! The placement of a rigid part from measured points along fixed directions: the alignment of
//! a reference point system (3-2-1, six directions met exactly) or of a best fit (more, in the
//! least-squares sense).
//!
//! Each constraint is a nominal point `p` of the part and a direction `d`, both in the part
//! frame, and the point measured in the base frame `m`. The placement `base_from_part = T`
//! minimises `Σ (d · (T⁻¹ m − p))²`: only the component of each point's deviation along its
//! direction counts. Gauss-Newton on the right-multiplied increment `T ← T exp(ξ)`,
//! `ξ = (ω, v)` in the part frame: `q = T⁻¹ m` moves by `−ω × q − v`, so the residual's
//! derivatives are `d × q` (rotation) and `−d` (translation). Six independent constraints
//! determine the placement; fewer, or directions that leave a motion free, are told before
//! anything is measured ([`free_motion`]).

use nalgebra::{Isometry3, Matrix6, Point3, SVector, Translation3, Unit, UnitQuaternion, Vector3, Vector6};

/// A nominal point of the part and the direction along which its measured position counts,
/// part frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Constraint {
    /// Nominal point, part frame, mm.
    pub point_in_part: Point3<f64>,
    /// The direction it fixes, part frame.
    pub direction_in_part: Unit<Vector3<f64>>,
}

/// A placement found from measured points.
#[derive(Debug, Clone, PartialEq)]
pub struct Placement {
    /// The part's frame in the base frame.
    pub base_from_part: Isometry3<f64>,
    /// Per constraint, `d · (T⁻¹ m − p)` at the solution, mm (zero for six constraints).
    pub residuals_mm: Vec<f64>,
}

/// The relative smallest singular value below which a motion counts as free.
const FREE_BELOW: f64 = 1e-6;

/// One row of the Jacobian: `[d × q, −d]`.
fn row(c: &Constraint, q: &Point3<f64>) -> SVector<f64, 6> {
    let d = c.direction_in_part.into_inner();
    let w = d.cross(&q.coords);
    SVector::<f64, 6>::from_column_slice(&[w.x, w.y, w.z, -d.x, -d.y, -d.z])
}

/// The centroid of points, and the length that makes turns and shifts comparable (their RMS
/// distance from it, at least 1 mm).
fn centroid_and_spread(points: &[Point3<f64>]) -> (Vector3<f64>, f64) {
    let n = points.len().max(1) as f64;
    let centroid = points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let spread = (points.iter().map(|p| (p.coords - centroid).norm_squared()).sum::<f64>() / n).sqrt().max(1.0);
    (centroid, spread)
}

/// The normal equations `JᵀJ` of turns about the origin of `points`' frame.
fn normal_matrix(constraints: &[Constraint], points: &[Point3<f64>]) -> Matrix6<f64> {
    let mut jtj = Matrix6::zeros();
    for (c, q) in constraints.iter().zip(points) {
        let r = row(c, q);
        jtj += r * r.transpose();
    }
    jtj
}

/// The motion the constraints leave free, in words, if any (fewer than six constraints, or
/// directions that do not determine the part), judged at the nominal points.
pub fn free_motion(constraints: &[Constraint]) -> Option<String> {
    if constraints.len() < 6 {
        return Some(format!("{} directions are fixed, a rigid part needs six", constraints.len()));
    }
    // Turns about the points' centroid: the rank does not depend on where the part's origin
    // lies, the conditioning would (a car body's origin may be metres away).
    let points: Vec<Point3<f64>> = constraints.iter().map(|c| c.point_in_part).collect();
    let (centroid, spread) = centroid_and_spread(&points);
    let centred: Vec<Point3<f64>> = points.iter().map(|p| p - centroid).collect();
    let jtj = normal_matrix(constraints, &centred);
    // Turns in radians times the spread: both columns in millimetres.
    let scale = Matrix6::from_diagonal(&Vector6::new(1.0 / spread, 1.0 / spread, 1.0 / spread, 1.0, 1.0, 1.0));
    let eig = (scale * jtj * scale).symmetric_eigen();
    let (k, smallest) =
        eig.eigenvalues.iter().enumerate().fold((0, f64::INFINITY), |b, (i, &v)| if v < b.1 { (i, v) } else { b });
    let largest = eig.eigenvalues.max();
    if smallest > FREE_BELOW * largest {
        return None;
    }
    let v = eig.eigenvectors.column(k);
    let (turn, shift) = (Vector3::new(v[0], v[1], v[2]), Vector3::new(v[3], v[4], v[5]));
    // The axis with its largest component positive, rounded, without negative zeros.
    let axis = |a: Vector3<f64>| {
        let a = a.normalize();
        let a = if a[a.iamax()] < 0.0 { -a } else { a };
        let r = a.map(|x| (x * 1000.0).round() / 1000.0 + 0.0);
        format!("({:.3}, {:.3}, {:.3})", r.x, r.y, r.z)
    };
    Some(if turn.norm() >= shift.norm() {
        format!("a turn about the part's axis {} is not fixed by any datum direction", axis(turn))
    } else {
        format!("a shift along the part's direction {} is not fixed by any datum direction", axis(shift))
    })
}

/// The placement that best meets the constraints with the measured points (base frame), from
/// the nominal placement on.
///
/// # Errors
/// The constraints leave a motion free ([`free_motion`]), or the points are not finite.
pub fn place(
    nominal_base_from_part: &Isometry3<f64>,
    constraints: &[Constraint],
    measured_in_base: &[Point3<f64>],
) -> Result<Placement, String> {
    assert_eq!(constraints.len(), measured_in_base.len(), "one measured point per constraint");
    if let Some(free) = free_motion(constraints) {
        return Err(free);
    }
    if !measured_in_base.iter().all(|m| m.coords.iter().all(|v| v.is_finite())) {
        return Err("a datum's measured centre is not finite".into());
    }
    let mut t = *nominal_base_from_part;
    let residuals = |t: &Isometry3<f64>| -> (Vec<Point3<f64>>, Vec<f64>) {
        let q: Vec<Point3<f64>> = measured_in_base.iter().map(|m| t.inverse_transform_point(m)).collect();
        let r = constraints.iter().zip(&q).map(|(c, q)| c.direction_in_part.dot(&(q - c.point_in_part))).collect();
        (q, r)
    };
    let (_, spread) = centroid_and_spread(&constraints.iter().map(|c| c.point_in_part).collect::<Vec<_>>());
    // The last step's largest motion of a point of the part, mm.
    let mut moved_mm = f64::INFINITY;
    for _ in 0..20 {
        let (q, r) = residuals(&t);
        let jtj = normal_matrix(constraints, &q);
        let jtr = constraints.iter().zip(&q).zip(&r).fold(Vector6::zeros(), |a, ((c, q), r)| a + row(c, q) * *r);
        let step = jtj.cholesky().ok_or("the datum directions do not determine the part")?.solve(&-jtr);
        let (omega, v) = (Vector3::new(step[0], step[1], step[2]), Vector3::new(step[3], step[4], step[5]));
        t *= Isometry3::from_parts(Translation3::from(v), UnitQuaternion::from_scaled_axis(omega));
        moved_mm = omega.norm() * (spread + t.translation.vector.norm()) + v.norm();
        if moved_mm < 1e-10 {
            break;
        }
    }
    if !(moved_mm < 1e-6) {
        return Err(format!("the placement did not converge (last step {moved_mm:.1e} mm)"));
    }
    let (_, residuals_mm) = residuals(&t);
    Ok(Placement { base_from_part: t, residuals_mm })
}

/// The covariance of a placement's increment `ξ = (ω, v)` (part frame, `T ← T exp(ξ)`) from
/// the standard uncertainties of the measured points along their directions (mm),
/// `(Jᵀ W J)⁻¹` with `W = diag(1/σ²)`; `None` when a σ is not positive or the directions do
/// not determine the part.
pub fn placement_covariance(placed: &Placement, constraints: &[Constraint], sigmas_mm: &[f64]) -> Option<Matrix6<f64>> {
    if sigmas_mm.len() != constraints.len() || !sigmas_mm.iter().all(|s| *s > 0.0 && s.is_finite()) {
        return None;
    }
    let mut jtwj = Matrix6::zeros();
    for ((c, r), s) in constraints.iter().zip(&placed.residuals_mm).zip(sigmas_mm) {
        // The measured point in the part frame at the solution: its nominal plus its residual
        // along the direction (what the other directions hold does not enter the row).
        let q = c.point_in_part + c.direction_in_part.into_inner() * *r;
        let j = row(c, &q);
        jtwj += j * j.transpose() / (s * s);
    }
    jtwj.try_inverse()
}

/// The covariance (mm²) that a placement's uncertainty `cov_xi` gives a point `q` of the part
/// carried into the part frame by it: `δq = q × ω − v`.
pub fn point_covariance(cov_xi: &Matrix6<f64>, q: &Point3<f64>) -> nalgebra::Matrix3<f64> {
    let mut j = nalgebra::Matrix3x6::zeros();
    j.fixed_view_mut::<3, 3>(0, 0).copy_from(&q.coords.cross_matrix());
    j.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-nalgebra::Matrix3::identity()));
    j * cov_xi * j.transpose()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(p: [f64; 3], d: [f64; 3]) -> Constraint {
        Constraint { point_in_part: Point3::from(p), direction_in_part: Unit::new_normalize(Vector3::from(d)) }
    }

    /// 3-2-1: the main hole fixes x, y, z, a second hole y (the turn about z), two surface
    /// points z (the turns about x and y).
    fn rps() -> Vec<Constraint> {
        vec![
            c([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]),
            c([0.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
            c([0.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
            c([100.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
            c([100.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
            c([0.0, 80.0, 0.0], [0.0, 0.0, 1.0]),
        ]
    }

    #[test]
    fn a_moved_part_is_found_exactly_from_six_directions() {
        let nominal = Isometry3::new(Vector3::new(700.0, -50.0, 180.0), Vector3::new(0.0, 0.0, 0.3));
        let moved =
            nominal * Isometry3::new(Vector3::new(0.4, -0.25, 0.1), Vector3::new(0.001, -0.0007, 0.1f64.to_radians()));
        let constraints = rps();
        // The measured points are the moved part's, plus errors along what each constraint
        // does not fix (the second hole's x, the surface points' x and y): they must not matter.
        let free = [[0.0; 3], [0.0; 3], [0.0; 3], [0.03, 0.0, 0.0], [0.02, -0.01, 0.0], [-0.02, 0.04, 0.0]];
        let measured: Vec<Point3<f64>> =
            constraints.iter().zip(free).map(|(c, e)| moved * (c.point_in_part + Vector3::from(e))).collect();
        let placed = place(&nominal, &constraints, &measured).unwrap();
        let error = placed.base_from_part.inverse() * moved;
        assert!(error.translation.vector.norm() < 1e-9, "{error:?}");
        assert!(error.rotation.angle() < 1e-12, "{error:?}");
        assert!(placed.residuals_mm.iter().all(|r| r.abs() < 1e-9), "{:?}", placed.residuals_mm);
    }

    #[test]
    fn the_placement_carries_the_datums_uncertainties_to_the_part() {
        // 3-2-1: only the main hole's x direction fixes the shift along x, so a point at the
        // main hole varies along x exactly as that measurement does; a point 100 mm along x
        // varies along y as the second hole's y measurement does (the turn about z pivots on
        // the main hole, whose y is known to its own sigma).
        let constraints = rps();
        let measured: Vec<Point3<f64>> = constraints.iter().map(|c| c.point_in_part).collect();
        let placed = place(&Isometry3::identity(), &constraints, &measured).unwrap();
        let sigmas = [0.001, 0.002, 0.003, 0.004, 0.005, 0.006];
        let cov = placement_covariance(&placed, &constraints, &sigmas).unwrap();
        let at_main = point_covariance(&cov, &Point3::origin());
        assert!((at_main[(0, 0)].sqrt() - 0.001).abs() < 1e-12 && (at_main[(1, 1)].sqrt() - 0.002).abs() < 1e-12);
        let at_second = point_covariance(&cov, &Point3::new(100.0, 0.0, 0.0));
        assert!((at_second[(1, 1)].sqrt() - 0.004).abs() < 1e-12, "{at_second}");
        assert!(placement_covariance(&placed, &constraints, &[0.0; 6]).is_none());
    }

    #[test]
    fn a_best_fit_averages_and_reports_its_residuals() {
        let nominal = Isometry3::identity();
        let moved = Isometry3::new(Vector3::new(0.3, 0.1, -0.2), Vector3::new(0.0, 0.0, 0.002));
        let holes = [[0.0, 0.0, 0.0], [120.0, 0.0, 5.0], [0.0, 90.0, 10.0], [120.0, 90.0, 0.0]];
        let mut constraints = Vec::new();
        for h in holes {
            for d in [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]] {
                constraints.push(c(h, d));
            }
        }
        // One hole 12 µm off along x: the fit spreads it, the residuals show it.
        let measured: Vec<Point3<f64>> = constraints
            .iter()
            .enumerate()
            .map(|(k, c)| {
                moved * c.point_in_part + if k == 9 { Vector3::new(0.012, 0.0, 0.0) } else { Vector3::zeros() }
            })
            .collect();
        let placed = place(&nominal, &constraints, &measured).unwrap();
        let error = placed.base_from_part.inverse() * moved;
        assert!(error.translation.vector.norm() < 0.01, "{error:?}");
        let worst = placed.residuals_mm.iter().fold(0.0f64, |a, r| a.max(r.abs()));
        assert!((placed.residuals_mm[9] - worst).abs() < 1e-12 && worst > 0.004, "{:?}", placed.residuals_mm);
        let sum: f64 = placed.residuals_mm.iter().step_by(3).sum();
        assert!(sum.abs() < 1e-9, "least squares: the x residuals sum to zero ({sum})");
    }

    #[test]
    fn directions_that_leave_a_motion_free_are_named() {
        // Three surface points and three in-plane directions at one hole: the turn about z
        // is free.
        let mut cs = rps();
        cs[3] = c([100.0, 0.0, 0.0], [1.0, 0.0, 0.0]);
        let free = free_motion(&cs).expect("the turn about z is free");
        assert!(
            free.contains("turn about the part's axis (0.000, 0.000, 1.000)")
                || free.contains("(-0.000, -0.000, -1.000)"),
            "{free}"
        );
        assert!(free_motion(&cs[..5]).unwrap().contains("5 directions are fixed"));
        assert!(free_motion(&rps()).is_none());
        let all_z: Vec<Constraint> =
            (0..6).map(|k| c([k as f64 * 10.0, (k % 2) as f64 * 7.0, 0.0], [0.0, 0.0, 1.0])).collect();
        assert!(free_motion(&all_z).unwrap().contains("shift") || free_motion(&all_z).unwrap().contains("turn"));
    }
}
