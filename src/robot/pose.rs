//! Flange poses as robot controllers report them, and their conversions.
//!
//! A flange pose is `frame_from_flange`: the position (mm) of the flange link's origin in
//! the frame link, and its orientation in one of four conventions, each its own field:
//!
//! | field | controller | meaning |
//! |---|---|---|
//! | `quaternion_wxyz` | ABB | unit quaternion `[w, x, y, z]` |
//! | `kuka_abc_deg` | KUKA | `[A, B, C]` deg, intrinsic Z-Y'-X'': `R = Rz(A) Ry(B) Rx(C)` |
//! | `fanuc_wpr_deg` | FANUC | `[W, P, R]` deg, fixed axes X, then Y, then Z: `R = Rz(R) Ry(P) Rx(W)` |
//! | `rotation_vector` | Universal Robots | `[rx, ry, rz]` rad, axis times angle |
//!
//! KUKA's `(A, B, C)` and FANUC's `(W, P, R)` give the same matrix with the angles in
//! reverse order: `kuka_abc_deg = [a, b, c]` equals `fanuc_wpr_deg = [c, b, a]`.
//!
//! Worked example: a flange turned 90° about the frame's z axis, 500 mm along x.
//! `quaternion_wxyz = [0.7071068, 0, 0, 0.7071068]`, `kuka_abc_deg = [90, 0, 0]`,
//! `fanuc_wpr_deg = [0, 0, 90]`, `rotation_vector = [0, 0, 1.5707963]`; all map the flange's
//! x axis to the frame's y axis: `R = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]`.

use super::chain::RobotError;
use nalgebra::{Isometry3, Matrix3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3};

/// A flange pose as sent by a controller (`frame_from_flange`).
#[derive(Debug, Clone, PartialEq)]
pub struct FlangePose {
    /// The URDF link the pose is expressed in (the controller's base frame); the robot's
    /// configured base link when absent.
    pub frame_link: Option<String>,
    /// The URDF link of the flange (the controller's TCP set to zero); the robot's configured
    /// flange link when absent.
    pub flange_link: Option<String>,
    /// Position of the flange in the frame, mm.
    pub position_mm: [f64; 3],
    /// ABB: unit quaternion `[w, x, y, z]`.
    pub quaternion_wxyz: Option<[f64; 4]>,
    /// KUKA: `[A, B, C]` deg, `R = Rz(A) Ry(B) Rx(C)`.
    pub kuka_abc_deg: Option<[f64; 3]>,
    /// FANUC: `[W, P, R]` deg, `R = Rz(R) Ry(P) Rx(W)`.
    pub fanuc_wpr_deg: Option<[f64; 3]>,
    /// Universal Robots: rotation vector, rad.
    pub rotation_vector: Option<[f64; 3]>,
}

/// `Rz(z) Ry(y) Rx(x)`, angles in rad.
pub fn zyx_rotation(z: f64, y: f64, x: f64) -> UnitQuaternion<f64> {
    super::chain::rpy_to_quaternion(x, y, z)
}

/// How a flange pose writes its orientation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RotationConvention {
    /// ABB: `quaternion_wxyz`.
    #[default]
    QuaternionWxyz,
    /// KUKA: `kuka_abc_deg`.
    KukaAbcDeg,
    /// FANUC: `fanuc_wpr_deg`.
    FanucWprDeg,
    /// Universal Robots: `rotation_vector`.
    RotationVector,
}

impl FlangePose {
    /// The convention its orientation is written in (the first given).
    pub fn convention(&self) -> RotationConvention {
        if self.kuka_abc_deg.is_some() {
            RotationConvention::KukaAbcDeg
        } else if self.fanuc_wpr_deg.is_some() {
            RotationConvention::FanucWprDeg
        } else if self.rotation_vector.is_some() {
            RotationConvention::RotationVector
        } else {
            RotationConvention::QuaternionWxyz
        }
    }

    /// `pose` (in the configured base link, of the configured flange link) written in one
    /// convention, the links left to their defaults.
    pub fn of(pose: &Isometry3<f64>, convention: RotationConvention) -> Self {
        let all = PoseConventions::of(pose);
        let mut out = Self {
            frame_link: None,
            flange_link: None,
            position_mm: all.position_mm,
            quaternion_wxyz: None,
            kuka_abc_deg: None,
            fanuc_wpr_deg: None,
            rotation_vector: None,
        };
        match convention {
            RotationConvention::QuaternionWxyz => out.quaternion_wxyz = Some(all.quaternion_wxyz),
            RotationConvention::KukaAbcDeg => out.kuka_abc_deg = Some(all.kuka_abc_deg),
            RotationConvention::FanucWprDeg => out.fanuc_wpr_deg = Some(all.fanuc_wpr_deg),
            RotationConvention::RotationVector => out.rotation_vector = Some(all.rotation_vector),
        }
        out
    }

    /// `frame_from_flange`, mm.
    ///
    /// # Errors
    /// [`RobotError::BadFlangePose`]: not exactly one orientation, a non-unit quaternion or a
    /// non-finite value.
    pub fn frame_from_flange(&self) -> Result<Isometry3<f64>, RobotError> {
        let bad = |m: String| RobotError::BadFlangePose(m);
        if !self.position_mm.iter().all(|v| v.is_finite()) {
            return Err(bad(format!("position_mm {:?} is not finite", self.position_mm)));
        }
        let given = [
            self.quaternion_wxyz.is_some(),
            self.kuka_abc_deg.is_some(),
            self.fanuc_wpr_deg.is_some(),
            self.rotation_vector.is_some(),
        ];
        if given.iter().filter(|g| **g).count() != 1 {
            return Err(bad(
                "give exactly one orientation: quaternion_wxyz, kuka_abc_deg, fanuc_wpr_deg or rotation_vector".into(),
            ));
        }
        let finite = |name: &str, v: &[f64]| {
            if v.iter().all(|x| x.is_finite()) { Ok(()) } else { Err(bad(format!("{name} {v:?} is not finite"))) }
        };
        let rotation = if let Some(q) = self.quaternion_wxyz {
            finite("quaternion_wxyz", &q)?;
            let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
            if (norm - 1.0).abs() > 1e-3 {
                return Err(bad(format!("quaternion_wxyz {q:?} is not a unit quaternion (norm {norm})")));
            }
            UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]))
        } else if let Some([a, b, c]) = self.kuka_abc_deg {
            finite("kuka_abc_deg", &[a, b, c])?;
            zyx_rotation(a.to_radians(), b.to_radians(), c.to_radians())
        } else if let Some([w, p, r]) = self.fanuc_wpr_deg {
            finite("fanuc_wpr_deg", &[w, p, r])?;
            zyx_rotation(r.to_radians(), p.to_radians(), w.to_radians())
        } else if let Some(v) = self.rotation_vector {
            finite("rotation_vector", &v)?;
            UnitQuaternion::from_scaled_axis(Vector3::from(v))
        } else {
            unreachable!("exactly one orientation was checked above")
        };
        let [x, y, z] = self.position_mm;
        Ok(Isometry3::from_parts(Translation3::new(x, y, z), rotation))
    }
}

/// A pose written in every convention (for `holesight fk` and the API).
#[derive(Debug, Clone, PartialEq)]
pub struct PoseConventions {
    /// Position, mm.
    pub position_mm: [f64; 3],
    /// ABB quaternion `[w, x, y, z]` (w ≥ 0).
    pub quaternion_wxyz: [f64; 4],
    /// KUKA `[A, B, C]`, deg.
    pub kuka_abc_deg: [f64; 3],
    /// FANUC `[W, P, R]`, deg.
    pub fanuc_wpr_deg: [f64; 3],
    /// UR rotation vector, rad.
    pub rotation_vector: [f64; 3],
}

impl PoseConventions {
    /// All conventions of one pose.
    pub fn of(pose: &Isometry3<f64>) -> Self {
        let q = pose.rotation;
        let q = if q.w < 0.0 { UnitQuaternion::new_unchecked(-q.into_inner()) } else { q };
        let (roll, pitch, yaw) = zyx_angles(&q.to_rotation_matrix().into_inner());
        let t = pose.translation.vector;
        Self {
            position_mm: [t.x, t.y, t.z],
            quaternion_wxyz: [q.w, q.i, q.j, q.k],
            kuka_abc_deg: [yaw.to_degrees(), pitch.to_degrees(), roll.to_degrees()],
            fanuc_wpr_deg: [roll.to_degrees(), pitch.to_degrees(), yaw.to_degrees()],
            rotation_vector: q.scaled_axis().into(),
        }
    }
}

/// `(x, y, z)` angles (rad) with `R = Rz(z) Ry(y) Rx(x)`; at gimbal lock (|y| = 90°) the
/// x angle is set to zero.
pub fn zyx_angles(r: &Matrix3<f64>) -> (f64, f64, f64) {
    let sy = -r[(2, 0)];
    if sy.abs() < 1.0 - 1e-12 {
        (r[(2, 1)].atan2(r[(2, 2)]), sy.asin(), r[(1, 0)].atan2(r[(0, 0)]))
    } else {
        let y = std::f64::consts::FRAC_PI_2.copysign(sy);
        (0.0, y, (-r[(0, 1)]).atan2(r[(1, 1)]))
    }
}

/// A 4 x 4 row-major matrix of a pose, translation in mm.
pub fn to_matrix_rows(pose: &Isometry3<f64>) -> [[f64; 4]; 4] {
    let m = pose.to_homogeneous();
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

/// The rotation of a row-major 4 x 4 matrix (for tests and readers).
pub fn rotation_of_rows(rows: &[[f64; 4]; 4]) -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::from_fn(|r, c| rows[r][c]))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(q: Option<[f64; 4]>, abc: Option<[f64; 3]>, wpr: Option<[f64; 3]>, rv: Option<[f64; 3]>) -> FlangePose {
        FlangePose {
            frame_link: None,
            flange_link: None,
            position_mm: [500.0, 0.0, 0.0],
            quaternion_wxyz: q,
            kuka_abc_deg: abc,
            fanuc_wpr_deg: wpr,
            rotation_vector: rv,
        }
    }

    #[test]
    fn the_worked_example_in_every_convention() {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let expected = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
        for p in [
            pose(Some([h, 0.0, 0.0, h]), None, None, None),
            pose(None, Some([90.0, 0.0, 0.0]), None, None),
            pose(None, None, Some([0.0, 0.0, 90.0]), None),
            pose(None, None, None, Some([0.0, 0.0, std::f64::consts::FRAC_PI_2])),
        ] {
            let t = p.frame_from_flange().unwrap();
            assert!((t.rotation.to_rotation_matrix().into_inner() - expected).abs().max() < 1e-12);
            assert_eq!(t.translation.vector, Vector3::new(500.0, 0.0, 0.0));
        }
    }

    #[test]
    fn kuka_abc_and_fanuc_wpr_are_the_same_matrix_reversed() {
        // Hand-worked: A = 30°, B = 20°, C = 10°; Rz(30) Ry(20) Rx(10), entry (2, 0) = -sin 20°,
        // entry (0, 0) = cos 30° cos 20°, entry (2, 2) = cos 20° cos 10°.
        let kuka = pose(None, Some([30.0, 20.0, 10.0]), None, None).frame_from_flange().unwrap();
        let fanuc = pose(None, None, Some([10.0, 20.0, 30.0]), None).frame_from_flange().unwrap();
        let m = kuka.rotation.to_rotation_matrix().into_inner();
        let (s20, c20) = 20f64.to_radians().sin_cos();
        assert!((m[(2, 0)] + s20).abs() < 1e-12);
        assert!((m[(0, 0)] - 30f64.to_radians().cos() * c20).abs() < 1e-12);
        assert!((m[(2, 2)] - c20 * 10f64.to_radians().cos()).abs() < 1e-12);
        assert!(kuka.rotation.angle_to(&fanuc.rotation) < 1e-12);
    }

    #[test]
    fn every_convention_round_trips() {
        let original = Isometry3::from_parts(Translation3::new(812.4, -35.1, 402.7), zyx_rotation(2.1, -0.7, 0.4));
        let all = PoseConventions::of(&original);
        for p in [
            pose(Some(all.quaternion_wxyz), None, None, None),
            pose(None, Some(all.kuka_abc_deg), None, None),
            pose(None, None, Some(all.fanuc_wpr_deg), None),
            pose(None, None, None, Some(all.rotation_vector)),
        ] {
            let back = FlangePose { position_mm: all.position_mm, ..p }.frame_from_flange().unwrap();
            assert!(back.rotation.angle_to(&original.rotation) < 1e-12);
            assert!((back.translation.vector - original.translation.vector).norm() < 1e-12);
        }
    }

    #[test]
    fn refuses_ambiguous_or_broken_orientations() {
        let both = pose(Some([1.0, 0.0, 0.0, 0.0]), Some([0.0; 3]), None, None);
        assert!(both.frame_from_flange().unwrap_err().to_string().contains("exactly one orientation"));
        let none = pose(None, None, None, None);
        assert!(none.frame_from_flange().is_err());
        let scaled = pose(Some([2.0, 0.0, 0.0, 0.0]), None, None, None);
        assert!(scaled.frame_from_flange().unwrap_err().to_string().contains("not a unit quaternion"));
    }
}
