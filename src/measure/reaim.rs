//! The re-aim hint: the sensor pose from which the hole would be seen at the image centre,
//! along its normal, at the calibrated stand-off — a suggestion for the cell, not a control
//! loop. A hole seen far off-axis, near the border or out of the depth of field measures
//! better from there.

use crate::calib::SensorCalibration;
use nalgebra::{Isometry3, Point2, Point3, Translation3, Unit, UnitQuaternion, Vector3};

/// Where to look from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReAim {
    /// The suggested sensor pose in the current sensor frame (mm): a point given in the
    /// suggested frame, mapped into the current one. Its optical axis runs along the hole's
    /// normal through the hole's centre, which lies at `standoff_mm` on it; its orientation
    /// is the current one turned by the smallest rotation that takes the optical axis there.
    pub sensor_from_target: Isometry3<f64>,
    /// The calibrated stand-off, mm.
    pub standoff_mm: f64,
    /// How far from the principal point the hole's centre is seen now, px.
    pub offset_px: f64,
    /// The angle between the hole's normal and the line of sight to its centre now, deg.
    pub view_angle_deg: f64,
}

/// The calibrated stand-off: the depth at which the two laser sheets' common line passes
/// nearest the optical axis (where the lines cross at the image centre).
pub fn standoff_mm(calib: &SensorCalibration) -> f64 {
    let [a, b] = calib.lasers;
    let (n1, n2) = (a.normal.into_inner(), b.normal.into_inner());
    let dir = n1.cross(&n2);
    let c = n1.dot(&n2);
    let det = 1.0 - c * c;
    // The least-norm point on both sheets, then the point of their line nearest the z axis.
    let on = n1 * ((a.offset_mm - c * b.offset_mm) / det) + n2 * ((b.offset_mm - c * a.offset_mm) / det);
    let (d, z) = (dir, Vector3::z());
    let (dd, dz) = (d.dot(&d), d.dot(&z));
    let denom = dd - dz * dz;
    let t = if denom.abs() < 1e-12 { 0.0 } else { (dz * on.dot(&z) - on.dot(&d)) / denom };
    (on + d * t).z
}

/// The re-aim hint for a hole centred at `center` (sensor frame, mm) with `normal` (towards
/// the sensor).
pub fn re_aim(calib: &SensorCalibration, center: &Point3<f64>, normal: &Unit<Vector3<f64>>) -> ReAim {
    let standoff = standoff_mm(calib);
    let axis = -normal.into_inner();
    // The smallest turn that takes the optical axis onto the new one (about x when they are
    // opposite, which a hole facing away from the sensor would need).
    let rotation = UnitQuaternion::rotation_between(&Vector3::z(), &axis)
        .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI));
    let origin = center - axis * standoff;
    let sensor_from_target = Isometry3::from_parts(Translation3::from(origin.coords), rotation);
    let cam = &calib.camera;
    // Where the projection fails (a centre outside the model's reach), its pinhole estimate.
    let pinhole_px = cam.fx * center.coords.xy().norm() / center.z.abs().max(1e-9);
    let offset_px = cam.project(center).map_or(pinhole_px, |p| (p - Point2::new(cam.cx, cam.cy)).norm());
    let sight = -center.coords.normalize();
    ReAim {
        sensor_from_target,
        standoff_mm: standoff,
        offset_px,
        view_angle_deg: normal.dot(&sight).clamp(-1.0, 1.0).acos().to_degrees(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::measure::test_support::calib;

    #[test]
    fn the_design_sensor_stands_off_100_mm_where_its_lines_cross_the_axis() {
        // calib/sensor.toml: both sheets meet the optical axis at z = 100 mm.
        assert!((standoff_mm(calib()) - 100.0).abs() < 1e-6, "{}", standoff_mm(calib()));
    }

    #[test]
    fn from_the_suggested_pose_the_hole_is_on_the_axis_at_the_stand_off_and_seen_along_its_normal() {
        let center = Point3::new(6.0, -4.0, 95.0);
        let normal = Unit::new_normalize(Vector3::new(0.3, -0.2, -1.0));
        let hint = re_aim(calib(), &center, &normal);
        let target_from_sensor = hint.sensor_from_target.inverse();
        let seen = target_from_sensor * center;
        assert!((seen - Point3::new(0.0, 0.0, hint.standoff_mm)).norm() < 1e-9, "{seen}");
        let n = target_from_sensor.rotation * normal.into_inner();
        assert!((n + Vector3::z()).norm() < 1e-12, "{n}");
        // The smallest turn: by the angle between the two optical axes, about an axis across both.
        let turn = hint.sensor_from_target.rotation;
        assert!((turn.angle() - Vector3::z().angle(&-normal.into_inner())).abs() < 1e-12, "{}", turn.angle());
        assert!(turn.axis().unwrap().dot(&Vector3::z()).abs() < 1e-12);
        assert!(hint.offset_px > 300.0 && hint.view_angle_deg > 10.0, "{hint:?}");
        // A hole already there: no move.
        let there = re_aim(calib(), &Point3::new(0.0, 0.0, 100.0), &-Vector3::z_axis());
        assert!(
            there.sensor_from_target.translation.vector.norm() < 1e-9
                && there.sensor_from_target.rotation.angle() < 1e-12
        );
        assert!(there.offset_px < 1e-9 && there.view_angle_deg < 1e-6);
    }
}
