//! The paper's conic fit: `a X^2 + b XY + c Y^2 + d X + e Y + 1 = 0` by least squares on
//! centred, scaled coordinates, with the centre in closed form
//! `X0 = (b e - 2 c d) / (4 a c - b^2)`, `Y0 = (b d - 2 a e) / (4 a c - b^2)`
//! (the rotation by `tan 2 theta = b / (a - c)` of the paper, without its 0/0 for a
//! frontal hole), and the semi-axes from the eigenvalues of the quadratic form.

use nalgebra::{Matrix2, Point2, SMatrix, SVector, Vector2};

/// An ellipse fitted as a conic.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ellipse {
    /// Centre.
    pub center: Point2<f64>,
    /// Semi-major axis length.
    pub semi_major: f64,
    /// Semi-minor axis length.
    pub semi_minor: f64,
    /// Angle of the major axis from the x axis, rad.
    pub angle_rad: f64,
}

/// Least-squares conic with the constant normalised to 1, on coordinates centred on the
/// points' mean and scaled to unit RMS radius. `None` when the conic is not an ellipse.
pub fn fit_ellipse_paper(points: &[Point2<f64>]) -> Option<Ellipse> {
    if points.len() < 5 {
        return None;
    }
    let n = points.len() as f64;
    let mean = points.iter().fold(Vector2::zeros(), |a, p| a + p.coords) / n;
    let scale = (points.iter().map(|p| (p.coords - mean).norm_squared()).sum::<f64>() / n).sqrt();
    if !(scale > 0.0) {
        return None;
    }
    let mut ata = SMatrix::<f64, 5, 5>::zeros();
    let mut atb = SVector::<f64, 5>::zeros();
    for p in points {
        let q = (p.coords - mean) / scale;
        let row = SVector::<f64, 5>::from([q.x * q.x, q.x * q.y, q.y * q.y, q.x, q.y]);
        ata += row * row.transpose();
        atb -= row;
    }
    let theta = ata.lu().solve(&atb)?;
    let (a, b, c, d, e) = (theta[0], theta[1], theta[2], theta[3], theta[4]);
    let det = 4.0 * a * c - b * b;
    if !(det > 0.0) {
        return None;
    }
    let x0 = (b * e - 2.0 * c * d) / det;
    let y0 = (b * d - 2.0 * a * e) / det;
    let value_at_center = 1.0 + (d * x0 + e * y0) / 2.0;
    let form = Matrix2::new(a, b / 2.0, b / 2.0, c);
    let eigen = form.symmetric_eigen();
    let (l0, l1) = (eigen.eigenvalues[0], eigen.eigenvalues[1]);
    let axis0 = (-value_at_center / l0).sqrt();
    let axis1 = (-value_at_center / l1).sqrt();
    if !(axis0.is_finite() && axis1.is_finite()) {
        return None;
    }
    let (semi_major, semi_minor, major_dir) = if axis0 >= axis1 {
        (axis0, axis1, eigen.eigenvectors.column(0).into_owned())
    } else {
        (axis1, axis0, eigen.eigenvectors.column(1).into_owned())
    };
    Some(Ellipse {
        center: Point2::from(Vector2::new(x0, y0) * scale + mean),
        semi_major: semi_major * scale,
        semi_minor: semi_minor * scale,
        angle_rad: major_dir.y.atan2(major_dir.x),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_rotated_ellipse_through_the_origin() {
        // The rim passes through X = Y = 0: the un-centred normalisation would fail here.
        let (a, b, angle) = (5.0, 3.0, 0.4f64);
        let center = Vector2::new(5.0 * angle.cos(), 5.0 * angle.sin());
        let points: Vec<_> = (0..72)
            .map(|i| {
                let t = i as f64 * std::f64::consts::TAU / 72.0;
                let local = Vector2::new(a * t.cos(), b * t.sin());
                Point2::from(center + nalgebra::Rotation2::new(angle) * local)
            })
            .collect();
        let fit = fit_ellipse_paper(&points).unwrap();
        assert!((fit.center.coords - center).norm() < 1e-9);
        assert!((fit.semi_major - a).abs() < 1e-9 && (fit.semi_minor - b).abs() < 1e-9);
        assert!((fit.angle_rad.rem_euclid(std::f64::consts::PI) - angle).abs() < 1e-9);
    }
}
