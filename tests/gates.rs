//! Every quality gate of `QualityGates`, set to a value no capture can meet, refuses a good
//! capture with its exact stage and kind; with the defaults the same capture is measured.
//! The capture (the taught case: an 8 mm hole at 100 mm, tilted 10°) is rendered once.

mod common;

use holesight::calib::SensorCalibration;
use holesight::measure::{ErrorKind, MeasureError, MeasureOptions, QualityGates, SensorMeasurement, Stage, measure};
use holesight::synth::plate::{RenderOptions, RenderedCapture, render};
use holesight::synth::{PlateParams, scene_from_params};
use std::sync::OnceLock;

fn calib() -> &'static SensorCalibration {
    static CALIB: OnceLock<SensorCalibration> = OnceLock::new();
    CALIB.get_or_init(|| common::calib("sensor.toml"))
}

fn capture() -> &'static RenderedCapture {
    static CAPTURE: OnceLock<RenderedCapture> = OnceLock::new();
    CAPTURE.get_or_init(|| {
        let params = PlateParams::taught();
        render(calib(), &scene_from_params(calib(), &params), &RenderOptions::default())
    })
}

fn measure_with(gates: QualityGates) -> Result<SensorMeasurement, MeasureError> {
    let r = capture();
    measure(calib(), &r.laser, &r.led, &MeasureOptions { gates, ..MeasureOptions::default() })
}

fn refused(gates: QualityGates, stage: Stage, kind: ErrorKind) -> MeasureError {
    let err = measure_with(gates).expect_err("an impossible gate must refuse");
    assert_eq!((err.stage, err.kind), (stage, kind), "{err}");
    assert!(err.seen.is_some(), "a refusal after decoding carries what was seen");
    err
}

const DEFAULTS: QualityGates = QualityGates {
    max_plane_rms_um: 25.0,
    max_circle_rms_um: 25.0,
    min_rim_coverage: 0.6,
    max_rim_clipped_fraction: 0.25,
    min_rim_contrast_fraction: 0.06,
    max_gap_mismatch_px: 4.0,
    min_points_per_line: 30,
};

#[test]
fn the_capture_passes_with_the_default_gates() {
    assert_eq!(QualityGates::default(), DEFAULTS);
    let m = measure_with(QualityGates::default()).unwrap();
    let d = &m.diagnostics;
    println!(
        "plane {:.2} um, circle {:.2} um, coverage {:.2}, clipped {:.2}, contrast {:.1} DN, gaps {:?} {:?} px, points {} {}",
        d.plane_rms_um,
        d.fit_rms_um,
        d.rim_coverage,
        d.rim_clipped_fraction,
        d.rim_contrast_dn,
        d.laser_x.gap_mismatch_px,
        d.laser_y.gap_mismatch_px,
        d.laser_x.points_used,
        d.laser_y.points_used
    );
    // Both lines cross the hole, so the consistency check judges both.
    assert!(d.laser_x.gap_mismatch_px.is_some() && d.laser_y.gap_mismatch_px.is_some());
}

#[test]
fn max_plane_rms_um() {
    let err =
        refused(QualityGates { max_plane_rms_um: 0.0, ..DEFAULTS }, Stage::QualityGate, ErrorKind::PlaneResidualHigh);
    assert!(err.message.ends_with("µm RMS about the surface plane (at most 0.0 µm)"), "{err}");
}

#[test]
fn max_circle_rms_um() {
    let err =
        refused(QualityGates { max_circle_rms_um: 0.0, ..DEFAULTS }, Stage::QualityGate, ErrorKind::CircleResidualHigh);
    assert!(err.message.ends_with("µm RMS about the fitted circle (at most 0.0 µm)"), "{err}");
}

#[test]
fn min_rim_coverage() {
    let err =
        refused(QualityGates { min_rim_coverage: 1.01, ..DEFAULTS }, Stage::QualityGate, ErrorKind::RimCoverageLow);
    assert!(err.message.ends_with("of the rim (at least 101 %)"), "{err}");
}

#[test]
fn max_rim_clipped_fraction() {
    let err = refused(
        QualityGates { max_rim_clipped_fraction: -0.01, ..DEFAULTS },
        Stage::QualityGate,
        ErrorKind::RimClipped,
    );
    assert!(err.message.starts_with("LED image: 0 % of the rim is clipped"), "{err}");
}

#[test]
fn min_rim_contrast_fraction() {
    // Above full scale no hole has contrast enough: the hole's location already refuses it,
    // before the rim is traced.
    let err = refused(
        QualityGates { min_rim_contrast_fraction: 1.01, ..DEFAULTS },
        Stage::HoleLocation,
        ErrorKind::RimContrastLow,
    );
    assert!(err.message.ends_with("is below 257.5 DN"), "{err}");
    // Between the median contrast of the rim edgels and the contrast around the hole, the
    // gate itself refuses.
    let m = measure_with(DEFAULTS).unwrap();
    let edgel_fraction = m.diagnostics.rim_contrast_dn / m.diagnostics.full_scale_dn;
    let gate = QualityGates { min_rim_contrast_fraction: edgel_fraction + 0.005, ..DEFAULTS };
    refused(gate, Stage::QualityGate, ErrorKind::RimContrastLow);
}

#[test]
fn max_gap_mismatch_px() {
    let err =
        refused(QualityGates { max_gap_mismatch_px: -0.1, ..DEFAULTS }, Stage::Consistency, ErrorKind::RobotMoved);
    assert!(err.message.starts_with("laser line x lies on the surface 0.0 px inside the hole's rim"), "{err}");
}

#[test]
fn min_points_per_line() {
    let err = refused(
        QualityGates { min_points_per_line: 100_000, ..DEFAULTS },
        Stage::LaserLines,
        ErrorKind::LaserLineMissing,
    );
    assert!(err.message.starts_with("laser line x not found in the laser image"), "{err}");
    // Between the points a line has and the points it has on the surface plane, the
    // surface plane stage refuses.
    let m = measure_with(DEFAULTS).unwrap();
    let used = m.diagnostics.laser_x.points_used.min(m.diagnostics.laser_y.points_used);
    let detected = m.diagnostics.laser_x.points_detected.min(m.diagnostics.laser_y.points_detected);
    assert!(used < detected);
    let err = refused(
        QualityGates { min_points_per_line: used + 1, ..DEFAULTS },
        Stage::SurfacePlane,
        ErrorKind::PlaneUndetermined,
    );
    assert!(err.message.contains(&format!("points on it (at least {} needed)", used + 1)), "{err}");
}
