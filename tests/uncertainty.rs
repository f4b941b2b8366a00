//! The uncertainty every measured hole carries, validated against what it claims:
//! - on seeded repeats (the same views, many noise draws) the stated σ matches the observed
//!   scatter within a factor of 1.5, for each of the four quantities;
//! - with the calibration perturbed by draws from the covariance it states, the error stays
//!   within 3σ in at least 99 % of cases per quantity, and the errors over their σ have an
//!   RMS near 1 (the σ is not inflated either).
//!
//! Figures are printed with `cargo test --test uncertainty -- --nocapture`.

mod common;

use holesight::calib::{CalibCovariance, SensorCalibration};
use holesight::measure::{MeasureOptions, SensorMeasurement, measure};
use holesight::numeric::rng::SplitMix64;
use holesight::synth::plate::RenderOptions;
use holesight::synth::{PlateCase, PlateParams, scene_from_params};
use nalgebra::{DVector, Point3, Unit, Vector3};
use rayon::prelude::*;

/// The views: on axis, tilted 20° and 35°, small and large holes, near and far.
fn views(calib: &SensorCalibration) -> Vec<PlateCase> {
    let params = [
        PlateParams {
            diameter_mm: 8.0,
            thickness_mm: 1.5,
            tilt_deg: 0.0,
            tilt_azimuth_deg: 0.0,
            distance_mm: 100.0,
            offset_px: [10.0, -5.0],
        },
        PlateParams {
            diameter_mm: 5.0,
            thickness_mm: 2.0,
            tilt_deg: 20.0,
            tilt_azimuth_deg: 60.0,
            distance_mm: 95.0,
            offset_px: [-30.0, 20.0],
        },
        PlateParams {
            diameter_mm: 12.0,
            thickness_mm: 1.0,
            tilt_deg: 35.0,
            tilt_azimuth_deg: 200.0,
            distance_mm: 106.0,
            offset_px: [40.0, 30.0],
        },
    ];
    params
        .iter()
        .enumerate()
        .map(|(k, p)| PlateCase {
            id: format!("V{k}"),
            scene: scene_from_params(calib, p),
            options: RenderOptions { seed: 9000 + k as u64, ..RenderOptions::default() },
        })
        .collect()
}

/// The six quantities of a measurement in the true hole's frame: centre along two in-plane
/// axes and the normal (µm), diameter (µm), normal tilts (deg).
fn quantities(m: &SensorMeasurement, center: &Point3<f64>, normal: &Unit<Vector3<f64>>) -> [f64; 6] {
    let n = normal.into_inner();
    let e1 = n.cross(&Vector3::x()).normalize();
    let e2 = n.cross(&e1);
    let d = m.hole.center_in_sensor - center;
    let mn = m.hole.normal_in_sensor.into_inner();
    [
        1000.0 * d.dot(&e1),
        1000.0 * d.dot(&e2),
        1000.0 * d.dot(&n),
        1000.0 * m.hole.diameter_mm,
        mn.dot(&e1).to_degrees(),
        mn.dot(&e2).to_degrees(),
    ]
}

#[test]
fn the_stated_sigma_matches_the_scatter_of_seeded_repeats() {
    const REPEATS: u64 = 24;
    let calib = common::calib("sensor.toml");
    let runs: Vec<(usize, [f64; 6], [f64; 4])> = views(&calib)
        .into_iter()
        .enumerate()
        .flat_map(|(v, case)| (0..REPEATS).map(move |r| (v, case.clone(), r)))
        .collect::<Vec<_>>()
        .into_par_iter()
        .map(|(v, mut case, r)| {
            case.options.seed = 100_000 * (v as u64 + 1) + r;
            let rendered = case.render(&calib);
            let m = measure(&calib, &rendered.laser, &rendered.led, &MeasureOptions::default())
                .unwrap_or_else(|e| panic!("view {v} repeat {r}: {e}"));
            // The random part: the method's share is a bias, the same in every repeat.
            let u = m.uncertainty.random();
            let q = quantities(&m, &case.scene.center_in_sensor(), &case.scene.normal_in_sensor());
            (v, q, [u.center_inplane_um, u.center_along_normal_um, u.diameter_um, u.normal_deg])
        })
        .collect();
    // Per quantity: the scatter about each view's mean, pooled over the views, against the
    // root mean square of the stated σ.
    let n_views = 3;
    let mut scatter_var = [0.0; 6];
    for v in 0..n_views {
        let of_view: Vec<&[f64; 6]> = runs.iter().filter(|r| r.0 == v).map(|r| &r.1).collect();
        for (k, var) in scatter_var.iter_mut().enumerate() {
            let mean = of_view.iter().map(|q| q[k]).sum::<f64>() / of_view.len() as f64;
            *var += of_view.iter().map(|q| (q[k] - mean).powi(2)).sum::<f64>() / (of_view.len() - 1) as f64;
        }
    }
    let scatter = [
        ((scatter_var[0] + scatter_var[1]) / (2.0 * n_views as f64)).sqrt(),
        (scatter_var[2] / n_views as f64).sqrt(),
        (scatter_var[3] / n_views as f64).sqrt(),
        ((scatter_var[4] + scatter_var[5]) / (2.0 * n_views as f64)).sqrt(),
    ];
    let names = ["centre in-plane µm", "centre along normal µm", "diameter µm", "normal deg"];
    for k in 0..4 {
        let stated = (runs.iter().map(|r| r.2[k] * r.2[k]).sum::<f64>() / runs.len() as f64).sqrt();
        let ratio = stated / scatter[k];
        eprintln!("{}: stated σ {stated:.5}, observed scatter {:.5}, ratio {ratio:.2}", names[k], scatter[k]);
        assert!((1.0 / 1.5..=1.5).contains(&ratio), "{}: stated {stated} against scatter {}", names[k], scatter[k]);
    }
}

/// The covariance a calibration states: `holesight calibrate sensor` run on 12 target and 4
/// laser views rendered with the design sensor (the calibration folder written and read
/// back as a user would).
fn stated_covariance(design: &SensorCalibration) -> CalibCovariance {
    use holesight::synth::board::{BoardSetSpec, board_render_options, seeded_board_views, write_calib_dataset};
    let dir = common::temp_dir("uncertainty-calib");
    let spec = BoardSetSpec { target_views: 12, plane_views: 4, ..BoardSetSpec::default() };
    let views = seeded_board_views(design, &spec, 5);
    write_calib_dataset(&dir, design, design, &spec.target(), &views, &board_render_options(5)).unwrap();
    let input = holesight::calibrate::report::read_input(&dir).unwrap();
    let options = holesight::calibrate::SensorOptions { validate: false, ..Default::default() };
    let calibrated = holesight::calibrate::calibrate_sensor(&input, &options).unwrap_or_else(|r| panic!("{r:?}"));
    // Through the file, as the service would read it.
    let text = holesight::calibrate::report::calibration_toml(&calibrated, "uncertainty", "2026-12-17").unwrap();
    let read = SensorCalibration::from_toml(&text, "calibrated").unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    read.covariance.expect("a calibrated file states its covariance")
}

/// One draw from the covariance: the calibration stepped by `V √Λ z`, carrying the covariance.
fn drawn(truth: &SensorCalibration, stated: &CalibCovariance, rng: &mut SplitMix64) -> SensorCalibration {
    let eigen = nalgebra::SymmetricEigen::new(stated.covariance.clone());
    let n = stated.parameters.len();
    let z = DVector::from_iterator(n, (0..n).map(|i| eigen.eigenvalues[i].max(0.0).sqrt() * rng.normal()));
    let delta = &eigen.eigenvectors * z;
    let mut c = truth.clone();
    for (p, d) in stated.parameters.iter().zip(delta.iter()) {
        c = c.stepped(*p, *d).expect("a camera");
    }
    c.covariance = Some(stated.clone());
    c
}

#[test]
fn with_the_calibration_drawn_from_its_covariance_errors_stay_within_three_sigma() {
    const DRAWS: usize = 40;
    let truth = common::calib("sensor.toml");
    let stated = stated_covariance(&truth);
    let rendered: Vec<(PlateCase, holesight::synth::plate::RenderedCapture)> =
        views(&truth).into_par_iter().map(|case| (case.clone(), case.render(&truth))).collect();
    let mut rng = SplitMix64::new(4242);
    let calibs: Vec<SensorCalibration> = (0..DRAWS).map(|_| drawn(&truth, &stated, &mut rng)).collect();
    let cases: Vec<(usize, usize)> = (0..rendered.len()).flat_map(|v| (0..DRAWS).map(move |d| (v, d))).collect();
    // Per case and quantity: error over stated σ (in-plane coordinates, along the normal, diameter).
    let normalised: Vec<[f64; 6]> = cases
        .par_iter()
        .map(|&(v, d)| {
            let (case, r) = &rendered[v];
            let m = measure(&calibs[d], &r.laser, &r.led, &MeasureOptions::default())
                .unwrap_or_else(|e| panic!("view {v} draw {d}: {e}"));
            let q = quantities(&m, &case.scene.center_in_sensor(), &case.scene.normal_in_sensor());
            let u = m.uncertainty.total;
            assert!(m.uncertainty.calibration.is_some(), "the calibration's share is stated");
            let diameter_err = q[3] - 1000.0 * case.scene.diameter_mm;
            // The normal's tilts against the truth's normal (q[4], q[5] are its components along
            // the true in-plane axes, degrees).
            [
                q[0] / u.center_inplane_um,
                q[1] / u.center_inplane_um,
                q[2] / u.center_along_normal_um,
                diameter_err / u.diameter_um,
                q[4] / u.normal_deg,
                q[5] / u.normal_deg,
            ]
        })
        .collect();
    let names = ["centre e1", "centre e2", "centre along normal", "diameter", "normal e1", "normal e2"];
    for k in 0..6 {
        let within = normalised.iter().filter(|z| z[k].abs() <= 3.0).count() as f64 / normalised.len() as f64;
        let rms = (normalised.iter().map(|z| z[k] * z[k]).sum::<f64>() / normalised.len() as f64).sqrt();
        let worst = normalised.iter().map(|z| z[k].abs()).fold(0.0, f64::max);
        eprintln!("{}: {:.1} % within 3σ, RMS of error/σ {rms:.2}, worst {worst:.2}", names[k], 100.0 * within);
        assert!(within >= 0.99, "{}: only {:.1} % within 3σ", names[k], 100.0 * within);
        assert!((0.5..=1.5).contains(&rms), "{}: RMS of error/σ {rms}: the σ does not describe the errors", names[k]);
    }
}
