//! Accuracy of the measurement against independent truth: a fixed, seeded set of synthetic
//! captures rendered once per run, and the independent physically based renders of
//! `shared/datasets/sample-mitsuba/sensor`.

mod common;

use holesight::calib::SensorCalibration;
use holesight::dataset::DatasetDir;
use holesight::measure::record::{DEFAULT_MAX_PIXELS, measure_capture};
use holesight::measure::{MeasureOptions, Method, measure};
use holesight::synth::{PlateCase, SetSpec, seeded_plate_set, seeded_plate_set_with};
use holesight::vision::Gray;
use rayon::prelude::*;
use std::sync::OnceLock;

const CENTER_RMS_UM: f64 = 5.0;
const CENTER_TOL_UM: f64 = 10.0;
const CENTER_MAX_UM: f64 = 25.0;
const DIAMETER_TOL_UM: f64 = 15.0;
const NORMAL_TOL_DEG: f64 = 0.02;

struct Rendered {
    calib: SensorCalibration,
    cases: Vec<(PlateCase, Gray, Gray)>,
}

/// The seeded set: 40 captures for the 100 mm sensor, 4 large holes (16-20 mm) for the
/// 150 mm sensor. Rendered once for this test binary.
fn seeded() -> &'static [Rendered] {
    static SET: OnceLock<Vec<Rendered>> = OnceLock::new();
    SET.get_or_init(|| {
        let render = |calib: SensorCalibration, cases: Vec<PlateCase>| {
            let cases = cases
                .into_par_iter()
                .map(|case| {
                    let r = case.render(&calib);
                    (case, r.laser, r.led)
                })
                .collect();
            Rendered { calib, cases }
        };
        let wd100 = common::calib("sensor.toml");
        let wd150 = common::calib("sensor-wd150.toml");
        let large = SetSpec { diameter_mm: (16.0, 20.0), distance_mm: (140.0, 160.0), ..SetSpec::wd100(4, 11) };
        vec![
            render(wd100.clone(), seeded_plate_set(&wd100, 40, 7)),
            render(wd150.clone(), seeded_plate_set_with(&wd150, &large)),
        ]
    })
}

struct Errors {
    id: String,
    center_um: f64,
    diameter_um: f64,
    normal_deg: f64,
}

fn errors(method: Method) -> Vec<Result<Errors, String>> {
    seeded()
        .iter()
        .flat_map(|set| {
            set.cases
                .par_iter()
                .map(move |(case, laser, led)| {
                    let truth = case.truth();
                    let options = MeasureOptions { method, ..MeasureOptions::default() };
                    let m = measure(&set.calib, laser, led, &options).map_err(|e| format!("{}: {e}", case.id))?;
                    let c = m.hole.center_in_sensor;
                    let n = m.hole.normal_in_sensor;
                    Ok(Errors {
                        id: case.id.clone(),
                        center_um: common::dist_um([c.x, c.y, c.z], truth.center_mm),
                        diameter_um: 1000.0 * (m.hole.diameter_mm - truth.diameter_mm),
                        normal_deg: common::angle_deg([n.x, n.y, n.z], truth.normal),
                    })
                })
                .collect::<Vec<_>>()
        })
        .collect()
}

fn rms(values: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = values.collect();
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

#[test]
fn seeded_set_meets_the_accuracy_bounds_and_beats_the_paper() {
    let robust = errors(Method::Robust);
    let paper = errors(Method::Paper);
    assert_eq!(robust.len(), 44);
    println!("capture   robust: centre um  diameter um  normal deg | paper: centre um  diameter um");
    for (r, p) in robust.iter().zip(&paper) {
        match (r, p) {
            (Ok(r), Ok(p)) => println!(
                "{:8} {:10.2} {:12.2} {:11.4} | {:10.2} {:12.2}",
                r.id, r.center_um, r.diameter_um, r.normal_deg, p.center_um, p.diameter_um
            ),
            (Ok(r), Err(e)) => println!(
                "{:8} {:10.2} {:12.2} {:11.4} | paper failed: {e}",
                r.id, r.center_um, r.diameter_um, r.normal_deg
            ),
            (Err(e), _) => println!("robust failed: {e}"),
        }
    }
    let robust: Vec<&Errors> =
        robust.iter().map(|r| r.as_ref().expect("the default method measures every capture")).collect();
    let centre_rms = rms(robust.iter().map(|e| e.center_um));
    let over_tol = robust.iter().filter(|e| e.center_um > CENTER_TOL_UM).count();
    let worst = robust.iter().map(|e| e.center_um).fold(0.0, f64::max);
    let worst_d = robust.iter().map(|e| e.diameter_um.abs()).fold(0.0, f64::max);
    let worst_n = robust.iter().map(|e| e.normal_deg).fold(0.0, f64::max);
    let paper_ok: Vec<&Errors> = paper.iter().filter_map(|p| p.as_ref().ok()).collect();
    let paper_rms = rms(paper_ok.iter().map(|e| e.center_um));
    let robust_on_same = rms(robust.iter().filter(|r| paper_ok.iter().any(|p| p.id == r.id)).map(|e| e.center_um));
    println!(
        "robust: centre RMS {centre_rms:.2} um, worst {worst:.2} um, {over_tol} over {CENTER_TOL_UM} um, diameter worst {worst_d:.2} um, normal worst {worst_n:.4} deg"
    );
    println!(
        "paper: {} of {} measured, centre RMS {paper_rms:.2} um (robust on the same captures {robust_on_same:.2} um)",
        paper_ok.len(),
        paper.len()
    );
    assert!(centre_rms <= CENTER_RMS_UM, "centre RMS {centre_rms} um");
    assert!(over_tol <= 2, "{over_tol} captures over {CENTER_TOL_UM} um");
    assert!(worst <= CENTER_MAX_UM, "worst centre error {worst} um");
    assert!(worst_d <= DIAMETER_TOL_UM, "worst diameter error {worst_d} um");
    assert!(worst_n <= NORMAL_TOL_DEG, "worst normal error {worst_n} deg");
    assert!(robust_on_same <= paper_rms, "the default must be at least as accurate as the paper's method");
}

#[test]
fn mitsuba_sensor_renders_are_measured_within_10_um() {
    let Some(dir) = common::shared("datasets/sample-mitsuba/sensor") else {
        return;
    };
    let ds = DatasetDir::open(&dir).unwrap();
    let calib = SensorCalibration::load(&ds.path(&ds.dataset.sensor)).unwrap();
    assert_eq!(ds.dataset.captures.len(), 6);
    for capture in &ds.dataset.captures {
        let laser = common::read(&ds.path(&capture.laser_image));
        let led = common::read(&ds.path(&capture.led_image));
        let record = measure_capture(&calib, None, &laser, &led, &MeasureOptions::default(), DEFAULT_MAX_PIXELS)
            .unwrap_or_else(|e| panic!("{}: {e}", capture.id))
            .record;
        let truth = capture.truth.as_ref().unwrap();
        let centre = common::dist_um(record.center_in_sensor_mm, truth.center_mm);
        let diameter = 1000.0 * (record.diameter_mm - truth.diameter_mm).abs();
        let normal = common::angle_deg(record.normal_in_sensor, truth.normal);
        println!("{}: centre {centre:.2} um, diameter {diameter:.2} um, normal {normal:.4} deg", capture.id);
        assert!(centre <= CENTER_TOL_UM, "{}: centre error {centre} um", capture.id);
        assert!(diameter <= DIAMETER_TOL_UM, "{}: diameter error {diameter} um", capture.id);
        assert!(normal <= NORMAL_TOL_DEG, "{}: normal error {normal} deg", capture.id);
    }
}
