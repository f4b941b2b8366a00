//! Routes and handlers.

use super::config::Role;
use super::stats::{Capability, MeanStd, capability, mean_std};
use super::{ApiError, AppState, SOFTWARE_VERSION, problem};
use crate::inspect::{Check, Deviations, Verdict, deviations, judge};
use crate::measure::record::{MeasurementRecord, record_of};
use crate::measure::{MeasureError, MeasureOptions, measure};
use crate::robot::{FlangePose, RobotPose};
use crate::store::{Filter, InspectionRecord, Numbers, StoredInspection, sha256_hex};
use crate::vision::{Gray, ImageRole};
use axum::extract::{DefaultBodyLimit, Multipart, Path, Query, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Instant;

/// The router of the service.
pub fn router(state: Arc<AppState>) -> Router {
    let limit = state.config.max_body_mib * 1024 * 1024;
    Router::new()
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .route("/v1/features", get(features))
        .route("/v1/features/{id}/stats", get(feature_stats))
        .route("/v1/inspections", post(post_inspection).get(list_inspections))
        .route("/v1/inspections/{id}", get(get_inspection))
        .route("/v1/inspections/{id}/images/{which}", get(get_image))
        .fallback(|| async { ApiError::NotFound("no such route".into()) })
        .layer(axum::middleware::from_fn_with_state(state.clone(), count_request))
        .layer(DefaultBodyLimit::max(limit))
        .with_state(state)
}

/// Counts every request in the metrics, by method and route template, with its status and
/// duration.
async fn count_request(
    State(state): State<Arc<AppState>>,
    request: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let started = Instant::now();
    let route = match request.extensions().get::<axum::extract::MatchedPath>() {
        Some(p) => format!("{} {}", request.method(), p.as_str()),
        None => format!("{} (unmatched)", request.method()),
    };
    let response = next.run(request).await;
    state.metrics.request(&route, response.status().as_u16(), started.elapsed().as_secs_f64());
    response
}

async fn healthz() -> Json<serde_json::Value> {
    Json(serde_json::json!({"status": "ok"}))
}

async fn readyz(State(state): State<Arc<AppState>>) -> Response {
    if state.store.ready().await {
        Json(serde_json::json!({"status": "ready", "features": state.plan.features.len()})).into_response()
    } else {
        problem(
            StatusCode::SERVICE_UNAVAILABLE,
            "not ready",
            "the database does not answer",
            serde_json::json!({"kind": "not_ready"}),
        )
    }
}

async fn metrics(State(state): State<Arc<AppState>>) -> Response {
    let mut r = state.metrics.render().into_response();
    r.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("text/plain; version=0.0.4"));
    r
}

async fn features(State(state): State<Arc<AppState>>, headers: HeaderMap) -> Result<Response, ApiError> {
    state.authorize(&headers, Role::Viewer)?;
    Ok(Json(serde_json::json!({"name": state.plan.name, "features": state.plan.features})).into_response())
}

/// The `meta` part of an inspection request.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct Meta {
    request_id: String,
    #[serde(default = "default_cell")]
    cell: String,
    #[serde(default)]
    part_serial: Option<String>,
    feature: String,
    #[serde(default)]
    joints: Option<BTreeMap<String, f64>>,
    #[serde(default)]
    joints_deg: Option<BTreeMap<String, f64>>,
    #[serde(default)]
    flange_pose: Option<FlangePose>,
}

fn default_cell() -> String {
    "default".into()
}

/// A stored inspection as the API shows it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct InspectionBody {
    /// Id.
    pub id: i64,
    /// When it was received, RFC 3339 UTC.
    pub created_at: String,
    /// The client's request id.
    pub request_id: String,
    /// Cell.
    pub cell: String,
    /// Part serial.
    pub part_serial: Option<String>,
    /// Feature id.
    pub feature: String,
    /// Overall verdict.
    pub verdict: Verdict,
    /// The measurement object (null when nothing was measured).
    pub measurement: Option<MeasurementRecord>,
    /// Deviations from nominal (null when nothing was measured).
    pub deviations: Option<Deviations>,
    /// The verdict per tolerance.
    pub checks: Vec<Check>,
    /// Why nothing was measured.
    pub error: Option<MeasureError>,
    /// Hash of the calibration it was measured with.
    pub calibration_hash: String,
    /// `robust` or `paper`.
    pub method: String,
    /// Software version.
    pub software_version: String,
}

fn bad(kind: &'static str, detail: impl Into<String>) -> ApiError {
    ApiError::BadRequest { kind, detail: detail.into() }
}

fn multipart_error(e: axum::extract::multipart::MultipartError) -> ApiError {
    if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
        ApiError::TooLarge(format!("request body larger than allowed: {}", e.body_text()))
    } else {
        bad("multipart", format!("multipart/form-data: {}", e.body_text()))
    }
}

/// The answer to an inspection: 201 with the body, or 422 with a problem document naming the
/// stage and reason and the stored inspection's id.
fn inspection_response(status: u16, body: &str) -> Response {
    let status = StatusCode::from_u16(status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
    if status == StatusCode::UNPROCESSABLE_ENTITY {
        let inspection: serde_json::Value = serde_json::from_str(body).unwrap_or_default();
        let e = &inspection["error"];
        let detail = e["message"].as_str().unwrap_or("not measured").to_string();
        let extra = serde_json::json!({
            "stage": e["stage"], "kind": e["kind"], "inspection_id": inspection["id"], "inspection": inspection,
        });
        return problem(
            status,
            "capture not measured",
            &format!("{}: {detail}", e["stage"].as_str().unwrap_or("")),
            extra,
        );
    }
    let mut r = (status, body.to_string()).into_response();
    r.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
    r
}

async fn post_inspection(
    State(state): State<Arc<AppState>>,
    headers: HeaderMap,
    multipart: Result<Multipart, axum::extract::multipart::MultipartRejection>,
) -> Response {
    let timeout = std::time::Duration::from_secs_f64(state.config.request_timeout_s);
    let result = match tokio::time::timeout(timeout, inspect(state.clone(), headers, multipart)).await {
        Ok(r) => r,
        Err(_) => Err(ApiError::Timeout(state.config.request_timeout_s)),
    };
    result.unwrap_or_else(IntoResponse::into_response)
}

async fn inspect(
    state: Arc<AppState>,
    headers: HeaderMap,
    multipart: Result<Multipart, axum::extract::multipart::MultipartRejection>,
) -> Result<Response, ApiError> {
    state.authorize(&headers, Role::Cell)?;
    let mut multipart = multipart
        .map_err(|e| bad("multipart", format!("expected multipart/form-data with parts laser, led and meta: {e}")))?;
    let (mut laser, mut led, mut meta_bytes) = (None, None, None);
    while let Some(field) = multipart.next_field().await.map_err(multipart_error)? {
        let name = field.name().unwrap_or("").to_string();
        let bytes = field.bytes().await.map_err(multipart_error)?;
        match name.as_str() {
            "laser" => laser = Some(bytes),
            "led" => led = Some(bytes),
            "meta" => meta_bytes = Some(bytes),
            other => return Err(bad("unknown_part", format!("unknown part {other:?} (laser, led, meta)"))),
        }
    }
    let missing = |what: &str| bad("missing_part", format!("the {what} part is missing"));
    let laser = laser.ok_or_else(|| missing("laser"))?;
    let led = led.ok_or_else(|| missing("led"))?;
    let meta_bytes = meta_bytes.ok_or_else(|| missing("meta"))?;
    let meta: Meta = serde_json::from_slice(&meta_bytes).map_err(|e| bad("bad_json", format!("meta: {e}")))?;
    if meta.request_id.trim().is_empty() {
        return Err(bad("bad_json", "meta: request_id must not be empty"));
    }
    let feature = state
        .plan
        .feature(&meta.feature)
        .cloned()
        .ok_or_else(|| bad("unknown_feature", format!("meta: unknown feature {:?}", meta.feature)))?;
    let pose = match (&meta.joints, &meta.joints_deg, &meta.flange_pose) {
        (Some(j), None, None) => RobotPose::Joints(j.clone()),
        (None, Some(j), None) => RobotPose::JointsDeg(j.clone()),
        (None, None, Some(f)) => RobotPose::FlangePose(f.clone()),
        _ => return Err(bad("bad_pose", "meta: give exactly one of joints, joints_deg, flange_pose")),
    };
    let frames = state.robot.frames(&pose).map_err(|e| bad("bad_pose", format!("meta: {e}")))?;
    let content_hash = sha256_hex(&[
        sha256_hex(&[&laser]).as_bytes(),
        sha256_hex(&[&led]).as_bytes(),
        sha256_hex(&[&meta_bytes]).as_bytes(),
    ]);

    // Idempotency: one request per (cell, request_id) at a time; a retry gets the original.
    let key = (meta.cell.clone(), meta.request_id.clone());
    let lock = {
        let mut map = state.inflight.lock().map_err(|_| ApiError::Internal("in-flight map poisoned".into()))?;
        map.entry(key.clone()).or_default().clone()
    };
    let _guard = lock.lock().await;
    let state = &state;
    let outcome = async {
        if let Some(existing) = state.store.by_key(&meta.cell, &meta.request_id).await? {
            return if existing.record.content_hash == content_hash {
                Ok(inspection_response(existing.record.http_status, &existing.response_json))
            } else {
                Err(ApiError::Conflict(format!(
                    "request_id {:?} of cell {:?} was used for other content (inspection {})",
                    meta.request_id, meta.cell, existing.id
                )))
            };
        }
        let permit = Arc::clone(&state.pool).try_acquire_owned().map_err(|_| ApiError::Busy(state.config.workers))?;
        // Decode and measure off the async runtime.
        let job_state = Arc::clone(state);
        let (laser_b, led_b) = (laser.clone(), led.clone());
        let expected = {
            let sensor_from_base = frames.base_from_sensor.inverse();
            let c = sensor_from_base * feature.center_in_base();
            state.calib.camera.project(&c)
        };
        let options = MeasureOptions {
            expected_px: expected,
            nominal_diameter_mm: Some(feature.diameter_mm),
            gates: state.config.gates,
            ..MeasureOptions::default()
        };
        let measured = tokio::task::spawn_blocking(move || {
            let _permit = permit;
            let t = Instant::now();
            let max = job_state.config.max_image_pixels;
            let cam = &job_state.calib.camera;
            let decode = |bytes: &[u8], role| {
                let g = Gray::decode(bytes, role, max)?;
                g.check_size(role, cam.width, cam.height)?;
                Ok::<_, crate::vision::ImageError>(g)
            };
            let laser = decode(&laser_b, ImageRole::Laser)?;
            let led = decode(&led_b, ImageRole::Led)?;
            let decode_ms = t.elapsed().as_secs_f64() * 1000.0;
            Ok::<_, crate::vision::ImageError>(measure(&job_state.calib, &laser, &led, &options).map(|m| record_of(&m, Some(&frames), decode_ms)))
        })
        .await
        .map_err(|e| ApiError::Internal(format!("measurement task: {e}")))?
        .map_err(|e| bad(if matches!(e, crate::vision::ImageError::TooLarge { .. }) { "image_too_large" } else { "image_decode" }, e.to_string()))?;

        // Keep the images (content-addressed), then the record.
        let (laser_sha, led_sha) = (sha256_hex(&[&laser]), sha256_hex(&[&led]));
        state.store.put_image(&laser_sha, &laser)?;
        state.store.put_image(&led_sha, &led)?;
        let tolerance = feature.tolerance.clone();
        let (verdict, measurement, devs, checks, error, numbers) = match measured {
            Ok(record) => {
                let (Some(c), Some(n)) = (record.center_in_base_mm, record.normal_in_base) else {
                    return Err(ApiError::Internal("measurement without base frame".into()));
                };
                let dev = deviations(&feature, c, n, record.diameter_mm);
                let (checks, verdict) = match &tolerance {
                    Some(t) => judge(&dev, t),
                    None => (Vec::new(), Verdict::Pass),
                };
                let numbers = Numbers {
                    center_base_mm: c,
                    diameter_mm: record.diameter_mm,
                    dev_x_mm: dev.dx_mm,
                    dev_y_mm: dev.dy_mm,
                    dev_normal_mm: dev.dn_mm,
                    true_position_mm: dev.true_position_mm,
                    diameter_dev_mm: dev.diameter_mm,
                    normal_dev_deg: dev.normal_deg,
                };
                (verdict, Some(record), Some(dev), checks, None, Some(numbers))
            }
            Err(e) => (Verdict::Error, None, None, Vec::new(), Some(e), None),
        };
        let status: u16 = if verdict == Verdict::Error { 422 } else { 201 };
        let created_at = crate::time::format_ms(crate::time::now_ms());
        let new = InspectionRecord {
            cell: meta.cell.clone(),
            request_id: meta.request_id.clone(),
            content_hash: content_hash.clone(),
            created_at: created_at.clone(),
            feature: feature.id.clone(),
            part_serial: meta.part_serial.clone(),
            verdict: verdict.name().into(),
            http_status: status,
            meta_json: String::from_utf8_lossy(&meta_bytes).into_owned(),
            calibration_hash: state.calibration_hash.clone(),
            tolerances_json: tolerance.as_ref().and_then(|t| serde_json::to_string(t).ok()),
            method: "robust".into(),
            software_version: SOFTWARE_VERSION.into(),
            laser_sha256: laser_sha,
            led_sha256: led_sha,
            numbers,
        };
        let body = InspectionBody {
            id: 0,
            created_at,
            request_id: meta.request_id.clone(),
            cell: meta.cell.clone(),
            part_serial: meta.part_serial.clone(),
            feature: feature.id.clone(),
            verdict,
            measurement,
            deviations: devs,
            checks,
            error,
            calibration_hash: state.calibration_hash.clone(),
            method: "robust".into(),
            software_version: SOFTWARE_VERSION.into(),
        };
        let (_, json) = state
            .store
            .insert(&new, |id| serde_json::to_string(&InspectionBody { id, ..body.clone() }).unwrap_or_default())
            .await?;
        state.metrics.outcome(verdict.name());
        tracing::info!(cell = %meta.cell, request_id = %meta.request_id, feature = %feature.id, verdict = verdict.name(), "inspection stored");
        Ok(inspection_response(status, &json))
    }
    .await;
    drop(_guard);
    if let Ok(mut map) = state.inflight.lock() {
        if Arc::strong_count(&lock) <= 2 {
            map.remove(&key);
        }
    }
    outcome
}

/// Query of the history.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ListQuery {
    feature: Option<String>,
    part_serial: Option<String>,
    cell: Option<String>,
    verdict: Option<String>,
    since: Option<String>,
    until: Option<String>,
    limit: Option<i64>,
    cursor: Option<i64>,
    format: Option<String>,
}

fn canonical_time(name: &str, v: &Option<String>) -> Result<Option<String>, ApiError> {
    crate::time::canonical(name, v.as_deref()).map_err(|m| bad("bad_query", m))
}

/// The CSV columns, in order (units in the names).
pub const CSV_COLUMNS: [&str; 18] = [
    "id",
    "created_at_utc",
    "cell",
    "request_id",
    "part_serial",
    "feature",
    "verdict",
    "center_x_base_mm",
    "center_y_base_mm",
    "center_z_base_mm",
    "diameter_mm",
    "dev_x_mm",
    "dev_y_mm",
    "dev_normal_mm",
    "true_position_mm",
    "diameter_dev_mm",
    "normal_dev_deg",
    "calibration_hash",
];

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) { format!("\"{}\"", s.replace('"', "\"\"")) } else { s.to_string() }
}

fn to_csv(rows: &[StoredInspection]) -> String {
    let mut out = CSV_COLUMNS.join(",") + "\r\n";
    for r in rows {
        let num =
            |f: fn(&Numbers) -> f64| r.record.numbers.as_ref().map(|n| format!("{:.6}", f(n))).unwrap_or_default();
        let fields = [
            r.id.to_string(),
            r.record.created_at.clone(),
            csv_field(&r.record.cell),
            csv_field(&r.record.request_id),
            csv_field(r.record.part_serial.as_deref().unwrap_or("")),
            csv_field(&r.record.feature),
            r.record.verdict.clone(),
            num(|n| n.center_base_mm[0]),
            num(|n| n.center_base_mm[1]),
            num(|n| n.center_base_mm[2]),
            num(|n| n.diameter_mm),
            num(|n| n.dev_x_mm),
            num(|n| n.dev_y_mm),
            num(|n| n.dev_normal_mm),
            num(|n| n.true_position_mm),
            num(|n| n.diameter_dev_mm),
            num(|n| n.normal_dev_deg),
            r.record.calibration_hash.clone(),
        ];
        out += &(fields.join(",") + "\r\n");
    }
    out
}

async fn list_inspections(
    State(state): State<Arc<AppState>>,
    headers: HeaderMap,
    query: Result<Query<ListQuery>, axum::extract::rejection::QueryRejection>,
) -> Response {
    let result = async {
        state.authorize(&headers, Role::Viewer)?;
        let Query(q) = query.map_err(|e| bad("bad_query", e.body_text()))?;
        if let Some(v) = &q.verdict {
            if !["pass", "fail", "error"].contains(&v.as_str()) {
                return Err(bad("bad_query", format!("verdict={v:?} is not pass, fail or error")));
            }
        }
        let limit = q.limit.unwrap_or(50);
        if !(1..=1000).contains(&limit) {
            return Err(bad("bad_query", format!("limit={limit} is not within 1..=1000")));
        }
        let filter = Filter {
            feature: q.feature.clone(),
            part_serial: q.part_serial.clone(),
            cell: q.cell.clone(),
            verdict: q.verdict.clone(),
            since: canonical_time("since", &q.since)?,
            until: canonical_time("until", &q.until)?,
            before_id: q.cursor,
        };
        let rows = state.store.list(&filter, limit + 1).await?;
        let more = rows.len() as i64 > limit;
        let rows = &rows[..rows.len().min(limit as usize)];
        let csv = q.format.as_deref() == Some("csv")
            || headers.get(header::ACCEPT).and_then(|v| v.to_str().ok()).is_some_and(|a| a.contains("text/csv"));
        if let Some(f) = q.format.as_deref().filter(|f| *f != "csv" && *f != "json") {
            return Err(bad("bad_query", format!("format={f:?} is not csv or json")));
        }
        if csv {
            let mut r = to_csv(rows).into_response();
            r.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("text/csv; charset=utf-8"));
            return Ok(r);
        }
        let items: Vec<serde_json::Value> =
            rows.iter().filter_map(|r| serde_json::from_str(&r.response_json).ok()).collect();
        let next = if more { rows.last().map(|r| r.id) } else { None };
        Ok(Json(serde_json::json!({"items": items, "next_cursor": next})).into_response())
    }
    .await;
    result.unwrap_or_else(IntoResponse::into_response)
}

fn parse_id(id: &str) -> Result<i64, ApiError> {
    id.parse::<i64>().map_err(|_| ApiError::NotFound(format!("no inspection {id:?}")))
}

async fn get_inspection(
    State(state): State<Arc<AppState>>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    state.authorize(&headers, Role::Viewer)?;
    let id = parse_id(&id)?;
    let row = state.store.get(id).await?.ok_or_else(|| ApiError::NotFound(format!("no inspection {id}")))?;
    let mut r = row.response_json.into_response();
    r.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
    Ok(r)
}

async fn get_image(
    State(state): State<Arc<AppState>>,
    headers: HeaderMap,
    Path((id, which)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    state.authorize(&headers, Role::Viewer)?;
    let id = parse_id(&id)?;
    let row = state.store.get(id).await?.ok_or_else(|| ApiError::NotFound(format!("no inspection {id}")))?;
    let gone = || ApiError::NotFound(format!("the images of inspection {id} are no longer kept"));
    let bytes = match which.as_str() {
        "laser" => state.store.image(&row.record.laser_sha256).ok_or_else(gone)?,
        "led" => state.store.image(&row.record.led_sha256).ok_or_else(gone)?,
        "overlay" => {
            let laser = state.store.image(&row.record.laser_sha256).ok_or_else(gone)?;
            let led = state.store.image(&row.record.led_sha256).ok_or_else(gone)?;
            let job = state.clone();
            tokio::task::spawn_blocking(move || -> Result<Vec<u8>, ApiError> {
                let max = job.config.max_image_pixels;
                let l = Gray::decode(&laser, ImageRole::Laser, max).map_err(|e| ApiError::Internal(e.to_string()))?;
                let e = Gray::decode(&led, ImageRole::Led, max).map_err(|e| ApiError::Internal(e.to_string()))?;
                let m = measure(&job.calib, &l, &e, &MeasureOptions::default())
                    .map_err(|e| ApiError::NotFound(format!("no overlay: the capture was not measured ({e})")))?;
                Ok(crate::measure::overlay::draw_measurement(&l, &e, &m).to_png())
            })
            .await
            .map_err(|e| ApiError::Internal(e.to_string()))??
        }
        other => return Err(ApiError::NotFound(format!("no image {other:?} (laser, led, overlay)"))),
    };
    // The images are served as they were received: PNG or TIFF, told by their signature.
    let kind = if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        "image/png"
    } else if bytes.starts_with(b"II*\0") || bytes.starts_with(b"MM\0*") {
        "image/tiff"
    } else {
        "application/octet-stream"
    };
    let mut r = bytes.into_response();
    r.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static(kind));
    Ok(r)
}

/// Query of the statistics.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct StatsQuery {
    since: Option<String>,
    until: Option<String>,
}

/// One value of a control chart.
#[derive(Debug, Serialize)]
struct ChartPoint {
    id: i64,
    created_at: String,
    part_serial: Option<String>,
    dev_x_mm: f64,
    dev_y_mm: f64,
    true_position_mm: f64,
    diameter_dev_mm: f64,
    normal_dev_deg: f64,
}

async fn feature_stats(
    State(state): State<Arc<AppState>>,
    headers: HeaderMap,
    Path(id): Path<String>,
    query: Result<Query<StatsQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Response, ApiError> {
    state.authorize(&headers, Role::Viewer)?;
    let Query(q) = query.map_err(|e| bad("bad_query", e.body_text()))?;
    let feature = state.plan.feature(&id).cloned().ok_or_else(|| ApiError::NotFound(format!("no feature {id:?}")))?;
    let (since, until) = (canonical_time("since", &q.since)?, canonical_time("until", &q.until)?);
    let (rows, counts) = state.store.for_stats(&id, since.as_deref(), until.as_deref()).await?;
    let nums: Vec<&Numbers> = rows.iter().filter_map(|r| r.record.numbers.as_ref()).collect();
    let col = |f: fn(&Numbers) -> f64| nums.iter().map(|n| f(n)).collect::<Vec<f64>>();
    let (dx, dy, tp, dd, dn, na) = (
        col(|n| n.dev_x_mm),
        col(|n| n.dev_y_mm),
        col(|n| n.true_position_mm),
        col(|n| n.diameter_dev_mm),
        col(|n| n.dev_normal_mm),
        col(|n| n.normal_dev_deg),
    );
    let tol = feature.tolerance.clone();
    let caps: Option<BTreeMap<&str, Capability>> = tol.as_ref().map(|t| {
        BTreeMap::from([
            ("diameter_dev_mm", capability(&dd, Some(-t.diameter_mm), t.diameter_mm)),
            ("dev_x_mm", capability(&dx, Some(-t.position_mm / 2.0), t.position_mm / 2.0)),
            ("dev_y_mm", capability(&dy, Some(-t.position_mm / 2.0), t.position_mm / 2.0)),
            ("true_position_mm", capability(&tp, None, t.position_mm)),
        ])
    });
    let ms = |v: &[f64]| -> Option<MeanStd> { mean_std(v) };
    let chart: Vec<ChartPoint> = rows
        .iter()
        .filter_map(|r| {
            r.record.numbers.map(|n| ChartPoint {
                id: r.id,
                created_at: r.record.created_at.clone(),
                part_serial: r.record.part_serial.clone(),
                dev_x_mm: n.dev_x_mm,
                dev_y_mm: n.dev_y_mm,
                true_position_mm: n.true_position_mm,
                diameter_dev_mm: n.diameter_dev_mm,
                normal_dev_deg: n.normal_dev_deg,
            })
        })
        .collect();
    Ok(Json(serde_json::json!({
        "feature": id,
        "since": since,
        "until": until,
        "count": counts.iter().sum::<i64>(),
        "pass": counts[0],
        "fail": counts[1],
        "error": counts[2],
        "n": nums.len(),
        "min_n": super::stats::MIN_N,
        "sigma": "overall sample standard deviation (n - 1) of the last valid inspection per part_serial and feature: the indices are Pp / Ppk",
        "deviations": {
            "dev_x_mm": ms(&dx), "dev_y_mm": ms(&dy), "dev_normal_mm": ms(&dn),
            "true_position_mm": ms(&tp), "diameter_dev_mm": ms(&dd), "normal_dev_deg": ms(&na),
        },
        "capability": caps,
        "values": chart,
    }))
    .into_response())
}
