//! Forward kinematics against independent references (pinocchio, `shared/robots/*/
//! fk_reference.json`), every case within 1e-9 m and 1e-9 rad, for `tool0` and
//! `sensor_optical_frame`; refused URDFs and joint inputs with their exact errors.

mod common;

use holesight::robot::pose::zyx_rotation;
use holesight::robot::{FlangePose, Robot, RobotError, RobotPose, UrdfModel};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, Vector3};
use serde::Deserialize;
use std::collections::BTreeMap;

#[derive(Deserialize)]
struct Reference {
    base_link: String,
    links: Vec<String>,
    cases: Vec<Case>,
}

#[derive(Deserialize)]
struct Case {
    label: String,
    joints: BTreeMap<String, f64>,
    poses: BTreeMap<String, [[f64; 4]; 4]>,
}

/// Translation error (m) and rotation angle error (rad) of a pose in mm against a URDF-unit
/// reference.
fn pose_error(pose_mm: &Isometry3<f64>, reference: &[[f64; 4]; 4]) -> (f64, f64) {
    let t = pose_mm.translation.vector / 1000.0;
    let dt = (t - Vector3::new(reference[0][3], reference[1][3], reference[2][3])).norm();
    let r_ref = Rotation3::from_matrix_unchecked(Matrix3::from_fn(|r, c| reference[r][c]));
    let r = pose_mm.rotation.to_rotation_matrix();
    // The angle of R_ref^T R from its skew part (sin of the angle), exact for small angles
    // where acos of the trace loses half the digits.
    let m = (r_ref.transpose() * r).into_inner();
    let vee = Vector3::new(m[(2, 1)] - m[(1, 2)], m[(0, 2)] - m[(2, 0)], m[(1, 0)] - m[(0, 1)]) / 2.0;
    let entry = (r.into_inner() - r_ref.into_inner()).abs().max();
    (dt, vee.norm().min(1.0).asin().max(entry))
}

fn check_robot(name: &str) {
    let Some(dir) = common::shared(&format!("robots/{name}")) else { return };
    let reference: Reference = serde_json::from_slice(&common::read(&dir.join("fk_reference.json"))).unwrap();
    let model = UrdfModel::load(&dir.join("robot.urdf")).unwrap();
    assert_eq!(reference.cases.len(), 215);
    let mut worst = (0.0f64, 0.0f64);
    for link in &reference.links {
        let robot = Robot::from_model(model.clone(), &reference.base_link, link, "tool0").unwrap();
        for case in &reference.cases {
            let frames =
                robot.frames(&RobotPose::Joints(case.joints.clone())).unwrap_or_else(|e| panic!("{}: {e}", case.label));
            let (dt, dr) = pose_error(&frames.base_from_sensor, &case.poses[link]);
            assert!(dt < 1e-9 && dr < 1e-9, "{name} {link} {}: {dt:e} m, {dr:e} rad", case.label);
            worst = (worst.0.max(dt), worst.1.max(dr));
        }
    }
    println!(
        "{name}: worst {:.1e} m, {:.1e} rad over {} cases x {} links",
        worst.0,
        worst.1,
        reference.cases.len(),
        reference.links.len()
    );
}

#[test]
fn ur10e_matches_the_reference() {
    check_robot("ur10e");
}

#[test]
fn fanuc_m10ia_matches_the_reference() {
    check_robot("fanuc-m10ia");
}

#[test]
fn joints_in_degrees_give_the_same_pose() {
    let robot =
        Robot::load(&common::root().join("calib/robot.urdf"), "base_link", "sensor_optical_frame", "tool0").unwrap();
    let rad: BTreeMap<String, f64> = robot
        .base_from_sensor_chain
        .input_joints()
        .enumerate()
        .map(|(i, j)| (j.name.clone(), 0.3 - 0.2 * i as f64))
        .collect();
    let deg: BTreeMap<String, f64> = rad.iter().map(|(k, v)| (k.clone(), v.to_degrees())).collect();
    let a = robot.frames(&RobotPose::Joints(rad)).unwrap().base_from_sensor;
    let b = robot.frames(&RobotPose::JointsDeg(deg)).unwrap().base_from_sensor;
    assert!((a.translation.vector - b.translation.vector).norm() < 1e-9 && a.rotation.angle_to(&b.rotation) < 1e-12);
}

#[test]
fn a_flange_pose_gives_the_pose_of_the_joints() {
    // UR controllers report the flange in their `base` frame, 180° about z from `base_link`.
    let robot =
        Robot::load(&common::root().join("calib/robot.urdf"), "base_link", "sensor_optical_frame", "tool0").unwrap();
    let q: BTreeMap<String, f64> = [
        ("shoulder_pan_joint", -0.24),
        ("shoulder_lift_joint", -1.42),
        ("elbow_joint", 1.76),
        ("wrist_1_joint", -1.81),
        ("wrist_2_joint", -1.67),
        ("wrist_3_joint", -1.62),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let by_joints = robot.frames(&RobotPose::Joints(q)).unwrap();
    let base_from_tool0 = by_joints.base_from_flange.unwrap();
    // base (UR) = Rz(pi) base_link; so base_from_tool0 in UR's base = Rz(pi) * base_link_from_tool0.
    let ur_base_from_base_link =
        Isometry3::from_parts(Translation3::identity(), zyx_rotation(std::f64::consts::PI, 0.0, 0.0));
    let in_ur_base = ur_base_from_base_link * base_from_tool0;
    let all = holesight::robot::PoseConventions::of(&in_ur_base);
    for orientation in 0..4 {
        let pose = FlangePose {
            frame_link: Some("base".into()),
            flange_link: Some("tool0".into()),
            position_mm: all.position_mm,
            quaternion_wxyz: (orientation == 0).then_some(all.quaternion_wxyz),
            kuka_abc_deg: (orientation == 1).then_some(all.kuka_abc_deg),
            fanuc_wpr_deg: (orientation == 2).then_some(all.fanuc_wpr_deg),
            rotation_vector: (orientation == 3).then_some(all.rotation_vector),
        };
        let frames = robot.frames(&RobotPose::FlangePose(pose)).unwrap();
        let d = frames.base_from_sensor.inverse() * by_joints.base_from_sensor;
        assert!(d.translation.vector.norm() < 1e-9 && d.rotation.angle() < 1e-12, "orientation {orientation}");
    }
}

#[test]
fn refuses_bad_joint_inputs_with_the_joint_named() {
    let robot =
        Robot::load(&common::root().join("calib/robot.urdf"), "base_link", "sensor_optical_frame", "tool0").unwrap();
    let good: BTreeMap<String, f64> =
        robot.base_from_sensor_chain.input_joints().map(|j| (j.name.clone(), 0.0)).collect();
    let with = |name: &str, value: Option<f64>| {
        let mut q = good.clone();
        match value {
            Some(v) => q.insert(name.to_string(), v),
            None => q.remove(name),
        };
        robot.frames(&RobotPose::Joints(q)).unwrap_err()
    };
    assert_eq!(with("elbow_joint", None), RobotError::MissingJoint { joint: "elbow_joint".into() });
    assert_eq!(with("gripper_joint", Some(0.0)), RobotError::UnknownJoint { joint: "gripper_joint".into() });
    assert!(matches!(with("wrist_1_joint", Some(f64::INFINITY)), RobotError::NotFinite { .. }));
    assert_eq!(
        with("elbow_joint", Some(3.2)).to_string(),
        format!(
            "joint \"elbow_joint\" position 3.2 rad is outside its limits [{}, {}] rad",
            -std::f64::consts::PI,
            std::f64::consts::PI
        )
    );
}

#[test]
fn refuses_bad_urdfs_at_load_naming_the_file_and_the_culprit() {
    let urdf = std::fs::read_to_string(common::root().join("calib/robot.urdf")).unwrap();
    let load = |text: &str, base: &str, sensor: &str| {
        UrdfModel::from_str(text, "bad.urdf")
            .and_then(|m| Robot::from_model(m, base, sensor, "tool0"))
            .unwrap_err()
            .to_string()
    };
    assert_eq!(
        load("<robot name=\"x\"><link name=", "base_link", "s"),
        load("<robot name=\"x\"><link name=", "base_link", "s")
    );
    assert!(load("<robot name=\"x\"><link name=", "base_link", "s").starts_with("URDF bad.urdf:"));
    assert_eq!(load(&urdf, "base_link", "camera"), "URDF bad.urdf: no link named \"camera\"");
    let zero = urdf.replacen("<axis xyz=\"0 0 1\" />", "<axis xyz=\"0 0 0\" />", 1);
    assert_eq!(
        load(&zero, "base_link", "sensor_optical_frame"),
        "URDF bad.urdf: joint \"shoulder_pan_joint\" has a zero axis"
    );
    let island = urdf.replace("</robot>", "<link name=\"island\" /></robot>");
    assert_eq!(
        load(&island, "base_link", "island"),
        "URDF bad.urdf: no kinematic path from link \"base_link\" to link \"island\""
    );
    // Meshes by package:// path are not needed and do not stop the load.
    let meshed = urdf.replacen(
        "<link name=\"tool0\" />",
        "<link name=\"tool0\"><visual><geometry><mesh filename=\"package://missing/meshes/tool0.stl\" /></geometry></visual></link>",
        1,
    );
    assert!(
        UrdfModel::from_str(&meshed, "m.urdf")
            .and_then(|m| Robot::from_model(m, "base_link", "sensor_optical_frame", "tool0"))
            .is_ok()
    );
}

#[test]
fn the_abb_robot_loads_without_robot_specific_code() {
    let Some(dir) = common::shared("robots/abb-irb2400") else { return };
    let robot = Robot::load(&dir.join("robot.urdf"), "base_link", "sensor_optical_frame", "tool0").unwrap();
    let q: BTreeMap<String, f64> = robot.base_from_sensor_chain.input_joints().map(|j| (j.name.clone(), 0.0)).collect();
    let frames = robot.frames(&RobotPose::Joints(q)).unwrap();
    // sensor = tool0 * mount: the mount's 150 mm stand-off shows in the distance.
    let flange = frames.base_from_flange.unwrap();
    let d = (frames.base_from_sensor.translation.vector - flange.translation.vector).norm();
    assert!((d - (12.0f64.powi(2) + 8.0f64.powi(2) + 150.0f64.powi(2)).sqrt()).abs() < 1e-9, "{d}");
}

#[test]
fn a_misspelt_flange_link_is_refused_and_flange_poses_default_to_the_configured_links() {
    let urdf = common::root().join("calib/robot.urdf");
    let err = Robot::load(&urdf, "base_link", "sensor_optical_frame", "tool_0").unwrap_err().to_string();
    assert!(err.contains("tool_0"), "{err}");
    // A cell whose controller reports the pose of UR's `flange` link (x along the tool axis):
    // a pose that names no links is that link's pose in base_link.
    let robot = Robot::load(&urdf, "base_link", "sensor_optical_frame", "flange").unwrap();
    let unnamed = FlangePose {
        frame_link: None,
        flange_link: None,
        position_mm: [500.0, -100.0, 400.0],
        quaternion_wxyz: Some([0.0, 1.0, 0.0, 0.0]),
        kuka_abc_deg: None,
        fanuc_wpr_deg: None,
        rotation_vector: None,
    };
    let named =
        FlangePose { frame_link: Some("base_link".into()), flange_link: Some("flange".into()), ..unnamed.clone() };
    let a = robot.frames(&RobotPose::FlangePose(unnamed)).unwrap();
    let b = robot.frames(&RobotPose::FlangePose(named.clone())).unwrap();
    assert_eq!(a, b);
    let tool0 = FlangePose { flange_link: Some("tool0".into()), ..named };
    let via_tool0 = robot.frames(&RobotPose::FlangePose(tool0)).unwrap();
    let moved_mm = (a.base_from_sensor.translation.vector - via_tool0.base_from_sensor.translation.vector).norm();
    assert!(moved_mm > 10.0, "the old serde default (tool0) put the sensor elsewhere: {moved_mm} mm");
}
