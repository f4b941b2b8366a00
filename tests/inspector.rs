//! The application layer in process: the router called with `tower::ServiceExt::oneshot`, a
//! real SQLite file and image folder, rendered captures, and a measurement seam that holds a
//! measurement in flight until the test lets it go. What the service promises under
//! concurrency (the pool, the time limit, duplicates in flight, the image files) is tested
//! here deterministically.

mod common;

use axum::body::Body;
use axum::http::{Request, StatusCode};
use holesight::app::{CaptureMeasurer, Inspector, InspectorParts, Limits, MeasureJob, Pipeline};
use holesight::measure::record::Captured;
use holesight::measure::{MeasureError, QualityGates};
use holesight::plan::FeaturePlan;
use holesight::robot::Robot;
use holesight::store::sqlite::{OpenMode, SqliteStore};
use holesight::store::{ImageStore, Images, InspectionStore, StoredCalibration};
use http_body_util::BodyExt;
use serde_json::{Value, json};
use std::num::NonZeroUsize;
use std::path::PathBuf;
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;
use tower::ServiceExt;

fn captures() -> &'static common::captures::Captures {
    common::captures::ph001()
}

/// A measurer that holds every measurement until released.
#[derive(Default)]
struct Held {
    state: Mutex<(bool, usize)>,
    changed: Condvar,
}

impl Held {
    fn release(&self) {
        self.state.lock().unwrap().0 = true;
        self.changed.notify_all();
    }

    fn entered(&self) -> usize {
        self.state.lock().unwrap().1
    }

    /// Waits (bounded) until `n` measurements have started.
    async fn until_entered(&self, n: usize) {
        for _ in 0..2000 {
            if self.entered() >= n {
                return;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        panic!("{n} measurements did not start");
    }
}

impl CaptureMeasurer for Held {
    fn measure(&self, job: &MeasureJob<'_>) -> Result<Captured, MeasureError> {
        let mut s = self.state.lock().unwrap();
        s.1 += 1;
        self.changed.notify_all();
        while !s.0 {
            s = self.changed.wait(s).unwrap();
        }
        drop(s);
        Pipeline.measure(job)
    }
}

struct Setup {
    workers: usize,
    timeout: Duration,
    gates: QualityGates,
    measurer: Arc<dyn CaptureMeasurer>,
}

impl Default for Setup {
    fn default() -> Self {
        Self {
            workers: 2,
            timeout: Duration::from_secs(30),
            gates: QualityGates::default(),
            measurer: Arc::new(Pipeline),
        }
    }
}

struct App {
    router: axum::Router,
    inspector: Arc<Inspector>,
    store: Arc<SqliteStore>,
    images_dir: PathBuf,
}

async fn app(name: &str, setup: Setup) -> App {
    // Rendered before any test's clock starts (the tests below wait for measurements to begin).
    let _ = captures();
    let root = common::root();
    let dir = common::temp_dir(&format!("inspector-{name}"));
    let store = Arc::new(SqliteStore::open(&dir.join("h.db"), OpenMode::Migrate).await.unwrap());
    let calibration = StoredCalibration {
        sensor_toml: std::fs::read_to_string(root.join("calib/sensor.toml")).unwrap(),
        urdf: std::fs::read_to_string(root.join("calib/robot.urdf")).unwrap(),
    };
    store.put_calibration("cal", &calibration).await.unwrap();
    let images_dir = dir.join("images");
    let parts = InspectorParts {
        calib: common::calib("sensor.toml"),
        robot: Robot::load(&root.join("calib/robot.urdf"), "base_link", "sensor_optical_frame", "tool0").unwrap(),
        plan: FeaturePlan::load(&root.join("calib/features.toml")).unwrap(),
        calibration_hash: "cal".into(),
        store: store.clone(),
        images: Images::Folder(ImageStore::open(&images_dir).unwrap()),
        limits: Limits {
            workers: NonZeroUsize::new(setup.workers).unwrap(),
            request_timeout: setup.timeout,
            max_image_pixels: 4 * 1300 * 1030,
        },
        gates: setup.gates,
    };
    let inspector = Arc::new(Inspector::with_measurer(parts, setup.measurer));
    let state = holesight::api::AppState {
        inspector: inspector.clone(),
        tokens: Vec::new(),
        max_body_bytes: 32 << 20,
        metrics: Default::default(),
    };
    App { router: holesight::api::router(Arc::new(state)), inspector, store, images_dir }
}

struct Answer {
    status: StatusCode,
    retry_after: Option<String>,
    body: Vec<u8>,
}

impl Answer {
    fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&self.body)))
    }
}

async fn call(router: &axum::Router, request: Request<Body>) -> Answer {
    let response = router.clone().oneshot(request).await.unwrap();
    let status = response.status();
    let retry_after = response.headers().get("retry-after").map(|v| v.to_str().unwrap().to_string());
    let body = response.into_body().collect().await.unwrap().to_bytes().to_vec();
    Answer { status, retry_after, body }
}

fn meta(request_id: &str, capture: usize) -> Vec<u8> {
    let c = captures();
    json!({"request_id": request_id, "cell": "c1", "part_serial": "S1", "feature": "PH001", "joints": c.joints[capture]})
        .to_string()
        .into_bytes()
}

fn post_parts(parts: &[(&str, &[u8])]) -> Request<Body> {
    let (content_type, body) = common::http::multipart(parts);
    Request::post("/v1/inspections").header("content-type", content_type).body(Body::from(body)).unwrap()
}

fn post(request_id: &str, capture: usize) -> Request<Body> {
    let c = captures();
    post_parts(&[("laser", &c.laser[capture]), ("led", &c.led[capture]), ("meta", &meta(request_id, capture))])
}

fn get(path: &str) -> Request<Body> {
    Request::get(path).body(Body::empty()).unwrap()
}

async fn stored(app: &App) -> usize {
    app.store.list(&Default::default(), 1000).await.unwrap().len()
}

/// Pixels of an overlay PNG drawn in colour (the images themselves are grey).
fn coloured_pixels(png: &[u8]) -> usize {
    let rgb = image::load_from_memory(png).unwrap().to_rgb8();
    rgb.pixels().filter(|p| p[0].abs_diff(p[1]) > 40 || p[1].abs_diff(p[2]) > 40).count()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_concurrent_posts_of_the_same_images_with_different_request_ids_both_succeed() {
    // The old image store wrote both to one temporary file named after the process id.
    let app = app("race", Setup::default()).await;
    let (a, b) = tokio::join!(call(&app.router, post("r1", 0)), call(&app.router, post("r2", 0)));
    assert_eq!(
        (a.status, b.status),
        (StatusCode::CREATED, StatusCode::CREATED),
        "{}",
        String::from_utf8_lossy(&b.body)
    );
    assert_eq!(stored(&app).await, 2);
    let files: usize = std::fs::read_dir(&app.images_dir)
        .unwrap()
        .map(|d| std::fs::read_dir(d.unwrap().path()).unwrap().count())
        .sum();
    assert_eq!(files, 2, "two images, stored once each, no temporary file left");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_pool_answers_503_with_retry_after_at_once_and_reads_go_on() {
    let held = Arc::new(Held::default());
    let app = app("busy", Setup { workers: 1, measurer: held.clone(), ..Setup::default() }).await;
    let first = tokio::spawn({
        let router = app.router.clone();
        async move { call(&router, post("r1", 0)).await }
    });
    held.until_entered(1).await;
    let busy = call(&app.router, post("r2", 1)).await;
    assert_eq!(busy.status, StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(busy.retry_after.as_deref(), Some("1"));
    assert_eq!(busy.json()["kind"], "busy");
    assert_eq!(call(&app.router, get("/healthz")).await.status, StatusCode::OK);
    assert_eq!(call(&app.router, get("/v1/inspections")).await.status, StatusCode::OK);
    held.release();
    assert_eq!(first.await.unwrap().status, StatusCode::CREATED);
    assert_eq!(stored(&app).await, 1, "the refused request stored nothing");
    assert_eq!(app.inspector.in_flight(), 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_workers_measure_one_per_core_at_once_and_the_others_wait_their_turn() {
    let cores = std::thread::available_parallelism().map_or(1, NonZeroUsize::get);
    let held = Arc::new(Held::default());
    let app = app("cores", Setup { workers: cores + 1, measurer: held.clone(), ..Setup::default() }).await;
    let posts: Vec<_> = (0..=cores)
        .map(|k| {
            let router = app.router.clone();
            tokio::spawn(async move { call(&router, post(&format!("core-{k}"), k % common::captures::POSES)).await })
        })
        .collect();
    held.until_entered(cores).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(held.entered(), cores, "one measurement per core computes at once; the one beyond waits, not refused");
    held.release();
    for p in posts {
        let answer = p.await.unwrap();
        assert_eq!(answer.status, StatusCode::CREATED, "{}", String::from_utf8_lossy(&answer.body));
    }
    assert_eq!(held.entered(), cores + 1);
    assert_eq!(stored(&app).await, cores + 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn beyond_two_requests_per_worker_a_request_is_refused_before_its_body_is_read() {
    let held = Arc::new(Held::default());
    let app = app("admission", Setup { workers: 1, measurer: held.clone(), ..Setup::default() }).await;
    // Two admitted: r1 measuring, and its duplicate waiting for it.
    let admitted: Vec<_> = (0..2)
        .map(|_| {
            let router = app.router.clone();
            tokio::spawn(async move { call(&router, post("r1", 0)).await })
        })
        .collect();
    held.until_entered(1).await;
    for _ in 0..2000 {
        if app.inspector.admitted() == 2 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    assert_eq!(app.inspector.admitted(), 2, "both admitted");
    // A body without its led part would be a 400 once read: the 503 says it was not.
    let c = captures();
    let refused = call(&app.router, post_parts(&[("laser", &c.laser[1]), ("meta", &meta("r2", 1))])).await;
    assert_eq!(refused.status, StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!((refused.json()["kind"].as_str(), refused.retry_after.as_deref()), (Some("busy"), Some("1")));
    held.release();
    for a in admitted {
        assert_eq!(a.await.unwrap().status, StatusCode::CREATED);
    }
    assert_eq!(stored(&app).await, 1);
    // Admission is free again: the malformed body is now read and refused for what it is.
    let read = call(&app.router, post_parts(&[("laser", &c.laser[1]), ("meta", &meta("r2", 1))])).await;
    assert_eq!((read.status, read.json()["kind"].as_str()), (StatusCode::BAD_REQUEST, Some("missing_part")));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_request_over_its_time_limit_answers_503_timeout_and_frees_its_key() {
    let held = Arc::new(Held::default());
    let setup = Setup { timeout: Duration::from_secs(3), measurer: held.clone(), ..Setup::default() };
    let app = app("timeout", setup).await;
    let late = call(&app.router, post("r1", 0)).await;
    assert_eq!(late.status, StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!((late.json()["kind"].as_str(), late.retry_after.as_deref()), (Some("timeout"), Some("1")));
    assert_eq!(app.inspector.in_flight(), 0, "the old handler leaked the in-flight entry of a timed-out request");
    assert_eq!(stored(&app).await, 0);
    // The retry with the same request id is measured and stored once.
    held.release();
    let retry = call(&app.router, post("r1", 0)).await;
    assert_eq!(retry.status, StatusCode::CREATED);
    assert_eq!(stored(&app).await, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_duplicate_in_flight_waits_for_the_first_and_answers_the_same() {
    let held = Arc::new(Held::default());
    let app = app("duplicate", Setup { measurer: held.clone(), ..Setup::default() }).await;
    let spawn = |request_id: &'static str| {
        let router = app.router.clone();
        tokio::spawn(async move { call(&router, post(request_id, 0)).await })
    };
    let first = spawn("r1");
    held.until_entered(1).await;
    let second = spawn("r1");
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert!(!second.is_finished(), "the duplicate waits");
    assert_eq!(held.entered(), 1, "and is not measured a second time");
    held.release();
    let (a, b) = (first.await.unwrap(), second.await.unwrap());
    assert_eq!((a.status, b.status), (StatusCode::CREATED, StatusCode::CREATED));
    assert_eq!(a.body, b.body, "the same stored answer");
    assert_eq!((held.entered(), stored(&app).await), (1, 1));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn overlays_show_what_was_measured_and_what_a_refused_capture_saw() {
    // An impossible gate refuses a good capture after everything was seen.
    let gates = QualityGates { max_circle_rms_um: 1e-9, ..QualityGates::default() };
    let refusing = app("overlay-refused", Setup { gates, ..Setup::default() }).await;
    let refused = call(&refusing.router, post("r1", 0)).await;
    assert_eq!(refused.status, StatusCode::UNPROCESSABLE_ENTITY);
    let problem = refused.json();
    assert_eq!(
        (problem["stage"].as_str(), problem["kind"].as_str()),
        (Some("quality_gate"), Some("circle_residual_high"))
    );
    assert!(
        problem["inspection"]["error"]["diagnostics"]["rim_points"].as_u64().unwrap() > 100,
        "the 422 body says what was seen"
    );
    let id = problem["inspection_id"].as_i64().unwrap();
    let overlay = call(&refusing.router, get(&format!("/v1/inspections/{id}/images/overlay"))).await;
    assert_eq!(overlay.status, StatusCode::OK, "the old service answered 404 for a refused capture");
    let refused_marks = coloured_pixels(&overlay.body);
    assert!(refused_marks > 500, "laser points and rim drawn: {refused_marks} coloured pixels");

    let app = app("overlay", Setup::default()).await;
    let id = call(&app.router, post("r1", 0)).await.json()["id"].as_i64().unwrap();
    let overlay = call(&app.router, get(&format!("/v1/inspections/{id}/images/overlay"))).await;
    assert_eq!(overlay.status, StatusCode::OK);
    let marks = coloured_pixels(&overlay.body);
    assert!(marks > refused_marks / 2, "fitted rim and centre drawn: {marks} coloured pixels");
    let plain = call(&app.router, get(&format!("/v1/inspections/{id}/images/led"))).await;
    assert_eq!(coloured_pixels(&plain.body), 0, "the images themselves are grey");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn overlays_go_through_the_measurement_pool() {
    let held = Arc::new(Held::default());
    let app = app("overlay-pool", Setup { workers: 1, measurer: held.clone(), ..Setup::default() }).await;
    held.release();
    let id = call(&app.router, post("r1", 0)).await.json()["id"].as_i64().unwrap();
    *held.state.lock().unwrap() = (false, 0);
    let busy_post = tokio::spawn({
        let router = app.router.clone();
        async move { call(&router, post("r2", 1)).await }
    });
    held.until_entered(1).await;
    let overlay = call(&app.router, get(&format!("/v1/inspections/{id}/images/overlay"))).await;
    assert_eq!(overlay.status, StatusCode::SERVICE_UNAVAILABLE, "an overlay is a measurement: it waits its turn");
    held.release();
    assert_eq!(busy_post.await.unwrap().status, StatusCode::CREATED);
}

#[tokio::test]
async fn malformed_requests_are_refused_before_anything_is_stored() {
    let app = app("malformed", Setup::default()).await;
    let c = captures();
    let m = meta("r1", 0);
    let array_meta = br#"["r1", "c1", "S1", "PH001", null, null, null]"#;
    type Case<'a> = (&'a str, Vec<(&'a str, &'a [u8])>, &'a str);
    let cases: Vec<Case> = vec![
        ("meta twice", vec![("laser", &c.laser[0]), ("led", &c.led[0]), ("meta", &m), ("meta", &m)], "duplicate_part"),
        (
            "laser twice",
            vec![("laser", &c.laser[0]), ("laser", &c.laser[0]), ("led", &c.led[0]), ("meta", &m)],
            "duplicate_part",
        ),
        ("meta as an array", vec![("laser", &c.laser[0]), ("led", &c.led[0]), ("meta", array_meta)], "bad_json"),
        (
            "unknown part",
            vec![("laser", &c.laser[0]), ("led", &c.led[0]), ("meta", &m), ("extra", b"x")],
            "unknown_part",
        ),
    ];
    for (what, parts, kind) in cases {
        let r = call(&app.router, post_parts(&parts)).await;
        assert_eq!(r.status, StatusCode::BAD_REQUEST, "{what}");
        assert_eq!(r.json()["kind"], kind, "{what}");
    }
    // Images that do not decode, or not to the calibration's size: the images are stored
    // while the measurement runs, but only once both decoded at the right size.
    let small = holesight::vision::Gray::new(64, 48, 10.0, 255.0).to_png_8bit();
    let cut_led = &c.led[0][..c.led[0].len() / 2];
    for (what, laser, led) in
        [("a small laser image", &small[..], &c.led[0][..]), ("a cut LED image", &c.laser[0][..], cut_led)]
    {
        let r = call(&app.router, post_parts(&[("laser", laser), ("led", led), ("meta", &m)])).await;
        assert_eq!((r.status, r.json()["kind"].as_str()), (StatusCode::BAD_REQUEST, Some("image_decode")), "{what}");
    }
    assert_eq!(stored(&app).await, 0);
    let image_files = std::fs::read_dir(&app.images_dir)
        .unwrap()
        .filter_map(|d| std::fs::read_dir(d.unwrap().path()).ok())
        .map(|d| d.count())
        .sum::<usize>();
    assert_eq!(image_files, 0, "no image file of a refused request");
    // Ids are canonical: `+1` is not inspection 1.
    let id = call(&app.router, post("r1", 0)).await.json()["id"].as_i64().unwrap();
    assert_eq!(call(&app.router, get(&format!("/v1/inspections/{id}"))).await.status, StatusCode::OK);
    for path in [format!("/v1/inspections/+{id}"), format!("/v1/inspections/0{id}"), format!("/v1/inspections/{id}.0")]
    {
        assert_eq!(call(&app.router, get(&path)).await.status, StatusCode::NOT_FOUND, "{path}");
    }
}

#[tokio::test]
async fn every_path_of_openapi_yaml_is_served() {
    let app = app("routes", Setup::default()).await;
    let spec = common::openapi::spec();
    let paths = spec["paths"].as_object().unwrap();
    assert!(paths.len() >= 8, "{paths:?}");
    for (path, methods) in paths {
        let concrete = path.replace("{id}", "1").replace("{which}", "laser").replace("{serial}", "S1");
        for method in methods.as_object().unwrap().keys() {
            let request =
                Request::builder().method(method.to_uppercase().as_str()).uri(&concrete).body(Body::empty()).unwrap();
            let r = call(&app.router, request).await;
            let detail = serde_json::from_slice::<Value>(&r.body).map(|v| v["detail"].clone()).unwrap_or_default();
            let fallback = r.status == StatusCode::NOT_FOUND && detail == "no such route";
            assert!(!fallback && r.status != StatusCode::METHOD_NOT_ALLOWED, "{method} {path}: {}", r.status);
        }
    }
}

#[tokio::test]
async fn export_refuses_an_inspection_it_cannot_read_back_instead_of_dropping_its_pose() {
    use holesight::app::export::{ExportError, export};
    let app = app("export", Setup::default()).await;
    let id = call(&app.router, post("r1", 0)).await.json()["id"].as_i64().unwrap();
    let images = Images::Folder(ImageStore::existing(&app.images_dir).unwrap());
    let links = holesight::robot::LinkNames::default();
    let out = app.images_dir.parent().unwrap().join("export");
    let summary = export(app.store.as_ref(), &images, &Default::default(), &links, &out).await.unwrap();
    assert_eq!(summary.datasets, vec![(out.clone(), 1)]);
    let dataset = holesight::dataset::DatasetDir::open(&out).unwrap();
    assert!(dataset.dataset.captures[0].joints.is_some(), "the pose as sent");
    // The old export turned a meta it could not parse into a capture without a pose.
    let db = app.images_dir.parent().unwrap().join("h.db");
    let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", db.display())).await.unwrap();
    sqlx::query("UPDATE inspections SET meta_json = '{\"request_id\": 1}'").execute(&pool).await.unwrap();
    let err = export(app.store.as_ref(), &images, &Default::default(), &links, &out).await.unwrap_err();
    assert!(matches!(&err, ExportError::Inspection { id: i, .. } if *i == id), "{err}");
}
