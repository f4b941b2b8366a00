//! The re-aim hint: measured again from the pose it suggests (rendered), the hole is at the
//! image centre and seen along its normal; with a robot, the suggested flange pose, sent back
//! in the request's convention, gives that sensor pose.

mod common;

use holesight::dataset::DatasetDir;
use holesight::measure::record::{DEFAULT_MAX_PIXELS, frames_at, measure_capture};
use holesight::measure::{MeasureOptions, measure};
use holesight::robot::{Robot, RobotPose};
use holesight::synth::plate::RenderOptions;
use holesight::synth::{PlateCase, PlateParams, scene_from_params};
use holesight::wire::MeasurementRecord;
use nalgebra::Point2;
use rayon::prelude::*;

#[test]
fn measured_again_from_the_suggested_pose_the_hole_is_centred_and_seen_along_its_normal() {
    let calib = common::calib("sensor.toml");
    let views = [
        // Far off-axis and tilted; near the border, tilted the other way; close and steep.
        PlateParams {
            diameter_mm: 8.0,
            thickness_mm: 1.5,
            tilt_deg: 25.0,
            tilt_azimuth_deg: 30.0,
            distance_mm: 104.0,
            offset_px: [240.0, -150.0],
        },
        PlateParams {
            diameter_mm: 6.0,
            thickness_mm: 2.0,
            tilt_deg: 15.0,
            tilt_azimuth_deg: 250.0,
            distance_mm: 96.0,
            offset_px: [-330.0, 250.0],
        },
        PlateParams {
            diameter_mm: 10.0,
            thickness_mm: 1.0,
            tilt_deg: 33.0,
            tilt_azimuth_deg: 140.0,
            distance_mm: 92.0,
            offset_px: [60.0, 120.0],
        },
    ];
    let center = Point2::new(calib.camera.cx, calib.camera.cy);
    let results: Vec<(f64, f64, f64, f64)> = views
        .par_iter()
        .enumerate()
        .map(|(k, p)| {
            let case = PlateCase {
                id: format!("R{k}"),
                scene: scene_from_params(&calib, p),
                options: RenderOptions { seed: 31 + k as u64, ..RenderOptions::default() },
            };
            let r = case.render(&calib);
            let first = measure(&calib, &r.laser, &r.led, &MeasureOptions::default()).unwrap();
            let mut again = case.clone();
            again.scene.sensor_from_plate = first.reaim.sensor_from_target.inverse() * case.scene.sensor_from_plate;
            let r = again.render(&calib);
            let second = measure(&calib, &r.laser, &r.led, &MeasureOptions::default()).unwrap();
            let [u, v] = second.diagnostics.hole_center_px;
            let moved_px = (Point2::new(u, v) - center).norm();
            eprintln!(
                "view {k}: seen {:.1} px off the centre at {:.1}°; from the suggested pose {moved_px:.2} px at {:.3}°",
                first.reaim.offset_px, first.diagnostics.view_angle_deg, second.diagnostics.view_angle_deg
            );
            (first.reaim.offset_px, first.diagnostics.view_angle_deg, moved_px, second.diagnostics.view_angle_deg)
        })
        .collect();
    for (offset, angle, moved, angle_after) in results {
        assert!(offset > 100.0 || angle > 20.0, "a view that needs the hint");
        assert!(moved < 3.0, "{moved} px from the image centre");
        assert!(angle_after < 1.0, "view angle {angle_after}°");
    }
}

#[test]
fn the_suggested_flange_pose_in_the_requests_convention_gives_the_suggested_sensor_pose() {
    let Some(dir) = common::shared("datasets/sample-mitsuba/robot") else {
        return;
    };
    let ds = DatasetDir::open(&dir).unwrap();
    let r = ds.dataset.robot.as_ref().unwrap();
    let robot = Robot::load(&ds.path(&r.urdf), &r.base_link, &r.sensor_link, "tool0").unwrap();
    let calib = holesight::calib::SensorCalibration::load(&ds.path(&ds.dataset.sensor)).unwrap();
    let capture = &ds.dataset.captures[0];
    let (laser, led) = (common::read(&ds.path(&capture.laser_image)), common::read(&ds.path(&capture.led_image)));
    let measured = |pose: &RobotPose| {
        let frames = frames_at(Some(&robot), Some(pose)).unwrap();
        let c = measure_capture(&calib, frames.as_ref(), &laser, &led, &MeasureOptions::default(), DEFAULT_MAX_PIXELS)
            .unwrap();
        let record = MeasurementRecord::from(&c);
        (c, serde_json::to_value(&record).unwrap())
    };
    // Joints: the suggestion comes as a quaternion, the default convention.
    let (by_joints, json) = measured(&RobotPose::Joints(capture.joints.clone().unwrap()));
    let suggested = &json["reaim"]["flange_pose_in_base"];
    assert!(suggested["quaternion_wxyz"].is_array() && suggested.get("kuka_abc_deg").is_none(), "{suggested}");
    let wanted = by_joints.in_base.as_ref().unwrap().base_from_sensor * by_joints.measurement.reaim.sensor_from_target;
    let back: holesight::dataset::FlangePoseJson = serde_json::from_value(suggested.clone()).unwrap();
    let frames = robot.frames(&RobotPose::FlangePose(back.into())).unwrap();
    let off = wanted.inverse() * frames.base_from_sensor;
    assert!(off.translation.vector.norm() < 1e-9 && off.rotation.angle() < 1e-9, "{off}");
    // A flange pose in KUKA's convention: the suggestion comes back in it.
    let base_from_flange =
        robot.frames(&RobotPose::Joints(capture.joints.clone().unwrap())).unwrap().base_from_flange.unwrap();
    let kuka: holesight::dataset::FlangePoseJson =
        holesight::robot::FlangePose::of(&base_from_flange, holesight::robot::RotationConvention::KukaAbcDeg).into();
    let (_, json) = measured(&RobotPose::FlangePose(kuka.into()));
    let suggested = &json["reaim"]["flange_pose_in_base"];
    assert!(suggested["kuka_abc_deg"].is_array() && suggested.get("quaternion_wxyz").is_none(), "{suggested}");
    let back: holesight::dataset::FlangePoseJson = serde_json::from_value(suggested.clone()).unwrap();
    let frames = robot.frames(&RobotPose::FlangePose(back.into())).unwrap();
    let off = wanted.inverse() * frames.base_from_sensor;
    assert!(off.translation.vector.norm() < 1e-6 && off.rotation.angle() < 1e-9, "{off}");
    // A flange pose of another link than the configured one: the suggestion is of the
    // configured flange, so that it can be sent back without links.
    let other = Robot::load(&ds.path(&r.urdf), &r.base_link, &r.sensor_link, "flange").unwrap();
    let base_from_other =
        other.frames(&RobotPose::Joints(capture.joints.clone().unwrap())).unwrap().base_from_flange.unwrap();
    let mut of_other: holesight::dataset::FlangePoseJson =
        holesight::robot::FlangePose::of(&base_from_other, holesight::robot::RotationConvention::FanucWprDeg).into();
    of_other.flange_link = Some("flange".into());
    let (_, json) = measured(&RobotPose::FlangePose(of_other.into()));
    let suggested = &json["reaim"]["flange_pose_in_base"];
    assert!(suggested["fanuc_wpr_deg"].is_array() && suggested.get("flange_link").is_none(), "{suggested}");
    let back: holesight::dataset::FlangePoseJson = serde_json::from_value(suggested.clone()).unwrap();
    let off = wanted.inverse() * robot.frames(&RobotPose::FlangePose(back.into())).unwrap().base_from_sensor;
    assert!(off.translation.vector.norm() < 1e-6 && off.rotation.angle() < 1e-9, "{off}");
}
