//! The calibrated model as a parameter vector: the camera's nine intrinsics, one pose per
//! view, the two laser sheets; and their local increments, so that a solver can step in flat
//! vectors while rotations and unit normals stay what they are.

use crate::calib::SensorCalibration;
use crate::geometry::Plane;
use crate::geometry::camera::Camera;
use nalgebra::{Isometry3, Point2, Point3, Translation3, Unit, UnitQuaternion, Vector3};

pub use crate::calib::INTRINSIC_NAMES;

/// Units of the intrinsics, in [`INTRINSIC_NAMES`] order.
pub const INTRINSIC_UNITS: [&str; 9] = ["px", "px", "px", "px", "", "", "", "", ""];

/// Central-difference steps of the intrinsics, the pose increments (rotation rad,
/// translation mm) and the sheet increments (normal tilt rad, offset mm).
const INTRINSIC_STEP: [f64; 9] = [1e-3, 1e-3, 1e-3, 1e-3, 1e-7, 1e-7, 1e-8, 1e-8, 1e-7];
const POSE_STEP: [f64; 6] = [1e-7, 1e-7, 1e-7, 1e-6, 1e-6, 1e-6];
const SHEET_STEP: [f64; 3] = [1e-7, 1e-7, 1e-6];

/// The state a calibration solves for.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    /// `fx, fy, cx, cy, k1, k2, p1, p2, k3`.
    pub intrinsics: [f64; 9],
    /// Image size, px.
    pub size: (u32, u32),
    /// `camera_from_target` per view.
    pub poses: Vec<Isometry3<f64>>,
    /// Laser sheets x and y (`n . p = d`, sensor frame).
    pub sheets: [Plane; 2],
}

impl Model {
    /// The camera of these intrinsics; `None` when a step led to values no camera has.
    pub fn camera(&self) -> Option<Camera> {
        let [fx, fy, cx, cy, k1, k2, p1, p2, k3] = self.intrinsics;
        Camera::try_new(self.size.0, self.size.1, fx, fy, cx, cy, [k1, k2, p1, p2, k3]).ok()
    }

    /// `base` with this model's camera and sheets; `None` when the intrinsics are no camera.
    pub fn calibration(&self, base: &SensorCalibration) -> Option<SensorCalibration> {
        let mut calib = base.clone();
        calib.camera = self.camera()?;
        calib.lasers = self.sheets;
        Some(calib)
    }

    /// Steps intrinsic `i` by `delta`.
    pub fn step_intrinsic(&mut self, i: usize, delta: f64) {
        self.intrinsics[i] += delta;
    }

    /// Steps a pose by a local increment `[ω (rad), τ (mm)]`: `R ← exp(ω) R`, `t ← t + τ`.
    pub fn step_pose(&mut self, view: usize, delta: &[f64]) {
        let pose = &mut self.poses[view];
        let w = Vector3::new(delta[0], delta[1], delta[2]);
        pose.rotation = UnitQuaternion::from_scaled_axis(w) * pose.rotation;
        pose.translation = Translation3::from(pose.translation.vector + Vector3::new(delta[3], delta[4], delta[5]));
    }

    /// Steps a sheet by a local increment `[a, b (rad), c (mm)]`: the normal tilts by `a`
    /// and `b` about two axes normal to it ([`Plane::tilt_basis`]) and the offset grows by `c`.
    pub fn step_sheet(&mut self, sheet: usize, delta: &[f64]) {
        let plane = &mut self.sheets[sheet];
        *plane = plane.tilted(delta[0], delta[1]);
        plane.offset_mm += delta[2];
    }

    /// The model after a step of the whole parameter vector in [`Layout`] order.
    pub fn stepped(&self, layout: &Layout, delta: &[f64]) -> Self {
        let mut m = self.clone();
        for (k, &i) in layout.free_intrinsics.iter().enumerate() {
            m.step_intrinsic(i, delta[k]);
        }
        for v in 0..self.poses.len() {
            m.step_pose(v, &delta[layout.pose(v)..layout.pose(v) + 6]);
        }
        if let Some(s) = layout.sheets {
            for k in 0..2 {
                m.step_sheet(k, &delta[s + 3 * k..s + 3 * k + 3]);
            }
        }
        m
    }
}

/// Where each parameter sits in the flat vector: the free intrinsics, 6 per pose, then 3 per
/// sheet when the sheets are solved for.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// Indices (into [`INTRINSIC_NAMES`]) of the intrinsics solved for.
    pub free_intrinsics: Vec<usize>,
    /// Number of views.
    pub views: usize,
    /// Start of the sheets' increments, when solved for.
    pub sheets: Option<usize>,
}

impl Layout {
    /// A layout of `views` poses, intrinsics `free_intrinsics`, and the sheets if `sheets`.
    pub fn new(free_intrinsics: Vec<usize>, views: usize, sheets: bool) -> Self {
        let start = free_intrinsics.len() + 6 * views;
        Self { free_intrinsics, views, sheets: sheets.then_some(start) }
    }

    /// The first index of a view's pose increment.
    pub fn pose(&self, view: usize) -> usize {
        self.free_intrinsics.len() + 6 * view
    }

    /// Length of the parameter vector.
    pub fn len(&self) -> usize {
        self.free_intrinsics.len() + 6 * self.views + if self.sheets.is_some() { 6 } else { 0 }
    }

    /// True for a layout with nothing to solve.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The central-difference step of every parameter.
    pub fn steps(&self) -> Vec<f64> {
        let mut steps: Vec<f64> = self.free_intrinsics.iter().map(|&i| INTRINSIC_STEP[i]).collect();
        for _ in 0..self.views {
            steps.extend_from_slice(&POSE_STEP);
        }
        if self.sheets.is_some() {
            steps.extend_from_slice(&SHEET_STEP);
            steps.extend_from_slice(&SHEET_STEP);
        }
        steps
    }
}

/// A point of the target plane, `(x, y, 0)` of the target frame, seen at pixel `pixel`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CornerSeen {
    /// On the target, mm.
    pub target_mm: Point2<f64>,
    /// In the image, px.
    pub pixel: Point2<f64>,
}

/// The reprojection residual of a target corner, px: projected minus seen; `None` behind
/// the camera.
pub fn corner_residual(camera: &Camera, pose: &Isometry3<f64>, corner: &CornerSeen) -> Option<[f64; 2]> {
    let p = pose * Point3::new(corner.target_mm.x, corner.target_mm.y, 0.0);
    let q = camera.project(&p)?;
    Some([q.x - corner.pixel.x, q.y - corner.pixel.y])
}

/// The plane of a view's surface in the sensor frame: the target's `z = offset_mm` plane.
pub fn surface_plane(pose: &Isometry3<f64>, offset_mm: f64) -> Plane {
    let normal = Unit::new_normalize(pose.rotation * Vector3::z());
    let on = pose * Point3::new(0.0, 0.0, offset_mm);
    Plane::through(&on, normal)
}

/// The residual of a laser stripe centre, mm: where its ray meets the view's surface, the
/// signed distance from the sheet; `None` when the ray misses the surface.
pub fn laser_residual(camera: &Camera, surface: &Plane, sheet: &Plane, pixel: Point2<f64>) -> Option<f64> {
    let ray = camera.ray_in_sensor(pixel)?;
    let p = surface.intersect_ray(&ray)?;
    Some(sheet.signed_distance(&p))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> Model {
        let sheet = |n: [f64; 3]| Plane { normal: Unit::new_normalize(Vector3::from(n)), offset_mm: 44.7 };
        Model {
            intrinsics: [5209.0, 5209.0, 649.5, 514.5, -0.04, 0.01, 0.0, 0.0, 0.0],
            size: (1300, 1030),
            poses: vec![Isometry3::translation(-8.0, -6.0, 100.0)],
            sheets: [sheet([0.0, 0.894, 0.447]), sheet([0.894, 0.0, 0.447])],
        }
    }

    #[test]
    fn a_zero_step_changes_nothing_and_a_step_moves_what_it_names() {
        let m = model();
        let layout = Layout::new(vec![0, 1, 2, 3, 4, 5, 6, 7], 1, true);
        assert_eq!((layout.len(), layout.steps().len(), layout.pose(0)), (8 + 6 + 6, 20, 8));
        assert_eq!(m.stepped(&layout, &vec![0.0; layout.len()]), m);
        let mut delta = vec![0.0; layout.len()];
        delta[2] = 1.5; // cx
        delta[layout.pose(0) + 5] = 2.0; // t_z
        delta[layout.sheets.unwrap() + 5] = 0.25; // offset of sheet y
        let s = m.stepped(&layout, &delta);
        assert_eq!((s.intrinsics[2], s.poses[0].translation.z, s.sheets[1].offset_mm), (651.0, 102.0, 44.95));
        assert_eq!(s.sheets[0], m.sheets[0]);
        let tilt = [1e-3, 0.0, 0.0];
        let mut t = m.clone();
        t.step_sheet(0, &tilt);
        assert!((t.sheets[0].normal.angle(&m.sheets[0].normal) - 1e-3).abs() < 1e-9);
    }

    /// A corner seen where the model projects it has no residual; a stripe centre whose ray
    /// meets the surface on the sheet has none either.
    #[test]
    fn residuals_vanish_on_the_model() {
        let m = model();
        let camera = m.camera().unwrap();
        let target = Point2::new(4.0, 2.0);
        let pixel = camera.project(&(m.poses[0] * Point3::new(4.0, 2.0, 0.0))).unwrap();
        let r = corner_residual(&camera, &m.poses[0], &CornerSeen { target_mm: target, pixel }).unwrap();
        assert!(r[0].abs() < 1e-9 && r[1].abs() < 1e-9);
        let surface = surface_plane(&m.poses[0], 0.0);
        assert!((surface.offset_mm - 100.0).abs() < 1e-12);
        // The point of the surface on sheet x straight ahead in y: n.p = d with x = 0.
        let sheet = m.sheets[0];
        let y = (sheet.offset_mm - sheet.normal.z * 100.0) / sheet.normal.y;
        let on = camera.project(&Point3::new(0.0, y, 100.0)).unwrap();
        assert!(laser_residual(&camera, &surface, &sheet, on).unwrap().abs() < 1e-9);
    }
}
