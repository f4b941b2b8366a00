//! The `holesight` binary as a user runs it: real files, exit codes and JSON output.

mod common;

use std::process::Command;

fn holesight(args: &[&str]) -> (i32, serde_json::Value, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_holesight")).args(args).current_dir(common::root()).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let json = serde_json::from_str(&stdout).unwrap_or(serde_json::Value::Null);
    (out.status.code().unwrap_or(-1), json, String::from_utf8_lossy(&out.stderr).to_string() + &stdout)
}

/// `holesight measure --laser L --led E --overlay O`.
fn measure_with_overlay(
    laser: &std::path::Path,
    led: &std::path::Path,
    overlay: &std::path::Path,
) -> (i32, serde_json::Value, String) {
    let path = |p: &std::path::Path| p.to_str().unwrap().to_string();
    let (l, e, o) = (path(laser), path(led), path(overlay));
    holesight(&["measure", "--laser", &l, "--led", &e, "--overlay", &o])
}

#[test]
fn synth_plate_then_measure_then_replay() {
    let dir = common::temp_dir("cli-plate");
    let out = dir.join("plate");
    let out_s = out.to_str().unwrap();
    let (code, _, text) = holesight(&[
        "synth",
        "plate",
        "--out",
        out_s,
        "--diameter-mm",
        "9",
        "--tilt-deg",
        "20",
        "--tilt-azimuth-deg",
        "60",
    ]);
    assert_eq!(code, 0, "{text}");
    let dataset: serde_json::Value = serde_json::from_slice(&common::read(&out.join("dataset.json"))).unwrap();
    let truth = &dataset["captures"][0]["truth"];
    let laser = out.join("images/P001-laser.png");
    let led = out.join("images/P001-led.png");
    let overlay = dir.join("overlay.png");
    let (code, json, text) = measure_with_overlay(&laser, &led, &overlay);
    assert_eq!(code, 0, "{text}");
    assert_eq!(json["ok"], true);
    assert_eq!(json["frame"], "sensor");
    let c: Vec<f64> = json["center_mm"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let t: Vec<f64> = truth["center_mm"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert!(common::dist_um([c[0], c[1], c[2]], [t[0], t[1], t[2]]) < 10.0);
    assert_eq!(json["measurement"]["method"], "robust");
    assert!(json["measurement"]["diagnostics"]["rim_points_used"].as_u64().unwrap() > 500);
    // The uncertainty with its sources; calib/sensor.toml states no covariance.
    let u = &json["measurement"]["uncertainty"];
    let sigma = |v: &serde_json::Value| v.as_f64().unwrap_or(-1.0);
    assert!((0.15..2.0).contains(&sigma(&u["center_inplane_um"])), "{u}");
    assert!(sigma(&u["diameter_um"]) >= sigma(&u["sources"]["method"]["diameter_um"]), "{u}");
    assert!(sigma(&u["sources"]["rim"]["center_inplane_um"]) > 0.0 && u["sources"]["calibration"].is_null(), "{u}");
    let png = image::open(&overlay).unwrap();
    assert_eq!((png.width(), png.height()), (1300, 1030));

    let report = dir.join("report.json");
    let html = dir.join("report.html");
    let (code, _, text) = holesight(&[
        "replay",
        out_s,
        "--report",
        report.to_str().unwrap(),
        "--html",
        html.to_str().unwrap(),
        "--fail-over-um",
        "10",
    ]);
    assert_eq!(code, 0, "{text}");
    assert!(text.contains("3D centre error: RMS"), "{text}");
    assert!(text.contains("error over uncertainty (k = 1): RMS in-plane"), "{text}");
    let r: serde_json::Value = serde_json::from_slice(&common::read(&report)).unwrap();
    assert_eq!(r["summary"]["all"]["n_ok"], 1);
    let z = &r["captures"][0]["error_over_uncertainty"];
    assert!(z["center_inplane"].as_f64().is_some_and(|v| (0.0..3.0).contains(&v)), "{z}");
    assert!(String::from_utf8(common::read(&html)).unwrap().contains("<svg"));
    let (code, _, text) = holesight(&["replay", out_s, "--fail-over-um", "0.00001"]);
    assert_eq!(code, 1, "{text}");
    assert!(text.contains("over 0.00001 um"), "{text}");
}

#[test]
fn a_black_laser_image_exits_non_zero_with_the_reason_in_json() {
    let dir = common::temp_dir("cli-black");
    let black = dir.join("black.png");
    std::fs::write(&black, holesight::vision::Gray::new(1300, 1030, 2.0, 255.0).to_png_8bit()).unwrap();
    let (code, json, _) = holesight(&["measure", "--laser", black.to_str().unwrap(), "--led", black.to_str().unwrap()]);
    assert_eq!(code, 1);
    assert_eq!(json["ok"], false);
    assert_eq!(json["stage"], "laser_lines");
    assert_eq!(json["kind"], "laser_image_black");
    assert!(json["error"].as_str().unwrap().contains("laser image is black"));
}

#[test]
fn a_refused_capture_still_writes_the_overlay_of_what_was_seen() {
    use holesight::synth::plate::{RenderOptions, render};
    use holesight::synth::{PlateParams, scene_from_params};
    let dir = common::temp_dir("cli-refused");
    let calib = common::calib("sensor.toml");
    let params = PlateParams::taught();
    // The robot moved 0.25 mm between the laser and the LED shot: refused by the last check.
    let options = RenderOptions { led_shift_mm: [0.25, 0.1, 0.0], ..RenderOptions::default() };
    let r = render(&calib, &scene_from_params(&calib, &params), &options);
    let (laser, led, overlay) = (dir.join("laser.png"), dir.join("led.png"), dir.join("overlay.png"));
    std::fs::write(&laser, r.laser.to_png_8bit()).unwrap();
    std::fs::write(&led, r.led.to_png_8bit()).unwrap();
    let (code, json, text) = measure_with_overlay(&laser, &led, &overlay);
    assert_eq!(code, 1, "{text}");
    assert_eq!((json["stage"].as_str(), json["kind"].as_str()), (Some("consistency"), Some("robot_moved")));
    let png = image::open(&overlay).unwrap().to_rgb8();
    assert_eq!(png.dimensions(), (1300, 1030));
    assert!(png.pixels().any(|p| p.0 == [0, 255, 0]), "the stripe centres used for the plane are drawn");
    assert!(png.pixels().any(|p| p.0 == [255, 0, 255]), "the fitted rim is drawn");
}

#[test]
fn a_missing_file_or_bad_joints_is_a_clear_error() {
    let (code, _, text) = holesight(&["measure", "--laser", "nowhere.png", "--led", "nowhere.png"]);
    assert_eq!(code, 2);
    assert!(text.contains("error: laser image nowhere.png"), "{text}");
    let (code, _, text) = holesight(&["fk", "--urdf", "calib/robot.urdf", "--joints", "{\"elbow_joint\": 1.0}"]);
    assert_eq!(code, 2);
    assert!(text.contains("joint \"shoulder_pan_joint\" is missing"), "{text}");
    let (code, _, text) = holesight(&["fk", "--urdf", "calib/robot.urdf", "--joints", "[1, 2]"]);
    assert_eq!(code, 2);
    assert!(text.contains("--joints: expected a JSON object"), "{text}");
}

#[test]
fn fk_prints_the_pose_in_every_convention() {
    let joints = r#"{"shoulder_pan_joint":0.1,"shoulder_lift_joint":-1.4,"elbow_joint":1.6,"wrist_1_joint":-1.77,"wrist_2_joint":-1.57,"wrist_3_joint":0.2}"#;
    let (code, json, text) = holesight(&["fk", "--urdf", "calib/robot.urdf", "--joints", joints]);
    assert_eq!(code, 0, "{text}");
    let rows = json["base_from_sensor"].as_array().unwrap();
    assert_eq!(rows.len(), 4);
    assert_eq!(rows[3], serde_json::json!([0.0, 0.0, 0.0, 1.0]));
    for key in ["quaternion_wxyz", "kuka_abc_deg", "fanuc_wpr_deg", "rotation_vector", "position_mm"] {
        assert!(json["flange_pose"].get(key).is_some(), "{key}");
    }
    // Degrees give the same pose.
    let rad: serde_json::Map<String, serde_json::Value> = serde_json::from_str(joints).unwrap();
    let deg: serde_json::Map<String, serde_json::Value> =
        rad.into_iter().map(|(k, v)| (k, v.as_f64().unwrap().to_degrees().into())).collect();
    let deg = serde_json::Value::Object(deg).to_string();
    let (_, json_deg, _) = holesight(&["fk", "--urdf", "calib/robot.urdf", "--joints-deg", &deg]);
    let a = json["base_from_sensor"][0][3].as_f64().unwrap();
    let b = json_deg["base_from_sensor"][0][3].as_f64().unwrap();
    assert!((a - b).abs() < 1e-9);
}

#[test]
fn help_lists_the_subcommands() {
    let (code, _, text) = holesight(&["--help"]);
    assert_eq!(code, 0);
    for sub in ["measure", "fk", "synth", "replay"] {
        assert!(text.contains(sub), "{sub} missing from --help");
    }
}

#[test]
fn bad_settings_are_refused_at_start_up_naming_the_setting() {
    // The old service started with each of these and then panicked on every request
    // (a negative time limit), refused every capture (an image limit below the sensor's
    // size), or created a SQLite file under a folder named `postgres:`.
    let dir = common::temp_dir("cli-bad-settings");
    let db = dir.join("h.db");
    let cases: [(&str, &str); 13] = [
        ("flange_link = \"tool_0\"", "flange_link = \"tool_0\" in"),
        ("request_timeout_s = -1", "request_timeout_s"),
        ("request_timeout_s = nan", "request_timeout_s"),
        ("image_retention_days = -3", "image_retention_days"),
        ("max_image_pixels = 1000", "max_image_pixels"),
        ("workers = 0", "workers"),
        ("workers = 100000", "workers"),
        ("max_body_mib = 0", "max_body_mib"),
        ("prune_interval_s = -5", "prune_interval_s"),
        ("image_retention_days = inf", "image_retention_days"),
        ("colour = \"red\"", "colour"),
        ("sensor = \"no/such/sensor.toml\"", "no/such/sensor.toml"),
        ("features = \"/\"", "setting `features`"),
    ];
    for (line, setting) in cases {
        let config = dir.join("bad.toml");
        std::fs::write(&config, line).unwrap();
        let (code, _, text) = holesight(&[
            "serve",
            "--bind",
            "127.0.0.1:0",
            "--config",
            config.to_str().unwrap(),
            "--database",
            db.to_str().unwrap(),
        ]);
        assert_eq!(code, 2, "{line}: {text}");
        assert!(text.contains(setting), "{line}: the message names the setting: {text}");
        assert!(!db.exists(), "{line}: nothing created");
    }
    let here = dir.join("cwd");
    std::fs::create_dir_all(&here).unwrap();
    // A PostgreSQL URL is a connection (here to a port where nothing listens), never a path.
    let config = dir.join("absolute.toml");
    let calib = common::root().join("calib");
    std::fs::write(
        &config,
        format!(
            "sensor = {:?}\nurdf = {:?}\nfeatures = {:?}\n",
            calib.join("sensor.toml"),
            calib.join("robot.urdf"),
            calib.join("features.toml")
        ),
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_holesight"))
        .args(["serve", "--bind", "127.0.0.1:0", "--database", "postgres://holesight:secret@127.0.0.1:1/holesight"])
        .arg("--config")
        .arg(&config)
        .current_dir(&here)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("error: database postgres://holesight:…@127.0.0.1:1/holesight: "), "{stderr}");
    assert!(stderr.contains("refused") && !stderr.contains("secret"), "{stderr}");
    assert_eq!(std::fs::read_dir(&here).unwrap().count(), 0, "a URL is never taken for a path");
}

/// `holesight calibrate sensor` on the independent sample: the calibrated file carries its
/// uncertainties and is read by `measure` without a warning; a refusal exits 1, writes no
/// calibration, and its report names the kind.
#[test]
fn calibrate_sensor_writes_a_file_measure_reads_and_refuses_by_kind() {
    let Some(sample) = common::shared("datasets/sample-mitsuba/calib") else { return };
    let Some(captures) = common::shared("datasets/sample-mitsuba/sensor") else { return };
    let dir = common::temp_dir("cli-calibrate");
    let (out, report) = (dir.join("sensor.toml"), dir.join("report.json"));
    let s = |p: &std::path::Path| p.to_str().unwrap().to_string();
    let (code, json, text) =
        holesight(&["calibrate", "sensor", &s(&sample), "--out", &s(&out), "--report", &s(&report)]);
    assert_eq!(code, 0, "{text}");
    assert_eq!((json["format"].as_str(), json["ok"].as_bool()), (Some("calibration-report/1"), Some(true)), "{text}");
    assert_eq!(json["inputs"]["views_used"], 12);
    let written: serde_json::Value = serde_json::from_slice(&common::read(&report)).unwrap();
    assert_eq!(written, json, "the report file is what was printed");
    let calib = holesight::calib::SensorCalibration::load(&out).unwrap();
    assert!(calib.warnings.is_empty(), "{:?}", calib.warnings);
    let file: toml::Table = std::fs::read_to_string(&out).unwrap().parse().unwrap();
    let u = &file["uncertainty"];
    assert_eq!(u["dataset"].as_str(), Some("sample-mitsuba-calib"));
    assert!(u["fx_px"].as_float().is_some_and(|v| v > 0.0 && v < 5.0), "{u}");
    let (laser, led) = (captures.join("images/S01-01-laser.png"), captures.join("images/S01-01-led.png"));
    // A capture of another sensor: measured or refused on its merits (exit 0 or 1), never a
    // file error (2), and the file gives no warning.
    let (code, json, text) = holesight(&["measure", "--calib", &s(&out), "--laser", &s(&laser), "--led", &s(&led)]);
    assert!(code < 2 && json["ok"].is_boolean(), "{text}");
    assert!(!text.contains("warning") && !text.contains("sensor calibration"), "{text}");

    let refused = dir.join("refused.toml");
    let (code, json, text) = holesight(&[
        "calibrate",
        "sensor",
        &s(&sample),
        "--out",
        &s(&refused),
        "--no-validate",
        "--max-reprojection-px",
        "0.01",
    ]);
    assert_eq!(code, 1, "{text}");
    assert_eq!(
        (json["ok"].as_bool(), json["refusal"]["kind"].as_str()),
        (Some(false), Some("reprojection_residual_high"))
    );
    assert!(text.contains("calibration refused"), "{text}");
    assert!(!refused.exists(), "a refusal writes no calibration");
    let (code, _, text) = holesight(&["calibrate", "sensor", &s(&dir), "--out", &s(&refused)]);
    assert_eq!(code, 2, "{text}");
    assert!(text.contains("dataset.json"), "{text}");
}
