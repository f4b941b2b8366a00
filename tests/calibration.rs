//! Sensor calibration against independent truth: the physically based renders of
//! `../shared/datasets/sample-mitsuba/calib` (with its `truth.json`), measured by the effect
//! on holes over the working volume, the metric the OpenCV baseline was measured with.

mod common;

use holesight::calib::{LaserId, SensorCalibration};
use holesight::calibrate::holes::rms_before_and_after_rigid;
use holesight::calibrate::{SensorOptions, calibrate_sensor, report};
use holesight::geometry::Plane;
use holesight::geometry::camera::Camera;
use nalgebra::{Unit, Vector3};
use serde_json::Value;
use std::path::Path;

/// The true sensor of a calibration folder's `truth.json`.
fn truth_of(dir: &Path, nominal: &SensorCalibration) -> SensorCalibration {
    let t: Value = serde_json::from_slice(&common::read(&dir.join("truth.json"))).unwrap();
    let c = &t["camera"];
    let f = |v: &Value| v.as_f64().unwrap();
    let d: Vec<f64> = c["distortion"].as_array().unwrap().iter().map(f).collect();
    let camera = Camera::try_new(
        c["width"].as_u64().unwrap() as u32,
        c["height"].as_u64().unwrap() as u32,
        f(&c["fx"]),
        f(&c["fy"]),
        f(&c["cx"]),
        f(&c["cy"]),
        [d[0], d[1], d[2], d[3], d[4]],
    )
    .unwrap();
    let mut truth = nominal.clone();
    truth.camera = camera;
    for laser in t["lasers"].as_array().unwrap() {
        let n: Vec<f64> = laser["normal"].as_array().unwrap().iter().map(f).collect();
        let id = if laser["name"] == "x" { LaserId::X } else { LaserId::Y };
        truth.lasers[id.index()] =
            Plane { normal: Unit::new_normalize(Vector3::new(n[0], n[1], n[2])), offset_mm: f(&laser["offset_mm"]) };
    }
    truth
}

/// The competent OpenCV calibration of these images (cv2.calibrateCamera with the distortion
/// model chosen by a likelihood-ratio test, sheets by total least squares), measured by the
/// issue on the same metric: hole centres over the working volume 42 µm RMS from the truth,
/// 1.1 µm after the best rigid motion; laser normals 0.008° and 0.013° off, offsets 7 µm.
/// The design values give 102 µm. This calibration must beat it on every figure.
#[test]
fn the_mitsuba_calibration_beats_opencv_on_every_figure() {
    let Some(dir) = common::shared("datasets/sample-mitsuba/calib") else { return };
    let input = report::read_input(&dir).unwrap();
    let truth = truth_of(&dir, &input.nominal);
    let calibrated = calibrate_sensor(&input, &SensorOptions::default()).unwrap();
    // Corners were found in every view, and every view was used.
    assert!(calibrated.per_view.iter().all(|v| v.used), "{:?}", calibrated.per_view);
    let recovered = &calibrated.calibration;
    let (design_um, _) = rms_before_and_after_rigid(&truth, &input.nominal).unwrap();
    let (before_um, after_um) = rms_before_and_after_rigid(&truth, recovered).unwrap();
    let normal_deg = |id: LaserId| recovered.laser(id).normal.angle(&truth.laser(id).normal).to_degrees();
    let offset_um = |id: LaserId| 1000.0 * (recovered.laser(id).offset_mm - truth.laser(id).offset_mm).abs();
    eprintln!(
        "mitsuba calib: holes {before_um:.2} µm RMS, {after_um:.3} µm after rigid (design {design_um:.1}); normals {:.4}° {:.4}°, offsets {:.2} {:.2} µm; reprojection {:.4} px",
        normal_deg(LaserId::X),
        normal_deg(LaserId::Y),
        offset_um(LaserId::X),
        offset_um(LaserId::Y),
        calibrated.reprojection_rms_px,
    );
    // The metric is the issue's: the design values come out near its 102 µm.
    assert!((80.0..130.0).contains(&design_um), "design {design_um} µm");
    assert!(before_um < 42.0, "{before_um} µm before the rigid fit (OpenCV 42)");
    assert!(after_um < 1.1, "{after_um} µm after the rigid fit (OpenCV 1.1)");
    assert!(normal_deg(LaserId::X) < 0.008 && normal_deg(LaserId::Y) < 0.013);
    assert!(offset_um(LaserId::X) < 7.0 && offset_um(LaserId::Y) < 7.0);
    // What the calibration says of itself holds: the hole-centre error lies within 3σ of
    // its reported uncertainty, and so does every camera parameter's.
    assert!(before_um < 3.0 * calibrated.uncertainty.hole_center_um_rms, "{:?}", calibrated.uncertainty);
    let cam = &truth.camera;
    let true_values =
        [cam.fx, cam.fy, cam.cx, cam.cy, cam.distortion[0], cam.distortion[1], cam.distortion[2], cam.distortion[3]];
    for (p, truth) in calibrated.parameters.iter().zip(true_values) {
        assert!((p.value - truth).abs() < 3.0 * p.sigma, "{}: {} vs {truth}, σ {}", p.name, p.value, p.sigma);
    }
    let v = calibrated.validation.expect("odd/even validation");
    assert!(v.center_diff_um_rms < 2.0 * v.predicted_um_rms, "{v:?}");
}

/// The sample's input, decoded once for the refusal tests.
fn sample_input() -> Option<&'static holesight::calibrate::CalibrationInput> {
    static INPUT: std::sync::OnceLock<Option<holesight::calibrate::CalibrationInput>> = std::sync::OnceLock::new();
    INPUT
        .get_or_init(|| common::shared("datasets/sample-mitsuba/calib").map(|dir| report::read_input(&dir).unwrap()))
        .as_ref()
}

fn refusal_of(
    input: &holesight::calibrate::CalibrationInput,
    options: &SensorOptions,
) -> holesight::calibrate::Refused {
    *calibrate_sensor(input, options).expect_err("this calibration must be refused")
}

const QUICK: SensorOptions =
    SensorOptions { k3: false, validate: false, max_reprojection_rms_px: 0.5, max_laser_rms_um: 25.0 };

#[test]
fn too_few_views_and_too_few_laser_views_are_refused_by_kind() {
    use holesight::calibrate::RefusalKind;
    let Some(sample) = sample_input() else { return };
    let mut few = sample.clone();
    few.views.retain(|v| ["plane-01", "plane-02", "target-03"].contains(&v.id.as_str()));
    let r = refusal_of(&few, &QUICK);
    assert_eq!(r.refusal.kind, RefusalKind::TooFewViews, "{}", r.refusal);
    assert!(r.refusal.message.contains("3 of 3 views") && r.refusal.message.contains("at least 4"), "{}", r.refusal);
    let mut one_laser = sample.clone();
    for v in one_laser.views.iter_mut().filter(|v| v.id != "plane-01") {
        v.laser = None;
    }
    let r = refusal_of(&one_laser, &QUICK);
    assert_eq!(r.refusal.kind, RefusalKind::TooFewLaserViews, "{}", r.refusal);
}

#[test]
fn residuals_above_their_limits_are_refused_by_kind() {
    use holesight::calibrate::RefusalKind;
    let Some(sample) = sample_input() else { return };
    let strict_corners = SensorOptions { max_reprojection_rms_px: 0.01, ..QUICK };
    let r = refusal_of(sample, &strict_corners);
    assert_eq!(r.refusal.kind, RefusalKind::ReprojectionResidualHigh, "{}", r.refusal);
    assert!(r.per_view.iter().all(|v| v.rms_px.is_some()), "the refusal still says how each view fitted");
    let strict_laser = SensorOptions { max_laser_rms_um: 0.1, ..QUICK };
    let r = refusal_of(sample, &strict_laser);
    assert_eq!(r.refusal.kind, RefusalKind::LaserResidualHigh, "{}", r.refusal);
    assert!(r.refusal.message.contains("laser line x"), "{}", r.refusal);
}

/// A view whose board is cut (half the image blanked) is dropped with a warning naming it;
/// the rest still calibrate.
#[test]
fn a_view_without_the_whole_board_is_dropped_with_a_warning() {
    let Some(sample) = sample_input() else { return };
    let mut cut = sample.clone();
    let view = cut.views.iter_mut().find(|v| v.id == "target-05").unwrap();
    let width = view.led.width;
    for (i, px) in view.led.data.iter_mut().enumerate() {
        if i % width < width / 2 {
            *px = 200.0;
        }
    }
    let c = calibrate_sensor(&cut, &QUICK).unwrap();
    let dropped = c.per_view.iter().find(|v| v.id == "target-05").unwrap();
    assert!(!dropped.used && dropped.note.as_deref().is_some_and(|n| n.contains("board not found whole")));
    assert!(c.warnings.iter().any(|w| w.contains("target-05")), "{:?}", c.warnings);
    assert_eq!(c.per_view.iter().filter(|v| v.used).count(), 11);
}
