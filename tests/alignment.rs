//! Part alignment end to end: the gauge block of `calib/gauge-block-part.toml` (`feature-plan/2`,
//! its holes in the part's frame, a 3-2-1 reference point system on PH001, PH007, PH005 and
//! PH006) sits in its fixture shifted by about 0.4 mm and turned by about 0.1°. Its holes are
//! rendered at the moved place (the truth), posted to the real server (127.0.0.1, an ephemeral
//! port, a fresh SQLite file) with the robot's joints, every response checked against
//! `openapi.yaml`.
//!
//! The fixture-frame deviations must show the part's placement, hole by hole as the rigid
//! motion predicts; the aligned deviations must be back within a few micrometres, and the
//! verdicts follow. A second part serial whose main datum was refused stays unaligned and says
//! so, and is left out of the aligned statistics.

mod common;

use common::client::{CELL, Client};
use common::postgres::Backend;
use holesight::dataset::{Capture, DatasetDir};
use holesight::plan::FeaturePlan;
use holesight::robot::Robot;
use holesight::synth::gauge::{GaugeOptions, part_motion, write_gauge_dataset};
use nalgebra::{Isometry3, Point3, Vector3};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

/// The part's misplacement: a shift of 0.4 mm and turns about the base axes through its
/// holes' centroid (mostly about z, as a part turned on its locating pin).
const SHIFT_MM: [f64; 3] = [0.3, -0.26, 0.05];
const TURN_DEG: [f64; 3] = [0.02, -0.015, 0.1];

fn plan_path() -> PathBuf {
    common::root().join("calib/gauge-block-part.toml")
}

/// One capture of every hole of the moved part, and the motion; rendered once per run.
fn rendered() -> (DatasetDir, Isometry3<f64>) {
    static RENDERED: std::sync::OnceLock<(DatasetDir, Isometry3<f64>)> = std::sync::OnceLock::new();
    RENDERED.get_or_init(|| render(&common::temp_dir("alignment-captures"))).clone()
}

fn render(dir: &Path) -> (DatasetDir, Isometry3<f64>) {
    let root = common::root();
    let urdf = std::fs::read_to_string(root.join("calib/robot.urdf")).unwrap();
    let robot = Robot::load(&root.join("calib/robot.urdf"), "base_link", "sensor_optical_frame", "tool0").unwrap();
    let plan = FeaturePlan::load(&plan_path()).unwrap();
    let motion = part_motion(&plan, SHIFT_MM, TURN_DEG);
    let options = GaugeOptions { poses_per_hole: 1, part_motion: motion, ..GaugeOptions::default() };
    write_gauge_dataset(dir, &common::calib("sensor.toml"), &robot, &urdf, &plan, &options).unwrap();
    (DatasetDir::open(dir).unwrap(), motion)
}

fn post(client: &Client, ds: &DatasetDir, c: &Capture, serial: &str, laser: Option<&[u8]>) -> common::http::Response {
    let meta = json!({
        "request_id": format!("{}-{serial}{}", c.feature, if laser.is_some() { "-dark" } else { "" }),
        "cell": "cell-A", "part_serial": serial,
        "feature": c.feature, "joints": c.joints,
    });
    let own = common::read(&ds.path(&c.laser_image));
    let led = common::read(&ds.path(&c.led_image));
    client.post(&[("laser", laser.unwrap_or(&own)), ("led", &led), ("meta", meta.to_string().as_bytes())], CELL)
}

fn vec3(v: &Value) -> Vector3<f64> {
    Vector3::new(v[0].as_f64().unwrap(), v[1].as_f64().unwrap(), v[2].as_f64().unwrap())
}

fn capture<'a>(ds: &'a DatasetDir, feature: &str) -> &'a Capture {
    ds.dataset.captures.iter().find(|c| c.feature == feature).unwrap()
}

#[test]
fn a_displaced_part_is_aligned_on_its_datums_and_judged_in_its_own_frame_on_sqlite() {
    displaced_part(Backend::Sqlite);
}

#[test]
fn a_displaced_part_is_aligned_on_its_datums_and_judged_in_its_own_frame_on_postgres() {
    displaced_part(Backend::Postgres);
}

fn displaced_part(backend: Backend) {
    let dir = common::temp_dir(&format!("alignment-{backend:?}"));
    let Some(db) = backend.fresh(&dir, "alignment") else { return };
    let (ds, motion) = rendered();
    let plan = FeaturePlan::load(&plan_path()).unwrap();
    let client = Client::start(&dir, &db.arg, &format!("features = {:?}\n", plan_path()));

    // A hole measured before its part's datums: judged in the fixture frame, alignment pending.
    let first = post(&client, &ds, capture(&ds, "PH002"), "P-1", None);
    assert_eq!(first.status, 201, "{}", first.text());
    let first = first.json();
    assert_eq!(first["alignment"]["status"], "pending", "{}", first["alignment"]);
    let message = first["alignment"]["message"].as_str().unwrap();
    assert!(message.contains("PH001, PH007, PH005, PH006"), "{message}");
    assert!(first.get("aligned").is_none());
    let ph002_id = first["id"].as_i64().unwrap();

    // The datums; the last one aligns the part.
    let mut last = Value::Null;
    for f in ["PH001", "PH007", "PH005", "PH006"] {
        let r = post(&client, &ds, capture(&ds, f), "P-1", None);
        assert_eq!(r.status, 201, "{f}: {}", r.text());
        last = r.json();
        let expected = if f == "PH006" { "aligned" } else { "pending" };
        assert_eq!(last["alignment"]["status"], expected, "{f}: {}", last["alignment"]);
    }
    let alignment = &last["alignment"];
    let nominal = plan.parts[0].nominal_base_from_part();
    let actual = holesight::plan::PlanPose {
        translation_mm: serde_json::from_value(alignment["base_from_part"]["translation_mm"].clone()).unwrap(),
        rpy_deg: serde_json::from_value(alignment["base_from_part"]["rpy_deg"].clone()).unwrap(),
    }
    .isometry();
    // The alignment found the motion: the part's points land where the motion puts them.
    let error = actual * nominal.inverse() * motion.inverse();
    let worst_um = plan
        .features
        .iter()
        .map(|f| (error * f.center_in_base() - f.center_in_base()).norm() * 1000.0)
        .fold(0.0f64, f64::max);
    eprintln!(
        "alignment: shift {} mm, turn {:.4} deg (true {:.4}); placement error at the holes up to {worst_um:.2} µm",
        alignment["shift_mm"],
        alignment["turn_deg"].as_f64().unwrap(),
        motion.rotation.angle().to_degrees()
    );
    assert!(worst_um < 5.0, "the alignment is off by {worst_um} µm at a hole");
    assert!((alignment["turn_deg"].as_f64().unwrap() - motion.rotation.angle().to_degrees()).abs() < 0.002);
    assert!(alignment["residual_rms_mm"].as_f64().unwrap() < 1e-9, "a 3-2-1 system meets its six directions");

    // The other holes, measured after the alignment: both frames in the answer.
    let mut bodies: Vec<Value> = Vec::new();
    for f in ["PH003", "PH004", "PH008"] {
        let r = post(&client, &ds, capture(&ds, f), "P-1", None);
        assert_eq!(r.status, 201, "{f}: {}", r.text());
        bodies.push(r.json());
    }
    // PH002 was judged again when its part was aligned.
    bodies.push(client.get(&format!("/v1/inspections/{ph002_id}")).json());
    for b in &bodies {
        let f = plan.feature(b["feature"].as_str().unwrap()).unwrap();
        let fixture_um = vec3(&b["deviations"]["center_in_base_mm"]) * 1000.0;
        let expected_um = (motion * f.center_in_base() - f.center_in_base()) * 1000.0;
        let aligned_um = vec3(&b["aligned"]["deviations"]["center_in_base_mm"]) * 1000.0;
        eprintln!(
            "{}: fixture deviation {:.1} µm (the motion moves it {:.1} µm), aligned {:.2} µm; verdicts {} / {}",
            f.id,
            fixture_um.norm(),
            expected_um.norm(),
            aligned_um.norm(),
            b["verdict"],
            b["aligned"]["verdict"]
        );
        assert!((fixture_um - expected_um).norm() < 3.0, "{}: the fixture frame shows the placement", f.id);
        assert!(fixture_um.norm() > 300.0, "{}", f.id);
        assert!(aligned_um.norm() < 5.0, "{}: aligned {aligned_um:?} µm", f.id);
        assert_eq!((b["verdict"].as_str(), b["aligned"]["verdict"].as_str()), (Some("fail"), Some("pass")), "{}", f.id);
        // The aligned deviation within three of its stated standard uncertainties, the
        // placement's share (three datums' uncertainties carried through the 3-2-1 system) of
        // the size of the hole's own.
        let u = &b["aligned"]["uncertainty"];
        let (dx, dy, dn) = (
            b["aligned"]["deviations"]["dx_mm"].as_f64().unwrap() * 1000.0,
            b["aligned"]["deviations"]["dy_mm"].as_f64().unwrap() * 1000.0,
            b["aligned"]["deviations"]["dn_mm"].as_f64().unwrap() * 1000.0,
        );
        let (u_in, u_n) = (u["center_inplane_um"].as_f64().unwrap(), u["center_along_normal_um"].as_f64().unwrap());
        let placement = u["placement_inplane_um"].as_f64().unwrap();
        eprintln!(
            "  aligned ({dx:+.2}, {dy:+.2}, {dn:+.2}) µm, u in-plane {u_in:.2} (placement {placement:.2}), along the normal {u_n:.2} µm"
        );
        assert!(dx.abs().max(dy.abs()) <= 3.0 * u_in && dn.abs() <= 3.0 * u_n, "{}: {u}", f.id);
        assert!(placement > 0.01 && placement < 5.0 && u_in > placement, "{}: {u}", f.id);
        let in_part = Point3::from(vec3(&b["aligned"]["center_in_part_mm"]));
        let nominal_in_part = Point3::from(f.in_part.as_ref().unwrap().center_mm);
        assert!((in_part - nominal_in_part).norm() * 1000.0 < 5.0, "{}", f.id);
    }

    // The inspection's page shows both frames.
    let page = client.get(&format!("/ui/inspections/{ph002_id}"));
    assert_eq!(page.status, 200);
    assert!(page.text().contains("Deviations, aligned part frame") && page.text().contains("GB8"), "{}", page.text());

    // The CSV and the statistics use the aligned deviations.
    let csv = client.get("/v1/inspections?format=csv&part_serial=P-1").text();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let column = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let rows: Vec<Vec<&str>> = csv.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 8);
    for r in &rows {
        assert!(r[column("true_position_mm")].parse::<f64>().unwrap() > 0.3, "{r:?}");
        if ["PH001", "PH005", "PH006", "PH007"].contains(&r[column("feature")]) {
            // The datums are reported in the fixture frame only (their fixed directions are met
            // by construction).
            assert_eq!(r[column("aligned_verdict")], "", "{r:?}");
            continue;
        }
        assert_eq!(r[column("aligned_verdict")], "pass", "{r:?}");
        let tp: f64 = r[column("aligned_true_position_mm")].parse().unwrap();
        assert!(tp < 0.008, "{r:?}");
    }
    let stats = client.get("/v1/features/PH002/stats").json();
    let aligned_dx = bodies[3]["aligned"]["deviations"]["dx_mm"].as_f64().unwrap();
    assert_eq!(stats["n"], 1);
    assert!((stats["values"][0]["dev_x_mm"].as_f64().unwrap() - aligned_dx).abs() < 1e-12, "{stats}");

    // Part P-2: its main datum refused (a black laser image). The part stays unaligned, says
    // why, and its holes are judged in the fixture frame only.
    let black = holesight::vision::Gray::new(1300, 1030, 3.0, 255.0).to_png_8bit();
    let refused = post(&client, &ds, capture(&ds, "PH001"), "P-2", Some(&black));
    assert_eq!(refused.status, 422, "{}", refused.text());
    for f in ["PH007", "PH005", "PH006", "PH002"] {
        let r = post(&client, &ds, capture(&ds, f), "P-2", None).json();
        assert_eq!(r["alignment"]["status"], "unaligned", "{f}: {}", r["alignment"]);
        assert!(r.get("aligned").is_none(), "{f}");
    }
    let found = client.get("/v1/alignments?part_serial=P-2").json();
    let a = &found["alignments"][0];
    assert_eq!(a["status"], "unaligned");
    let message = a["message"].as_str().unwrap();
    assert!(message.contains("datum PH001 was refused"), "{message}");
    let ph001 = &a["datums"][0];
    assert_eq!((ph001["state"].as_str(), ph001["feature"].as_str()), (Some("refused"), Some("PH001")));
    assert!(ph001["refusal"].as_str().unwrap().starts_with("laser_"), "{ph001}");
    // P-2 is not aligned: PH002's aligned statistics and process control still hold P-1 alone
    // (its fixture-frame inspection is left out).
    assert_eq!(client.get("/v1/features/PH002/stats").json()["n"], 1);
    let spc = client.get("/v1/features/PH002/spc").json();
    assert_eq!(spc["n"], 1, "{spc}");
    // A refused retry of a datum of P-1 does not undo its alignment: its measured inspection
    // still counts.
    let retry = post(&client, &ds, capture(&ds, "PH007"), "P-1", Some(&black));
    assert_eq!(retry.status, 422);
    let again = client.get("/v1/alignments?part_serial=P-1").json();
    assert_eq!(again["alignments"][0]["status"], "aligned");
    assert_eq!(again["alignments"][0]["id"], alignment["id"], "the same datum inspections: the same alignment");
    assert_eq!(client.call("GET", "/v1/alignments", Some(common::client::VIEWER), None, &[]).status, 400);
    client.server.stop();

    // The history copied to another database: the alignments are computed there again.
    let copy = dir.join("copy/holesight.db");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_holesight"))
        .args(["db", "copy", "--from", &db.arg, "--to"])
        .arg(&copy)
        .arg("--features")
        .arg(plan_path())
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{said} {}", String::from_utf8_lossy(&out.stderr));
    assert!(said.contains("part alignment: 2 part serials in the target, 1 of them aligned"), "{said}");
    let client = Client::start(&dir, &copy, &format!("features = {:?}\n", plan_path()));
    let stats = client.get("/v1/features/PH002/stats").json();
    assert_eq!(stats["n"], 1);
    assert!((stats["values"][0]["dev_x_mm"].as_f64().unwrap() - aligned_dx).abs() < 1e-12, "{stats}");
    client.server.stop();
}
