//! Replay of gauge datasets: a synthetic gauge block through the robot chain, the
//! independent Mitsuba renders of a UR10e cell, and a dataset with broken captures.

mod common;

use holesight::dataset::{Dataset, DatasetDir};
use holesight::plan::FeaturePlan;
use holesight::replay::{ReplayOptions, Replayer, Report, ReportCapture};
use holesight::robot::Robot;
use holesight::synth::gauge::{GaugeOptions, write_gauge_dataset};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

const CENTER_TOL_UM: f64 = 10.0;
const DIAMETER_TOL_UM: f64 = 15.0;

/// The default gauge block (calib/features.toml) from 2 poses per hole, rendered once.
fn gauge_block() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = common::temp_dir("gauge-block");
        let root = common::root();
        let urdf = std::fs::read_to_string(root.join("calib/robot.urdf")).unwrap();
        let robot = Robot::load(&root.join("calib/robot.urdf"), "base_link", "sensor_optical_frame", "tool0").unwrap();
        let plan = FeaturePlan::load(&root.join("calib/features.toml")).unwrap();
        write_gauge_dataset(&dir, &common::calib("sensor.toml"), &robot, &urdf, &plan, &GaugeOptions::default())
            .unwrap();
        dir
    })
}

fn replay(dir: &Path) -> Report {
    Replayer::open(dir).unwrap().replay(&ReplayOptions::default(), &|_| {})
}

fn err3_um(c: &ReportCapture) -> f64 {
    let e = c.error_mm.expect("error with truth");
    1000.0 * (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt()
}

/// Sample standard deviation, recomputed here independently of the replay code.
fn std_dev(v: &[f64]) -> f64 {
    let m = v.iter().sum::<f64>() / v.len() as f64;
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
}

#[test]
fn the_synthetic_gauge_block_replays_within_the_core_bounds_and_the_tables_add_up() {
    let report = replay(gauge_block());
    assert_eq!(report.captures.len(), 16);
    for c in &report.captures {
        assert!(c.outcome.ok, "{}: {:?}", c.id, c.outcome.error);
        assert_eq!(c.outcome.frame, Some(holesight::dataset::Frame::Base));
        assert!(err3_um(c) <= CENTER_TOL_UM, "{}: {} um", c.id, err3_um(c));
        assert!(1000.0 * c.diameter_error_mm.unwrap().abs() <= DIAMETER_TOL_UM);
    }
    // The tables, recomputed from the per-capture results.
    let ph003: Vec<&ReportCapture> = report.captures.iter().filter(|c| c.feature == "PH003").collect();
    assert_eq!(ph003.len(), 2);
    let xs: Vec<f64> = ph003.iter().map(|c| c.outcome.center_mm.unwrap()[0]).collect();
    let table = &report.summary.features["PH003"];
    let x = table.measured.x.unwrap();
    assert_eq!((table.n, table.n_ok), (2, 2));
    assert!((x.max - xs.iter().copied().fold(f64::MIN, f64::max)).abs() < 1e-12);
    assert!((x.min - xs.iter().copied().fold(f64::MAX, f64::min)).abs() < 1e-12);
    assert!((x.range - (x.max - x.min)).abs() < 1e-12);
    assert!((x.std.unwrap() - std_dev(&xs)).abs() < 1e-12);
    let e3: Vec<f64> = report.captures.iter().map(err3_um).collect();
    let rms = (e3.iter().map(|e| e * e).sum::<f64>() / e3.len() as f64).sqrt();
    let all = report.summary.all.error.as_ref().unwrap().center_3d_um.unwrap();
    assert!((all.rms - rms).abs() < 1e-9 && (all.max - e3.iter().copied().fold(0.0, f64::max)).abs() < 1e-9);
    let dz: Vec<f64> = report.captures.iter().map(|c| c.error_mm.unwrap()[2]).collect();
    assert!((report.summary.all.error.as_ref().unwrap().axes.z.unwrap().std.unwrap() - std_dev(&dz)).abs() < 1e-12);
    println!("gauge block: 3D centre error RMS {:.3} um, max {:.3} um", all.rms, all.max);
}

#[test]
fn two_replays_give_identical_captures_and_summary() {
    let a = replay(gauge_block());
    let b = replay(gauge_block());
    assert_eq!(serde_json::to_value(&a.captures).unwrap(), serde_json::to_value(&b.captures).unwrap());
    assert_eq!(serde_json::to_value(&a.summary).unwrap(), serde_json::to_value(&b.summary).unwrap());
    let json = serde_json::to_value(&a).unwrap();
    assert!(json["captures"][0].get("error_mm").is_some() && json["timing"]["captures"].is_object());
    assert!(json["captures"][0]["measurement"].get("timings").is_none(), "timings only in the timing section");
}

#[test]
fn the_mitsuba_robot_renders_replay_within_10_um_in_the_base_frame() {
    let Some(dir) = common::shared("datasets/sample-mitsuba/robot") else { return };
    let report = replay(&dir);
    assert_eq!(report.captures.len(), 4);
    for c in &report.captures {
        assert!(c.outcome.ok, "{}: {:?}", c.id, c.outcome.error);
        println!("{}: {:.3} um, diameter {:.3} um", c.id, err3_um(c), 1000.0 * c.diameter_error_mm.unwrap());
        assert!(err3_um(c) <= CENTER_TOL_UM);
        assert!(1000.0 * c.diameter_error_mm.unwrap().abs() <= DIAMETER_TOL_UM);
    }
}

#[test]
fn broken_captures_are_reported_and_the_others_measured() {
    let dir = common::temp_dir("broken");
    let source = gauge_block();
    let mut dataset: Dataset = DatasetDir::open(source).unwrap().dataset;
    dataset.captures.truncate(4);
    std::fs::create_dir_all(dir.join("images")).unwrap();
    for name in ["sensor.toml", "robot.urdf"] {
        std::fs::copy(source.join(name), dir.join(name)).unwrap();
    }
    for c in &dataset.captures {
        for image in [&c.laser_image, &c.led_image] {
            std::fs::copy(source.join(image), dir.join(image)).unwrap();
        }
    }
    // 0: its LED image is missing; 1: a joint out of its limits; 2: a black laser image.
    std::fs::remove_file(dir.join(&dataset.captures[0].led_image)).unwrap();
    dataset.captures[1].joints.as_mut().unwrap().insert("elbow_joint".into(), 4.0);
    let black = holesight::vision::Gray::new(1300, 1030, 3.0, 255.0).to_png_8bit();
    std::fs::write(dir.join(&dataset.captures[2].laser_image), black).unwrap();
    DatasetDir::write_json(&dir, &dataset).unwrap();
    let report = replay(&dir);
    let kind = |i: usize| report.captures[i].outcome.kind.map(|k| k.name());
    assert_eq!(kind(0), Some("image_missing"));
    assert!(report.captures[0].outcome.error.as_deref().unwrap().contains("LED image"));
    assert_eq!(kind(1), Some("bad_pose"));
    assert!(report.captures[1].outcome.error.as_deref().unwrap().contains("\"elbow_joint\""));
    assert_eq!(kind(2), Some("laser_image_black"));
    assert!(report.captures[3].outcome.ok);
    assert_eq!((report.summary.all.n, report.summary.all.n_ok), (4, 1));
}

#[test]
fn a_dataset_that_cannot_be_read_as_a_whole_is_refused_naming_the_file_and_field() {
    let dir = common::temp_dir("unreadable");
    let open = |text: &str| {
        std::fs::write(dir.join("dataset.json"), text).unwrap();
        Replayer::open(&dir).err().map(|e| e.to_string()).unwrap_or_default()
    };
    assert!(open("{ not json").contains("dataset.json"));
    let wrong = r#"{"format": "gauge-dataset/9", "name": "x", "sensor": "sensor.toml", "captures": []}"#;
    assert!(open(wrong).contains("field format: unknown format \"gauge-dataset/9\""));
    let no_sensor = r#"{"format": "gauge-dataset/1", "name": "x", "sensor": "nowhere.toml", "captures": []}"#;
    assert!(open(no_sensor).contains("field sensor: sensor calibration"), "{}", open(no_sensor));
}
