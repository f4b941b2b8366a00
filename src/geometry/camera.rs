//! The camera model of `shared/spec/sensor-model.md`: OpenCV pinhole with the five
//! Brown-Conrady coefficients `[k1, k2, p1, p2, k3]`.
//!
//! Pixel (0, 0) is the centre of the top-left pixel; x grows with the column u, y with
//! the row v, z along the optical axis. Normalised coordinates are `(X/Z, Y/Z)`.
//! Undistortion inverts the distortion polynomial by a damped fixed-point iteration
//! refined with Newton steps, to well below 1e-6 px.

use nalgebra::{Matrix2, Point2, Point3, Vector2, Vector3};

/// Why camera intrinsics were refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CameraError {
    /// The image size is zero or absurd.
    #[error("camera size {width} x {height} px is not usable")]
    BadSize {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// A focal length is not a positive finite number.
    #[error("camera focal length {name} = {value} px must be positive and finite")]
    BadFocal {
        /// `fx` or `fy`.
        name: &'static str,
        /// The refused value.
        value: f64,
    },
    /// A principal point or distortion value is not finite.
    #[error("camera parameter {name} = {value} is not finite")]
    NotFinite {
        /// The parameter name.
        name: &'static str,
        /// The refused value.
        value: f64,
    },
}

/// Validated pinhole intrinsics with OpenCV distortion.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along u, px.
    pub fx: f64,
    /// Focal length along v, px.
    pub fy: f64,
    /// Principal point column, px.
    pub cx: f64,
    /// Principal point row, px.
    pub cy: f64,
    /// `[k1, k2, p1, p2, k3]`, OpenCV order.
    pub distortion: [f64; 5],
}

impl Camera {
    /// Checks the intrinsics once so that the rest of the code can trust them.
    ///
    /// # Errors
    /// A zero size, a non-positive focal length or a non-finite value.
    pub fn try_new(
        width: u32,
        height: u32,
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
        distortion: [f64; 5],
    ) -> Result<Self, CameraError> {
        if width == 0 || height == 0 || width > 65_535 || height > 65_535 {
            return Err(CameraError::BadSize { width, height });
        }
        for (name, value) in [("fx", fx), ("fy", fy)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(CameraError::BadFocal { name, value });
            }
        }
        for (name, value) in [("cx", cx), ("cy", cy)] {
            if !value.is_finite() {
                return Err(CameraError::NotFinite { name, value });
            }
        }
        const NAMES: [&str; 5] = ["k1", "k2", "p1", "p2", "k3"];
        for (name, value) in NAMES.iter().zip(distortion) {
            if !value.is_finite() {
                return Err(CameraError::NotFinite { name, value });
            }
        }
        Ok(Self { width, height, fx, fy, cx, cy, distortion })
    }

    /// True when all distortion coefficients are zero.
    pub fn is_distortion_free(&self) -> bool {
        self.distortion.iter().all(|&k| k == 0.0)
    }

    /// Applies the distortion polynomial to undistorted normalised coordinates.
    pub fn distort_normalized(&self, xy: Vector2<f64>) -> Vector2<f64> {
        let [k1, k2, p1, p2, k3] = self.distortion;
        let (x, y) = (xy.x, xy.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        Vector2::new(
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// The Jacobian of [`Camera::distort_normalized`] at `xy`.
    fn distortion_jacobian(&self, xy: Vector2<f64>) -> Matrix2<f64> {
        let [k1, k2, p1, p2, k3] = self.distortion;
        let (x, y) = (xy.x, xy.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let dradial_dr2 = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
        let (dr2_dx, dr2_dy) = (2.0 * x, 2.0 * y);
        Matrix2::new(
            radial + x * dradial_dr2 * dr2_dx + 2.0 * p1 * y + p2 * (dr2_dx + 4.0 * x),
            x * dradial_dr2 * dr2_dy + 2.0 * p1 * x + p2 * dr2_dy,
            y * dradial_dr2 * dr2_dx + p1 * dr2_dx + 2.0 * p2 * y,
            radial + y * dradial_dr2 * dr2_dy + p1 * (dr2_dy + 4.0 * y) + 2.0 * p2 * x,
        )
    }

    /// Distorted normalised coordinates of a pixel (no undistortion).
    pub fn pixel_to_distorted(&self, pixel: Point2<f64>) -> Vector2<f64> {
        Vector2::new((pixel.x - self.cx) / self.fx, (pixel.y - self.cy) / self.fy)
    }

    /// Pixel of distorted normalised coordinates.
    pub fn distorted_to_pixel(&self, xy: Vector2<f64>) -> Point2<f64> {
        Point2::new(self.fx * xy.x + self.cx, self.fy * xy.y + self.cy)
    }

    /// Projects a point in the sensor frame (mm) to a pixel; `None` behind the camera.
    pub fn project(&self, point_in_sensor: &Point3<f64>) -> Option<Point2<f64>> {
        if point_in_sensor.z <= 0.0 {
            return None;
        }
        let xy = Vector2::new(point_in_sensor.x / point_in_sensor.z, point_in_sensor.y / point_in_sensor.z);
        Some(self.distorted_to_pixel(self.distort_normalized(xy)))
    }

    /// Undistorted normalised coordinates `(x', y')` of a pixel: the iterative inverse of
    /// the distortion model. `None` when the iteration does not converge (far outside the
    /// domain where the polynomial is invertible).
    pub fn undistort_pixel(&self, pixel: Point2<f64>) -> Option<Vector2<f64>> {
        let target = self.pixel_to_distorted(pixel);
        if self.is_distortion_free() {
            return Some(target);
        }
        let mut xy = target;
        for _ in 0..30 {
            let residual = self.distort_normalized(xy) - target;
            if residual.norm() < 1e-14 {
                return Some(xy);
            }
            let step = self.distortion_jacobian(xy).try_inverse()? * residual;
            xy -= step;
            if !xy.x.is_finite() || !xy.y.is_finite() {
                return None;
            }
        }
        let residual = self.distort_normalized(xy) - target;
        (residual.norm() < 1e-10).then_some(xy)
    }

    /// The viewing ray of a pixel in the sensor frame, as `(x', y', 1)` (not unit).
    pub fn ray_in_sensor(&self, pixel: Point2<f64>) -> Option<Vector3<f64>> {
        self.undistort_pixel(pixel).map(|xy| Vector3::new(xy.x, xy.y, 1.0))
    }

    /// Millimetres per pixel at depth `z_mm` on the optical axis (mean of both axes).
    pub fn mm_per_px_at(&self, z_mm: f64) -> f64 {
        z_mm * 2.0 / (self.fx + self.fy)
    }

    /// True when the pixel lies inside the image (pixel centres `0..width-1`).
    pub fn contains(&self, pixel: Point2<f64>) -> bool {
        pixel.x >= -0.5 && pixel.y >= -0.5 && pixel.x <= self.width as f64 - 0.5 && pixel.y <= self.height as f64 - 0.5
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera(distortion: [f64; 5]) -> Camera {
        Camera::try_new(1300, 1030, 5209.0, 5209.0, 649.5, 514.5, distortion).unwrap()
    }

    #[test]
    fn projects_a_hand_computed_point() {
        // X = 10, Y = -5, Z = 100: x' = 0.1, y' = -0.05, r2 = 0.0125,
        // radial = 1 - 0.05 * 0.0125 = 0.999375; u = 5209 * 0.0999375 + 649.5.
        let cam = camera([-0.05, 0.0, 0.0, 0.0, 0.0]);
        let pixel = cam.project(&Point3::new(10.0, -5.0, 100.0)).unwrap();
        assert!((pixel.x - 1170.074437_5).abs() < 1e-9, "{}", pixel.x);
        assert!((pixel.y - 254.212781_25).abs() < 1e-9, "{}", pixel.y);
    }

    #[test]
    fn undistortion_inverts_distortion_across_the_image() {
        let cam = camera([-0.05, 0.02, 0.001, -0.0007, 0.01]);
        for v in (0..1030).step_by(103) {
            for u in (0..1300).step_by(130) {
                let pixel = Point2::new(u as f64, v as f64);
                let xy = cam.undistort_pixel(pixel).unwrap();
                let back = cam.distorted_to_pixel(cam.distort_normalized(xy));
                assert!((back - pixel).norm() < 1e-8, "{pixel} -> {back}");
            }
        }
    }

    #[test]
    fn refuses_bad_intrinsics() {
        assert_eq!(
            Camera::try_new(1300, 1030, 0.0, 5209.0, 0.0, 0.0, [0.0; 5]),
            Err(CameraError::BadFocal { name: "fx", value: 0.0 })
        );
        assert!(Camera::try_new(0, 1030, 1.0, 1.0, 0.0, 0.0, [0.0; 5]).is_err());
        assert!(Camera::try_new(10, 10, 1.0, 1.0, 0.0, 0.0, [f64::NAN, 0.0, 0.0, 0.0, 0.0]).is_err());
    }
}
