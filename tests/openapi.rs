//! `openapi.yaml` is exactly in step with what the code writes: real outputs validated against
//! its schemas (types, required fields, enums, and no field the spec does not list).

mod common;

use holesight::measure::record::{CaptureInput, CaptureOutcome, measure_capture};
use holesight::measure::{ErrorKind, MeasureOptions, Stage};
use holesight::synth::plate::{RenderOptions, render};
use holesight::synth::{PlateParams, scene_from_params};
use serde_json::Value;

pub fn spec() -> Value {
    let text = std::fs::read_to_string(common::root().join("openapi.yaml")).unwrap();
    let yaml: serde_norway::Value = serde_norway::from_str(&text).unwrap();
    serde_json::to_value(yaml).unwrap()
}

/// A minimal JSON Schema check for the subset the spec uses.
fn validate(spec: &Value, schema: &Value, value: &Value, path: &str, errors: &mut Vec<String>) {
    if let Some(r) = schema.get("$ref").and_then(Value::as_str) {
        let name = r.trim_start_matches("#/components/schemas/");
        return validate(spec, &spec["components"]["schemas"][name], value, path, errors);
    }
    if let Some(types) = schema.get("type") {
        let names: Vec<&str> = match types {
            Value::String(s) => vec![s.as_str()],
            Value::Array(a) => a.iter().filter_map(Value::as_str).collect(),
            _ => vec![],
        };
        let ok = names.iter().any(|t| match *t {
            "object" => value.is_object(),
            "array" => value.is_array(),
            "string" => value.is_string(),
            "number" => value.is_number(),
            "integer" => value.is_u64() || value.is_i64(),
            "boolean" => value.is_boolean(),
            "null" => value.is_null(),
            _ => false,
        });
        if !ok {
            errors.push(format!("{path}: {value} is not {names:?}"));
            return;
        }
    }
    if let Some(values) = schema.get("enum").and_then(Value::as_array) {
        if !values.contains(value) {
            errors.push(format!("{path}: {value} not in the enum"));
        }
    }
    if let Some(obj) = value.as_object() {
        let props = schema.get("properties").and_then(Value::as_object);
        for req in schema.get("required").and_then(Value::as_array).into_iter().flatten() {
            if !obj.contains_key(req.as_str().unwrap()) {
                errors.push(format!("{path}: required {req} missing"));
            }
        }
        for (k, v) in obj {
            match props.and_then(|p| p.get(k)) {
                Some(s) => validate(spec, s, v, &format!("{path}.{k}"), errors),
                None if schema.get("additionalProperties") == Some(&Value::Bool(false)) => {
                    errors.push(format!("{path}.{k}: not in the spec"))
                }
                None => {}
            }
        }
    }
    if let Some(items) = value.as_array() {
        if let Some(n) = schema.get("minItems").and_then(Value::as_u64) {
            if (items.len() as u64) < n {
                errors.push(format!("{path}: fewer than {n} items"));
            }
        }
        if let Some(n) = schema.get("maxItems").and_then(Value::as_u64) {
            if (items.len() as u64) > n {
                errors.push(format!("{path}: more than {n} items"));
            }
        }
        if let Some(s) = schema.get("items") {
            for (i, v) in items.iter().enumerate() {
                validate(spec, s, v, &format!("{path}[{i}]"), errors);
            }
        }
    }
}

fn check(name: &str, value: &Value) {
    let spec = spec();
    let mut errors = Vec::new();
    validate(&spec, &spec["components"]["schemas"][name], value, name, &mut errors);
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
    let input = CaptureInput { laser: &laser, led: &led, pose: None };
    let outcome = CaptureOutcome::from_result(
        measure_capture(&calib, None, &input, &MeasureOptions::default()).map(|r| r.0),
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
    }
    assert_eq!(stages, all_stages.len());
}
