//! Robot calibration against independent truth: gauge blocks rendered once (48 captures of the
//! plan's eight holes, six poses each in both wrist configurations), seen by UR10e and ABB IRB
//! 2400 robots whose true kinematics differ from their URDFs by seeded errors. The views do not
//! depend on the robot, so every variant links the same images; only the joints differ. The
//! calibration never sees the error (`robot-error.json`); the tests compare with it.

mod common;

use common::http::{Server, config_file, multipart};
use holesight::calibrate::RefusalKind;
use holesight::calibrate::robot::{ParamSet, RobotCalibrated, RobotInput, RobotOptions, calibrate_robot, held_out};
use holesight::calibrate::robot_report::read_robot_input;
use holesight::plan::FeaturePlan;
use holesight::robot::{Corrections, Robot, UrdfModel};
use holesight::synth::gauge::{GaugeImages, GaugeOptions, seeded_robot_error, write_gauge_dataset_with};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

const POSES: usize = 6;

fn ur10e() -> PathBuf {
    common::root().join("calib/robot.urdf")
}

fn abb() -> Option<PathBuf> {
    common::shared("robots/abb-irb2400/robot.urdf")
}

/// Writes a gauge dataset for `urdf` whose true robot has the seeded error; images rendered
/// (`from` None) or linked from the rendered set.
fn variant(dir: &Path, urdf: &Path, error_seed: Option<u64>, mount: Option<(f64, f64)>, from: Option<&Path>) {
    let root = common::root();
    let text = std::fs::read_to_string(urdf).unwrap();
    let robot = Robot::from_model(
        UrdfModel::from_str(&text, "robot.urdf").unwrap(),
        "base_link",
        "sensor_optical_frame",
        "tool0",
    )
    .unwrap();
    let plan = FeaturePlan::load(&root.join("calib/features.toml")).unwrap();
    let calib = common::calib("sensor.toml");
    let mut options = GaugeOptions { poses_per_hole: POSES, ..GaugeOptions::default() };
    if error_seed.is_some() || mount.is_some() {
        let path = robot.model.serial_path("base_link", "sensor_optical_frame").unwrap();
        options.robot_error = seeded_robot_error(&path, error_seed.unwrap_or(1), error_seed.is_some(), mount);
        options.robot_error_seed = error_seed;
    }
    let images = from.map_or(GaugeImages::Render, GaugeImages::From);
    write_gauge_dataset_with(dir, &calib, &robot, &text, &plan, &options, images).unwrap();
}

/// The rendered images, once per run.
fn rendered() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = common::temp_dir("robot-calib-rendered");
        variant(&dir, &ur10e(), None, None, None);
        dir
    })
}

fn robot_error(dir: &Path) -> BTreeMap<String, f64> {
    let json: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("robot-error.json")).unwrap()).unwrap();
    json["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p["name"].as_str().unwrap().to_string(), p["value"].as_f64().unwrap()))
        .collect()
}

/// The identifiable combinations of the seeded error: the same calibration run on the same
/// captures with noise-free truth (each centre and normal carried by the true robot), so that
/// what the reduced parameters stand for, to every order, is the reference.
fn exact_counterpart(input: &RobotInput, urdf: &Path, corrections: &Corrections) -> RobotCalibrated {
    let text = std::fs::read_to_string(urdf).unwrap();
    let truth = UrdfModel::from_str(&text, "t").unwrap().corrected(corrections).unwrap();
    let chain = truth.chain("base_link", "sensor_optical_frame").unwrap();
    let mut exact = input.clone();
    for c in &mut exact.captures {
        let t = chain.forward_with(&c.joints);
        c.center_in_base = t * c.center_in_sensor;
        c.normal_in_base = nalgebra::Unit::new_normalize(t.rotation * c.normal_in_sensor.into_inner());
    }
    calibrate_robot(&exact, &RobotOptions::default()).unwrap()
}

/// Identified parameters against the identifiable combinations of the seeded error (within
/// 3σ, all, largest |z|); and the report's first-order aliases against the seeded error (the
/// largest difference, mm or degrees).
fn parameter_check(
    out: &RobotCalibrated,
    exact: &RobotCalibrated,
    seeded: &BTreeMap<String, f64>,
) -> (usize, usize, f64, f64) {
    let z: Vec<f64> = out
        .parameters
        .iter()
        .zip(&exact.parameters)
        .map(|(p, e)| {
            assert_eq!(p.name, e.name);
            ((p.value - e.value) / p.sigma).abs()
        })
        .collect();
    let mut linear: BTreeMap<String, f64> =
        out.parameters.iter().map(|p| (p.name.clone(), seeded.get(&p.name).copied().unwrap_or(0.0))).collect();
    for d in &out.dropped {
        let dropped = seeded.get(&d.name).copied().unwrap_or(0.0);
        for (name, coefficient) in &d.absorbed_by {
            *linear.get_mut(name).unwrap() += coefficient * dropped;
        }
    }
    let alias_off = exact.parameters.iter().map(|p| (p.value - linear[&p.name]).abs()).fold(0.0, f64::max);
    (z.iter().filter(|z| **z <= 3.0).count(), z.len(), z.iter().copied().fold(0.0, f64::max), alias_off)
}

#[test]
fn seeded_robot_errors_come_down_to_the_sensor_on_held_out_poses() {
    let rendered = rendered();
    let mut robots = vec![("ur10e", ur10e())];
    robots.extend(abb().map(|a| ("abb", a)));
    let mut within = 0;
    let mut total = 0;
    let mut largest = 0f64;
    for (name, urdf) in robots {
        for seed in [11, 12, 13] {
            let dir = common::temp_dir(&format!("robot-calib-{name}-{seed}"));
            variant(&dir, &urdf, Some(seed), Some((0.5, 0.2)), Some(rendered));
            let data = read_robot_input(&dir).unwrap();
            assert_eq!(data.input.captures.len(), 8 * POSES, "{name} {seed}: {:?}", data.input.unused);
            let out = calibrate_robot(&data.input, &RobotOptions::default()).unwrap();
            let v = out.validation.unwrap();
            let path = data.input.path.clone();
            let corrections = seeded_robot_error(&path, seed, true, Some((0.5, 0.2)));
            let exact = exact_counterpart(&data.input, &urdf, &corrections);
            let (ok, n, worst, alias_off) = parameter_check(&out, &exact, &robot_error(&dir));
            eprintln!(
                "{name} seed {seed}: held-out {} poses {:.1} µm RMS / {:.1} max -> {:.2} / {:.2}; {} identified, {} dropped, condition {:.0}; {ok}/{n} within 3σ (largest {worst:.2}σ); first-order aliases within {alias_off:.4}",
                v.n,
                v.before_um_rms,
                v.before_um_max,
                v.after_um_rms,
                v.after_um_max,
                out.parameters.len(),
                out.dropped.len(),
                out.condition_after
            );
            assert!(v.before_um_rms > 100.0, "{name} {seed}: the seeded error is too small to test: {v:?}");
            assert!(v.after_um_rms <= 10.0 && v.after_um_max <= 25.0, "{name} {seed}: {v:?}");
            // Every dropped direction is an exact redundancy of these captures, none a guess.
            assert!(out.dropped.iter().all(|d| d.independent_share < 1e-6), "{:?}", out.dropped);
            // The report's aliases say, to first order, what the identified values stand for.
            assert!(alias_off < 0.002, "{name} {seed}: aliases off by {alias_off}");
            // Both wrist configurations are among the captures, and among the held-out ones.
            let wrist = |c: &holesight::calibrate::robot::RobotCapture| c.joints[4] > 0.0;
            let held = held_out(&data.input.captures, 0.25);
            for subset in [vec![true, false], vec![true]] {
                let of: Vec<bool> = data
                    .input
                    .captures
                    .iter()
                    .zip(&held)
                    .filter(|(_, h)| subset.contains(h))
                    .map(|(c, _)| wrist(c))
                    .collect();
                assert!(of.contains(&true) && of.contains(&false), "{name} {seed}: one wrist configuration only");
            }
            within += ok;
            total += n;
            largest = largest.max(worst);
        }
    }
    // 0.27% of normal errors lie beyond 3σ. The three seeds of a robot share one gauge block's
    // images (only the robot differs), so the sensor's errors, and the z they give a parameter,
    // repeat across the seeds: the 180 are some 60 draws, and one parameter a little beyond 3σ
    // shows three times (measured 177 of 180, the largest 3.2σ, since the stripe detector of
    // issue 16 made the points, and so the residual σ, smaller). Allow one in fifty, none past 4σ.
    assert!(within * 50 >= total * 49, "{within}/{total} identified parameters within 3σ of the seeded error");
    assert!(largest <= 4.0, "a parameter {largest:.2}σ from the seeded error");
}

#[test]
fn the_mount_alone_is_recovered_after_a_sensor_swap() {
    let dir = common::temp_dir("robot-calib-mount");
    variant(&dir, &ur10e(), None, Some((0.5, 0.2)), Some(rendered()));
    let data = read_robot_input(&dir).unwrap();
    let options = RobotOptions { params: ParamSet::Mount, ..RobotOptions::default() };
    let out = calibrate_robot(&data.input, &options).unwrap();
    assert!(out.dropped.is_empty(), "the mount is identifiable from these captures: {:?}", out.dropped);
    // The corrected mount against the true one: the seeded error is in robot-error.json.
    let truth = robot_error(&dir);
    let mount = data.input.path.last().unwrap();
    let true_correction = holesight::robot::JointCorrection {
        translation_mm: nalgebra::Vector3::new(
            truth[&format!("{}.x", mount.name)],
            truth[&format!("{}.y", mount.name)],
            truth[&format!("{}.z", mount.name)],
        ),
        rotation_rad: nalgebra::Vector3::new(
            truth[&format!("{}.rx", mount.name)].to_radians(),
            truth[&format!("{}.ry", mount.name)].to_radians(),
            truth[&format!("{}.rz", mount.name)].to_radians(),
        ),
        zero_offset: 0.0,
    };
    let want = true_correction.corrected_origin(mount);
    let got = out.corrections[&mount.name].corrected_origin(mount);
    let off_um = (want.translation.vector - got.translation.vector).norm() * 1000.0;
    let off_deg = want.rotation.angle_to(&got.rotation).to_degrees();
    let seeded_um = true_correction.translation_mm.norm() * 1000.0;
    eprintln!("mount: seeded {seeded_um:.0} µm / 0.2°, recovered within {off_um:.3} µm / {off_deg:.5}°");
    assert!((seeded_um - 500.0).abs() < 1e-6);
    assert!(off_um <= 5.0 && off_deg <= 0.002, "{off_um} µm, {off_deg}°");
}

fn holesight(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_holesight")).args(args).current_dir(common::root()).output().unwrap()
}

fn replay_rms_um(dataset: &Path) -> f64 {
    let report = dataset.join("replay.json");
    let out = holesight(&["replay", dataset.to_str().unwrap(), "--report", report.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json: Value = serde_json::from_str(&std::fs::read_to_string(report).unwrap()).unwrap();
    json["summary"]["all"]["error"]["center_3d_um"]["rms"].as_f64().unwrap()
}

/// The README's walk-through: synth with a robot error, replay (bad), calibrate, replay with
/// the new URDF (good); then the service measures with it, and its calibration hash says so.
#[test]
fn the_command_line_calibrates_a_cell_and_replay_and_the_service_use_the_result() {
    let dir = common::temp_dir("robot-calib-cli");
    let data = dir.join("gauge");
    let out = holesight(&[
        "synth",
        "gauge-block",
        data.to_str().unwrap(),
        "--poses",
        &POSES.to_string(),
        "--robot-error",
        "21",
        "--images-from",
        rendered().to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let nominal_text = std::fs::read_to_string(data.join("robot.urdf")).unwrap();
    let before = replay_rms_um(&data);
    let urdf = dir.join("robot-calibrated.urdf");
    let report = dir.join("report.json");
    let out = holesight(&[
        "calibrate",
        "robot",
        data.to_str().unwrap(),
        "--out",
        urdf.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(
        (r["format"].as_str(), r["kind"].as_str(), r["ok"].as_bool()),
        (Some("calibration-report/1"), Some("robot"), Some(true))
    );
    assert_eq!(r["validation"]["method"], "held-out poses");
    assert_eq!(r["inputs"]["captures_validation"], 12);
    assert!(r["identification"]["condition_before"].is_null(), "all candidates together are singular");
    assert!(r["dropped"].as_array().unwrap().iter().any(|d| d["name"] == "shoulder_pan_joint.rz"));
    // Same links, joints, limits and comments; a comment says what was calibrated.
    let text = std::fs::read_to_string(&urdf).unwrap();
    assert!(text.contains("Calibrated by holesight") && text.contains("calibrate robot"));
    for line in nominal_text.lines().filter(|l| l.contains("<limit") || l.contains("<!--") || l.contains("<link")) {
        assert!(text.contains(line.trim()), "lost: {line}");
    }
    let (a, b) = (UrdfModel::from_str(&nominal_text, "a").unwrap(), UrdfModel::from_str(&text, "b").unwrap());
    let names = |m: &UrdfModel| {
        m.serial_path("base_link", "sensor_optical_frame").unwrap().into_iter().map(|j| j.name).collect::<Vec<_>>()
    };
    assert_eq!(names(&a), names(&b));
    // Replay with the calibrated URDF in place of the dataset's.
    std::fs::write(data.join("robot.urdf"), &text).unwrap();
    let after = replay_rms_um(&data);
    eprintln!(
        "replay of all 48 captures: centre error {before:.1} µm RMS with the URDF, {after:.2} µm with the calibrated one"
    );
    assert!(before > 100.0 && after < 10.0, "{before} -> {after}");

    // Replay with the report: the pose's share (held-out RMS / √3 per coordinate) is in every
    // base-frame uncertainty, and the errors over it are of order one.
    let pose_um = r["validation"]["center_err_um_rms"].as_f64().unwrap() / 3f64.sqrt();
    let replayed = dir.join("replay-with-report.json");
    let out = holesight(&[
        "replay",
        data.to_str().unwrap(),
        "--report",
        replayed.to_str().unwrap(),
        "--robot-report",
        report.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text_out = String::from_utf8_lossy(&out.stdout);
    assert!(text_out.contains("error over uncertainty (k = 1)"), "{text_out}");
    let rep: Value = serde_json::from_str(&std::fs::read_to_string(&replayed).unwrap()).unwrap();
    let captures = rep["captures"].as_array().unwrap();
    let mut z2 = Vec::new();
    for c in captures.iter().filter(|c| c["ok"] == true) {
        let u = &c["measurement"]["uncertainty"];
        assert!((u["pose_in_base"]["center_um"].as_f64().unwrap() - pose_um).abs() < 1e-9, "{u}");
        let in_base = u["in_base"]["center_inplane_um"].as_f64().unwrap();
        let along = u["in_base"]["center_along_normal_um"].as_f64().unwrap();
        let sensor = |k: &str| u[k].as_f64().unwrap();
        assert!((in_base - sensor("center_inplane_um").hypot(pose_um)).abs() < 1e-12, "{u}");
        assert!((along - sensor("center_along_normal_um").hypot(pose_um)).abs() < 1e-12, "{u}");
        let z = &c["error_over_uncertainty"];
        z2.push(z["center_inplane"].as_f64().unwrap().powi(2) + z["center_along_normal"].as_f64().unwrap().powi(2));
    }
    let z_rms = (z2.iter().sum::<f64>() / (2.0 * z2.len() as f64)).sqrt();
    eprintln!(
        "replay with the robot report: pose share {pose_um:.2} µm per coordinate, RMS of error over σ {z_rms:.2}"
    );
    // Measured 0.23: these renders' errors (0.05 µm) lie well inside the method's stated share.
    assert!(z2.len() >= 40 && (0.1..=2.0).contains(&z_rms), "{} captures, RMS of error over σ {z_rms}", z2.len());

    // The service, pointed at the calibrated URDF, stores another calibration hash.
    let capture = holesight::dataset::DatasetDir::open(&data).unwrap().dataset.captures[0].clone();
    let laser = common::read(&data.join(&capture.laser_image));
    let led = common::read(&data.join(&capture.led_image));
    let db = dir.join("history.db");
    let mut hashes = Vec::new();
    for (k, urdf_path) in [(0, data.join("nominal.urdf")), (1, urdf.clone())] {
        if k == 0 {
            std::fs::write(&urdf_path, &nominal_text).unwrap();
        }
        // The calibrated robot with its report: the answer states the pose's share.
        let with_report =
            if k == 1 { format!("robot_report = {:?}\n", report.display().to_string()) } else { String::new() };
        let config = config_file(
            &dir,
            &format!(
                "urdf = {:?}\n{with_report}tokens = [{{ token = \"cell-secret\", role = \"cell\", name = \"cell A\" }}]\n",
                urdf_path.display().to_string()
            ),
        );
        let server = Server::start(&config, &db);
        let meta = serde_json::json!({"request_id": format!("r{k}"), "cell": "cell-A", "part_serial": "S1", "feature": capture.feature, "joints": capture.joints}).to_string();
        let (ct, body) = multipart(&[("laser", &laser), ("led", &led), ("meta", meta.as_bytes())]);
        let r = server.request(
            "POST",
            "/v1/inspections",
            &[("Authorization", "Bearer cell-secret"), ("Content-Type", &ct)],
            &body,
        );
        assert_eq!(r.status, 201, "{}", r.text());
        let j = r.json();
        let pose = &j["measurement"]["uncertainty"]["pose_in_base"];
        assert_eq!(pose.is_null(), k == 0, "{pose}");
        hashes
            .push((j["calibration_hash"].as_str().unwrap().to_string(), j["measurement"]["center_in_base_mm"].clone()));
        server.stop();
    }
    assert_ne!(hashes[0].0, hashes[1].0, "a new robot calibration must show in the history");
    let truth = capture.truth.unwrap().center_mm;
    let err_um = |v: &Value| {
        let c: Vec<f64> = v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        common::dist_um([c[0], c[1], c[2]], truth)
    };
    let (e0, e1) = (err_um(&hashes[0].1), err_um(&hashes[1].1));
    eprintln!("service: centre error {e0:.1} µm with the URDF, {e1:.2} µm with the calibrated one");
    assert!(e0 > 50.0 && e1 < 10.0, "{e0} -> {e1}");
}

fn refused_kind(dataset: &Path, extra: &[&str]) -> (String, bool) {
    let out_urdf = dataset.join("out.urdf");
    let report = dataset.join("refusal.json");
    let mut args = vec![
        "calibrate",
        "robot",
        dataset.to_str().unwrap(),
        "--out",
        out_urdf.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let out = holesight(&args);
    assert_eq!(out.status.code(), Some(1), "{}", String::from_utf8_lossy(&out.stderr));
    let r: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(r["ok"], false);
    (r["refusal"]["kind"].as_str().unwrap().to_string(), out_urdf.exists())
}

#[test]
fn refusals_name_their_kind_and_write_no_urdf() {
    let dir = common::temp_dir("robot-calib-refusals");
    // Too few captures: six of the 48 kept.
    let few = dir.join("few");
    variant(&few, &ur10e(), Some(31), None, Some(rendered()));
    let mut ds = holesight::dataset::DatasetDir::open(&few).unwrap();
    ds.dataset.captures.truncate(6);
    holesight::dataset::DatasetDir::write_json(&few, &ds.dataset).unwrap();
    assert_eq!(refused_kind(&few, &[]), ("too_few_captures".to_string(), false));
    // One robot configuration: every capture with the first capture's joints.
    let one = dir.join("one");
    variant(&one, &ur10e(), Some(31), None, Some(rendered()));
    let mut ds = holesight::dataset::DatasetDir::open(&one).unwrap();
    let first = ds.dataset.captures[0].joints.clone();
    for c in &mut ds.dataset.captures {
        c.joints = first.clone();
    }
    holesight::dataset::DatasetDir::write_json(&one, &ds.dataset).unwrap();
    assert_eq!(refused_kind(&one, &[]), ("too_little_spread".to_string(), false));

    // No convergence and no improvement, on the measured captures of a real dataset.
    let good = dir.join("good");
    variant(&good, &ur10e(), Some(31), None, Some(rendered()));
    let data = read_robot_input(&good).unwrap();
    let tight = RobotOptions { max_iterations: 1, ..RobotOptions::default() };
    assert_eq!(calibrate_robot(&data.input, &tight).unwrap_err().refusal.kind, RefusalKind::NotConverged);
    // The held-out poses' truth as the nominal robot sees them: nothing can improve on it.
    let mut input = data.input.clone();
    let held = held_out(&input.captures, 0.25);
    let robot = Robot::load(&good.join("robot.urdf"), "base_link", "sensor_optical_frame", "tool0").unwrap();
    for (c, h) in input.captures.iter_mut().zip(held) {
        if h {
            let q: Vec<f64> = c.joints.clone();
            let t = robot.base_from_sensor_chain.forward_with(&q);
            c.center_in_base = t * c.center_in_sensor;
            c.normal_in_base = nalgebra::Unit::new_normalize(t.rotation * c.normal_in_sensor.into_inner());
        }
    }
    assert_eq!(calibrate_robot(&input, &RobotOptions::default()).unwrap_err().refusal.kind, RefusalKind::NoImprovement);
}
