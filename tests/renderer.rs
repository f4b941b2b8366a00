//! The renderer is honest: its images agree with pixel coordinates computed by hand from
//! the spec's camera model (written into the test), not only with our own projection code.

mod common;

use holesight::calib::SensorCalibration;
use holesight::synth::plate::{PlateScene, RenderOptions, render};
use holesight::synth::surface::SurfaceFinish;
use holesight::vision::Gray;
use nalgebra::{Point3, Unit, Vector3};

/// The paper's sensor with the principal point on a pixel centre, k1 = -0.05.
fn calib() -> SensorCalibration {
    let text = std::fs::read_to_string(common::root().join("calib/sensor.toml"))
        .unwrap()
        .replace("cx = 649.5", "cx = 650.0")
        .replace("cy = 514.5", "cy = 515.0");
    SensorCalibration::from_toml(&text, "test").unwrap()
}

fn noiseless() -> RenderOptions {
    RenderOptions {
        read_noise_dn: 0.0,
        gain_e_per_dn: 0.0,
        blur_sigma_px: 0.0,
        blur_px_per_mm: 0.0,
        ..RenderOptions::default()
    }
}

/// A frontal foil at z = 90 mm (1 µm thick, so that no inner wall shows) with a 10 mm hole
/// whose centre is at `center_x_mm` on the x axis.
fn frontal(center_x_mm: f64) -> (Gray, Gray) {
    let scene = PlateScene::new(Point3::new(center_x_mm, 0.0, 90.0), Unit::new_normalize(-Vector3::z()), 10.0, 0.001);
    let r = render(&calib(), &scene, &noiseless());
    (r.laser, r.led)
}

#[test]
fn laser_stripe_lies_where_the_hand_computed_model_puts_it() {
    // Laser x: 2 y + z = 100, so on the plate z = 90 the stripe is at y = 5 mm. In the
    // column of the principal point x = 0: y' = 5/90, r2 = y'^2 = 0.0030864,
    // radial = 1 - 0.05 r2 = 0.99984568, v = 515 + 5209 y' radial = 804.3443 px.
    const V_HAND: f64 = 804.344_230;
    // The hole is off to the left, far from this column.
    let (laser, _) = frontal(-8.0);
    let column = 650;
    let background = 5.0 * 1.0; // the ambient term on the plate
    let (mut sw, mut swv) = (0.0, 0.0);
    for v in 790..820 {
        let w = f64::from(laser.at(column, v)) - background;
        sw += w;
        swv += w * v as f64;
    }
    let centroid = swv / sw;
    assert!((centroid - V_HAND).abs() < 0.02, "stripe centroid {centroid} px, hand-computed {V_HAND} px");
}

#[test]
fn hole_rim_lies_where_the_hand_computed_model_puts_it() {
    // The rim point (5, 0, 90): x' = 5/90, radial = 0.99984568, u = 650 + 289.3443 px; by
    // symmetry the left rim is at 650 - 289.3443 px, both in row 515.
    const R_HAND_PX: f64 = 289.344_230;
    let (_, led) = frontal(0.0);
    let row = 515;
    assert!(led.at(650 + 280, row) < 10.0, "inside the hole is dark");
    assert!(led.at(650 + 300, row) > 100.0, "the plate is lit");
    // Edge position by the area (integral) method: each pixel's value between the levels on
    // both sides is the fraction of it that is lit.
    let edge = |from: usize, to: usize, rising: bool| {
        let inner = f64::from(led.at(if rising { from } else { to }, row));
        let outer = f64::from(led.at(if rising { to } else { from }, row));
        let lit: f64 =
            (from..=to).map(|u| ((f64::from(led.at(u, row)) - inner) / (outer - inner)).clamp(0.0, 1.0)).sum();
        if rising { to as f64 + 0.5 - lit } else { from as f64 - 0.5 + lit }
    };
    let right = edge(650 + 284, 650 + 294, true);
    let left = edge(650 - 294, 650 - 284, false);
    assert!((right - (650.0 + R_HAND_PX)).abs() < 0.05, "right rim at {right} px");
    assert!((left - (650.0 - R_HAND_PX)).abs() < 0.05, "left rim at {left} px");
}

#[test]
fn rendering_is_deterministic_for_a_seed() {
    let calib = calib();
    let scene =
        PlateScene::new(Point3::new(0.5, -0.3, 100.0), Unit::new_normalize(Vector3::new(0.2, 0.1, -1.0)), 6.0, 1.5);
    let options = RenderOptions { seed: 42, ..RenderOptions::default() };
    let a = render(&calib, &scene, &options);
    let b = render(&calib, &scene, &options);
    assert_eq!(a, b);
    let other = render(&calib, &scene, &RenderOptions { seed: 43, ..RenderOptions::default() });
    assert_ne!(a.led, other.led, "another seed gives other noise");
}

/// The stripe of laser x on a frontal plate at 100 mm (no hole), with the renderer's noise and
/// blur, a peak of 60 DN (nothing clips): per column away from the image border, the grey level
/// at the stripe's centre row and the stripe's sum across, above the ambient level.
fn stripe_columns(finish: Option<SurfaceFinish>) -> (Vec<f64>, Vec<f64>) {
    let mut scene = PlateScene::new(Point3::new(0.0, 0.0, 100.0), Unit::new_normalize(-Vector3::z()), 0.0, 2.0);
    scene.finish = finish;
    let laser = render(&calib(), &scene, &RenderOptions { laser_peak_dn: 60.0, ..RenderOptions::default() }).laser;
    // Laser x: 2 y + z = 100 meets z = 100 at y = 0: the stripe is on the centre row (515).
    let (mut core, mut sums) = (Vec::new(), Vec::new());
    for u in (100..550).chain(750..1200) {
        let at = |v: usize| f64::from(laser.data[v * laser.width + u]) - 5.0;
        core.push(at(515));
        sums.push((505..=525).map(at).sum());
    }
    (core, sums)
}

fn contrast(values: &[f64]) -> f64 {
    let mean = values.iter().sum::<f64>() / values.len() as f64;
    (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / values.len() as f64).sqrt() / mean
}

#[test]
fn speckle_gives_the_stripe_the_contrast_of_a_real_laser() {
    // Clean plastic: the stripe's level varies only by the camera noise.
    let (core, sums) = stripe_columns(None);
    assert!(contrast(&core) < 0.1 && contrast(&sums) < 0.05, "{} {}", contrast(&core), contrast(&sums));
    // Fully developed speckle of a 20 µm grain, integrated over 19 µm pixels and the lens blur:
    // a pixel of the stripe's core varies by about 0.6, the stripe's sum across a column (the
    // light a column's centre is found from, more grains) by about 0.3.
    let finish = SurfaceFinish { speckle_grain_mm: 0.02, seed: 9, ..SurfaceFinish::clean() };
    let (core, sums) = stripe_columns(Some(finish.clone()));
    println!("speckle contrast: core {:.3}, sum across {:.3}", contrast(&core), contrast(&sums));
    assert!((0.5..0.75).contains(&contrast(&core)), "core contrast {}", contrast(&core));
    assert!((0.22..0.4).contains(&contrast(&sums)), "sum contrast {}", contrast(&sums));
    // The mean is the clean stripe's (speckle moves light about, it does not absorb it).
    let (_, clean_sums) = stripe_columns(None);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    assert!((mean(&sums) / mean(&clean_sums) - 1.0).abs() < 0.05, "{} {}", mean(&sums), mean(&clean_sums));
    // A coarser grain (fewer grains per pixel) gives more contrast.
    let (coarse, _) = stripe_columns(Some(SurfaceFinish { speckle_grain_mm: 0.04, ..finish }));
    assert!(contrast(&coarse) > contrast(&core) + 0.1, "{} {}", contrast(&coarse), contrast(&core));
}
