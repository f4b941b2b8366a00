//! Each bad input gets its exact error kind and a message naming the image or stage; none
//! panics. Rendered captures with one thing wrong each.

mod common;

use holesight::calib::SensorCalibration;
use holesight::measure::record::{DEFAULT_MAX_PIXELS, measure_capture};
use holesight::measure::{ErrorKind, MeasureError, MeasureOptions, Stage};
use holesight::synth::plate::{PlateHole, PlateScene, RenderOptions, RenderedCapture, render};
use holesight::synth::surface::{OilFilm, SurfaceFinish};
use holesight::synth::{PlateParams, scene_from_params};
use holesight::vision::Gray;
use holesight::wire::MeasurementRecord;

fn calib() -> SensorCalibration {
    common::calib("sensor.toml")
}

/// The taught case: an 8 mm hole at 100 mm, tilted 10°, both laser lines across it.
fn taught() -> PlateScene {
    let params = PlateParams::taught();
    scene_from_params(&calib(), &params)
}

fn measure_rendered(r: &RenderedCapture) -> Result<MeasurementRecord, MeasureError> {
    let (laser, led) = (r.laser.to_png_8bit(), r.led.to_png_8bit());
    measure_capture(&calib(), None, &laser, &led, &MeasureOptions::default(), DEFAULT_MAX_PIXELS)
        .map(|c| MeasurementRecord::from(&c))
}

fn expect_error(r: &RenderedCapture, stage: Stage, kind: ErrorKind, words: &str) -> MeasureError {
    let err = measure_rendered(r).expect_err("this capture must be refused");
    assert_eq!((err.stage, err.kind), (stage, kind), "{err}");
    assert!(err.to_string().contains(words), "{err:?} should say {words:?}");
    err
}

#[test]
fn the_taught_case_itself_measures() {
    let r = render(&calib(), &taught(), &RenderOptions::default());
    let m = measure_rendered(&r).unwrap();
    let truth = taught().center_in_sensor();
    assert!(common::dist_um(m.center_in_sensor_mm, [truth.x, truth.y, truth.z]) < 2.0);
    assert!(m.diagnostics.laser_x.gap_mismatch_px.is_some() && m.diagnostics.laser_y.gap_mismatch_px.is_some());
}

#[test]
fn a_black_laser_image() {
    let r = render(&calib(), &taught(), &RenderOptions { lasers_on: [false, false], ..RenderOptions::default() });
    expect_error(&r, Stage::LaserLines, ErrorKind::LaserImageBlack, "laser image is black");
}

#[test]
fn one_laser_line_missing() {
    let r = render(&calib(), &taught(), &RenderOptions { lasers_on: [true, false], ..RenderOptions::default() });
    expect_error(&r, Stage::LaserLines, ErrorKind::LaserLineMissing, "laser line y not found");
}

#[test]
fn only_one_laser_line_on_the_surface() {
    // A 6 mm hole 250 px right of the centre, on a plate whose left edge is 52 px right of
    // the centre: laser y misses the plate and falls on a dark grey surface 12 mm behind it.
    let params = PlateParams {
        diameter_mm: 6.0,
        thickness_mm: 1.5,
        tilt_deg: 0.0,
        tilt_azimuth_deg: 0.0,
        distance_mm: 100.0,
        offset_px: [250.0, 0.0],
    };
    let mut scene = scene_from_params(&calib(), &params);
    let hole_x_mm = scene.center_in_sensor().x;
    scene.plate_half_size_mm = 40.0;
    scene.plate_center_mm = [40.0 + 1.0 - hole_x_mm, 0.0];
    scene.background_z_mm = 112.0;
    scene.background_albedo = 0.15;
    let r = render(&calib(), &scene, &RenderOptions::default());
    expect_error(&r, Stage::SurfacePlane, ErrorKind::PlaneUndetermined, "only laser line x lies on the surface");
}

#[test]
fn no_hole() {
    let mut scene = taught();
    scene.diameter_mm = 0.0;
    let r = render(&calib(), &scene, &RenderOptions::default());
    expect_error(&r, Stage::HoleLocation, ErrorKind::NoHole, "no hole in the LED image");
}

#[test]
fn a_hole_cut_by_the_image_border() {
    let params = PlateParams {
        diameter_mm: 8.0,
        thickness_mm: 2.0,
        tilt_deg: 0.0,
        tilt_azimuth_deg: 0.0,
        distance_mm: 100.0,
        offset_px: [560.0, 0.0],
    };
    let r = render(&calib(), &scene_from_params(&calib(), &params), &RenderOptions::default());
    expect_error(&r, Stage::HoleLocation, ErrorKind::HoleCutByBorder, "cut by the LED image border");
}

#[test]
fn a_saturated_led_image() {
    let r = render(&calib(), &taught(), &RenderOptions { led_level_dn: 900.0, ..RenderOptions::default() });
    expect_error(&r, Stage::HoleLocation, ErrorKind::LedSaturated, "LED image is saturated");
}

#[test]
fn the_robot_moved_between_the_shots() {
    // 0.25 mm (13 px) between the laser and the LED shot.
    let r = render(&calib(), &taught(), &RenderOptions { led_shift_mm: [0.25, 0.1, 0.0], ..RenderOptions::default() });
    expect_error(&r, Stage::Consistency, ErrorKind::RobotMoved, "the robot moved between the shots");
}

#[test]
fn a_truncated_png_and_a_file_that_is_no_image() {
    let r = render(&calib(), &taught(), &RenderOptions::default());
    let (laser, led) = (r.laser.to_png_8bit(), r.led.to_png_8bit());
    let truncated = &laser[..laser.len() / 2];
    let err =
        measure_capture(&calib(), None, truncated, &led, &MeasureOptions::default(), DEFAULT_MAX_PIXELS).unwrap_err();
    assert_eq!((err.stage, err.kind), (Stage::Decode, ErrorKind::ImageDecode));
    assert!(err.to_string().starts_with("decode: laser image: cannot decode"), "{err}");
    let not_an_image = b"{\"not\": \"an image\"}";
    let err = measure_capture(&calib(), None, &laser, not_an_image, &MeasureOptions::default(), DEFAULT_MAX_PIXELS)
        .unwrap_err();
    assert_eq!(err.to_string(), "decode: LED image: cannot decode: not a PNG or TIFF file");
}

#[test]
fn an_image_whose_size_differs_from_the_calibration() {
    let small = Gray::new(640, 480, 20.0, 255.0).to_png_8bit();
    let r = render(&calib(), &taught(), &RenderOptions::default());
    let led = r.led.to_png_8bit();
    let err =
        measure_capture(&calib(), None, &small, &led, &MeasureOptions::default(), DEFAULT_MAX_PIXELS).unwrap_err();
    assert_eq!(err.kind, ErrorKind::SizeMismatch);
    assert_eq!(err.to_string(), "decode: laser image: size 640 x 480 px differs from the calibration's 1300 x 1030 px");
}

#[test]
fn with_two_holes_in_view_the_nearest_to_the_expected_position_is_measured() {
    let mut scene = taught();
    scene.diameter_mm = 6.0;
    // A second, 5 mm hole 9.5 mm to the side in the plate.
    scene.other_holes.push(PlateHole { center_mm: [9.5, 0.0], diameter_mm: 5.0 });
    let r = render(&calib(), &scene, &RenderOptions::default());
    let m = measure_rendered(&r).unwrap();
    let truth = scene.center_in_sensor();
    assert!(common::dist_um(m.center_in_sensor_mm, [truth.x, truth.y, truth.z]) < 5.0);
    assert!((m.diameter_mm - 6.0).abs() < 0.01);
    assert_eq!(m.diagnostics.other_holes_px.len(), 1, "the other hole is reported");
    let other = scene.sensor_from_plate * nalgebra::Point3::new(9.5, 0.0, 0.0);
    let other_px = calib().camera.project(&other).unwrap();
    let seen = m.diagnostics.other_holes_px[0];
    assert!((seen[0] - other_px.x).hypot(seen[1] - other_px.y) < 20.0, "{seen:?} vs {other_px}");
}

#[test]
fn specular_glints_that_clip_some_stripe_pixels_still_measure() {
    let r =
        render(&calib(), &taught(), &RenderOptions { glint: 3.0, glint_shininess: 60.0, ..RenderOptions::default() });
    let m = measure_rendered(&r).unwrap();
    assert!(m.diagnostics.laser_clipped_px > 20, "the glint clips: {} px", m.diagnostics.laser_clipped_px);
    let truth = taught().center_in_sensor();
    let err = common::dist_um(m.center_in_sensor_mm, [truth.x, truth.y, truth.z]);
    assert!(err < 10.0, "centre error {err} um with glints");
}

#[test]
fn sixteen_bit_and_tiff_images_measure_the_same() {
    let r = render(&calib(), &taught(), &RenderOptions::default());
    let eight = measure_rendered(&r).unwrap();
    let encode = |g: &Gray, format: image::ImageFormat| {
        let raw: Vec<u16> = g.data.iter().map(|&v| (v * 257.0) as u16).collect();
        let img = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(g.width as u32, g.height as u32, raw).unwrap();
        let mut out = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut out), format).unwrap();
        out
    };
    for format in [image::ImageFormat::Png, image::ImageFormat::Tiff] {
        let (laser, led) = (encode(&r.laser, format), encode(&r.led, format));
        let m = MeasurementRecord::from(
            &measure_capture(&calib(), None, &laser, &led, &MeasureOptions::default(), DEFAULT_MAX_PIXELS).unwrap(),
        );
        assert!(common::dist_um(m.center_in_sensor_mm, eight.center_in_sensor_mm) < 0.05, "{format:?}");
        assert_eq!(m.diagnostics.full_scale_dn, 65535.0);
    }
}

/// The taught case on sheet metal (speckle, mottle, scratches, droplets) with a dark oil film
/// over `span_deg` of the rim's surroundings, out to 1.5 mm beyond the rim.
fn under_a_film(span_deg: f64) -> RenderedCapture {
    let mut scene = taught();
    let mut finish = SurfaceFinish::seeded(4, scene.diameter_mm);
    finish.film = Some(OilFilm { from_deg: 40.0, span_deg, outer_radius_mm: 5.5, albedo_factor: 0.08 });
    scene.finish = Some(finish);
    render(&calib(), &scene, &RenderOptions::default())
}

#[test]
fn a_rim_partly_hidden_by_a_dark_oil_film_is_measured_on_the_rest() {
    // Up to 40 % of the rim may be hidden: the film's arc is left out, sector by sector, and
    // what is left is measured as well as a clean rim is. (Before the bore fit restarted from
    // a circle the film's arc cannot pull, an 80° film was refused with half the rim left out.)
    let truth = taught().center_in_sensor();
    for span_deg in [80.0, 120.0] {
        let m = measure_rendered(&under_a_film(span_deg)).unwrap_or_else(|e| panic!("{span_deg}°: {e}"));
        let error_um = common::dist_um(m.center_in_sensor_mm, [truth.x, truth.y, truth.z]);
        let hidden = m.diagnostics.rim_hidden_fraction;
        eprintln!(
            "film over {span_deg}°: centre {error_um:.2} µm, diameter {:+.2} µm, {:.0} % of the rim left out",
            (m.diameter_mm - taught().diameter_mm) * 1000.0,
            hidden * 100.0
        );
        assert!(error_um < 1.0, "{span_deg}°: {error_um} µm");
        assert!(((m.diameter_mm - taught().diameter_mm) * 1000.0).abs() < 1.0, "{span_deg}°: {}", m.diameter_mm);
        assert!(hidden >= span_deg / 360.0 - 0.03 && hidden <= span_deg / 360.0 + 0.12, "{span_deg}°: {hidden}");
    }
}

#[test]
fn a_rim_hidden_by_a_dark_oil_film_is_refused_for_its_rim() {
    // Over 200° the film's edge is what the tracer finds: not one circle with the rest of the
    // rim. Refused for the rim, not as a robot that moved (the laser gap disagrees too).
    let err = expect_error(
        &under_a_film(200.0),
        Stage::QualityGate,
        ErrorKind::RimCoverageLow,
        "the edge traced lies off the rim fitted to it",
    );
    assert!(err.message.contains("something on the surface (a dark film, dirt) hides it"), "{err}");
    let seen = err.seen.expect("a gate refusal carries what was seen");
    assert!(
        seen.diagnostics.rim_hidden_fraction > 0.4 && seen.diagnostics.rim_hidden_offset_um > 300.0,
        "{:?}",
        seen.diagnostics
    );
}
