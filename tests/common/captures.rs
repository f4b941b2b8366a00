//! Rendered gauge-block captures of PH001 from four robot poses, rendered once per test
//! process and shared by the tests that post them.

use holesight::plan::FeaturePlan;
use holesight::robot::Robot;
use holesight::synth::gauge::{GaugeOptions, write_gauge_dataset};
use serde_json::{Value, json};
use std::sync::OnceLock;

/// Poses rendered.
pub const POSES: usize = 4;

/// The captures: PNG bytes and the joints of each pose.
pub struct Captures {
    /// Laser images.
    pub laser: Vec<Vec<u8>>,
    /// LED images.
    pub led: Vec<Vec<u8>>,
    /// Joints, as the request's `joints` object.
    pub joints: Vec<Value>,
}

impl Captures {
    /// The flange pose of capture `k`'s joints moved by `offset_mm` in the base frame: to the
    /// service a hole displaced by `offset_mm` (the truth of each part's deviation).
    pub fn flange_pose(&self, k: usize, offset_mm: [f64; 3]) -> Value {
        let robot =
            Robot::load(&super::root().join("calib/robot.urdf"), "base_link", "sensor_optical_frame", "tool0").unwrap();
        let joints = serde_json::from_value(self.joints[k].clone()).unwrap();
        let frames = robot.frames(&holesight::robot::RobotPose::Joints(joints)).unwrap();
        let pose =
            nalgebra::Translation3::new(offset_mm[0], offset_mm[1], offset_mm[2]) * frames.base_from_flange.unwrap();
        let (t, r) = (pose.translation.vector, pose.rotation.scaled_axis());
        json!({"position_mm": [t.x, t.y, t.z], "rotation_vector": [r.x, r.y, r.z]})
    }

    /// The meta part of a request for capture `k`.
    pub fn meta(&self, k: usize, request_id: &str, cell: &str, serial: &str) -> Vec<u8> {
        json!({"request_id": request_id, "cell": cell, "part_serial": serial, "feature": "PH001", "joints": self.joints[k]})
            .to_string()
            .into_bytes()
    }
}

/// The captures of PH001, rendered on first use.
pub fn ph001() -> &'static Captures {
    static CAPTURES: OnceLock<Captures> = OnceLock::new();
    CAPTURES.get_or_init(|| {
        let root = super::root();
        let dir = super::temp_dir("captures-ph001");
        let urdf = std::fs::read_to_string(root.join("calib/robot.urdf")).unwrap();
        let robot = Robot::load(&root.join("calib/robot.urdf"), "base_link", "sensor_optical_frame", "tool0").unwrap();
        let mut plan = FeaturePlan::load(&root.join("calib/features.toml")).unwrap();
        plan.features.retain(|f| f.id == "PH001");
        let options = GaugeOptions { poses_per_hole: POSES, ..GaugeOptions::default() };
        let ds = write_gauge_dataset(&dir, &super::calib("sensor.toml"), &robot, &urdf, &plan, &options).unwrap();
        let read = |p: &str| super::read(&dir.join(p));
        Captures {
            laser: ds.captures.iter().map(|c| read(&c.laser_image)).collect(),
            led: ds.captures.iter().map(|c| read(&c.led_image)).collect(),
            joints: ds.captures.iter().map(|c| json!(c.joints)).collect(),
        }
    })
}
