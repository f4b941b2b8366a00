//! `openapi.yaml` is exactly in step with what the code writes: real outputs validated against
//! its schemas (types, required fields, enums, and no field the spec does not list).

mod common;

use common::openapi::{check_schema, spec};
use holesight::dataset::CaptureOutcome;
use holesight::measure::record::{DEFAULT_MAX_PIXELS, measure_capture};
use holesight::measure::{ErrorKind, MeasureOptions, Stage};
use holesight::synth::plate::{RenderOptions, render};
use holesight::synth::{PlateParams, scene_from_params};
use holesight::wire::MeasurementRecord;
use serde_json::Value;

fn check(name: &str, value: &Value) {
    let errors = check_schema(&spec(), name, value);
    assert!(errors.is_empty(), "{errors:#?}");
}

#[test]
fn measured_and_refused_outcomes_match_the_spec() {
    let calib = common::calib("sensor.toml");
    let params = PlateParams {
        diameter_mm: 7.0,
        thickness_mm: 2.0,
        tilt_deg: 12.0,
        tilt_azimuth_deg: 10.0,
        distance_mm: 100.0,
        offset_px: [0.0, 0.0],
    };
    let r = render(&calib, &scene_from_params(&calib, &params), &RenderOptions::default());
    let (laser, led) = (r.laser.to_png_8bit(), r.led.to_png_8bit());
    let outcome = CaptureOutcome::from_result(
        measure_capture(&calib, None, &laser, &led, &MeasureOptions::default(), DEFAULT_MAX_PIXELS)
            .map(|c| MeasurementRecord::from(&c)),
        holesight::dataset::Frame::Sensor,
    );
    assert!(outcome.ok);
    check("CaptureOutcome", &serde_json::to_value(&outcome).unwrap());
    let refused = CaptureOutcome::failure(&holesight::measure::MeasureError::new(
        Stage::Consistency,
        ErrorKind::RobotMoved,
        "moved",
    ));
    check("CaptureOutcome", &serde_json::to_value(&refused).unwrap());
}

#[test]
fn every_error_kind_and_stage_is_in_the_spec() {
    let spec = spec();
    let kinds = spec["components"]["schemas"]["ErrorKind"]["enum"].as_array().unwrap().len();
    let stages = spec["components"]["schemas"]["Stage"]["enum"].as_array().unwrap().len();
    // The enums of the code, through serde: every variant must validate, and the spec lists no
    // more than the code has.
    use ErrorKind as K;
    let all_kinds = [
        K::ImageDecode,
        K::ImageTooLarge,
        K::SizeMismatch,
        K::ImageMissing,
        K::LaserImageBlack,
        K::LaserLineMissing,
        K::PlaneUndetermined,
        K::NoHole,
        K::HoleCutByBorder,
        K::LedSaturated,
        K::RimContrastLow,
        K::RimCoverageLow,
        K::FitFailed,
        K::PlaneResidualHigh,
        K::CircleResidualHigh,
        K::RimClipped,
        K::RobotMoved,
        K::BadPose,
    ];
    for k in all_kinds {
        check("ErrorKind", &serde_json::to_value(k).unwrap());
        // The old name() fell back to "" where serde failed; it is a plain match now.
        assert_eq!(serde_json::to_value(k).unwrap(), k.name(), "{k:?}");
    }
    assert_eq!(kinds, all_kinds.len());
    use Stage as S;
    let all_stages = [
        S::Decode,
        S::LaserLines,
        S::SurfacePlane,
        S::HoleLocation,
        S::Rim,
        S::Fit,
        S::QualityGate,
        S::Consistency,
        S::Robot,
    ];
    for s in all_stages {
        check("Stage", &serde_json::to_value(s).unwrap());
        assert_eq!(serde_json::to_value(s).unwrap(), s.name(), "{s:?}");
    }
    assert_eq!(stages, all_stages.len());
}

/// With a robot whose calibration states its pose uncertainty: `pose_in_base`, `in_base` and
/// the suggested flange pose; and a refusal after the hole was located carries its hint.
#[test]
fn a_measurement_with_a_robot_and_a_refusal_with_a_hint_match_the_spec() {
    use holesight::measure::QualityGates;
    use holesight::measure::record::frames_at;
    use holesight::robot::{PoseUncertainty, Robot, RobotPose};
    let Some(dir) = common::shared("datasets/sample-mitsuba/robot") else {
        return;
    };
    let ds = holesight::dataset::DatasetDir::open(&dir).unwrap();
    let r = ds.dataset.robot.as_ref().unwrap();
    let mut robot = Robot::load(&ds.path(&r.urdf), &r.base_link, &r.sensor_link, "tool0").unwrap();
    robot.pose_uncertainty = Some(PoseUncertainty { center_um: 12.0, normal_deg: 0.01 });
    let calib = holesight::calib::SensorCalibration::load(&ds.path(&ds.dataset.sensor)).unwrap();
    let capture = &ds.dataset.captures[0];
    let (laser, led) = (common::read(&ds.path(&capture.laser_image)), common::read(&ds.path(&capture.led_image)));
    let frames = frames_at(Some(&robot), Some(&RobotPose::Joints(capture.joints.clone().unwrap()))).unwrap();
    let measured =
        measure_capture(&calib, frames.as_ref(), &laser, &led, &MeasureOptions::default(), DEFAULT_MAX_PIXELS).unwrap();
    let json = serde_json::to_value(MeasurementRecord::from(&measured)).unwrap();
    check("Measurement", &json);
    let u = &json["uncertainty"];
    assert_eq!(u["pose_in_base"]["center_um"], 12.0);
    assert!(u["in_base"]["center_inplane_um"].as_f64().unwrap() > 12.0);
    assert!(json["reaim"]["flange_pose_in_base"]["quaternion_wxyz"].is_array());

    let gates = QualityGates { max_circle_rms_um: 0.0, ..QualityGates::default() };
    let options = MeasureOptions { gates, ..MeasureOptions::default() };
    let refused = measure_capture(&calib, None, &laser, &led, &options, DEFAULT_MAX_PIXELS).unwrap_err();
    let body = serde_json::to_value(holesight::app::body::Refusal::from(&refused)).unwrap();
    check("MeasureError", &body);
    assert!(body["reaim"]["sensor_from_target"].is_array(), "{body}");
}

/// The CSV columns the spec lists are the ones the history writes, in order.
#[test]
fn the_csv_columns_of_the_spec_are_the_ones_written() {
    let spec = spec();
    let text = spec["paths"]["/v1/inspections"]["get"]["responses"]["200"]["description"].as_str().unwrap();
    let start = text.find("CSV columns, in order:").expect("the CSV columns") + "CSV columns, in order:".len();
    let end = start + text[start..].find(" (").unwrap();
    let listed: Vec<String> = text[start..end].split(',').map(|c| c.trim().to_string()).collect();
    assert_eq!(listed, holesight::api::CSV_COLUMNS.map(String::from).to_vec());
}
