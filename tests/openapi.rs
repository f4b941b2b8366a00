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
