//! The HTTP service for cell controllers and quality engineers (axum). The only place that
//! knows HTTP: routes, request and response types, and [`ApiError`], which decides every
//! status in one `match`. Measurement runs off the async runtime in a bounded pool.

pub mod config;
pub mod handlers;
mod metrics;
pub mod stats;

use crate::calib::SensorCalibration;
use crate::plan::FeaturePlan;
use crate::robot::Robot;
use crate::store::Store;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use config::{Config, Role};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// The lock one (cell, request_id) holds while its request is in flight.
pub type InflightLock = Arc<tokio::sync::Mutex<()>>;

/// Everything a request needs, shared.
pub struct AppState {
    /// Settings.
    pub config: Config,
    /// The sensor calibration.
    pub calib: SensorCalibration,
    /// The robot.
    pub robot: Robot,
    /// The feature plan.
    pub plan: FeaturePlan,
    /// The history.
    pub store: Store,
    /// Hash of the calibration files (sensor and URDF), as stored.
    pub calibration_hash: String,
    /// Measurements running at once.
    pub pool: Arc<tokio::sync::Semaphore>,
    /// Requests in flight by (cell, request_id), so that a duplicate waits for the first.
    pub inflight: Mutex<HashMap<(String, String), InflightLock>>,
    /// Counters for `/metrics`.
    pub metrics: metrics::Metrics,
}

/// The software version written into every record.
pub const SOFTWARE_VERSION: &str = concat!("holesight ", env!("CARGO_PKG_VERSION"));

/// What can go wrong with a request; the status is decided here only.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// No or an unknown token.
    #[error("{0}")]
    Unauthorized(String),
    /// The token's role may not do this.
    #[error("{0}")]
    Forbidden(String),
    /// The request is malformed or invalid; nothing was stored.
    #[error("{detail}")]
    BadRequest {
        /// A stable kind (`missing_part`, `bad_json`, `image_decode`, `unknown_feature`, `bad_pose`, …).
        kind: &'static str,
        /// What was wrong.
        detail: String,
    },
    /// The body is larger than allowed.
    #[error("{0}")]
    TooLarge(String),
    /// No such resource.
    #[error("{0}")]
    NotFound(String),
    /// The same (cell, request_id) with other content.
    #[error("{0}")]
    Conflict(String),
    /// The measurement pool is full.
    #[error("all {0} measurement workers are busy; retry shortly")]
    Busy(usize),
    /// The request took too long.
    #[error("the request took longer than {0} s")]
    Timeout(f64),
    /// Anything else: logged, and answered as "internal error".
    #[error("internal error")]
    Internal(String),
}

impl From<crate::store::StoreError> for ApiError {
    fn from(e: crate::store::StoreError) -> Self {
        match e {
            crate::store::StoreError::Conflict => {
                ApiError::Conflict("an inspection with this cell and request_id exists".into())
            }
            other => ApiError::Internal(other.to_string()),
        }
    }
}

/// An RFC 9457 problem document.
pub fn problem(status: StatusCode, title: &str, detail: &str, extra: serde_json::Value) -> Response {
    let mut body = serde_json::json!({
        "type": "about:blank",
        "title": title,
        "status": status.as_u16(),
        "detail": detail,
    });
    if let (Some(b), serde_json::Value::Object(e)) = (body.as_object_mut(), extra) {
        b.extend(e);
    }
    let mut response = (status, body.to_string()).into_response();
    response.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("application/problem+json"));
    response
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let detail = self.to_string();
        let (status, title, kind) = match &self {
            ApiError::Unauthorized(_) => (StatusCode::UNAUTHORIZED, "unauthorized", "unauthorized"),
            ApiError::Forbidden(_) => (StatusCode::FORBIDDEN, "forbidden", "forbidden"),
            ApiError::BadRequest { kind, .. } => (StatusCode::BAD_REQUEST, "bad request", *kind),
            ApiError::TooLarge(_) => (StatusCode::PAYLOAD_TOO_LARGE, "payload too large", "too_large"),
            ApiError::NotFound(_) => (StatusCode::NOT_FOUND, "not found", "not_found"),
            ApiError::Conflict(_) => (StatusCode::CONFLICT, "conflict", "conflict"),
            ApiError::Busy(_) => (StatusCode::SERVICE_UNAVAILABLE, "busy", "busy"),
            ApiError::Timeout(_) => (StatusCode::SERVICE_UNAVAILABLE, "timeout", "timeout"),
            ApiError::Internal(message) => {
                tracing::error!(error = %message, "internal error");
                (StatusCode::INTERNAL_SERVER_ERROR, "internal error", "internal")
            }
        };
        let mut response = problem(status, title, &detail, serde_json::json!({ "kind": kind }));
        if matches!(self, ApiError::Busy(_) | ApiError::Timeout(_)) {
            response.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
        }
        if matches!(self, ApiError::Unauthorized(_)) {
            response.headers_mut().insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        response
    }
}

impl AppState {
    /// Checks the bearer token for a role; with no tokens configured, everything is allowed
    /// (the server then binds only to loopback).
    ///
    /// # Errors
    /// 401 without a known token, 403 when its role may not.
    pub fn authorize(&self, headers: &HeaderMap, need: Role) -> Result<(), ApiError> {
        if self.config.tokens.is_empty() {
            return Ok(());
        }
        let given = headers
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "))
            .ok_or_else(|| ApiError::Unauthorized("missing bearer token (Authorization: Bearer …)".into()))?;
        let token = self
            .config
            .tokens
            .iter()
            .find(|t| t.token == given)
            .ok_or_else(|| ApiError::Unauthorized("unknown bearer token".into()))?;
        let ok = token.role == Role::Admin || token.role == need;
        if ok {
            Ok(())
        } else {
            Err(ApiError::Forbidden(format!("a {:?} token may not do this", token.role).to_lowercase()))
        }
    }
}

pub use handlers::{CSV_COLUMNS, router};
