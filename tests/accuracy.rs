//! Accuracy of the measurement against independent truth: a fixed, seeded set of synthetic
//! captures rendered once per run, steep views of thick plates, and the independent
//! physically based renders of `shared/datasets/sample-mitsuba/sensor`.

mod common;

use holesight::calib::SensorCalibration;
use holesight::dataset::DatasetDir;
use holesight::measure::record::{DEFAULT_MAX_PIXELS, measure_capture};
use holesight::measure::uncertainty::{HoleUncertainty, method_at};
use holesight::measure::{MeasureOptions, Method, measure};
use holesight::numeric::{mean, rms};
use holesight::synth::plate::RenderOptions;
use holesight::synth::surface::SurfaceFinish;
use holesight::synth::{PlateCase, PlateParams, SetSpec, scene_from_params, seeded_plate_set, seeded_plate_set_with};
use holesight::vision::Gray;
use holesight::wire::MeasurementRecord;
use rayon::prelude::*;
use std::sync::OnceLock;

// Bounds a few times the figures measured on these sets (README, "Accuracy"; printed with
// `cargo test --test accuracy -- --nocapture`), so that a change that loses accuracy fails.
/// Seeded set, default method: RMS of the 3D centre error (measured 0.16 µm).
const CENTER_RMS_UM: f64 = 0.5;
/// ... its worst capture (measured 0.50 µm).
const CENTER_MAX_UM: f64 = 1.5;
/// ... worst diameter error (measured 0.91 µm).
const DIAMETER_MAX_UM: f64 = 2.5;
/// ... worst normal error (measured 0.001°).
const NORMAL_MAX_DEG: f64 = 0.006;
/// ... mean signed error of each centre coordinate and of the diameter: a bias, small
/// against the RMS (measured x -0.001, y -0.005, z -0.067 µm, diameter +0.031 µm).
const BIAS_UM: f64 = 0.2;
/// Seeded set, the paper's method: RMS of the 3D centre error (measured 0.22 µm).
const PAPER_CENTER_RMS_UM: f64 = 0.7;
/// Mitsuba renders: worst 3D centre error (measured 0.04-0.31 µm).
const MITSUBA_CENTER_MAX_UM: f64 = 1.3;
/// ... worst diameter error (measured at most 0.20 µm).
const MITSUBA_DIAMETER_MAX_UM: f64 = 0.6;
/// ... worst normal error (measured at most 0.0007°).
const MITSUBA_NORMAL_MAX_DEG: f64 = 0.012;

struct Rendered {
    calib: SensorCalibration,
    cases: Vec<(PlateCase, Gray, Gray)>,
}

/// The seeded set: 40 captures for the 100 mm sensor, 4 large holes (16-20 mm) for the
/// 150 mm sensor. Rendered once for this test binary.
fn seeded() -> &'static [Rendered] {
    static SET: OnceLock<Vec<Rendered>> = OnceLock::new();
    SET.get_or_init(|| {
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
    /// Measured minus true centre, sensor frame, µm.
    center_signed_um: [f64; 3],
    center_um: f64,
    /// Measured minus true diameter, µm.
    diameter_um: f64,
    normal_deg: f64,
    /// The centre error along the true normal, µm.
    along_normal_um: f64,
    /// The stated standard uncertainty of the centre along the normal, µm.
    stated_along_normal_um: f64,
}

impl Errors {
    /// The in-plane part of the centre error, per in-plane coordinate (its length over √2), µm.
    fn inplane_per_axis_um(&self) -> f64 {
        (self.center_um.powi(2) - self.along_normal_um.powi(2)).max(0.0).sqrt() / std::f64::consts::SQRT_2
    }
}

/// The method's stated uncertainty (`measure::uncertainty::METHOD`) covers the RMS errors with
/// an exact calibration: per in-plane coordinate, along the normal, in diameter, per normal axis.
fn assert_within_the_method_uncertainty(errors: &[&Errors], set: &str) {
    assert_within(errors, set, holesight::measure::uncertainty::METHOD);
}

fn assert_within(errors: &[&Errors], set: &str, m: HoleUncertainty) {
    let inplane = rms(errors.iter().map(|e| e.inplane_per_axis_um()));
    let along = rms(errors.iter().map(|e| e.along_normal_um));
    let diameter = rms(errors.iter().map(|e| e.diameter_um));
    let normal = rms(errors.iter().map(|e| e.normal_deg / std::f64::consts::SQRT_2));
    println!(
        "{set}: RMS error per in-plane coordinate {inplane:.3} um, along the normal {along:.3} um, diameter {diameter:.3} um, per normal axis {normal:.5} deg"
    );
    assert!(inplane <= m.center_inplane_um, "{set}: in-plane RMS {inplane} um beyond the method's {m:?}");
    assert!(along <= m.center_along_normal_um, "{set}: along-normal RMS {along} um beyond the method's {m:?}");
    assert!(diameter <= m.diameter_um, "{set}: diameter RMS {diameter} um beyond the method's {m:?}");
    assert!(normal <= m.normal_deg, "{set}: normal RMS {normal} deg beyond the method's {m:?}");
}

/// Steep views of thick plates: 2.5 and 3 mm, tilted 38-45° at azimuths all round, both laser
/// lines crossing the hole with saturated cores, so that the inner wall is in view over much of
/// the rim. Rendered once for this test binary.
fn steep() -> &'static [Rendered] {
    static SET: OnceLock<Vec<Rendered>> = OnceLock::new();
    SET.get_or_init(|| {
        let calib = common::calib("sensor.toml");
        let cases: Vec<PlateCase> = (0..16)
            .map(|k| {
                let params = PlateParams {
                    diameter_mm: [8.0, 6.0, 10.0, 8.0][k % 4],
                    thickness_mm: [2.5, 3.0][k % 2],
                    tilt_deg: 38.0 + 7.0 * ((k / 2) % 4) as f64 / 3.0,
                    tilt_azimuth_deg: 22.5 * k as f64,
                    distance_mm: 100.0,
                    offset_px: [0.0, 0.0],
                };
                let options = RenderOptions { seed: 500 + k as u64, laser_peak_dn: 400.0, ..RenderOptions::default() };
                PlateCase { id: format!("T{:02}", k + 1), scene: scene_from_params(&calib, &params), options }
            })
            .collect();
        vec![render(calib, cases)]
    })
}

/// Sheet metal (`SurfaceFinish::seeded`: speckle of a 20 µm grain, a ±8 % mottle, scratches
/// across and beside the rim, oil droplets with glints): 24 views of the core set's kind
/// (diameters 5-14 mm, tilts 0-35°, 92-108 mm, plates 1-3 mm), the laser's core saturating.
fn sheet_metal() -> &'static [Rendered] {
    static SET: OnceLock<Vec<Rendered>> = OnceLock::new();
    SET.get_or_init(|| {
        let calib = common::calib("sensor.toml");
        let mut rng = holesight::numeric::rng::SplitMix64::new(99);
        let cases: Vec<PlateCase> = (0..24)
            .map(|k| {
                let params = PlateParams {
                    diameter_mm: rng.range(5.0, 14.0),
                    thickness_mm: rng.range(1.0, 3.0),
                    tilt_deg: rng.range(0.0, 35.0),
                    tilt_azimuth_deg: rng.range(0.0, 360.0),
                    distance_mm: rng.range(92.0, 108.0),
                    offset_px: [rng.range(-40.0, 40.0), rng.range(-40.0, 40.0)],
                };
                let mut scene = scene_from_params(&calib, &params);
                scene.finish = Some(SurfaceFinish::seeded(k as u64 + 1, params.diameter_mm));
                let options = RenderOptions { seed: 500 + k as u64, laser_peak_dn: 400.0, ..RenderOptions::default() };
                PlateCase { id: format!("M{:02}", k + 1), scene, options }
            })
            .collect();
        vec![render(calib, cases)]
    })
}

/// The cases rendered for `calib`, in parallel.
fn render(calib: SensorCalibration, cases: Vec<PlateCase>) -> Rendered {
    let cases = cases
        .into_par_iter()
        .map(|case| {
            let r = case.render(&calib);
            (case, r.laser, r.led)
        })
        .collect();
    Rendered { calib, cases }
}

fn errors(method: Method) -> Vec<Result<Errors, String>> {
    errors_of(seeded(), method)
}

fn errors_of(sets: &'static [Rendered], method: Method) -> Vec<Result<Errors, String>> {
    sets.iter()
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
                        center_signed_um: std::array::from_fn(|k| 1000.0 * (c[k] - truth.center_mm[k])),
                        center_um: common::dist_um([c.x, c.y, c.z], truth.center_mm),
                        diameter_um: 1000.0 * (m.hole.diameter_mm - truth.diameter_mm),
                        normal_deg: common::angle_deg([n.x, n.y, n.z], truth.normal),
                        along_normal_um: 1000.0
                            * (0..3).map(|k| (c[k] - truth.center_mm[k]) * truth.normal[k]).sum::<f64>(),
                        stated_along_normal_um: m.uncertainty.total.center_along_normal_um,
                    })
                })
                .collect::<Vec<_>>()
        })
        .collect()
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
    let bias_um: [f64; 3] = std::array::from_fn(|k| mean(robust.iter().map(|e| e.center_signed_um[k])));
    let bias_d_um = mean(robust.iter().map(|e| e.diameter_um));
    let worst = robust.iter().map(|e| e.center_um).fold(0.0, f64::max);
    let worst_d = robust.iter().map(|e| e.diameter_um.abs()).fold(0.0, f64::max);
    let worst_n = robust.iter().map(|e| e.normal_deg).fold(0.0, f64::max);
    let paper_ok: Vec<&Errors> = paper.iter().filter_map(|p| p.as_ref().ok()).collect();
    let paper_rms = rms(paper_ok.iter().map(|e| e.center_um));
    let robust_on_same = rms(robust.iter().filter(|r| paper_ok.iter().any(|p| p.id == r.id)).map(|e| e.center_um));
    println!(
        "robust: centre RMS {centre_rms:.3} um, worst {worst:.3} um, diameter worst {worst_d:.3} um, normal worst {worst_n:.5} deg"
    );
    println!(
        "robust: mean signed error x {:.3} y {:.3} z {:.3} um, diameter {bias_d_um:.3} um",
        bias_um[0], bias_um[1], bias_um[2]
    );
    println!(
        "paper: {} of {} measured, centre RMS {paper_rms:.3} um (robust on the same captures {robust_on_same:.3} um)",
        paper_ok.len(),
        paper.len()
    );
    assert!(centre_rms <= CENTER_RMS_UM, "centre RMS {centre_rms} um");
    assert!(worst <= CENTER_MAX_UM, "worst centre error {worst} um");
    assert!(worst_d <= DIAMETER_MAX_UM, "worst diameter error {worst_d} um");
    assert!(worst_n <= NORMAL_MAX_DEG, "worst normal error {worst_n} deg");
    for (axis, b) in ["x", "y", "z"].iter().zip(bias_um) {
        assert!(b.abs() <= BIAS_UM, "mean signed centre error in {axis}: {b} um");
    }
    assert!(bias_d_um.abs() <= BIAS_UM, "mean signed diameter error {bias_d_um} um");
    assert_eq!(paper_ok.len(), paper.len(), "the paper's method measures every capture");
    assert!(paper_rms <= PAPER_CENTER_RMS_UM, "paper's method: centre RMS {paper_rms} um");
    assert!(robust_on_same <= paper_rms, "the default must be at least as accurate as the paper's method");
    assert_within_the_method_uncertainty(&robust, "seeded set");
}

#[test]
fn sheet_metal_with_laser_speckle_is_measured_within_half_a_micrometre() {
    let all: Vec<Errors> = errors_of(sheet_metal(), Method::Robust).into_iter().map(|e| e.unwrap()).collect();
    for e in &all {
        println!(
            "{}: centre {:.3} um (along the normal {:+.3}), diameter {:+.3} um",
            e.id, e.center_um, e.along_normal_um, e.diameter_um
        );
    }
    let centre_rms = rms(all.iter().map(|e| e.center_um));
    let worst = all.iter().map(|e| e.center_um).fold(0.0, f64::max);
    let along = rms(all.iter().map(|e| e.along_normal_um));
    let inplane = rms(all.iter().map(Errors::inplane_per_axis_um));
    let worst_d = all.iter().map(|e| e.diameter_um.abs()).fold(0.0, f64::max);
    println!(
        "sheet metal: centre RMS {centre_rms:.3} um, worst {worst:.3} um; RMS per in-plane coordinate {inplane:.3} um, along the normal {along:.3} um; diameter worst {worst_d:.3} um"
    );
    // The bound (measured 0.395 um RMS, 0.735 um worst).
    assert!(centre_rms <= 0.5, "centre RMS {centre_rms} um");
    // Speckle is a random error the plane's covariance sees in its residuals: the error along
    // the normal over its stated uncertainty.
    let z: Vec<f64> = all.iter().map(|e| e.along_normal_um / e.stated_along_normal_um).collect();
    let within = z.iter().filter(|z| z.abs() <= 3.0).count();
    println!(
        "sheet metal: error along the normal over its uncertainty: RMS {:.2}, within 3 sigma {within} of {}",
        rms(z.iter().copied()),
        z.len()
    );
    // Measured: RMS 0.55, all 24 within 3 sigma (the budget states more than speckle costs).
    assert!(within * 100 >= z.len() * 95, "{within} of {} within 3 sigma", z.len());
    assert!(worst <= CENTER_MAX_UM, "worst centre error {worst} um");
    assert!(worst_d <= DIAMETER_MAX_UM, "worst diameter error {worst_d} um");
}

#[test]
fn steep_views_of_thick_plates_are_measured_within_the_seeded_bounds() {
    let all: Vec<Errors> = errors_of(steep(), Method::Robust).into_iter().map(|e| e.unwrap()).collect();
    for e in &all {
        println!(
            "{}: centre {:.3} um, diameter {:+.3} um, normal {:.5} deg",
            e.id, e.center_um, e.diameter_um, e.normal_deg
        );
    }
    let centre_rms = rms(all.iter().map(|e| e.center_um));
    let worst = all.iter().map(|e| e.center_um).fold(0.0, f64::max);
    let worst_d = all.iter().map(|e| e.diameter_um.abs()).fold(0.0, f64::max);
    let worst_n = all.iter().map(|e| e.normal_deg).fold(0.0, f64::max);
    println!(
        "steep: centre RMS {centre_rms:.3} um, worst {worst:.3} um, diameter worst {worst_d:.3} um, normal worst {worst_n:.5} deg"
    );
    assert!(centre_rms <= CENTER_RMS_UM, "centre RMS {centre_rms} um");
    assert!(worst <= CENTER_MAX_UM, "worst centre error {worst} um");
    assert!(worst_d <= DIAMETER_MAX_UM, "worst diameter error {worst_d} um");
    assert!(worst_n <= NORMAL_MAX_DEG, "worst normal error {worst_n} deg");
    // The method's stated share at each capture's view angle covers the set's RMS.
    let stated: Vec<HoleUncertainty> = steep()[0]
        .cases
        .iter()
        .map(|(case, _, _)| {
            let t = case.truth();
            let sight = t.center_mm.map(|x| -x / common::dist_um(t.center_mm, [0.0; 3]) * 1000.0);
            let cos = (0..3).map(|k| sight[k] * t.normal[k]).sum::<f64>();
            method_at(cos.clamp(-1.0, 1.0).acos().to_degrees())
        })
        .collect();
    let m = HoleUncertainty {
        center_inplane_um: rms(stated.iter().map(|m| m.center_inplane_um)),
        center_along_normal_um: rms(stated.iter().map(|m| m.center_along_normal_um)),
        diameter_um: rms(stated.iter().map(|m| m.diameter_um)),
        normal_deg: rms(stated.iter().map(|m| m.normal_deg)),
    };
    println!("steep set: the method's stated share, RMS over the captures: {m:?}");
    assert_within(&all.iter().collect::<Vec<_>>(), "steep set", m);
}

#[test]
fn mitsuba_sensor_renders_are_measured_within_a_micrometre() {
    let Some(dir) = common::shared("datasets/sample-mitsuba/sensor") else {
        return;
    };
    let ds = DatasetDir::open(&dir).unwrap();
    let calib = SensorCalibration::load(&ds.path(&ds.dataset.sensor)).unwrap();
    assert_eq!(ds.dataset.captures.len(), 6);
    let mut all = Vec::new();
    for capture in &ds.dataset.captures {
        let laser = common::read(&ds.path(&capture.laser_image));
        let led = common::read(&ds.path(&capture.led_image));
        let captured = measure_capture(&calib, None, &laser, &led, &MeasureOptions::default(), DEFAULT_MAX_PIXELS)
            .unwrap_or_else(|e| panic!("{}: {e}", capture.id));
        let record = MeasurementRecord::from(&captured);
        let truth = capture.truth.as_ref().unwrap();
        let centre = common::dist_um(record.center_in_sensor_mm, truth.center_mm);
        let diameter = 1000.0 * (record.diameter_mm - truth.diameter_mm).abs();
        let normal = common::angle_deg(record.normal_in_sensor, truth.normal);
        println!("{}: centre {centre:.3} um, diameter {diameter:.3} um, normal {normal:.5} deg", capture.id);
        assert!(centre <= MITSUBA_CENTER_MAX_UM, "{}: centre error {centre} um", capture.id);
        assert!(diameter <= MITSUBA_DIAMETER_MAX_UM, "{}: diameter error {diameter} um", capture.id);
        assert!(normal <= MITSUBA_NORMAL_MAX_DEG, "{}: normal error {normal} deg", capture.id);
        let c = record.center_in_sensor_mm;
        all.push(Errors {
            id: capture.id.clone(),
            center_signed_um: std::array::from_fn(|k| 1000.0 * (c[k] - truth.center_mm[k])),
            center_um: centre,
            diameter_um: diameter,
            normal_deg: normal,
            along_normal_um: 1000.0 * (0..3).map(|k| (c[k] - truth.center_mm[k]) * truth.normal[k]).sum::<f64>(),
            stated_along_normal_um: record.uncertainty.budget.total.center_along_normal_um,
        });
    }
    assert_within_the_method_uncertainty(&all.iter().collect::<Vec<_>>(), "Mitsuba sensor/");
}
