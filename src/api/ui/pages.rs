//! The five pages and the images they show. Each reads through the `Inspector`, as the JSON
//! routes do, and renders what it got; every value from a request or the history is escaped
//! by maud.

use super::charts::{self, Used};
use super::{Page, layout, viewer};
use crate::api::AppState;
use crate::api::handlers::{HistoryQuery, bad_query, parse_id, to_csv, with_type};
use crate::app::ImageKind;
use crate::app::process::{Characteristic, SpcQuery};
use crate::inspect::Verdict;
use crate::plan::Feature;
use crate::store::{Filter, StoredInspection, TimeWindow};
use crate::time::UtcTime;
use axum::extract::{Path, Query, State};
use axum::http::HeaderMap;
use axum::response::IntoResponse;
use maud::{Markup, html};
use serde::Deserialize;
use serde_json::Value;
use std::collections::BTreeMap;
use std::sync::Arc;

/// Rows of one history page.
const PAGE_ROWS: i64 = 100;

/// `?days=`: the period of the overview and the feature page (default a week).
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Period {
    days: Option<u32>,
}

/// The period as extracted: a malformed `?days=` is refused as a page, not as axum's text.
pub(crate) type PeriodQuery = Result<Query<Period>, axum::extract::rejection::QueryRejection>;

impl Period {
    fn days(&self) -> u32 {
        self.days.unwrap_or(7).clamp(1, 3660)
    }

    fn window(&self) -> TimeWindow {
        let since = UtcTime::from_millis(UtcTime::now().as_millis() - i64::from(self.days()) * 86_400_000);
        TimeWindow { since, until: None }
    }
}

fn verdict_cell(v: Verdict) -> Markup {
    html! { span class=(v.name()) { (v.name()) } }
}

fn mm(v: f64) -> String {
    format!("{v:.4}")
}

/// The share of the tolerance a stored inspection uses: the largest of true position over its
/// zone and the diameter deviation over its ± tolerance.
fn tolerance_used(feature: &Feature, row: &StoredInspection) -> Option<f64> {
    let (t, n) = (feature.tolerance.as_ref()?, row.record.numbers.as_ref()?);
    Some((n.true_position_mm / t.position_mm).max(n.diameter_dev_mm.abs() / t.diameter_mm))
}

/// How many of a characteristic's newest points count as "open" for an alert on the overview.
const RECENT_POINTS: usize = 25;

/// The newest measured inspection of a feature (a refusal uses no tolerance), given its newest.
async fn last_measured(
    state: &AppState,
    feature: &str,
    last: Option<&StoredInspection>,
) -> Result<Option<StoredInspection>, crate::app::InspectError> {
    if last.is_none_or(|r| r.record.numbers.is_some()) {
        return Ok(last.cloned());
    }
    let of = |verdict| Filter { feature: Some(feature.to_string()), verdict, ..Filter::default() };
    let pass = state.inspector.history(&of(Some(Verdict::Pass)), 1).await?.pop();
    let fail = state.inspector.history(&of(Some(Verdict::Fail)), 1).await?.pop();
    Ok(pass.into_iter().chain(fail).max_by_key(|r| r.id))
}

/// One feature's line of the overview, from its analysis over the period.
async fn overview_row(
    state: &AppState,
    f: &Feature,
    period: &Period,
    spc: &crate::app::process::FeatureSpc,
) -> Result<Markup, crate::app::InspectError> {
    let inspector = &state.inspector;
    let counts_today = inspector.counts(&f.id, &Period { days: Some(1) }.window()).await?;
    let counts = inspector.counts(&f.id, &period.window()).await?;
    let last = inspector.history(&Filter { feature: Some(f.id.clone()), ..Filter::default() }, 1).await?;
    let position = spc.characteristics.iter().find(|c| c.characteristic == Characteristic::TruePosition);
    let capability = position.and_then(|c| c.capability.as_ref());
    let said = spc.statements.iter().find(|s| s.kind != "stable").or(spc.statements.first());
    let used = last_measured(state, &f.id, last.first()).await?.and_then(|r| tolerance_used(f, &r));
    Ok(html! {
        tr class=(Used(used).class()) {
            td { a href={ "/ui/features/" (f.id) } { (f.id) } }
            td { @if let Some(r) = last.first() { a href={ "/ui/inspections/" (r.id) } { (verdict_cell(r.record.verdict)) } } @else { "–" } }
            td.num { (counts_today.pass) " / " (counts_today.fail) " / " (counts_today.error) }
            td.num { (counts.pass) " / " (counts.fail) " / " (counts.error) }
            td.num {
                @match capability.and_then(|c| c.ppk.as_ref()) {
                    Some(e) => { (format!("{:.2}", e.value)) " (n = " (capability.map_or(0, |c| c.n)) ")" }
                    None => "–",
                }
            }
            td.num { (Used(used)) }
            td { @if let Some(s) = said { (s.text) } }
        }
    })
}

/// `/ui/`: per feature the last verdict, counts, capability, the statement, the tolerance used;
/// per cell its last inspection; the open alerts. Each feature is analysed once.
pub(crate) async fn overview(State(state): State<Arc<AppState>>, headers: HeaderMap, period: PeriodQuery) -> Page {
    viewer(&state, &headers)?;
    let Query(period) = period.map_err(|e| bad_query(e.body_text()))?;
    let (mut rows, mut analyses) = (Vec::new(), Vec::new());
    for f in &state.inspector.plan().features {
        let spc = state.inspector.spc(&f.id, &period.window(), &SpcQuery::default()).await?;
        rows.push(overview_row(&state, f, &period, &spc).await?);
        analyses.push(spc);
    }
    let cells = state.inspector.last_per_cell().await?;
    let (violations, said) = crate::app::process::alerts_of(&analyses, RECENT_POINTS);
    let page = html! {
        h1 { "Overview" }
        p { "Period: the last " (period.days()) " days. Counts are pass / fail / error; the row's colour is the share of the tolerance the last measured part used." }
        table #features {
            tr { th { "Feature" } th { "Last" } th { "Last 24 h" } th { "Period" } th { "Ppk of true position" } th { "Tolerance used" } th { "Statement" } }
            @for r in &rows { (r) }
        }
        h2 { "Cells" }
        table #cells {
            tr { th { "Cell" } th { "Last inspection" } th { "At (UTC)" } }
            @for r in &cells {
                tr { td { (r.record.key.cell) } td { a href={ "/ui/inspections/" (r.id) } { "#" (r.id) " " (r.record.feature) } } td { (r.record.created_at.to_stored()) } }
            }
        }
        h2 { "Open alerts" }
        p { "Rule violations among each characteristic's last " (RECENT_POINTS) " points, drifts and shifts in force." }
        @if violations.is_empty() && said.is_empty() { p { "None." } }
        ul #alerts {
            @for v in &violations { li { a href={ "/ui/features/" (v.feature) } { (v.feature) } " " (v.characteristic.name()) ": " (v.description) } }
            @for s in &said { li { a href={ "/ui/features/" (s.feature) } { (s.feature) } " " (s.text) } }
        }
    };
    Ok(layout("Overview", page).into_response())
}

/// The query string of a history query's filters (without the cursor), encoded.
fn query_string(q: &HistoryQuery) -> String {
    let fields = [
        ("feature", &q.feature),
        ("part_serial", &q.part_serial),
        ("cell", &q.cell),
        ("verdict", &q.verdict),
        ("since", &q.since),
        ("until", &q.until),
    ];
    let given = fields.iter().filter_map(|(k, v)| HistoryQuery::given(v).map(|v| (*k, v)));
    given.map(|(k, v)| format!("{k}={}", encode(&v))).collect::<Vec<_>>().join("&")
}

/// Percent-encodes a query value.
fn encode(v: &str) -> String {
    v.bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' | b'~' => (b as char).to_string(),
            _ => format!("%{b:02X}"),
        })
        .collect()
}

fn history_form(state: &AppState, q: &HistoryQuery) -> Markup {
    let value = |v: &Option<String>| v.clone().unwrap_or_default();
    html! {
        form.filters method="get" action="/ui/inspections" {
            label { "Feature" select name="feature" {
                option value="" { "any" }
                @for f in &state.inspector.plan().features {
                    option value=(f.id) selected[q.feature.as_deref() == Some(f.id.as_str())] { (f.id) }
                }
            } }
            label { "Part" input name="part_serial" value=(value(&q.part_serial)); }
            label { "Cell" input name="cell" value=(value(&q.cell)); }
            label { "Verdict" select name="verdict" {
                option value="" { "any" }
                @for v in ["pass", "fail", "error"] { option value=(v) selected[q.verdict.as_deref() == Some(v)] { (v) } }
            } }
            label { "Since (RFC 3339)" input name="since" value=(value(&q.since)); }
            label { "Until" input name="until" value=(value(&q.until)); }
            button type="submit" { "Filter" }
        }
    }
}

fn history_table(rows: &[StoredInspection]) -> Markup {
    html! {
        div.scroll { table #history {
            tr { th { "Id" } th { "At (UTC)" } th { "Cell" } th { "Part" } th { "Feature" } th { "Verdict" } th { "True position, mm" } th { "Diameter dev., mm" } }
            @for r in rows {
                tr {
                    td { a href={ "/ui/inspections/" (r.id) } { (r.id) } }
                    td { (r.record.created_at.to_stored()) }
                    td { (r.record.key.cell) }
                    td { @if let Some(s) = &r.record.part_serial { a href={ "/ui/parts/" (encode(s)) } { (s) } } }
                    td { a href={ "/ui/features/" (r.record.feature) } { (r.record.feature) } }
                    td { (verdict_cell(r.record.verdict)) }
                    td.num { @if let Some(n) = &r.record.numbers { (mm(n.true_position_mm)) } }
                    td.num { @if let Some(n) = &r.record.numbers { (mm(n.diameter_dev_mm)) } }
                }
            }
        } }
    }
}

/// The viewer's filters and at most `limit` rows of the history under them.
async fn history_rows(
    state: &AppState,
    headers: &HeaderMap,
    query: Result<Query<HistoryQuery>, axum::extract::rejection::QueryRejection>,
    limit: i64,
) -> Result<(HistoryQuery, Vec<StoredInspection>), super::PageError> {
    viewer(state, headers)?;
    let Query(q) = query.map_err(|e| bad_query(e.body_text()))?;
    if q.limit.is_some() || q.format.is_some() {
        return Err(bad_query("limit and format are for /v1/inspections: a page shows 100 rows").into());
    }
    let rows = state.inspector.history(&q.filter()?, limit).await?;
    Ok((q, rows))
}

/// `/ui/inspections`: the filtered history, a hundred rows a page (keyset), and the CSV of
/// exactly the rows shown.
pub(crate) async fn history(
    State(state): State<Arc<AppState>>,
    headers: HeaderMap,
    query: Result<Query<HistoryQuery>, axum::extract::rejection::QueryRejection>,
) -> Page {
    let (q, rows) = history_rows(&state, &headers, query, PAGE_ROWS + 1).await?;
    let more = rows.len() as i64 > PAGE_ROWS;
    let rows = &rows[..rows.len().min(PAGE_ROWS as usize)];
    let filters = query_string(&q);
    // Pinned to the rows shown: inspections stored after the page was made are not in it.
    let csv_cursor = rows.first().map(|r| format!("&cursor={}", r.id + 1)).unwrap_or_default();
    let page = html! {
        h1 { "History" }
        (history_form(&state, &q))
        p {
            (rows.len()) " inspections shown. "
            a #csv href={ "/ui/inspections.csv?" (filters) (csv_cursor) } { "CSV of these rows" }
        }
        (history_table(rows))
        @if let (true, Some(last)) = (more, rows.last()) {
            p { a #older href={ "/ui/inspections?" (filters) "&cursor=" (last.id) } { "Older →" } }
        }
    };
    Ok(layout("History", page).into_response())
}

/// `/ui/inspections.csv`: the rows of a history page as the API's CSV.
pub(crate) async fn history_csv(
    State(state): State<Arc<AppState>>,
    headers: HeaderMap,
    query: Result<Query<HistoryQuery>, axum::extract::rejection::QueryRejection>,
) -> Page {
    let (_, rows) = history_rows(&state, &headers, query, PAGE_ROWS).await?;
    let flags = state.inspector.spc_flags(&rows).await?;
    let aligned = state.inspector.aligned(&rows).await?;
    Ok(with_type(to_csv(&rows, &flags, &aligned), "text/csv; charset=utf-8"))
}

/// A JSON object's fields as a table (numbers to 4 decimals, vectors joined).
fn fields_table(id: &str, value: &Value) -> Markup {
    let show = |v: &Value| match v {
        Value::Number(n) => n.as_f64().map_or(n.to_string(), |f| format!("{f:.4}")),
        Value::Array(a) => {
            a.iter().map(|x| x.as_f64().map_or(x.to_string(), |f| format!("{f:.4}"))).collect::<Vec<_>>().join(", ")
        }
        Value::String(s) => s.clone(),
        Value::Null => "–".into(),
        other => other.to_string(),
    };
    html! {
        table id=(id) {
            @if let Some(o) = value.as_object() {
                @for (k, v) in o { @if !v.is_object() { tr { th { (k) } td.num { (show(v)) } } } }
            }
        }
    }
}

/// `/ui/inspections/{id}`: the numbers, the checks, the refusal, the provenance, and the
/// overlay of what was measured (for a refused capture too).
pub(crate) async fn inspection(State(state): State<Arc<AppState>>, headers: HeaderMap, Path(id): Path<String>) -> Page {
    viewer(&state, &headers)?;
    let row = state.inspector.inspection(parse_id(&id)?).await?;
    let served = state.inspector.served(std::slice::from_ref(&row)).await?.pop().unwrap_or_default();
    let body: Value = serde_json::from_str(&served).unwrap_or(Value::Null);
    let r = &row.record;
    let page = html! {
        h1 { "Inspection " (row.id) " · " (verdict_cell(r.verdict)) }
        table #provenance {
            tr { th { "Feature" } td { a href={ "/ui/features/" (r.feature) } { (r.feature) } } }
            tr { th { "Part" } td { @if let Some(s) = &r.part_serial { a href={ "/ui/parts/" (encode(s)) } { (s) } } } }
            tr { th { "Cell, request id" } td { (r.key.cell) ", " (r.key.request_id) } }
            tr { th { "At (UTC)" } td { (r.created_at.to_stored()) } }
            tr { th { "Calibration" } td { code { (r.calibration_hash) } } }
            tr { th { "Method, version" } td { (r.method.name()) ", " (r.software_version) } }
        }
        @if let Some(e) = body.get("error").filter(|e| !e.is_null()) {
            p.refusal #refusal {
                "Refused at " strong { (e["stage"].as_str().unwrap_or("")) } " (" (e["kind"].as_str().unwrap_or("")) "): "
                (e["message"].as_str().unwrap_or(""))
            }
        }
        @if let Some(checks) = body["checks"].as_array().filter(|c| !c.is_empty()) {
            h2 { "Tolerances" }
            table #checks {
                tr { th { "Tolerance" } th { "Value" } th { "Limit" } th { "Unit" } th { "Verdict" } }
                @for c in checks {
                    tr {
                        td { (c["tolerance"].as_str().unwrap_or("")) }
                        td.num { (format!("{:.4}", c["value"].as_f64().unwrap_or(f64::NAN))) }
                        td.num { (format!("{:.4}", c["limit"].as_f64().unwrap_or(f64::NAN))) }
                        td { (c["unit"].as_str().unwrap_or("")) }
                        td { span class=(c["verdict"].as_str().unwrap_or("")) { (c["verdict"].as_str().unwrap_or("")) } }
                    }
                }
            }
        }
        @if let Some(a) = body.get("alignment").filter(|a| a.is_object()) {
            p #alignment {
                "Part alignment (" (a["part"].as_str().unwrap_or("")) "): " strong { (a["status"].as_str().unwrap_or("")) } ". "
                (a["message"].as_str().unwrap_or(""))
            }
        }
        div.grid {
            @if body["measurement"].is_object() { div { h2 { "Measurement" } (fields_table("measurement", &body["measurement"])) } }
            @if body["deviations"].is_object() { div { h2 { "Deviations, fixture frame" } (fields_table("deviations", &body["deviations"])) } }
            @if body["aligned"].is_object() {
                div {
                    h2 { "Deviations, aligned part frame · " (body["aligned"]["verdict"].as_str().and_then(|v| v.parse::<Verdict>().ok()).map(verdict_cell).unwrap_or_default()) }
                    (fields_table("aligned", &body["aligned"]["deviations"]))
                }
            }
        }
        h2 { "Images" }
        figure {
            img #overlay src={ "/ui/inspections/" (row.id) "/images/overlay" } alt="what was measured, over both images";
            figcaption {
                "What was measured over both images. As received: "
                a href={ "/ui/inspections/" (row.id) "/images/laser" } { "laser" } ", "
                a href={ "/ui/inspections/" (row.id) "/images/led" } { "LED" } "."
            }
        }
    };
    Ok(layout(&format!("Inspection {}", row.id), page).into_response())
}

/// `/ui/inspections/{id}/images/{which}`: as the API's images, with the page's access.
pub(crate) async fn image(
    State(state): State<Arc<AppState>>,
    headers: HeaderMap,
    Path((id, which)): Path<(String, String)>,
) -> Page {
    viewer(&state, &headers)?;
    let kind = match which.as_str() {
        "laser" => ImageKind::Laser,
        "led" => ImageKind::Led,
        "overlay" => ImageKind::Overlay,
        other => {
            return Err(crate::app::InspectError::NotFound(format!("no image {other:?} (laser, led, overlay)")).into());
        }
    };
    let bytes = state.inspector.image(parse_id(&id)?, kind).await?;
    let content_type = if bytes.starts_with(b"\x89PNG\r\n\x1a\n") { "image/png" } else { "image/tiff" };
    Ok(with_type(bytes, content_type))
}

/// `/ui/features/{id}`: the control chart of each characteristic, capability with intervals,
/// the statements, and the nominal geometry.
pub(crate) async fn feature(
    State(state): State<Arc<AppState>>,
    headers: HeaderMap,
    Path(id): Path<String>,
    period: PeriodQuery,
) -> Page {
    viewer(&state, &headers)?;
    let Query(period) = period.map_err(|e| bad_query(e.body_text()))?;
    let f = state
        .inspector
        .plan()
        .feature(&id)
        .cloned()
        .ok_or_else(|| crate::app::InspectError::NotFound(format!("no feature {id:?}")))?;
    let spc = state.inspector.spc(&id, &period.window(), &SpcQuery::default()).await?;
    let page = html! {
        h1 { "Feature " (f.id) }
        p { (spc.n) " parts in the last " (period.days()) " days; " (spc.chart) " chart; " (spc.limits_note) }
        h2 { "Statements" }
        ul #statements { @for s in &spc.statements { li { strong { (s.characteristic.name()) } ": " (s.text) } } }
        @for c in &spc.characteristics {
            h2 { (c.characteristic.name()) " (" (c.unit) ")" }
            (charts::control_chart(c, &spc.violations, &spc.events))
            (charts::capability_table(c))
        }
        h2 { "Nominal geometry" }
        table #nominal {
            tr { th { "Centre, base frame, mm" } td { (f.center_mm.map(mm).join(", ")) } }
            tr { th { "Normal" } td { (f.normal.map(|v| format!("{v:.4}")).join(", ")) } }
            tr { th { "Diameter, mm" } td { (mm(f.diameter_mm)) } }
            tr { th { "Plate thickness, mm" } td { (mm(f.thickness_mm)) } }
            @if let Some(t) = &f.tolerance {
                tr { th { "Tolerances" } td { "position ⌀" (mm(t.position_mm)) " mm, diameter ±" (mm(t.diameter_mm)) " mm, normal " (t.normal_deg) "°" } }
            }
        }
    };
    Ok(layout(&format!("Feature {}", f.id), page).into_response())
}

/// `/ui/parts/{serial}`: every feature of one part, and the map of its holes.
pub(crate) async fn part(State(state): State<Arc<AppState>>, headers: HeaderMap, Path(serial): Path<String>) -> Page {
    viewer(&state, &headers)?;
    let rows =
        state.inspector.history(&Filter { part_serial: Some(serial.clone()), ..Filter::default() }, 1000).await?;
    let mut latest: BTreeMap<&str, &StoredInspection> = BTreeMap::new();
    for r in &rows {
        latest.entry(r.record.feature.as_str()).or_insert(r);
    }
    let plan = state.inspector.plan();
    let holes: Vec<(&Feature, Option<&StoredInspection>)> =
        plan.features.iter().map(|f| (f, latest.get(f.id.as_str()).copied())).collect();
    let used: Vec<Option<f64>> = holes.iter().map(|(f, r)| r.and_then(|r| tolerance_used(f, r))).collect();
    let page = html! {
        h1 { "Part " (serial) }
        (charts::hole_map(&holes, &used))
        table #part {
            tr { th { "Feature" } th { "Inspection" } th { "Verdict" } th { "True position, mm" } th { "Diameter dev., mm" } th { "Tolerance used" } }
            @for ((f, r), u) in holes.iter().zip(&used) {
                tr class=(Used(*u).class()) {
                    td { a href={ "/ui/features/" (f.id) } { (f.id) } }
                    @match r {
                        Some(r) => {
                            td { a href={ "/ui/inspections/" (r.id) } { (r.id) } }
                            td { (verdict_cell(r.record.verdict)) }
                            td.num { @if let Some(n) = &r.record.numbers { (mm(n.true_position_mm)) } }
                            td.num { @if let Some(n) = &r.record.numbers { (mm(n.diameter_dev_mm)) } }
                            td.num { @if u.is_some() { (Used(*u)) } }
                        }
                        None => { td colspan="5" { "not inspected" } }
                    }
                }
            }
        }
    };
    Ok(layout(&format!("Part {serial}"), page).into_response())
}
