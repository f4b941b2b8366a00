//! Routes and handlers: parsing HTTP into application calls and mapping their answers.

use super::stats::{Capability, MeanStd, capability, mean_std};
use super::{ApiError, AppState, bad, problem};
use crate::app::process::Characteristic;
use crate::app::{BadRequestKind, ImageKind, InspectError, InspectionRequest};
use crate::inspect::Verdict;
use crate::settings::Role;
use crate::store::{Filter, Numbers, StoredAligned, StoredInspection, TimeWindow};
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
    let limit = state.max_body_bytes;
    Router::new()
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .route("/v1/features", get(features))
        .route("/v1/alignments", get(alignments))
        .route("/v1/features/{id}/stats", get(feature_stats))
        .route("/v1/features/{id}/spc", get(super::spc::feature_spc))
        .route(
            "/v1/features/{id}/baseline",
            get(super::spc::get_baseline).put(super::spc::put_baseline).delete(super::spc::delete_baseline),
        )
        .route("/v1/alerts", get(super::spc::alerts))
        .route("/v1/inspections", post(post_inspection).get(list_inspections))
        .route("/v1/inspections/{id}", get(get_inspection))
        .route("/v1/inspections/{id}/images/{which}", get(get_image))
        .merge(super::ui::routes())
        .fallback(|| async { ApiError::from(InspectError::NotFound("no such route".into())) })
        .method_not_allowed_fallback(|method: axum::http::Method| async move {
            ApiError::MethodNotAllowed(format!("{method} is not allowed on this route"))
        })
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
    match state.inspector.ready().await {
        Ok(()) => {
            let (database, images) = state.inspector.storage();
            Json(serde_json::json!({
                "status": "ready",
                "features": state.inspector.plan().features.len(),
                "database": database,
                "images": images,
            }))
            .into_response()
        }
        Err(e) => {
            tracing::warn!(error = %e, "not ready");
            let mut response = problem(
                StatusCode::SERVICE_UNAVAILABLE,
                "not ready",
                &e.to_string(),
                serde_json::json!({"kind": "not_ready"}),
            );
            let after = HeaderValue::from(crate::app::STORAGE_FAULT_HOLD.as_secs());
            response.headers_mut().insert(axum::http::header::RETRY_AFTER, after);
            response
        }
    }
}

async fn metrics(State(state): State<Arc<AppState>>) -> Response {
    let mut r = state.metrics.render().into_response();
    r.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("text/plain; version=0.0.4"));
    r
}

async fn features(State(state): State<Arc<AppState>>, headers: HeaderMap) -> Result<Response, ApiError> {
    state.authorize(&headers, Role::Viewer)?;
    let plan = state.inspector.plan();
    Ok(Json(serde_json::json!({"name": plan.name, "parts": plan.parts, "features": plan.features})).into_response())
}

/// Query of the alignments.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct AlignmentQuery {
    part_serial: Option<String>,
    part: Option<String>,
}

async fn alignments(
    State(state): State<Arc<AppState>>,
    headers: HeaderMap,
    query: Result<Query<AlignmentQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Response, ApiError> {
    state.authorize(&headers, Role::Viewer)?;
    let Query(q) = query.map_err(|e| bad_query(e.body_text()))?;
    let serial = q.part_serial.filter(|s| !s.trim().is_empty()).ok_or_else(|| bad_query("part_serial is required"))?;
    let found = state.inspector.alignments(&serial, q.part.as_deref()).await?;
    Ok(Json(serde_json::json!({"part_serial": serial, "alignments": found})).into_response())
}

fn multipart_error(e: axum::extract::multipart::MultipartError) -> ApiError {
    if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
        ApiError::TooLarge(format!("request body larger than allowed: {}", e.body_text()))
    } else {
        bad(BadRequestKind::Multipart, format!("multipart/form-data: {}", e.body_text()))
    }
}

/// The answer to an inspection: 201 with the body, or 422 with a problem document naming the
/// stage and reason and the stored inspection's id.
fn inspection_response(verdict: Verdict, body: &str) -> Result<Response, ApiError> {
    if verdict == Verdict::Error {
        let inspection: serde_json::Value =
            serde_json::from_str(body).map_err(|e| InspectError::Internal(format!("stored body is not JSON: {e}")))?;
        let e = &inspection["error"];
        let (stage, message) = (e["stage"].as_str().unwrap_or("?"), e["message"].as_str().unwrap_or("?"));
        let extra = serde_json::json!({
            "stage": e["stage"], "kind": e["kind"], "inspection_id": inspection["id"], "inspection": inspection,
        });
        return Ok(problem(
            StatusCode::UNPROCESSABLE_ENTITY,
            "capture not measured",
            &format!("{stage}: {message}"),
            extra,
        ));
    }
    let mut r = (StatusCode::CREATED, body.to_string()).into_response();
    r.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
    Ok(r)
}

async fn post_inspection(
    State(state): State<Arc<AppState>>,
    headers: HeaderMap,
    multipart: Result<Multipart, axum::extract::multipart::MultipartRejection>,
) -> Result<Response, ApiError> {
    state.authorize(&headers, Role::Cell)?;
    let limit = state.inspector.request_timeout();
    let _admitted = match state.inspector.admit() {
        Ok(permit) => permit,
        Err(busy) => {
            // Read and drop the body (bounded by the body limit and the time limit) rather than
            // close on a client still sending: it then gets the 503, not a reset connection.
            let _ = tokio::time::timeout(limit, drain(multipart)).await;
            return Err(busy.into());
        }
    };
    let request = tokio::time::timeout(limit, read_parts(multipart)).await.map_err(|_| {
        ApiError::BodyTimeout(format!("the request body did not arrive within {} s", limit.as_secs_f64()))
    })??;
    let inspection = state.inspector.submit(request).await?;
    if !inspection.replayed {
        state.metrics.outcome(inspection.verdict.name());
    }
    inspection_response(inspection.verdict, &inspection.body_json)
}

/// Reads a multipart body to its end, keeping nothing.
async fn drain(multipart: Result<Multipart, axum::extract::multipart::MultipartRejection>) {
    let Ok(mut multipart) = multipart else { return };
    while let Ok(Some(mut field)) = multipart.next_field().await {
        while let Ok(Some(_)) = field.chunk().await {}
    }
}

/// The parts `laser`, `led` and `meta`, each exactly once.
async fn read_parts(
    multipart: Result<Multipart, axum::extract::multipart::MultipartRejection>,
) -> Result<InspectionRequest, ApiError> {
    let mut multipart = multipart.map_err(|e| {
        bad(BadRequestKind::Multipart, format!("expected multipart/form-data with parts laser, led and meta: {e}"))
    })?;
    let mut parts: [(&str, Option<bytes::Bytes>); 3] = [("laser", None), ("led", None), ("meta", None)];
    while let Some(field) = multipart.next_field().await.map_err(multipart_error)? {
        let name = field.name().unwrap_or("").to_string();
        let bytes = field.bytes().await.map_err(multipart_error)?;
        let Some(slot) = parts.iter_mut().find(|(n, _)| *n == name) else {
            return Err(bad(BadRequestKind::UnknownPart, format!("unknown part {name:?} (laser, led, meta)")));
        };
        if slot.1.replace(bytes).is_some() {
            return Err(bad(BadRequestKind::DuplicatePart, format!("the {name} part is given twice")));
        }
    }
    let [laser, led, meta] = parts.map(|(name, bytes)| {
        bytes.ok_or_else(|| bad(BadRequestKind::MissingPart, format!("the {name} part is missing")))
    });
    Ok(InspectionRequest { laser: laser?, led: led?, meta_json: meta? })
}

/// The history's query, as the API and the pages take it: the filters (a blank field, as a
/// form sends it, is no filter), the cursor, and the API's page size and format.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct HistoryQuery {
    pub(crate) feature: Option<String>,
    pub(crate) part_serial: Option<String>,
    pub(crate) cell: Option<String>,
    pub(crate) verdict: Option<String>,
    pub(crate) since: Option<String>,
    pub(crate) until: Option<String>,
    pub(crate) cursor: Option<i64>,
    pub(crate) limit: Option<i64>,
    pub(crate) format: Option<String>,
}

impl HistoryQuery {
    /// A field's value, trimmed; blank is none.
    pub(crate) fn given(v: &Option<String>) -> Option<String> {
        v.as_ref().map(|s| s.trim().to_string()).filter(|s| !s.is_empty())
    }

    /// The store's filter of these fields and the cursor.
    ///
    /// # Errors
    /// A bad query naming a verdict or time that does not parse.
    pub(crate) fn filter(&self) -> Result<Filter, ApiError> {
        let verdict = Self::given(&self.verdict)
            .map(|v| v.parse::<Verdict>().map_err(|e| bad_query(format!("verdict={e}"))))
            .transpose()?;
        Ok(Filter {
            feature: Self::given(&self.feature),
            part_serial: Self::given(&self.part_serial),
            cell: Self::given(&self.cell),
            verdict,
            window: window(Self::given(&self.since).as_deref(), Self::given(&self.until).as_deref())?,
            before_id: self.cursor,
        })
    }
}

pub(super) fn bad_query(detail: impl Into<String>) -> ApiError {
    bad(BadRequestKind::BadQuery, detail)
}

pub(super) fn window(since: Option<&str>, until: Option<&str>) -> Result<TimeWindow, ApiError> {
    TimeWindow::parse(since, until).map_err(|(name, e)| bad_query(format!("{name} {e}")))
}

/// The CSV columns, in order (units in the names).
pub const CSV_COLUMNS: [&str; 30] = [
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
    "u_center_inplane_um",
    "u_center_along_normal_um",
    "u_diameter_um",
    "u_normal_deg",
    "calibration_hash",
    "spc",
    "alignment_id",
    "aligned_verdict",
    "aligned_dev_x_mm",
    "aligned_dev_y_mm",
    "aligned_dev_normal_mm",
    "aligned_true_position_mm",
    "aligned_normal_dev_deg",
];

/// The measurement's standard uncertainties as stored in its answer, in the base frame of the
/// other columns (`measurement.uncertainty.in_base`, with the pose's share, where the robot
/// states one; the sensor's totals otherwise): four CSV fields, empty for a refusal or an
/// answer stored before uncertainties were stated.
fn uncertainty_fields(response_json: &str) -> [String; 4] {
    let value: serde_json::Value = serde_json::from_str(response_json).unwrap_or_default();
    let u = crate::app::body::stated_uncertainty(&value["measurement"]);
    ["center_inplane_um", "center_along_normal_um", "diameter_um", "normal_deg"]
        .map(|k| u[k].as_f64().map(|v| format!("{v:.6}")).unwrap_or_default())
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) { format!("\"{}\"", s.replace('"', "\"\"")) } else { s.to_string() }
}

/// The rows as CSV; `flags` are the process-control flags of each inspection (the `spc`
/// column: the run rules it is involved in and the shifts that start at it), `aligned` the
/// judgements of aligned features in their part's aligned frame (the `aligned_` columns,
/// empty where there is none).
pub(super) fn to_csv(
    rows: &[StoredInspection],
    flags: &BTreeMap<i64, String>,
    aligned: &BTreeMap<i64, StoredAligned>,
) -> String {
    let mut out = CSV_COLUMNS.join(",") + "\r\n";
    for r in rows {
        let num =
            |f: fn(&Numbers) -> f64| r.record.numbers.as_ref().map(|n| format!("{:.6}", f(n))).unwrap_or_default();
        let mut fields = vec![
            r.id.to_string(),
            r.record.created_at.to_stored(),
            csv_field(&r.record.key.cell),
            csv_field(&r.record.key.request_id),
            csv_field(r.record.part_serial.as_deref().unwrap_or("")),
            csv_field(&r.record.feature),
            r.record.verdict.name().to_string(),
        ];
        fields.extend(Numbers::COLUMNS.map(|(_, f)| num(f)));
        fields.extend(uncertainty_fields(&r.response_json));
        fields.push(r.record.calibration_hash.clone());
        fields.push(csv_field(flags.get(&r.id).map_or("", String::as_str)));
        match aligned.get(&r.id) {
            Some(a) => {
                let n = &a.row.numbers;
                fields.extend([a.alignment_id.to_string(), a.row.verdict.name().to_string()]);
                fields.extend(
                    [n.dev_x_mm, n.dev_y_mm, n.dev_normal_mm, n.true_position_mm, n.normal_dev_deg]
                        .map(|v| format!("{v:.6}")),
                );
            }
            None => fields.extend(std::iter::repeat_n(String::new(), 7)),
        }
        out += &(fields.join(",") + "\r\n");
    }
    out
}

pub(super) fn with_type(body: impl IntoResponse, content_type: &'static str) -> Response {
    let mut r = body.into_response();
    r.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    r
}

async fn list_inspections(
    State(state): State<Arc<AppState>>,
    headers: HeaderMap,
    query: Result<Query<HistoryQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Response, ApiError> {
    state.authorize(&headers, Role::Viewer)?;
    let Query(q) = query.map_err(|e| bad_query(e.body_text()))?;
    let filter = q.filter()?;
    let limit = q.limit.unwrap_or(50);
    if !(1..=1000).contains(&limit) {
        return Err(bad_query(format!("limit={limit} is not within 1..=1000")));
    }
    if let Some(f) = q.format.as_deref().filter(|f| *f != "csv" && *f != "json") {
        return Err(bad_query(format!("format={f:?} is not csv or json")));
    }
    let rows = state.inspector.history(&filter, limit + 1).await?;
    let more = rows.len() as i64 > limit;
    let rows = &rows[..rows.len().min(limit as usize)];
    let csv = q.format.as_deref() == Some("csv")
        || headers.get(header::ACCEPT).and_then(|v| v.to_str().ok()).is_some_and(|a| a.contains("text/csv"));
    if csv {
        let flags = state.inspector.spc_flags(rows).await?;
        let aligned = state.inspector.aligned(rows).await?;
        return Ok(with_type(to_csv(rows, &flags, &aligned), "text/csv; charset=utf-8"));
    }
    // The stored bodies as they are: every row of the page, none re-encoded.
    let next = match rows.last() {
        Some(r) if more => r.id.to_string(),
        _ => "null".into(),
    };
    let items = state.inspector.served(rows).await?;
    Ok(with_type(format!("{{\"items\":[{}],\"next_cursor\":{next}}}", items.join(",")), "application/json"))
}

/// An inspection id: canonical decimal digits only (`+1` or `01` are not ids).
pub(super) fn parse_id(id: &str) -> Result<i64, ApiError> {
    let not_found = || ApiError::Inspect(InspectError::NotFound(format!("no inspection {id:?}")));
    let n = id.parse::<i64>().map_err(|_| not_found())?;
    if n.to_string() == id { Ok(n) } else { Err(not_found()) }
}

async fn get_inspection(
    State(state): State<Arc<AppState>>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    state.authorize(&headers, Role::Viewer)?;
    let row = state.inspector.inspection(parse_id(&id)?).await?;
    let body = state.inspector.served(std::slice::from_ref(&row)).await?.pop().unwrap_or(row.response_json);
    Ok(with_type(body, "application/json"))
}

async fn get_image(
    State(state): State<Arc<AppState>>,
    headers: HeaderMap,
    Path((id, which)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    state.authorize(&headers, Role::Viewer)?;
    let id = parse_id(&id)?;
    let which = match which.as_str() {
        "laser" => ImageKind::Laser,
        "led" => ImageKind::Led,
        "overlay" => ImageKind::Overlay,
        other => return Err(InspectError::NotFound(format!("no image {other:?} (laser, led, overlay)")).into()),
    };
    let bytes = state.inspector.image(id, which).await?;
    // The images are served as they were received: PNG or TIFF, told by their signature.
    let kind = if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        "image/png"
    } else if bytes.starts_with(b"II*\0") || bytes.starts_with(b"MM\0*") {
        "image/tiff"
    } else {
        "application/octet-stream"
    };
    Ok(with_type(bytes, kind))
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
    let Query(q) = query.map_err(|e| bad_query(e.body_text()))?;
    let window = window(q.since.as_deref(), q.until.as_deref())?;
    let (feature, rows, counts) = state.inspector.feature_rows(&id, &window).await?;
    let col = |c: Characteristic| rows.iter().map(|r| c.value(&r.numbers)).collect::<Vec<f64>>();
    let deviations: BTreeMap<&str, Option<MeanStd>> =
        Characteristic::ALL.iter().map(|&c| (c.name(), mean_std(&col(c)))).collect();
    // Pp/Ppk of the characteristics with an upper limit in every plan, against the limits the
    // process control uses (`Characteristic::spec`).
    let caps: Option<BTreeMap<&str, Capability>> = feature.tolerance.as_ref().map(|t| {
        [Characteristic::DiameterDev, Characteristic::DevX, Characteristic::DevY, Characteristic::TruePosition]
            .iter()
            .filter_map(|&c| {
                let spec = c.spec(t);
                spec.upper.map(|upper| (c.name(), capability(&col(c), spec.lower, upper)))
            })
            .collect()
    });
    let chart: Vec<ChartPoint> = rows
        .iter()
        .map(|r| (r, &r.numbers))
        .map(|(r, n)| ChartPoint {
            id: r.inspection_id,
            created_at: r.created_at.to_stored(),
            part_serial: r.part_serial.clone(),
            dev_x_mm: n.dev_x_mm,
            dev_y_mm: n.dev_y_mm,
            true_position_mm: n.true_position_mm,
            diameter_dev_mm: n.diameter_dev_mm,
            normal_dev_deg: n.normal_dev_deg,
        })
        .collect();
    Ok(Json(serde_json::json!({
        "feature": id,
        "since": window.since.map(|t| t.to_stored()),
        "until": window.until.map(|t| t.to_stored()),
        "count": counts.total(),
        "pass": counts.pass,
        "fail": counts.fail,
        "error": counts.error,
        "n": rows.len(),
        "min_n": super::stats::MIN_N,
        "sigma": "overall sample standard deviation (n - 1) of the last valid inspection per part_serial and feature: the indices are Pp / Ppk",
        "deviations": deviations,
        "capability": caps,
        "values": chart,
    }))
    .into_response())
}
