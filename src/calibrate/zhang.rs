//! The closed-form start of a camera calibration (Zhang 2000): a homography per view of the
//! planar target, the intrinsics from their constraints, and each view's pose.

use nalgebra::{DMatrix, Isometry3, Matrix3, Point2, Rotation3, Translation3, UnitQuaternion, Vector3};

/// The homography `pixel ~ H (x, y, 1)` of a planar target, by the normalised DLT.
///
/// `None` when there are fewer than 4 points or they are degenerate.
pub fn homography(target_mm: &[Point2<f64>], pixels: &[Point2<f64>]) -> Option<Matrix3<f64>> {
    if target_mm.len() < 4 || target_mm.len() != pixels.len() {
        return None;
    }
    let (ta, tb) = (normaliser(target_mm)?, normaliser(pixels)?);
    let mut a = DMatrix::<f64>::zeros(2 * target_mm.len(), 9);
    for (i, (p, q)) in target_mm.iter().zip(pixels).enumerate() {
        let p = ta * Vector3::new(p.x, p.y, 1.0);
        let q = tb * Vector3::new(q.x, q.y, 1.0);
        let (x, y, u, v) = (p.x, p.y, q.x, q.y);
        let rows = [[-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u], [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v]];
        for (k, row) in rows.iter().enumerate() {
            for (j, value) in row.iter().enumerate() {
                a[(2 * i + k, j)] = *value;
            }
        }
    }
    let h = smallest_right_singular_vector(&(a.transpose() * &a))?;
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    // Points on a line (in either plane) give a rank-deficient map, not a homography.
    let sv = hn.singular_values();
    if !(sv.min() > 1e-6 * sv.max()) {
        return None;
    }
    let h = tb.try_inverse()? * hn * ta;
    let scale = h[(2, 2)];
    (scale.abs() > 1e-12 && h.iter().all(|v| v.is_finite())).then(|| h / scale)
}

/// The similarity that moves points to their centroid and scales them to a mean distance of
/// √2 (Hartley's normalisation).
fn normaliser(points: &[Point2<f64>]) -> Option<Matrix3<f64>> {
    let n = points.len() as f64;
    let (mx, my) = (points.iter().map(|p| p.x).sum::<f64>() / n, points.iter().map(|p| p.y).sum::<f64>() / n);
    let mean_dist = points.iter().map(|p| ((p.x - mx).powi(2) + (p.y - my).powi(2)).sqrt()).sum::<f64>() / n;
    if !(mean_dist > 1e-12) {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / mean_dist;
    Some(Matrix3::new(s, 0.0, -s * mx, 0.0, s, -s * my, 0.0, 0.0, 1.0))
}

/// The unit vector that minimises `x' M x` for a symmetric positive semi-definite `M`;
/// `None` when that minimum is not unique (the two smallest eigenvalues are both
/// negligible: the data leave more than a scale free).
fn smallest_right_singular_vector(m: &DMatrix<f64>) -> Option<Vec<f64>> {
    let eig = m.clone().symmetric_eigen();
    let mut order: Vec<usize> = (0..eig.eigenvalues.len()).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let largest = eig.eigenvalues[*order.last()?];
    if !(eig.eigenvalues[order[1]] > 1e-12 * largest) {
        return None;
    }
    Some(eig.eigenvectors.column(order[0]).iter().copied().collect())
}

/// Intrinsics of a pinhole camera without skew.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PinholeStart {
    /// Focal length along u, px.
    pub fx: f64,
    /// Focal length along v, px.
    pub fy: f64,
    /// Principal point u, px.
    pub cx: f64,
    /// Principal point v, px.
    pub cy: f64,
}

impl PinholeStart {
    fn k(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }
}

/// Zhang's closed form: the intrinsics (zero skew) from three or more homographies of an
/// image of `width` x `height` px (pixels are scaled to about ±1 around the image centre
/// first, so that the system is well conditioned).
///
/// `None` when the views do not determine them (too few, or too similar: the conic `B` is
/// not positive definite).
pub fn zhang_intrinsics(homographies: &[Matrix3<f64>], width: u32, height: u32) -> Option<PinholeStart> {
    if homographies.len() < 3 {
        return None;
    }
    let s = f64::from(width.max(height)) / 2.0;
    let (u0, v0) = ((f64::from(width) - 1.0) / 2.0, (f64::from(height) - 1.0) / 2.0);
    let n = Matrix3::new(1.0 / s, 0.0, -u0 / s, 0.0, 1.0 / s, -v0 / s, 0.0, 0.0, 1.0);
    // v_ij of Zhang's paper, for columns i and j of H.
    let v = |h: &Matrix3<f64>, i: usize, j: usize| {
        let (a, b) = (h.column(i), h.column(j));
        [
            a[0] * b[0],
            a[0] * b[1] + a[1] * b[0],
            a[1] * b[1],
            a[2] * b[0] + a[0] * b[2],
            a[2] * b[1] + a[1] * b[2],
            a[2] * b[2],
        ]
    };
    // Zero skew is a row of its own: B12 = 0.
    let rows = 2 * homographies.len() + 1;
    let mut m = DMatrix::<f64>::zeros(rows, 6);
    for (k, h) in homographies.iter().enumerate() {
        let h = n * h;
        let h = h / h.column(0).norm().max(h.column(1).norm());
        let (v12, v11, v22) = (v(&h, 0, 1), v(&h, 0, 0), v(&h, 1, 1));
        for j in 0..6 {
            m[(2 * k, j)] = v12[j];
            m[(2 * k + 1, j)] = v11[j] - v22[j];
        }
    }
    m[(rows - 1, 1)] = 1.0;
    let b = smallest_right_singular_vector(&(m.transpose() * &m))?;
    let b = if b[0] < 0.0 { b.iter().map(|x| -x).collect::<Vec<_>>() } else { b };
    let (b11, b12, b22, b13, b23, b33) = (b[0], b[1], b[2], b[3], b[4], b[5]);
    let den = b11 * b22 - b12 * b12;
    if !(b11 > 0.0 && den > 0.0) {
        return None;
    }
    let cy = (b12 * b13 - b11 * b23) / den;
    let lambda = b33 - (b13 * b13 + cy * (b12 * b13 - b11 * b23)) / b11;
    if !(lambda / b11 > 0.0) {
        return None;
    }
    let fx = (lambda / b11).sqrt();
    let fy = (lambda * b11 / den).sqrt();
    let cx = -b13 * fx * fx / lambda;
    let start = PinholeStart { fx: fx * s, fy: fy * s, cx: cx * s + u0, cy: cy * s + v0 };
    [start.fx, start.fy, start.cx, start.cy].iter().all(|x| x.is_finite()).then_some(start)
}

/// The pose `camera_from_target` of a view from its homography and the intrinsics: the
/// rotation's columns from `K⁻¹ H`, made orthonormal (the nearest rotation), the target in
/// front of the camera.
pub fn pose_from_homography(h: &Matrix3<f64>, start: &PinholeStart) -> Option<Isometry3<f64>> {
    let m = start.k().try_inverse()? * h;
    let scale = 1.0 / m.column(0).norm();
    let mut m = m * scale;
    if m[(2, 2)] < 0.0 {
        m = -m; // the target's origin lies in front of the camera
    }
    let (r1, r2) = (m.column(0).into_owned(), m.column(1).into_owned());
    let r = Matrix3::from_columns(&[r1, r2, r1.cross(&r2)]);
    let svd = r.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut rot = u * vt;
    if rot.determinant() < 0.0 {
        rot = -rot;
    }
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rot));
    let t: Vector3<f64> = m.column(2).into_owned();
    Some(Isometry3::from_parts(Translation3::from(t), rotation))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    fn project(k: &PinholeStart, pose: &Isometry3<f64>, p: &Point2<f64>) -> Point2<f64> {
        let q = pose * Point3::new(p.x, p.y, 0.0);
        Point2::new(k.fx * q.x / q.z + k.cx, k.fy * q.y / q.z + k.cy)
    }

    fn grid() -> Vec<Point2<f64>> {
        (0..63).map(|k| Point2::new(2.0 * (k % 9) as f64, 2.0 * (k / 9) as f64)).collect()
    }

    fn pose(axis: [f64; 3], angle_deg: f64, t: [f64; 3]) -> Isometry3<f64> {
        let axis = nalgebra::Unit::new_normalize(Vector3::from(axis));
        Isometry3::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            UnitQuaternion::from_axis_angle(&axis, angle_deg.to_radians()),
        )
    }

    /// A hand-made camera and views: the closed form gives them back exactly from noiseless
    /// corners, and the homography maps the target onto the pixels.
    #[test]
    fn the_closed_form_recovers_a_known_camera_and_its_poses() {
        let k = PinholeStart { fx: 5200.0, fy: 5190.0, cx: 655.0, cy: 508.0 };
        let poses = [
            pose([1.0, 0.0, 0.0], 30.0, [-8.0, -6.0, 95.0]),
            pose([0.0, 1.0, 0.0], -28.0, [-7.0, -5.0, 100.0]),
            pose([1.0, 1.0, 0.0], 25.0, [-8.0, -7.0, 105.0]),
            pose([0.3, -1.0, 0.1], 33.0, [-6.0, -6.0, 98.0]),
        ];
        let target = grid();
        let hs: Vec<Matrix3<f64>> = poses
            .iter()
            .map(|pose| {
                let px: Vec<Point2<f64>> = target.iter().map(|p| project(&k, pose, p)).collect();
                let h = homography(&target, &px).unwrap();
                for (p, q) in target.iter().zip(&px) {
                    let m = h * Vector3::new(p.x, p.y, 1.0);
                    assert!((Point2::new(m.x / m.z, m.y / m.z) - q).norm() < 1e-6);
                }
                h
            })
            .collect();
        let got = zhang_intrinsics(&hs, 1300, 1030).unwrap();
        assert!((got.fx - k.fx).abs() < 0.05 && (got.fy - k.fy).abs() < 0.05, "{got:?}");
        assert!((got.cx - k.cx).abs() < 0.05 && (got.cy - k.cy).abs() < 0.05, "{got:?}");
        for (h, truth) in hs.iter().zip(&poses) {
            let p = pose_from_homography(h, &got).unwrap();
            assert!((p.translation.vector - truth.translation.vector).norm() < 1e-3);
            assert!(p.rotation.angle_to(&truth.rotation) < 1e-6);
        }
    }

    #[test]
    fn too_few_or_degenerate_views_give_no_start() {
        let target = grid();
        let k = PinholeStart { fx: 5200.0, fy: 5200.0, cx: 650.0, cy: 515.0 };
        let frontal = pose([1.0, 0.0, 0.0], 0.0, [-8.0, -6.0, 100.0]);
        let px: Vec<Point2<f64>> = target.iter().map(|p| project(&k, &frontal, p)).collect();
        let h = homography(&target, &px).unwrap();
        assert!(zhang_intrinsics(&[h, h], 1300, 1030).is_none());
        assert!(homography(&target[..3], &px[..3]).is_none());
        assert!(zhang_intrinsics(&[h, h, h], 1300, 1030).is_none(), "three copies of one frontal view");
        let on_a_line: Vec<Point2<f64>> = px.iter().map(|p| Point2::new(p.x, 500.0)).collect();
        assert!(homography(&target, &on_a_line).is_none(), "corners seen on a line");
    }
}
