//! The inspection service end to end: the real server on 127.0.0.1 with an ephemeral port and
//! a fresh database of each backend (a SQLite file; a database of a throwaway PostgreSQL
//! cluster), synthetic gauge-block captures (some holes displaced or resized so that they
//! fail) posted over real HTTP, every response validated against `openapi.yaml`. The same
//! test bodies run on both backends.

mod common;

use common::client::{CELL, Client, VIEWER};
use common::http::{Response, Server, config_file};
use common::postgres::{Backend, TestDb};
use holesight::dataset::{Capture, DatasetDir};
use holesight::plan::FeaturePlan;
use holesight::robot::Robot;
use holesight::synth::gauge::{GaugeOptions, HoleChange, write_gauge_dataset};
use serde_json::{Value, json};
use std::path::Path;

/// PH001 from 5 poses (for statistics), the other holes from 1; PH003 displaced 0.3 mm in
/// its plane (fails position), PH005 0.1 mm larger (fails diameter). Rendered once per run.
fn dataset() -> DatasetDir {
    static DATASET: std::sync::OnceLock<DatasetDir> = std::sync::OnceLock::new();
    DATASET.get_or_init(|| render_dataset(&common::temp_dir("service-dataset"))).clone()
}

fn render_dataset(dir: &Path) -> DatasetDir {
    let root = common::root();
    let urdf = std::fs::read_to_string(root.join("calib/robot.urdf")).unwrap();
    let robot = Robot::load(&root.join("calib/robot.urdf"), "base_link", "sensor_optical_frame", "tool0").unwrap();
    let plan = FeaturePlan::load(&root.join("calib/features.toml")).unwrap();
    let calib = common::calib("sensor.toml");
    let mut ph001 = plan.clone();
    ph001.features.retain(|f| f.id == "PH001");
    let mut others = plan.clone();
    others.features.retain(|f| f.id != "PH001");
    let mut options = GaugeOptions { poses_per_hole: 5, ..GaugeOptions::default() };
    write_gauge_dataset(&dir.join("ph001"), &calib, &robot, &urdf, &ph001, &options).unwrap();
    options.poses_per_hole = 1;
    options.changes.insert("PH003".into(), HoleChange { displace_mm: [0.3, 0.0, 0.0], resize_mm: 0.0 });
    options.changes.insert("PH005".into(), HoleChange { displace_mm: [0.0; 3], resize_mm: 0.1 });
    let ds = write_gauge_dataset(&dir.join("others"), &calib, &robot, &urdf, &others, &options).unwrap();
    let mut first = DatasetDir::open(&dir.join("ph001")).unwrap();
    for c in ds.captures {
        let mut c = c;
        c.laser_image = format!("../others/{}", c.laser_image);
        c.led_image = format!("../others/{}", c.led_image);
        first.dataset.captures.push(c);
    }
    first
}

fn meta(capture: &Capture, request_id: &str, serial: &str) -> Vec<u8> {
    json!({"request_id": request_id, "cell": "cell-A", "part_serial": serial, "feature": capture.feature, "joints": capture.joints})
        .to_string()
        .into_bytes()
}

fn images(ds: &DatasetDir, c: &Capture) -> (Vec<u8>, Vec<u8>) {
    (common::read(&ds.path(&c.laser_image)), common::read(&ds.path(&c.led_image)))
}

fn start(dir: &Path, db: &TestDb) -> Client {
    Client::start(dir, &db.arg, "")
}

fn count(client: &Client) -> usize {
    client.get("/v1/inspections?limit=1000").json()["items"].as_array().unwrap().len()
}

/// What the end-to-end sections share: one server on one database, with every capture posted
/// (PH001 five parts, one part for each other hole), one refused capture, and a re-measurement
/// of part S-000 of PH001. Sections only read, or send requests that store nothing, so each
/// can assert exact counts on its own.
struct Fixture {
    dir: std::path::PathBuf,
    ds: DatasetDir,
    db: TestDb,
    client: Client,
    /// Ids of the posted captures, in dataset order.
    ids: Vec<i64>,
    /// The 422 answer of the refused capture.
    refused: Response,
    /// Inspections stored in all.
    stored: usize,
}

const MEASURED: usize = 12;

fn post_everything(dir: &Path, db: TestDb) -> Fixture {
    let ds = dataset();
    let client = start(dir, &db);
    assert_eq!(ds.dataset.captures.len(), MEASURED);
    let mut ids = Vec::new();
    for (k, c) in ds.dataset.captures.iter().enumerate() {
        let (laser, led) = images(&ds, c);
        let serial = format!("S-{k:03}");
        let r =
            client.post(&[("laser", &laser), ("led", &led), ("meta", &meta(c, &format!("req-{k}"), &serial))], CELL);
        assert_eq!(r.status, 201, "{}: {}", c.id, r.text());
        ids.push(r.json()["id"].as_i64().unwrap());
    }
    // A valid request whose capture cannot be measured: 422, stored with verdict error.
    let c0 = &ds.dataset.captures[0];
    let (_, led0) = images(&ds, c0);
    let black = holesight::vision::Gray::new(1300, 1030, 3.0, 255.0).to_png_8bit();
    let refused = client.post(&[("laser", &black), ("led", &led0), ("meta", &meta(c0, "req-black", "S-000"))], CELL);
    // Part S-000 of PH001 measured again (new request id, same serial): its value replaces the first.
    let c2 = &ds.dataset.captures[2];
    let (l2, e2) = images(&ds, c2);
    let re = client.post(&[("laser", &l2), ("led", &e2), ("meta", &meta(c2, "req-remeasure", "S-000"))], CELL);
    assert_eq!(re.status, 201, "{}", re.text());
    // One request id reused for other content (409, stores nothing), for the metrics.
    let (l1, e1) = images(&ds, &ds.dataset.captures[1]);
    let other =
        client.post(&[("laser", &l2), ("led", &e1), ("meta", &meta(&ds.dataset.captures[1], "req-1", "S-001"))], CELL);
    assert_eq!(other.status, 409, "{}", other.text());
    let _ = l1;
    Fixture { dir: dir.to_path_buf(), ds, db, client, ids, refused, stored: MEASURED + 2 }
}

/// Runs a section, keeping its failure so that the next sections still run.
fn section(failures: &mut Vec<String>, name: &str, f: impl FnOnce()) {
    if let Err(e) = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)) {
        let message = e.downcast_ref::<String>().cloned().or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()));
        failures.push(format!("{name}: {}", message.unwrap_or_default()));
    }
}

#[test]
fn the_service_end_to_end_on_sqlite() {
    end_to_end(Backend::Sqlite);
}

#[test]
fn the_service_end_to_end_on_postgres() {
    end_to_end(Backend::Postgres);
}

fn end_to_end(backend: Backend) {
    let dir = common::temp_dir(&format!("service-{backend:?}"));
    let Some(db) = backend.fresh(&dir, "holesight") else { return };
    let fx = post_everything(&dir, db);
    let mut failures = Vec::new();
    section(&mut failures, "measured and judged", || measured_and_judged(&fx));
    section(&mut failures, "a refused capture", || refused_capture(&fx));
    section(&mut failures, "retries and conflicts", || retries_and_conflicts(&fx));
    section(&mut failures, "bad requests", || bad_requests(&fx));
    section(&mut failures, "history", || history(&fx));
    section(&mut failures, "csv", || csv(&fx));
    section(&mut failures, "images", || images_and_overlays(&fx));
    section(&mut failures, "statistics", || statistics(&fx));
    section(&mut failures, "metrics", || metrics(&fx));
    section(&mut failures, "export beside the live service", || export_replays_the_same_numbers(&fx));
    // Last: it stops the server.
    section(&mut failures, "restart", || restart_keeps_everything(fx));
    assert!(failures.is_empty(), "{} sections failed:\n{}", failures.len(), failures.join("\n"));
}

fn measured_and_judged(fx: &Fixture) {
    assert_eq!(fx.client.call("GET", "/healthz", None, None, &[]).json()["status"], "ok");
    assert_eq!(fx.client.get("/v1/features").json()["features"].as_array().unwrap().len(), 8);
    for (c, id) in fx.ds.dataset.captures.iter().zip(&fx.ids) {
        let body = fx.client.get(&format!("/v1/inspections/{id}")).json();
        let truth = c.truth.as_ref().unwrap();
        let centre: Vec<f64> =
            body["measurement"]["center_in_base_mm"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let err = common::dist_um([centre[0], centre[1], centre[2]], truth.center_mm);
        assert!(err < 2.0, "{}: {err} um from the rendered truth", c.id);
        let expected = match c.feature.as_str() {
            "PH003" | "PH005" => "fail",
            _ => "pass",
        };
        assert_eq!(body["verdict"], expected, "{}: {}", c.id, body["checks"]);
        if c.feature == "PH003" {
            let failed: Vec<&str> = body["checks"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|ch| ch["verdict"] == "fail")
                .map(|ch| ch["tolerance"].as_str().unwrap())
                .collect();
            assert_eq!(failed, ["position"]);
            assert!((body["deviations"]["true_position_mm"].as_f64().unwrap() - 0.6).abs() < 0.01);
        }
        if c.feature == "PH005" {
            assert!((body["deviations"]["diameter_mm"].as_f64().unwrap() - 0.1).abs() < 0.005);
        }
    }
    assert_eq!(count(&fx.client), fx.stored);
}

fn refused_capture(fx: &Fixture) {
    let r = &fx.refused;
    assert_eq!(r.status, 422);
    assert_eq!(r.header("content-type"), Some("application/problem+json"));
    let problem = r.json();
    assert_eq!((problem["stage"].as_str(), problem["kind"].as_str()), (Some("laser_lines"), Some("laser_image_black")));
    let error_id = problem["inspection_id"].as_i64().unwrap();
    assert_eq!(fx.client.get(&format!("/v1/inspections/{error_id}")).json()["verdict"], "error");
}

fn retries_and_conflicts(fx: &Fixture) {
    // The same content returns the original status and body; other content is a 409.
    let c0 = &fx.ds.dataset.captures[0];
    let (laser0, led0) = images(&fx.ds, c0);
    let black = holesight::vision::Gray::new(1300, 1030, 3.0, 255.0).to_png_8bit();
    let again = fx.client.post(&[("laser", &black), ("led", &led0), ("meta", &meta(c0, "req-black", "S-000"))], CELL);
    assert_eq!((again.status, &again.body), (422, &fx.refused.body));
    let c1 = &fx.ds.dataset.captures[1];
    let (l1, e1) = images(&fx.ds, c1);
    let first = fx.client.post(&[("laser", &l1), ("led", &e1), ("meta", &meta(c1, "req-1", "S-001"))], CELL);
    assert_eq!(first.status, 201);
    assert_eq!(first.json()["id"].as_i64(), Some(fx.ids[1]));
    let other = fx.client.post(&[("laser", &laser0), ("led", &led0), ("meta", &meta(c1, "req-1", "S-001"))], CELL);
    assert_eq!(other.status, 409);
    assert_eq!(count(&fx.client), fx.stored, "retries store nothing");
}

fn bad_requests(fx: &Fixture) {
    // A clear 4xx, never a 500, and nothing stored.
    let c0 = &fx.ds.dataset.captures[0];
    let (laser0, led0) = images(&fx.ds, c0);
    let good_meta = meta(c0, "req-bad", "S-900");
    let ihdr = png_with_size(100_000, 100_000);
    let oversize = vec![7u8; 5 * 1024 * 1024];
    let mut bad_joints = c0.joints.clone().unwrap();
    bad_joints.remove("elbow_joint");
    let mut far_joints = c0.joints.clone().unwrap();
    far_joints.insert("elbow_joint".into(), 4.0);
    let meta_with = |f: &dyn Fn(&mut Value)| {
        let mut m: Value = serde_json::from_slice(&good_meta).unwrap();
        f(&mut m);
        m.to_string().into_bytes()
    };
    // The meta with a flange pose instead of the joints.
    let flange = |pose: Value| {
        meta_with(&|m| {
            m.as_object_mut().unwrap().remove("joints");
            m["flange_pose"] = pose.clone();
        })
    };
    let with_meta = |meta: Vec<u8>| vec![("laser", laser0.clone()), ("led", led0.clone()), ("meta", meta)];
    type Case<'a> = (&'a str, Vec<(&'a str, Vec<u8>)>, &'a str, u16, &'a str);
    let cases: Vec<Case> = vec![
        ("missing part", vec![("laser", laser0.clone()), ("meta", good_meta.clone())], CELL, 400, "missing_part"),
        (
            "not an image",
            vec![("laser", b"hello".to_vec()), ("led", led0.clone()), ("meta", good_meta.clone())],
            CELL,
            400,
            "image_decode",
        ),
        (
            "truncated image",
            vec![("laser", laser0[..laser0.len() / 3].to_vec()), ("led", led0.clone()), ("meta", good_meta.clone())],
            CELL,
            400,
            "image_decode",
        ),
        (
            "huge declared size",
            vec![("laser", ihdr.clone()), ("led", led0.clone()), ("meta", good_meta.clone())],
            CELL,
            400,
            "image_too_large",
        ),
        (
            "oversize body",
            vec![("laser", oversize.clone()), ("led", led0.clone()), ("meta", good_meta.clone())],
            CELL,
            413,
            "too_large",
        ),
        (
            "bad JSON",
            vec![("laser", laser0.clone()), ("led", led0.clone()), ("meta", b"{\"request_id\": ".to_vec())],
            CELL,
            400,
            "bad_json",
        ),
        (
            "unknown feature",
            vec![
                ("laser", laser0.clone()),
                ("led", led0.clone()),
                ("meta", meta_with(&|m| m["feature"] = json!("PH999"))),
            ],
            CELL,
            400,
            "unknown_feature",
        ),
        (
            "missing joint",
            vec![
                ("laser", laser0.clone()),
                ("led", led0.clone()),
                ("meta", meta_with(&|m| m["joints"] = json!(bad_joints))),
            ],
            CELL,
            400,
            "bad_pose",
        ),
        (
            "joint out of limits",
            vec![
                ("laser", laser0.clone()),
                ("led", led0.clone()),
                ("meta", meta_with(&|m| m["joints"] = json!(far_joints))),
            ],
            CELL,
            400,
            "bad_pose",
        ),
        (
            "flange position of 1e308 mm",
            with_meta(flange(json!({"position_mm": [1e308, 0.0, 0.0], "rotation_vector": [0.0, 0.0, 0.0]}))),
            CELL,
            400,
            "bad_pose",
        ),
        (
            "rotation vector of 1e308 rad",
            with_meta(flange(json!({"position_mm": [700.0, 0.0, 400.0], "rotation_vector": [1e308, 1e308, 0.0]}))),
            CELL,
            400,
            "bad_pose",
        ),
        (
            "wrong token",
            vec![("laser", laser0.clone()), ("led", led0.clone()), ("meta", good_meta.clone())],
            "Bearer nope",
            401,
            "unauthorized",
        ),
        (
            "wrong role",
            vec![("laser", laser0.clone()), ("led", led0.clone()), ("meta", good_meta.clone())],
            VIEWER,
            403,
            "forbidden",
        ),
    ];
    for (what, parts, token, status, kind) in &cases {
        let parts: Vec<(&str, &[u8])> = parts.iter().map(|(n, b)| (*n, b.as_slice())).collect();
        let r = fx.client.post(&parts, token);
        assert_eq!(r.status, *status, "{what}: {}", r.text());
        assert_eq!(r.json()["kind"], *kind, "{what}: {}", r.text());
    }
    let r = fx.client.call("GET", "/v1/inspections", None, None, &[]);
    assert_eq!(r.status, 401, "reading needs a token");
    let r = fx.client.call("GET", "/v1/inspections", Some(CELL), None, &[]);
    assert_eq!(r.status, 403, "a cell token may not read");
    assert_eq!(count(&fx.client), fx.stored, "no bad request stored anything");
}

fn page(fx: &Fixture, q: &str) -> Value {
    fx.client.get(&format!("/v1/inspections?{q}")).json()
}

fn history(fx: &Fixture) {
    let n = |q: &str| page(fx, q)["items"].as_array().unwrap().len();
    assert_eq!(n("feature=PH001"), 7, "five parts, the refused capture and the re-measurement");
    assert_eq!(n("verdict=fail"), 2);
    assert_eq!(n("verdict=error"), 1);
    assert_eq!(n("part_serial=S-003"), 1);
    assert_eq!(n("cell=cell-A"), fx.stored);
    assert_eq!(n("cell=cell-B"), 0);
    let all = page(fx, "limit=1000");
    let times: Vec<&str> = all["items"].as_array().unwrap().iter().map(|i| i["created_at"].as_str().unwrap()).collect();
    assert!(times.windows(2).all(|w| w[0] >= w[1]), "newest first");
    let pivot = times[times.len() / 2];
    let since = n(&format!("since={}", pivot.replace('Z', "%2B00:00")));
    let until = n(&format!("until={pivot}"));
    assert_eq!(since + until, fx.stored, "since is inclusive and until exclusive");
    let mut seen = Vec::new();
    let mut cursor: Option<i64> = None;
    loop {
        let q = match cursor {
            Some(c) => format!("limit=4&cursor={c}"),
            None => "limit=4".into(),
        };
        let p = page(fx, &q);
        seen.extend(p["items"].as_array().unwrap().iter().map(|i| i["id"].as_i64().unwrap()));
        match p["next_cursor"].as_i64() {
            Some(c) => cursor = Some(c),
            None => break,
        }
    }
    let mut sorted = seen.clone();
    sorted.sort_unstable_by(|a, b| b.cmp(a));
    sorted.dedup();
    assert_eq!((seen.len(), sorted), (fx.stored, seen.clone()), "pages cover everything once, newest first");
    let r = fx.client.call("GET", "/v1/inspections", None, None, &[]);
    assert_eq!(r.status, 401, "reading needs a token");
    let r = fx.client.call("GET", "/v1/inspections", Some(CELL), None, &[]);
    assert_eq!(r.status, 403, "a cell token may not read");
    let r = fx.client.call("GET", "/v1/inspections?verdict=maybe", Some(VIEWER), None, &[]);
    assert_eq!((r.status, r.json()["kind"].as_str()), (400, Some("bad_query")));
}

fn csv(fx: &Fixture) {
    let json = fx.client.call("GET", "/v1/inspections?feature=PH003", Some(VIEWER), None, &[]);
    assert!(json.header("content-type").unwrap().starts_with("application/json"));
    let csv = fx.client.server.request(
        "GET",
        "/v1/inspections?feature=PH003",
        &[("Authorization", VIEWER), ("Accept", "text/csv")],
        &[],
    );
    assert_eq!(csv.header("content-type"), Some("text/csv; charset=utf-8"));
    let lines: Vec<&str> = std::str::from_utf8(&csv.body).unwrap().lines().collect();
    assert_eq!(lines[0], holesight::api::CSV_COLUMNS.join(","));
    assert_eq!(lines.len(), 2);
    assert!(lines[1].contains(",PH003,fail,") && lines[1].contains('.'), "{}", lines[1]);
    // The uncertainty columns are the measurement's stated uncertainty.
    let (header, row): (Vec<&str>, Vec<&str>) = (lines[0].split(',').collect(), lines[1].split(',').collect());
    let stated = &json.json()["items"][0]["measurement"]["uncertainty"];
    assert!(stated["in_base"].is_null(), "no robot_report here: the sensor's totals");
    let u = stated;
    for key in ["center_inplane_um", "center_along_normal_um", "diameter_um", "normal_deg"] {
        let i = header.iter().position(|h| *h == format!("u_{key}")).unwrap();
        let stated = u[key].as_f64().unwrap_or_else(|| panic!("{key} in {u}"));
        assert!(
            stated > 0.0 && (row[i].parse::<f64>().unwrap() - stated).abs() < 1e-6,
            "{key}: {} against {stated}",
            row[i]
        );
    }
    assert_eq!(fx.client.get("/v1/inspections?format=csv").text().lines().count(), fx.stored + 1);
}

fn images_and_overlays(fx: &Fixture) {
    let (laser0, _) = images(&fx.ds, &fx.ds.dataset.captures[0]);
    let r = fx.client.get(&format!("/v1/inspections/{}/images/laser", fx.ids[0]));
    assert_eq!(r.body, laser0);
    let overlay = fx.client.get(&format!("/v1/inspections/{}/images/overlay", fx.ids[0]));
    let rgb = image::load_from_memory(&overlay.body).unwrap().to_rgb8();
    assert_eq!(rgb.dimensions(), (1300, 1030));
    let coloured = rgb.pixels().filter(|p| p[0].abs_diff(p[1]) > 40 || p[1].abs_diff(p[2]) > 40).count();
    assert!(coloured > 500, "the overlay draws what was measured: {coloured} coloured pixels");
    assert_eq!(fx.client.get("/v1/inspections/99999").status, 404);
}

fn statistics(fx: &Fixture) {
    // Recomputed by hand from the stored deviations; the re-measurement of S-000 replaced
    // its first value.
    let stats = fx.client.get("/v1/features/PH001/stats").json();
    assert_eq!((stats["count"].as_i64(), stats["error"].as_i64(), stats["pass"].as_i64()), (Some(7), Some(1), Some(6)));
    assert_eq!(stats["n"], 5, "one value per part serial");
    let items = page(fx, "feature=PH001&limit=1000");
    let mut by_serial: std::collections::BTreeMap<String, f64> = std::collections::BTreeMap::new();
    for item in items["items"].as_array().unwrap().iter().rev().filter(|i| i["verdict"] != "error") {
        by_serial
            .insert(item["part_serial"].as_str().unwrap().into(), item["deviations"]["diameter_mm"].as_f64().unwrap());
    }
    let v: Vec<f64> = by_serial.values().copied().collect();
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    let std = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt();
    let d = &stats["deviations"]["diameter_dev_mm"];
    assert!((d["mean"].as_f64().unwrap() - mean).abs() < 1e-12 && (d["std"].as_f64().unwrap() - std).abs() < 1e-12);
    let cap = &stats["capability"]["diameter_dev_mm"];
    let tol = 0.05;
    assert!((cap["pp"].as_f64().unwrap() - 2.0 * tol / (6.0 * std)).abs() < 1e-9);
    assert!((cap["ppk"].as_f64().unwrap() - (tol - mean).min(mean + tol) / (3.0 * std)).abs() < 1e-9);
    assert!(stats["capability"]["true_position_mm"]["pp"].is_null(), "one-sided");
    assert_eq!(stats["values"].as_array().unwrap().len(), 5);
    let few = fx.client.get("/v1/features/PH003/stats").json();
    assert!(few["capability"]["diameter_dev_mm"]["ppk"].is_null(), "null below the minimum n");
}

fn metrics(fx: &Fixture) {
    let metrics = fx.client.call("GET", "/metrics", None, None, &[]).text();
    for line in [
        "holesight_inspections_total{verdict=\"fail\"} 2",
        "holesight_inspections_total{verdict=\"error\"} 1",
        "holesight_inspections_total{verdict=\"pass\"} 11",
    ] {
        assert!(metrics.contains(line), "{line}: {metrics}");
    }
    assert!(
        metrics.contains("holesight_http_requests_total{route=\"POST /v1/inspections\",status=\"409\"}"),
        "{metrics}"
    );
    assert!(
        metrics.contains("holesight_http_request_duration_seconds_bucket{route=\"POST /v1/inspections\""),
        "{metrics}"
    );
}

fn export_replays_the_same_numbers(fx: &Fixture) {
    // Export reads the live service's database read-only, beside it.
    let export = fx.dir.join("export");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_holesight"))
        .args(["export", "--feature", "PH001", "--database"])
        .arg(&fx.db.arg)
        .arg(&export)
        .current_dir(common::root())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report = holesight::replay::Replayer::open(&export).unwrap().replay(&Default::default(), &|_| {});
    assert_eq!(report.captures.len(), 7);
    let stored = page(fx, "feature=PH001&limit=100");
    for item in stored["items"].as_array().unwrap() {
        let id = format!("PH001-{}", item["id"]);
        let replayed = report.captures.iter().find(|c| c.id == id).unwrap();
        assert_eq!(replayed.outcome.ok, item["verdict"] != "error", "{id}");
        if let Some(c) = replayed.outcome.center_mm {
            let s: Vec<f64> = item["measurement"]["center_in_base_mm"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            assert!(common::dist_um(c, [s[0], s[1], s[2]]) < 1e-6, "{id}: replay equals the service");
        }
    }
}

fn restart_keeps_everything(fx: Fixture) {
    let before = fx.client.get("/v1/inspections?limit=1000").body;
    let one = fx.client.get(&format!("/v1/inspections/{}", fx.ids[3])).body;
    fx.client.server.stop();
    if let Some(file) = &fx.db.file {
        assert!(!file.with_extension("db-wal").exists(), "a clean stop closes the database (no WAL left behind)");
    }
    let client = start(&fx.dir, &fx.db);
    assert_eq!(client.get("/v1/inspections?limit=1000").body, before);
    assert_eq!(client.get(&format!("/v1/inspections/{}", fx.ids[3])).body, one);
    let c1 = &fx.ds.dataset.captures[1];
    let (l1, e1) = images(&fx.ds, c1);
    let retry = client.post(&[("laser", &l1), ("led", &e1), ("meta", &meta(c1, "req-1", "S-001"))], CELL);
    assert_eq!(retry.json()["id"].as_i64(), Some(fx.ids[1]), "idempotency survives a restart");
}

/// A PNG declaring `w` x `h` with a few bytes of pixel data (a decompression bomb's header).
fn png_with_size(w: u32, h: u32) -> Vec<u8> {
    let mut ihdr = w.to_be_bytes().to_vec();
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[8, 0, 0, 0, 0]);
    let mut png = common::PNG_SIGNATURE.to_vec();
    png.extend(common::png_chunk(b"IHDR", &ihdr));
    png.extend(common::png_chunk(b"IDAT", &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01]));
    png.extend(common::png_chunk(b"IEND", &[]));
    png
}

/// Sends the start of a request and stops; returns what the server answered until it closed
/// the connection (`None`: not within `wait`) and how long that took.
fn send_and_stall(client: &Client, start: &[u8], wait: std::time::Duration) -> (Option<Vec<u8>>, std::time::Duration) {
    use std::io::{Read, Write};
    let mut stream = std::net::TcpStream::connect(&client.server.addr).unwrap();
    stream.set_read_timeout(Some(wait)).unwrap();
    stream.write_all(start).unwrap();
    let started = std::time::Instant::now();
    let mut answer = Vec::new();
    let closed = stream.read_to_end(&mut answer).is_ok();
    (closed.then_some(answer), started.elapsed())
}

#[test]
fn a_connection_that_stops_in_its_headers_is_closed() {
    let dir = common::temp_dir("slowloris");
    let client = Client::start(&dir, dir.join("h.db"), "");
    let start = b"POST /v1/inspections HTTP/1.1\r\nHost: x\r\nContent-Ty";
    let (answer, waited) = send_and_stall(&client, start, std::time::Duration::from_secs(60));
    assert!(answer.is_some(), "the connection was not closed within 60 s");
    let limit = holesight::api::HEADER_READ_TIMEOUT;
    assert!(waited >= limit / 2 && waited < limit * 2, "closed after {waited:?} (limit {limit:?})");
    assert_eq!(client.get("/healthz").status, 200);
    client.server.stop();
}

#[test]
fn a_client_that_stalls_its_body_gets_408_not_a_503() {
    let dir = common::temp_dir("stalled-body");
    let client = Client::start(&dir, dir.join("h.db"), "request_timeout_s = 1.0\n");
    let head = "POST /v1/inspections HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer cell-secret\r\n\
                Content-Type: multipart/form-data; boundary=b\r\nContent-Length: 100000\r\n\r\n--b\r\n";
    let (answer, waited) = send_and_stall(&client, head.as_bytes(), std::time::Duration::from_secs(20));
    let answer = answer.expect("answered and closed within 20 s");
    let text = String::from_utf8_lossy(&answer);
    assert!(text.starts_with("HTTP/1.1 408"), "{text}");
    assert!(text.contains("\"kind\":\"request_timeout\""), "{text}");
    assert!(waited < std::time::Duration::from_secs(10), "answered after {waited:?}");
    assert_eq!(client.get("/healthz").status, 200);
    client.server.stop();
}

#[test]
fn a_file_that_is_not_a_database_is_refused_at_start_up_and_left_as_it_was() {
    let dir = common::temp_dir("not-a-database");
    let db = dir.join("h.db");
    let garbage: Vec<u8> = (0..10_000u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8).collect();
    std::fs::write(&db, &garbage).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_holesight"))
        .args(["serve", "--bind", "127.0.0.1:0", "--database"])
        .arg(&db)
        .current_dir(common::root())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains(&format!("database {} is not a readable SQLite database", db.display())), "{stderr}");
    assert_eq!(std::fs::read(&db).unwrap(), garbage, "the file is left as it was");
}

#[test]
fn a_database_of_a_newer_schema_is_refused_at_start_up() {
    let dir = common::temp_dir("newer-schema");
    let db = dir.join("h.db");
    let config = config_file(&dir, "");
    Server::start(&config, &db).stop();
    // Pretend a newer holesight migrated this file.
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", db.display())).await.unwrap();
        sqlx::query("INSERT INTO _sqlx_migrations (version, description, success, checksum, execution_time) VALUES (99, 'future', 1, x'00', 0)")
            .execute(&pool)
            .await
            .unwrap();
        pool.close().await;
    });
    refused_as_newer(&config, &db.display().to_string(), 6);
}

#[test]
fn a_postgres_database_of_a_newer_schema_is_refused_at_start_up() {
    let Some(cluster) = common::postgres::cluster() else { return };
    let dir = common::temp_dir("newer-schema-pg");
    let url = cluster.database("newer");
    let config = config_file(&dir, "");
    Server::start(&config, &url).stop();
    cluster.psql(
        &url,
        "INSERT INTO _sqlx_migrations (version, description, success, checksum, execution_time) \
         VALUES (99, 'future', true, '\\x00', 0)",
    );
    refused_as_newer(&config, &url, 2);
}

/// `serve` on a database a newer holesight migrated exits 2, naming both versions.
fn refused_as_newer(config: &Path, database: &str, known: i64) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_holesight"))
        .args(["serve", "--bind", "127.0.0.1:0", "--config"])
        .arg(config)
        .arg("--database")
        .arg(database)
        .current_dir(common::root())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains(&format!("has schema version 99, newer than this build knows ({known})")), "{stderr}");
}

#[test]
fn without_tokens_the_server_refuses_a_non_loopback_address() {
    let dir = common::temp_dir("no-tokens");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_holesight"))
        .args(["serve", "--bind", "0.0.0.0:0", "--database"])
        .arg(dir.join("h.db"))
        .current_dir(common::root())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("refusing to bind 0.0.0.0:0"));
}
