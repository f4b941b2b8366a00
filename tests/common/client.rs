//! A client of the real server that checks every response against `openapi.yaml`.

use super::http::{Response, Server, config_file, multipart};
use std::path::Path;

/// The cell controller's token.
pub const CELL: &str = "Bearer cell-secret";
/// A quality engineer's.
pub const VIEWER: &str = "Bearer viewer-secret";
/// An administrator's.
pub const ADMIN: &str = "Bearer admin-secret";

/// A client of the real server that validates every response against `openapi.yaml`.
pub struct Client {
    /// The server.
    pub server: Server,
    spec: serde_json::Value,
}

impl Client {
    /// Starts the server with the cell, viewer and admin tokens, two workers and `extra`
    /// configuration lines.
    pub fn start(dir: &Path, db: impl AsRef<std::ffi::OsStr>, extra: &str) -> Client {
        Client { server: Server::start(&Self::config(dir, extra), db), spec: super::openapi::spec() }
    }

    /// As [`Client::start`], with the server's log written to `log`.
    pub fn start_logged(dir: &Path, db: impl AsRef<std::ffi::OsStr>, extra: &str, log: &Path) -> Client {
        Client { server: Server::start_logged(&Self::config(dir, extra), db, log), spec: super::openapi::spec() }
    }

    fn config(dir: &Path, extra: &str) -> std::path::PathBuf {
        config_file(
            dir,
            &format!(
                r#"max_body_mib = 4
workers = 2
tokens = [
  {{ token = "cell-secret", role = "cell", name = "cell A" }},
  {{ token = "viewer-secret", role = "viewer", name = "quality" }},
  {{ token = "admin-secret", role = "admin", name = "admin" }},
]
{extra}"#
            ),
        )
    }

    /// Sends a request; panics when the response does not fit the spec.
    pub fn call(
        &self,
        method: &str,
        path: &str,
        token: Option<&str>,
        content_type: Option<&str>,
        body: &[u8],
    ) -> Response {
        let mut headers = Vec::new();
        if let Some(t) = token {
            headers.push(("Authorization", t));
        }
        if let Some(c) = content_type {
            headers.push(("Content-Type", c));
        }
        let r = self.server.request(method, path, &headers, body);
        let errors = super::openapi::check_response(
            &self.spec,
            method,
            path,
            r.status,
            r.header("content-type").unwrap_or(""),
            &r.body,
        );
        assert!(errors.is_empty(), "{method} {path} -> {} {}: {errors:#?}", r.status, r.text());
        r
    }

    /// A GET with the viewer token.
    pub fn get(&self, path: &str) -> Response {
        self.call("GET", path, Some(VIEWER), None, &[])
    }

    /// A multipart POST of an inspection.
    pub fn post(&self, parts: &[(&str, &[u8])], token: &str) -> Response {
        let (ct, body) = multipart(parts);
        self.call("POST", "/v1/inspections", Some(token), Some(&ct), &body)
    }
}
