//! Process control end to end: rendered captures posted to the real server (127.0.0.1, an
//! ephemeral port, a fresh SQLite file), every response checked against `openapi.yaml`.
//!
//! Rendered captures of each hole, posted once per part with the robot's flange pose moved by
//! a known, seeded amount: to the service that is a hole whose position relative to its
//! nominal moves per part, and the truth of each part's deviation is known (a flange
//! translated by δ moves the measured centre by δ). PH001's parts cycle through four views
//! rendered apart, so the vision's own scatter from view to view is in the sequence too.
//! PH001 drifts along its x axis at 1 µm per part with 2 µm of part-to-part noise; PH002 is
//! stable until the cell's calibration changes (the sensor mount moved by 30 µm along the
//! hole's x axis, the server restarted on the same database), and the shift is named with it.

mod common;

use common::client::{ADMIN, CELL, Client, VIEWER};
use holesight::dataset::{Capture, DatasetDir};
use holesight::numeric::rng::SplitMix64;
use holesight::plan::FeaturePlan;
use holesight::robot::{Robot, RobotPose};
use holesight::synth::gauge::{GaugeOptions, write_gauge_dataset};
use nalgebra::{Isometry3, Translation3, Vector3};
use serde_json::{Value, json};
use std::path::Path;

const DRIFT_MM_PER_PART: f64 = 0.001;
const NOISE_MM: f64 = 0.002;
const PARTS: usize = 60;
const MOUNT_SHIFT_MM: f64 = 0.030;

fn robot(urdf: &Path) -> Robot {
    Robot::load(urdf, "base_link", "sensor_optical_frame", "tool0").unwrap()
}

/// Captures of one hole from `poses` robot poses.
fn captures(dir: &Path, feature: &str, poses: usize) -> DatasetDir {
    let root = common::root();
    let urdf = std::fs::read_to_string(root.join("calib/robot.urdf")).unwrap();
    let mut plan = FeaturePlan::load(&root.join("calib/features.toml")).unwrap();
    plan.features.retain(|f| f.id == feature);
    let options = GaugeOptions { poses_per_hole: poses, ..GaugeOptions::default() };
    let calib = common::calib("sensor.toml");
    write_gauge_dataset(dir, &calib, &robot(&root.join("calib/robot.urdf")), &urdf, &plan, &options).unwrap();
    DatasetDir::open(dir).unwrap()
}

/// The flange pose of a capture's joints, moved by `offset_mm` in the base frame.
fn flange_pose(capture: &Capture, offset_mm: Vector3<f64>) -> Value {
    let joints = capture.joints.clone().unwrap();
    let frames = robot(&common::root().join("calib/robot.urdf")).frames(&RobotPose::Joints(joints)).unwrap();
    let pose: Isometry3<f64> = Translation3::from(offset_mm) * frames.base_from_flange.unwrap();
    let t = pose.translation.vector;
    let r = pose.rotation.scaled_axis();
    json!({"position_mm": [t.x, t.y, t.z], "rotation_vector": [r.x, r.y, r.z]})
}

struct Part {
    serial: String,
    offset_mm: Vector3<f64>,
}

/// Posts one part; returns the stored inspection.
fn post(client: &Client, ds: &DatasetDir, capture: &Capture, part: &Part) -> Value {
    let meta = json!({
        "request_id": format!("{}-{}", capture.feature, part.serial), "cell": "cell-A", "part_serial": part.serial,
        "feature": capture.feature, "flange_pose": flange_pose(capture, part.offset_mm),
    });
    let (laser, led) = (common::read(&ds.path(&capture.laser_image)), common::read(&ds.path(&capture.led_image)));
    let r = client.post(&[("laser", &laser), ("led", &led), ("meta", meta.to_string().as_bytes())], CELL);
    assert!(r.status == 201, "{}: {} {}", part.serial, r.status, r.text());
    r.json()
}

/// The URDF with the sensor mount moved by `shift_in_base_mm` at the pose of `capture`.
fn moved_mount(capture: &Capture, shift_in_base_mm: Vector3<f64>, out: &Path) {
    let path = common::root().join("calib/robot.urdf");
    let frames = robot(&path).frames(&RobotPose::Joints(capture.joints.clone().unwrap())).unwrap();
    let in_tool0_m = frames.base_from_flange.unwrap().rotation.inverse() * shift_in_base_mm / 1000.0;
    let text = std::fs::read_to_string(&path).unwrap();
    let old = r#"<origin xyz="0 0.03 0.16" rpy="0.01 -0.02 1.5708" />"#;
    assert!(text.contains(old), "the mount's origin in calib/robot.urdf changed");
    let new = format!(
        r#"<origin xyz="{} {} {}" rpy="0.01 -0.02 1.5708" />"#,
        in_tool0_m.x,
        0.03 + in_tool0_m.y,
        0.16 + in_tool0_m.z
    );
    std::fs::write(out, text.replace(old, &new)).unwrap();
}

fn statements_of<'a>(spc: &'a Value, kind: &str, characteristic: &str) -> Vec<&'a Value> {
    spc["statements"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["kind"] == kind && s["characteristic"] == characteristic)
        .collect()
}

#[test]
fn a_drift_and_a_calibration_shift_are_found_said_and_alerted() {
    let dir = common::temp_dir("process-control");
    let (views, single) = (captures(&dir.join("ph001"), "PH001", 4), captures(&dir.join("ph002"), "PH002", 1));
    let ph002 = &single.dataset.captures[0];
    assert_eq!(views.dataset.captures.len(), 4);
    let db = dir.join("data/holesight.db");
    let mut rng = SplitMix64::new(2026);
    let mut noise = || Vector3::new(rng.normal(), rng.normal(), 0.0) * NOISE_MM;
    // Both holes have the base x axis as their in-plane x axis (calib/features.toml).
    let x = Vector3::x();

    let client = Client::start(&dir, &db, "");
    let mut ph001_ids = Vec::new();
    let mut base_dev_x = Vec::new();
    for k in 0..PARTS {
        let part = Part { serial: format!("P-{k:03}"), offset_mm: x * (DRIFT_MM_PER_PART * k as f64) + noise() };
        let body = post(&client, &views, &views.dataset.captures[k % 4], &part);
        base_dev_x.push(body["deviations"]["dx_mm"].as_f64().unwrap() - part.offset_mm.x);
        ph001_ids.push(body["id"].as_i64().unwrap());
    }
    // The four views agree within a few µm (the vision's scatter across views).
    let spread = base_dev_x.iter().fold(f64::NEG_INFINITY, |a, b| a.max(*b))
        - base_dev_x.iter().fold(f64::INFINITY, |a, b| a.min(*b));
    assert!(spread > 0.0 && spread < 0.005, "views differ by {spread} mm");
    eprintln!("the four views of PH001 differ by {:.2} µm in x", spread * 1000.0);
    let base_dev_x = base_dev_x.iter().sum::<f64>() / PARTS as f64;
    let before: Vec<i64> = (0..PARTS / 2)
        .map(|k| {
            post(&client, &single, ph002, &Part { serial: format!("Q-{k:03}"), offset_mm: noise() })["id"]
                .as_i64()
                .unwrap()
        })
        .collect();
    client.server.stop();

    let urdf = dir.join("moved.urdf");
    moved_mount(ph002, x * MOUNT_SHIFT_MM, &urdf);
    let client = Client::start(&dir, &db, &format!("urdf = {:?}\n", urdf.display().to_string()));
    let after: Vec<i64> = (PARTS / 2..PARTS)
        .map(|k| {
            post(&client, &single, ph002, &Part { serial: format!("Q-{k:03}"), offset_mm: noise() })["id"]
                .as_i64()
                .unwrap()
        })
        .collect();

    // PH001: drifting +x at the seeded rate, inside its interval, with the crossing ahead.
    let spc = client.get("/v1/features/PH001/spc?characteristic=dev_x_mm&rules=all").json();
    assert_eq!(spc["limits_from"], "data");
    assert_eq!(spc["n"], PARTS);
    let drift = statements_of(&spc, "drift", "dev_x_mm");
    assert_eq!(drift.len(), 1, "{:#}", spc["statements"]);
    let d = drift[0];
    let rate = d["rate_per_part"].as_f64().unwrap();
    let [lo, hi] = [d["rate_interval"][0].as_f64().unwrap(), d["rate_interval"][1].as_f64().unwrap()];
    // Within three of its standard uncertainties (the 95 % interval's coverage is proven on
    // 100 seeded sequences in spc::change's tests).
    let sigma = d["rate_sigma"].as_f64().unwrap();
    assert!((rate - DRIFT_MM_PER_PART).abs() <= 3.0 * sigma, "rate {rate} ± {sigma}, 95 % [{lo}, {hi}]");
    assert!(lo < rate && rate < hi && sigma < 1e-4, "{d:#}");
    assert!(d["text"].as_str().unwrap().contains("PH001 is drifting +x"), "{}", d["text"]);
    // The true crossing of +0.1 mm, counted from the last part (index PARTS - 1).
    let crossing = (0.1 - base_dev_x) / DRIFT_MM_PER_PART - (PARTS - 1) as f64;
    // The forecast turns the line about its middle part: the crossing at any rate r is
    // (estimate + m) · rate / r - m parts ahead, m the middle's distance from the last part.
    // The true crossing lies between those of rate ± 3σ (the 95 % interval's coverage of the
    // crossing is proven on 100 seeded sequences in spc::change's tests).
    let f = &d["parts_to_limit"];
    let (estimate, m) = (f["estimate"].as_f64().unwrap(), (PARTS - 1) as f64 / 2.0);
    let at = |r: f64| (estimate + m) * rate / r - m;
    assert!(at(rate + 3.0 * sigma) <= crossing && crossing <= at(rate - 3.0 * sigma), "{f} vs {crossing}");
    assert!(f["lower"].as_f64().unwrap() <= estimate && estimate <= f["upper"].as_f64().unwrap(), "{f}");
    assert!(d["seconds_to_limit"]["estimate"].as_f64().unwrap() >= 0.0);
    let violations = spc["violations"].as_array().unwrap();
    assert!(violations.iter().any(|v| v["rule"] == "nelson-1" && v["characteristic"] == "dev_x_mm"), "{violations:#?}");
    assert!(
        violations.iter().all(|v| v["inspection_ids"]
            .as_array()
            .unwrap()
            .iter()
            .all(|i| ph001_ids.contains(&i.as_i64().unwrap())))
    );

    // PH002: shifted +30 µm in x at the calibration change, and said so.
    let spc = client.get("/v1/features/PH002/spc").json();
    let shifts = statements_of(&spc, "shift", "dev_x_mm");
    assert_eq!(shifts.len(), 1, "{:#}", spc["statements"]);
    let s = shifts[0];
    assert!((s["size"].as_f64().unwrap() - MOUNT_SHIFT_MM).abs() < 0.004, "{s:#}");
    let since = s["since_inspection_id"].as_i64().unwrap();
    assert!((since - after[0]).abs() <= 3, "since {since}, the calibration changed at {}", after[0]);
    assert_eq!(s["coincides_with"]["kind"], "calibration");
    assert_eq!(s["coincides_with"]["inspection_id"], after[0]);
    assert!(s["text"].as_str().unwrap().contains("coincides with a calibration change"), "{}", s["text"]);
    let events = spc["events"].as_array().unwrap();
    assert_eq!(events.len(), 1, "{events:?}");
    assert!(statements_of(&spc, "stable", "dev_y_mm").len() == 1, "{:#}", spc["statements"]);

    // The alerts a dashboard polls: both, newest first, each with its feature.
    let alerts = client.get("/v1/alerts").json();
    let said: Vec<(&str, &str)> = alerts["statements"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| (s["feature"].as_str().unwrap(), s["kind"].as_str().unwrap()))
        .collect();
    assert!(said.contains(&("PH001", "drift")) && said.contains(&("PH002", "shift")), "{said:?}");
    assert!(alerts["violations"].as_array().unwrap().iter().any(|v| v["feature"] == "PH001"));
    let times: Vec<&str> =
        alerts["statements"].as_array().unwrap().iter().map(|s| s["latest_at"].as_str().unwrap()).collect();
    assert!(times.windows(2).all(|w| w[0] >= w[1]), "newest first: {times:?}");

    // The CSV names the rules an inspection is involved in.
    let csv = client.get("/v1/inspections?feature=PH001&limit=1000&format=csv").text();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let spc = header.iter().position(|h| *h == "spc").expect("an spc column");
    // PH001 is a hole of no part: its aligned columns are empty.
    assert!(
        csv.lines().skip(1).map(|l| l.split(',').collect::<Vec<_>>()).any(|f| {
            let flags = f[spc];
            (flags.ends_with("dev_x_mm") || flags.contains("nelson-1 dev_x_mm") || flags.contains("we-1 dev_x_mm"))
                && f[spc + 1..].iter().all(|a| a.is_empty())
        }),
        "{csv}"
    );

    baselines(&client, &before, &after);
    command_line(&dir, &db);
    client.server.stop();
}

/// `holesight spc` beside the live service (read-only): the chart as text and the statement.
fn command_line(dir: &Path, db: &Path) {
    let spc = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_holesight"))
            .arg("spc")
            .args(args)
            .arg("--config")
            .arg(dir.join("holesight.toml"))
            .arg("--database")
            .arg(db)
            .current_dir(common::root())
            .output()
            .unwrap()
    };
    let out = spc(&["--feature", "PH001", "--characteristic", "dev_x", "--last", "5"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("[drift] PH001 is drifting +x"), "{text}");
    assert!(text.contains("limits from the 60 parts shown"), "{text}");
    assert_eq!(text.lines().filter(|l| l.contains("UTC") && l.contains('|')).count(), 5, "{text}");
    let json = spc(&["--feature", "PH002", "--json"]);
    let value: Value = serde_json::from_slice(&json.stdout).unwrap();
    let errors = common::openapi::check_schema(&common::openapi::spec(), "FeatureSpc", &value);
    assert!(errors.is_empty(), "{errors:#?}");
    let bad = spc(&["--feature", "PH009"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("feature \"PH009\" is not in"));
    let bad = spc(&["--feature", "PH001", "--rules", "we-7"]);
    assert!(String::from_utf8_lossy(&bad.stderr).contains("rule \"we-7\""));
}

/// Phase II: limits frozen from the parts before the change; refusals; clearing.
fn baselines(client: &Client, before: &[i64], after: &[i64]) {
    let put = |token: &str, body: Value| {
        client.call(
            "PUT",
            "/v1/features/PH002/baseline",
            Some(token),
            Some("application/json"),
            body.to_string().as_bytes(),
        )
    };
    assert_eq!(client.get("/v1/features/PH002/baseline").status, 404);
    assert_eq!(put(VIEWER, json!({"from_id": before[0]})).status, 403);
    let few = put(ADMIN, json!({"from_id": before[0], "to_id": before[4]}));
    assert_eq!(few.status, 400, "{}", few.text());
    assert!(few.json()["detail"].as_str().unwrap().contains("at least 20"), "{}", few.text());
    assert_eq!(put(ADMIN, json!({"from_id": 9, "to_id": 1})).status, 400);
    assert_eq!(put(ADMIN, json!({"from": 1})).status, 400, "unknown fields are refused");
    let set = put(ADMIN, json!({"from_id": before[0], "to_id": before[before.len() - 1]}));
    assert_eq!(set.status, 201, "{}", set.text());
    assert_eq!(set.json()["points"], before.len());
    assert_eq!(set.json()["set_by"], "admin");
    let spc = client.get("/v1/features/PH002/spc?characteristic=dev_x_mm").json();
    assert_eq!(spc["limits_from"], "baseline");
    let c = &spc["characteristics"][0];
    // The frozen centre is the mean of the baseline's parts, not of all shown.
    let values: Vec<f64> = c["points"].as_array().unwrap().iter().map(|p| p["value"].as_f64().unwrap()).collect();
    let baseline_mean = values[..before.len()].iter().sum::<f64>() / before.len() as f64;
    assert!((c["location"]["center"].as_f64().unwrap() - baseline_mean).abs() < 1e-12);
    let shift = statements_of(&spc, "shift", "dev_x_mm");
    assert!(shift.len() == 1 && shift[0]["coincides_with"]["inspection_id"] == after[0], "{:#}", spc["statements"]);
    let delete = |token: &str| client.call("DELETE", "/v1/features/PH002/baseline", Some(token), None, &[]);
    assert_eq!(delete(VIEWER).status, 403);
    assert_eq!(delete(ADMIN).status, 204);
    assert_eq!(delete(ADMIN).status, 404);
    assert_eq!(client.get("/v1/features/PH002/spc").json()["limits_from"], "data");
    assert_eq!(client.get("/v1/features/NOPE/spc").status, 404);
    assert_eq!(client.get("/v1/features/PH002/spc?rules=we-9").status, 400);
    assert_eq!(client.get("/v1/features/PH002/spc?characteristic=width").status, 400);
}
