//! The web pages for quality engineers and cell operators: server-rendered HTML (maud, every
//! value escaped), charts and the hole map as server-side SVG, no JavaScript and no asset
//! from outside the binary. The pages call the same application functions as the JSON API
//! (`Inspector::history`, `spc`, `inspection`, `image`): no SQL here, no measurement code.
//!
//! With tokens configured a viewer (or admin) token is asked once, on `/ui/login`, and kept in
//! an HttpOnly, SameSite=Strict cookie; the pages only read. Without tokens (loopback only)
//! they are open, as the API is.

mod charts;
mod pages;

use super::{ApiError, AppState};
use crate::settings::Role;
use axum::Router;
use axum::extract::{Form, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Redirect, Response};
use axum::routing::get;
use maud::{DOCTYPE, Markup, html};
use std::sync::Arc;

/// The cookie that carries the viewer's token.
const COOKIE: &str = "holesight_token";

/// The routes of the pages (fixed, so that links and bookmarks last).
pub fn routes() -> Router<Arc<AppState>> {
    Router::new()
        .route("/", get(|| async { Redirect::to("/ui/") }))
        .route("/ui/", get(pages::overview))
        .route("/ui/login", get(login_form).post(login))
        .route("/ui/inspections", get(pages::history))
        .route("/ui/inspections.csv", get(pages::history_csv))
        .route("/ui/inspections/{id}", get(pages::inspection))
        .route("/ui/inspections/{id}/images/{which}", get(pages::image))
        .route("/ui/features/{id}", get(pages::feature))
        .route("/ui/parts/{serial}", get(pages::part))
}

/// What a page handler answers: a page, or a redirect to the login form.
pub(crate) type Page = Result<Response, PageError>;

/// Why a page is not shown.
pub(crate) enum PageError {
    /// No valid viewer token: to the login form.
    Login,
    /// What the application refused or failed at, shown as a page with its status.
    Api(ApiError),
}

impl From<ApiError> for PageError {
    fn from(e: ApiError) -> Self {
        Self::Api(e)
    }
}

impl From<crate::app::InspectError> for PageError {
    fn from(e: crate::app::InspectError) -> Self {
        Self::Api(e.into())
    }
}

impl IntoResponse for PageError {
    fn into_response(self) -> Response {
        match self {
            PageError::Login => Redirect::to("/ui/login").into_response(),
            PageError::Api(e) => {
                let detail = e.to_string();
                let api = e.into_response();
                let status = api.status();
                // As the JSON answer: a 5xx says no more than "internal error" (details go to the log).
                let detail = if status.is_server_error() && status != StatusCode::SERVICE_UNAVAILABLE {
                    "internal error".to_string()
                } else {
                    detail
                };
                let retry_after = api.headers().get(header::RETRY_AFTER).cloned();
                let body = layout(
                    "Not shown",
                    html! {
                        h1 { (status.as_u16()) " " (status.canonical_reason().unwrap_or("")) }
                        p.refusal { (detail) }
                        p { a href="/ui/" { "Overview" } }
                    },
                );
                let mut response = (status, body).into_response();
                if let Some(after) = retry_after {
                    response.headers_mut().insert(header::RETRY_AFTER, after);
                }
                response
            }
        }
    }
}

/// The viewer's token from the cookie (or a bearer header, for scripts).
fn token_of(headers: &HeaderMap) -> Option<String> {
    let bearer = headers.get(header::AUTHORIZATION).and_then(|v| v.to_str().ok()?.strip_prefix("Bearer "));
    if let Some(t) = bearer {
        return Some(t.to_string());
    }
    let cookies = headers.get_all(header::COOKIE).iter().filter_map(|v| v.to_str().ok());
    cookies.flat_map(|c| c.split(';')).find_map(|c| c.trim().strip_prefix(COOKIE)?.strip_prefix('=').map(String::from))
}

/// A viewer may read the pages; without tokens configured everyone on loopback may.
pub(crate) fn viewer(state: &AppState, headers: &HeaderMap) -> Result<(), PageError> {
    if state.tokens.is_empty() {
        return Ok(());
    }
    let Some(token) = token_of(headers) else { return Err(PageError::Login) };
    let mut with_bearer = HeaderMap::new();
    let value = HeaderValue::from_str(&format!("Bearer {token}")).map_err(|_| PageError::Login)?;
    with_bearer.insert(header::AUTHORIZATION, value);
    match state.authorize(&with_bearer, Role::Viewer) {
        Ok(()) => Ok(()),
        Err(ApiError::Unauthorized(_)) => Err(PageError::Login),
        Err(e) => Err(e.into()),
    }
}

async fn login_form() -> Markup {
    login_page(None)
}

fn login_page(refusal: Option<&str>) -> Markup {
    layout(
        "Sign in",
        html! {
            h1 { "Sign in" }
            @if let Some(r) = refusal { p.refusal { (r) } }
            form method="post" action="/ui/login" {
                label { "Viewer token " input type="password" name="token" autofocus; }
                " " button type="submit" { "Sign in" }
            }
        },
    )
}

#[derive(serde::Deserialize)]
struct LoginForm {
    token: String,
}

/// Checks the token and keeps it in the cookie.
async fn login(
    State(state): State<Arc<AppState>>,
    form: Result<Form<LoginForm>, axum::extract::rejection::FormRejection>,
) -> Response {
    let token = form.map(|Form(f)| f.token).unwrap_or_default();
    let known = state.tokens.iter().find(|t| t.token == token);
    match known {
        Some(t) if matches!(t.role, Role::Viewer | Role::Admin) => {
            let cookie = format!("{COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/ui");
            let mut response = Redirect::to("/ui/").into_response();
            match HeaderValue::from_str(&cookie) {
                Ok(v) => response.headers_mut().insert(header::SET_COOKIE, v),
                Err(_) => {
                    return (StatusCode::BAD_REQUEST, login_page(Some("That token cannot be kept."))).into_response();
                }
            };
            response
        }
        Some(_) => (StatusCode::FORBIDDEN, login_page(Some("That token may not read the pages."))).into_response(),
        None => (StatusCode::UNAUTHORIZED, login_page(Some("Unknown token."))).into_response(),
    }
}

/// The frame of every page: the navigation and the embedded style sheet.
pub(crate) fn layout(title: &str, body: Markup) -> Markup {
    html! {
        (DOCTYPE)
        html lang="en" {
            head {
                meta charset="utf-8";
                meta name="viewport" content="width=device-width, initial-scale=1";
                title { (title) " · holesight" }
                style { (maud::PreEscaped(STYLE)) }
            }
            body {
                nav {
                    strong { "holesight" }
                    a href="/ui/" { "Overview" }
                    a href="/ui/inspections" { "History" }
                }
                main { (body) }
            }
        }
    }
}

const STYLE: &str = "
body { font: 15px/1.4 system-ui, sans-serif; margin: 0; color: #1b1f24; background: #f6f7f9; }
nav { background: #1f2d3d; color: #fff; padding: .6em 1em; display: flex; gap: 1.2em; align-items: center; }
nav a { color: #cfe3ff; text-decoration: none; }
main { padding: 1em; max-width: 1240px; margin: auto; }
table { border-collapse: collapse; background: #fff; width: 100%; margin: .5em 0 1.2em; }
th, td { border-bottom: 1px solid #dde1e6; padding: .3em .5em; text-align: left; vertical-align: top; }
th { background: #eef1f4; font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
.pass { color: #1a7f37; font-weight: 600; } .fail { color: #cf222e; font-weight: 600; }
.error { color: #9a6700; font-weight: 600; }
.refusal { background: #fff4e5; border-left: 4px solid #d4a72c; padding: .5em .8em; }
.used-low { background: #dafbe1; } .used-mid { background: #fff8c5; } .used-high { background: #ffebe9; }
form.filters { display: flex; flex-wrap: wrap; gap: .6em; align-items: end; background: #fff; padding: .6em; }
form.filters label { display: flex; flex-direction: column; font-size: .85em; }
.grid { display: grid; grid-template-columns: repeat(auto-fit, minmax(320px, 1fr)); gap: 1em; }
figure { margin: 0; background: #fff; padding: .5em; } figure img { max-width: 100%; height: auto; }
svg { background: #fff; max-width: 100%; height: auto; }
.scroll { overflow-x: auto; }
@media (max-width: 900px) { body { font-size: 14px; } th, td { padding: .25em .35em; } }
";
