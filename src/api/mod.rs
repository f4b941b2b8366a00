//! The HTTP service for cell controllers and quality engineers (axum). The only place that
//! knows HTTP: routes, request and response types, and [`ApiError`], which decides every
//! status in one `match`. Measurement runs off the async runtime in a bounded pool.

pub mod handlers;
mod metrics;
mod spc;
pub mod stats;
mod ui;

use crate::app::{InspectError, Inspector};
use crate::settings::{Role, Token};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use std::sync::Arc;

/// Everything a request needs, shared.
pub struct AppState {
    /// The application.
    pub inspector: Arc<Inspector>,
    /// Bearer tokens; none: open (the server then binds only to loopback).
    pub tokens: Vec<Token>,
    /// Largest request body, bytes.
    pub max_body_bytes: usize,
    /// Counters for `/metrics`.
    pub metrics: metrics::Metrics,
}

/// What can go wrong with a request; the status is decided here only.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// No or an unknown token.
    #[error("{0}")]
    Unauthorized(String),
    /// The token's role may not do this.
    #[error("{0}")]
    Forbidden(String),
    /// The route exists, not with this method.
    #[error("{0}")]
    MethodNotAllowed(String),
    /// The body is larger than allowed.
    #[error("{0}")]
    TooLarge(String),
    /// The client did not send its body within the time limit (the client stalled, not the
    /// service: 408, not 503).
    #[error("{0}")]
    BodyTimeout(String),
    /// What the application refused or failed at.
    #[error(transparent)]
    Inspect(#[from] InspectError),
}

/// A bad request (nothing stored).
pub fn bad(kind: crate::app::BadRequestKind, detail: impl Into<String>) -> ApiError {
    ApiError::Inspect(InspectError::bad(kind, detail))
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
            ApiError::MethodNotAllowed(_) => {
                (StatusCode::METHOD_NOT_ALLOWED, "method not allowed", "method_not_allowed")
            }
            ApiError::TooLarge(_) => (StatusCode::PAYLOAD_TOO_LARGE, "payload too large", "too_large"),
            ApiError::BodyTimeout(_) => (StatusCode::REQUEST_TIMEOUT, "request timeout", "request_timeout"),
            ApiError::Inspect(e) => match e {
                InspectError::BadRequest { kind, .. } => (StatusCode::BAD_REQUEST, "bad request", kind.name()),
                InspectError::NotFound(_) => (StatusCode::NOT_FOUND, "not found", "not_found"),
                InspectError::Conflict(_) => (StatusCode::CONFLICT, "conflict", "conflict"),
                InspectError::Busy { .. } => (StatusCode::SERVICE_UNAVAILABLE, "busy", "busy"),
                InspectError::Timeout { .. } => (StatusCode::SERVICE_UNAVAILABLE, "timeout", "timeout"),
                InspectError::Unavailable(_) => {
                    tracing::warn!(error = %e, "storage unavailable");
                    (StatusCode::SERVICE_UNAVAILABLE, "storage unavailable", "storage_unavailable")
                }
                InspectError::Storage(_) | InspectError::Internal(_) => {
                    tracing::error!(error = %e, "internal error");
                    return problem(
                        StatusCode::INTERNAL_SERVER_ERROR,
                        "internal error",
                        "internal error",
                        serde_json::json!({"kind": "internal"}),
                    );
                }
            },
        };
        let mut response = problem(status, title, &detail, serde_json::json!({ "kind": kind }));
        if status == StatusCode::SERVICE_UNAVAILABLE {
            // A busy pool frees within a measurement; a storage fault is held for as long.
            let after = if matches!(self, ApiError::Inspect(InspectError::Unavailable(_))) {
                HeaderValue::from(crate::app::STORAGE_FAULT_HOLD.as_secs())
            } else {
                HeaderValue::from_static("1")
            };
            response.headers_mut().insert(header::RETRY_AFTER, after);
        }
        if status == StatusCode::UNAUTHORIZED {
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
        self.authorized(headers, need).map(|_| ())
    }

    /// As [`AppState::authorize`], and says who: the token's name (its role when it has
    /// none), or `loopback` when no tokens are configured.
    ///
    /// # Errors
    /// As [`AppState::authorize`].
    pub fn authorized(&self, headers: &HeaderMap, need: Role) -> Result<String, ApiError> {
        if self.tokens.is_empty() {
            return Ok("loopback".into());
        }
        let given = headers
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "))
            .ok_or_else(|| ApiError::Unauthorized("missing bearer token (Authorization: Bearer …)".into()))?;
        let token = self
            .tokens
            .iter()
            .find(|t| t.token == given)
            .ok_or_else(|| ApiError::Unauthorized("unknown bearer token".into()))?;
        let ok = token.role == Role::Admin || token.role == need;
        if ok {
            Ok(if token.name.is_empty() { format!("{:?}", token.role).to_lowercase() } else { token.name.clone() })
        } else {
            Err(ApiError::Forbidden(format!("a {:?} token may not do this", token.role).to_lowercase()))
        }
    }
}

pub use handlers::{CSV_COLUMNS, router};

/// How long a client may take to send a request's headers: a connection that sends part of
/// them and stops (slowloris) is closed then, instead of being held forever.
pub const HEADER_READ_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);

/// The read buffer of a connection, and so the most a request's head may take (hyper's
/// default is about 400 KB): a larger head is refused with 431 instead of being buffered.
pub const MAX_HEADER_BYTES: usize = 64 * 1024;

/// Serves the API on a bound listener until `shutdown` completes, then finishes the requests
/// in flight. HTTP/1.1 through hyper, with [`HEADER_READ_TIMEOUT`] on every request's headers
/// (axum's own `serve` sets no timer, so hyper's header timeout never fires there).
///
/// # Errors
/// None today: a failed accept is logged and the loop goes on.
pub async fn serve(
    listener: tokio::net::TcpListener,
    state: Arc<AppState>,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    use hyper_util::rt::{TokioIo, TokioTimer};
    let app = router(state);
    let mut http = hyper::server::conn::http1::Builder::new();
    http.timer(TokioTimer::new()).header_read_timeout(HEADER_READ_TIMEOUT).max_buf_size(MAX_HEADER_BYTES);
    let graceful = hyper_util::server::graceful::GracefulShutdown::new();
    let mut shutdown = std::pin::pin!(shutdown);
    loop {
        let stream = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok((stream, _)) => stream,
                Err(e) => {
                    // Out of file descriptors and the like: wait a little rather than spin.
                    tracing::warn!(error = %e, "accept failed");
                    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                    continue;
                }
            },
            () = &mut shutdown => break,
        };
        let service = hyper_util::service::TowerToHyperService::new(app.clone());
        let connection = graceful.watch(http.serve_connection(TokioIo::new(stream), service));
        tokio::spawn(async move {
            if let Err(e) = connection.await {
                tracing::debug!(error = %e, "connection ended");
            }
        });
    }
    graceful.shutdown().await;
    Ok(())
}
