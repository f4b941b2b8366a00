//! Circle fits in a plane's own 2D coordinates: the algebraic (Kåsa) fit as a start, then
//! the geometric fit (Gauss-Newton on the orthogonal distances `|p - c| - r`) with robust
//! trimming of stray points. The back-projection of a round hole's top rim onto its
//! surface plane is a circle, so this fit gives centre, diameter and residual at once.

use nalgebra::{Matrix3, Point2, Vector2, Vector3};

/// A circle in 2D, mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Circle {
    /// Centre, mm.
    pub center: Point2<f64>,
    /// Radius, mm.
    pub radius_mm: f64,
}

/// Options of the robust geometric circle fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CircleFitOptions {
    /// Residuals beyond this many robust sigmas are rejected.
    pub reject_sigmas: f64,
    /// Never reject points closer than this to the circle, mm.
    pub min_threshold_mm: f64,
}

impl Default for CircleFitOptions {
    fn default() -> Self {
        Self { reject_sigmas: 3.0, min_threshold_mm: 0.003 }
    }
}

impl CircleFitOptions {
    /// The rejection threshold for these absolute residuals: `reject_sigmas` robust sigmas
    /// (1.4826 MAD), never below `min_threshold_mm`.
    pub fn threshold(&self, mut abs_residuals: Vec<f64>) -> f64 {
        let sigma = 1.4826 * crate::numeric::median(&mut abs_residuals);
        (self.reject_sigmas * sigma).max(self.min_threshold_mm)
    }
}

/// A robust circle fit.
#[derive(Debug, Clone, PartialEq)]
pub struct CircleFit {
    /// The circle.
    pub circle: Circle,
    /// Per input point: kept for the final fit.
    pub inliers: Vec<bool>,
    /// RMS of the inliers' radial residuals, mm.
    pub rms_mm: f64,
}

/// Kåsa's algebraic fit `x^2 + y^2 + D x + E y + F = 0` on centred coordinates.
/// `None` with fewer than 3 points or collinear points.
pub fn fit_circle_algebraic(points: &[Point2<f64>]) -> Option<Circle> {
    if points.len() < 3 {
        return None;
    }
    let mean = points.iter().fold(Vector2::zeros(), |a, p| a + p.coords) / points.len() as f64;
    let mut m = Matrix3::zeros();
    let mut rhs = Vector3::zeros();
    for p in points {
        let d = p.coords - mean;
        let row = Vector3::new(d.x, d.y, 1.0);
        m += row * row.transpose();
        rhs -= row * d.norm_squared();
    }
    let s = m.lu().solve(&rhs)?;
    let center = Vector2::new(-s.x / 2.0, -s.y / 2.0);
    let r2 = center.norm_squared() - s.z;
    (r2 > 0.0 && r2.is_finite()).then(|| Circle { center: Point2::from(center + mean), radius_mm: r2.sqrt() })
}

/// Geometric least squares (Gauss-Newton on `|p - c| - r`) on the points selected by
/// `keep`, starting at `start`; `None` when it leaves the circles or the system is singular.
pub fn fit_circle_geometric(points: &[Point2<f64>], keep: &[bool], start: Circle) -> Option<Circle> {
    let mut c = start;
    for _ in 0..50 {
        let mut jtj = Matrix3::zeros();
        let mut jtr = Vector3::zeros();
        for (p, _) in points.iter().zip(keep).filter(|(_, k)| **k) {
            let d = p - c.center;
            let dist = d.norm();
            if dist < 1e-12 {
                continue;
            }
            let residual = dist - c.radius_mm;
            let j = Vector3::new(-d.x / dist, -d.y / dist, -1.0);
            jtj += j * j.transpose();
            jtr += j * residual;
        }
        let step = jtj.cholesky()?.solve(&jtr);
        c.center -= Vector2::new(step.x, step.y);
        c.radius_mm -= step.z;
        if !(c.radius_mm > 0.0 && c.radius_mm.is_finite()) {
            return None;
        }
        if step.norm() < 1e-12 {
            break;
        }
    }
    Some(c)
}

/// Robust geometric circle fit: algebraic start, geometric refinement, then trimming at
/// `reject_sigmas` robust sigmas (1.4826 MAD) until the inlier set is stable.
pub fn fit_circle_robust(points: &[Point2<f64>], options: &CircleFitOptions) -> Option<CircleFit> {
    let start = fit_circle_algebraic(points)?;
    let mut inliers = vec![true; points.len()];
    let mut circle = fit_circle_geometric(points, &inliers, start)?;
    for _ in 0..15 {
        let residuals: Vec<f64> =
            points.iter().map(|p| ((p - circle.center).norm() - circle.radius_mm).abs()).collect();
        let threshold = options.threshold(residuals.clone());
        let next: Vec<bool> = residuals.iter().map(|r| *r <= threshold).collect();
        if next.iter().filter(|k| **k).count() < 3 {
            return None;
        }
        let stable = next == inliers;
        inliers = next;
        circle = fit_circle_geometric(points, &inliers, circle)?;
        if stable {
            break;
        }
    }
    let (sum, count) = points
        .iter()
        .zip(&inliers)
        .filter(|(_, k)| **k)
        .map(|(p, _)| ((p - circle.center).norm() - circle.radius_mm).powi(2))
        .fold((0.0, 0usize), |(s, n), r2| (s + r2, n + 1));
    Some(CircleFit { circle, inliers, rms_mm: (sum / count as f64).sqrt() })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arc(center: Point2<f64>, r: f64, n: usize, from: f64, to: f64) -> Vec<Point2<f64>> {
        (0..n)
            .map(|i| {
                let a = from + (to - from) * i as f64 / (n - 1) as f64;
                center + Vector2::new(a.cos(), a.sin()) * r
            })
            .collect()
    }

    #[test]
    fn recovers_an_exact_circle_from_a_partial_arc() {
        let truth = Point2::new(3.0, -4.0);
        let points = arc(truth, 4.5, 100, 0.3, 3.5);
        let fit = fit_circle_robust(&points, &CircleFitOptions::default()).unwrap();
        assert!((fit.circle.center - truth).norm() < 1e-10);
        assert!((fit.circle.radius_mm - 4.5).abs() < 1e-10);
    }

    #[test]
    fn rejects_stray_points_that_would_bias_the_fit() {
        let truth = Point2::new(0.5, 0.25);
        let mut points = arc(truth, 3.0, 360, 0.0, std::f64::consts::TAU * 359.0 / 360.0);
        // A crescent of 40 points pulled 0.3 mm inwards, like a bottom-rim confusion.
        for p in points.iter_mut().take(40) {
            *p = truth + (*p - truth) * 0.9;
        }
        let fit = fit_circle_robust(&points, &CircleFitOptions::default()).unwrap();
        assert!((fit.circle.center - truth).norm() < 1e-9, "{}", fit.circle.center);
        assert_eq!(fit.inliers.iter().filter(|k| !**k).count(), 40);
        let plain = fit_circle_algebraic(&points).unwrap();
        assert!((plain.center - truth).norm() > 1e-3);
    }
}
