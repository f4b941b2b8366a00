//! What the two backends share: the query text (written once, with `?` placeholders and two
//! markers that each dialect renders in its own terms) and the reading of rows into domain
//! values. SQLite keeps times as fixed-width RFC 3339 text (text order is time order);
//! PostgreSQL keeps them as `timestamptz` (partitions and time ranges need the type), read
//! back as the same text.
//!
//! The markers: `{time}` is a bound time (SQLite `?`; PostgreSQL `$n::timestamptz`, the text
//! cast on the server), `{ts:COLUMN}` a time read out as text (SQLite the column; PostgreSQL
//! `to_char(… AT TIME ZONE 'UTC', …) AS COLUMN`).

use super::{
    AlignedRow, BaselineRange, Filter, FrozenLimits, IdRange, InspectionRecord, InspectionStore, Measured,
    NewAlignment, NewBaseline, Numbers, RenderBody, RequestKey, StoreError, StoredAligned, StoredAlignment,
    StoredBaseline, StoredCalibration, StoredInspection, TimeWindow, VerdictCounts,
};
use crate::time::UtcTime;
use sqlx::Row;

/// The SQL dialect a text is rendered for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Dialect {
    /// SQLite: `?` placeholders, times as text.
    Sqlite,
    /// PostgreSQL: `$n` placeholders, times as `timestamptz`.
    Postgres,
}

/// `to_char` format of [`UtcTime::to_stored`] (`2026-12-12T08:49:31.123Z`).
const PG_TIME_TEXT: &str = "'YYYY-MM-DD\"T\"HH24:MI:SS.MS\"Z\"'";

impl Dialect {
    /// The text of a query template in this dialect.
    pub(super) fn render(self, template: &str) -> String {
        let mut out = String::with_capacity(template.len() + 64);
        let mut n = 0;
        let mut rest = template;
        while let Some(at) = rest.find(['?', '{']) {
            out.push_str(&rest[..at]);
            rest = &rest[at..];
            if rest.starts_with('?') {
                n += 1;
                match self {
                    Dialect::Sqlite => out.push('?'),
                    Dialect::Postgres => out.push_str(&format!("${n}")),
                }
                rest = &rest[1..];
            } else if let Some(r) = rest.strip_prefix("{time}") {
                n += 1;
                match self {
                    Dialect::Sqlite => out.push('?'),
                    Dialect::Postgres => out.push_str(&format!("${n}::timestamptz")),
                }
                rest = r;
            } else if let Some(r) = rest.strip_prefix("{ts:") {
                let end = r.find('}').expect("a {ts:COLUMN} marker is closed");
                let column = &r[..end];
                let name = column.rsplit('.').next().unwrap_or(column);
                match self {
                    Dialect::Sqlite => out.push_str(column),
                    Dialect::Postgres => {
                        out.push_str(&format!("to_char({column} AT TIME ZONE 'UTC', {PG_TIME_TEXT}) AS {name}"))
                    }
                }
                rest = &r[end + 1..];
            } else {
                out.push('{');
                rest = &rest[1..];
            }
        }
        out.push_str(rest);
        out
    }
}

/// Every column of an inspection, in the order [`inspection_of`] reads them by name.
pub(super) const COLUMNS: &str = "id, cell, request_id, content_hash, {ts:created_at}, feature, part_serial, verdict, \
    response_json, meta_json, calibration_hash, tolerances_json, method, software_version, laser_sha256, led_sha256, \
    center_x_base_mm, center_y_base_mm, center_z_base_mm, diameter_mm, dev_x_mm, dev_y_mm, dev_normal_mm, \
    true_position_mm, diameter_dev_mm, normal_dev_deg";

/// What statistics read of a row ([`Measured`]): not the bodies (kilobytes a row).
pub(super) const MEASURED_COLUMNS: &str = "id, {ts:created_at}, part_serial, calibration_hash, software_version, \
    center_x_base_mm, center_y_base_mm, center_z_base_mm, diameter_mm, dev_x_mm, dev_y_mm, dev_normal_mm, \
    true_position_mm, diameter_dev_mm, normal_dev_deg";

/// The columns an insert writes, after the id (both backends bind them in this order through
/// [`bind_record`]).
pub(super) const INSERT_COLUMNS: &str = "cell, request_id, content_hash, created_at, feature, part_serial, verdict, \
    response_json, meta_json, calibration_hash, tolerances_json, method, software_version, laser_sha256, led_sha256, \
    center_x_base_mm, center_y_base_mm, center_z_base_mm, diameter_mm, dev_x_mm, dev_y_mm, dev_normal_mm, \
    true_position_mm, diameter_dev_mm, normal_dev_deg";

/// The placeholders of [`INSERT_COLUMNS`].
pub(super) const INSERT_VALUES: &str = "?, ?, ?, {time}, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?";

/// The columns of a baseline row.
pub(super) const BASELINE_COLUMNS: &str =
    "id, from_id, to_id, {ts:since}, {ts:until}, subgroup_size, {ts:set_at}, set_by, {ts:cleared_at}";

/// A stored inspection's value in a bind: text, integer, real, or NULL of one of them.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Text(Option<String>),
    Int(Option<i64>),
    Real(Option<f64>),
}

/// The values of [`INSERT_COLUMNS`] for a record and its body.
///
/// # Errors
/// [`StoreError::Body`] when the tolerances cannot be written as JSON.
pub(super) fn record_values(new: &InspectionRecord, body: &str) -> Result<Vec<Value>, StoreError> {
    let tolerances = new
        .tolerances
        .as_ref()
        .map(serde_json::to_string)
        .transpose()
        .map_err(|e| StoreError::Body(format!("tolerances: {e}")))?;
    let text = |s: &str| Value::Text(Some(s.to_string()));
    let mut values = vec![
        text(&new.key.cell),
        text(&new.key.request_id),
        text(&new.content_hash),
        text(&new.created_at.to_stored()),
        text(&new.feature),
        Value::Text(new.part_serial.clone()),
        text(new.verdict.name()),
        text(body),
        text(&new.meta_json),
        text(&new.calibration_hash),
        Value::Text(tolerances),
        text(new.method.name()),
        text(&new.software_version),
        text(&new.laser_sha256),
        text(&new.led_sha256),
    ];
    values.extend(Numbers::COLUMNS.map(|(_, f)| Value::Real(new.numbers.as_ref().map(f))));
    Ok(values)
}

/// Binds [`Value`]s to a query of either backend.
macro_rules! bind_values {
    ($query:expr, $values:expr) => {{
        let mut q = $query;
        for v in $values {
            q = match v {
                $crate::store::sql::Value::Text(t) => q.bind(t.clone()),
                $crate::store::sql::Value::Int(i) => q.bind(*i),
                $crate::store::sql::Value::Real(r) => q.bind(*r),
            };
        }
        q
    }};
}
pub(super) use bind_values;

/// A query's template with its bound values, built clause by clause so that no clause needs
/// an untyped `? IS NULL`. (It, [`Value`], [`Cells`] and [`Engine`] are public inside this
/// private module only: the backends' shared vocabulary, not nameable outside the store.)
#[derive(Debug, Clone, Default)]
pub struct Clauses {
    /// The template (see [`Dialect::render`]).
    pub sql: String,
    /// Its values, in placeholder order.
    pub binds: Vec<Value>,
}

impl Clauses {
    pub(super) fn new(sql: impl Into<String>) -> Self {
        Self { sql: sql.into(), binds: Vec::new() }
    }

    /// A text clause, when the value is given.
    pub(super) fn text(&mut self, clause: &str, value: Option<&str>) {
        if let Some(v) = value {
            self.sql.push_str(clause);
            self.binds.push(Value::Text(Some(v.to_string())));
        }
    }

    /// An integer clause, when the value is given.
    pub(super) fn int(&mut self, clause: &str, value: Option<i64>) {
        if let Some(v) = value {
            self.sql.push_str(clause);
            self.binds.push(Value::Int(Some(v)));
        }
    }

    /// Id bounds.
    pub(super) fn ids(&mut self, ids: IdRange) {
        self.int(" AND id >= ?", ids.from);
        self.int(" AND id <= ?", ids.to);
    }

    /// A time window on `created_at`.
    pub(super) fn window(&mut self, w: &TimeWindow) {
        self.text(" AND created_at >= {time}", w.since.map(|t| t.to_stored()).as_deref());
        self.text(" AND created_at < {time}", w.until.map(|t| t.to_stored()).as_deref());
    }

    /// The measured inspections of a feature in the window and the ids: `WHERE` and its
    /// values, for a statistics query (both backends' `for_stats`).
    pub(super) fn measured_of_feature(select: &str, feature: &str, window: &TimeWindow, ids: IdRange) -> Self {
        let mut c = Self::new(format!("{select} FROM inspections WHERE feature = ? AND verdict <> 'error'"));
        c.binds.push(Value::Text(Some(feature.to_string())));
        c.window(window);
        c.ids(ids);
        c
    }

    /// The verdict counts of a feature in the window and the ids.
    pub(super) fn counts(feature: &str, window: &TimeWindow, ids: IdRange) -> Self {
        let mut c = Self::new("SELECT verdict, COUNT(*) AS n FROM inspections WHERE feature = ?");
        c.binds.push(Value::Text(Some(feature.to_string())));
        c.window(window);
        c.ids(ids);
        c.sql.push_str(" GROUP BY verdict");
        c
    }

    /// The history's page: newest first.
    pub(super) fn list(f: &Filter, limit: i64) -> Self {
        let mut c = Self::new(format!("SELECT {COLUMNS} FROM inspections WHERE 1 = 1"));
        c.text(" AND feature = ?", f.feature.as_deref());
        c.text(" AND part_serial = ?", f.part_serial.as_deref());
        c.text(" AND cell = ?", f.cell.as_deref());
        c.text(" AND verdict = ?", f.verdict.map(|v| v.name()));
        c.window(&f.window);
        c.int(" AND id < ?", f.before_id);
        c.int(" ORDER BY id DESC LIMIT ?", Some(limit));
        c
    }

    /// Every inspection after an id, oldest first (for copies).
    pub(super) fn after(id: i64, limit: i64) -> Self {
        let mut c = Self::new(format!("SELECT {COLUMNS} FROM inspections WHERE 1 = 1"));
        c.int(" AND id > ?", Some(id));
        c.int(" ORDER BY id LIMIT ?", Some(limit));
        c
    }
}

/// The cells of a row that the stores read, by column name, whichever the backend.
pub trait Cells {
    fn text(&self, name: &str) -> Result<String, sqlx::Error>;
    fn opt_text(&self, name: &str) -> Result<Option<String>, sqlx::Error>;
    fn int(&self, name: &str) -> Result<i64, sqlx::Error>;
    fn opt_int(&self, name: &str) -> Result<Option<i64>, sqlx::Error>;
    fn real(&self, name: &str) -> Result<f64, sqlx::Error>;
    fn opt_real(&self, name: &str) -> Result<Option<f64>, sqlx::Error>;
}

macro_rules! cells_of {
    ($row:ty) => {
        impl Cells for $row {
            fn text(&self, name: &str) -> Result<String, sqlx::Error> {
                self.try_get(name)
            }
            fn opt_text(&self, name: &str) -> Result<Option<String>, sqlx::Error> {
                self.try_get(name)
            }
            fn int(&self, name: &str) -> Result<i64, sqlx::Error> {
                self.try_get(name)
            }
            fn opt_int(&self, name: &str) -> Result<Option<i64>, sqlx::Error> {
                self.try_get(name)
            }
            fn real(&self, name: &str) -> Result<f64, sqlx::Error> {
                self.try_get(name)
            }
            fn opt_real(&self, name: &str) -> Result<Option<f64>, sqlx::Error> {
                self.try_get(name)
            }
        }
    };
}
cells_of!(sqlx::sqlite::SqliteRow);
cells_of!(sqlx::postgres::PgRow);

/// Names the row and column of a cell that cannot be read.
fn cell<T>(id: i64, name: &'static str, got: Result<T, sqlx::Error>) -> Result<T, StoreError> {
    got.map_err(|e| StoreError::Corrupt { id, column: name, message: e.to_string() })
}

/// Parses a text column into a domain value.
pub(super) fn parsed<T>(
    id: i64,
    name: &'static str,
    text: &str,
    parse: impl FnOnce(&str) -> Result<T, String>,
) -> Result<T, StoreError> {
    parse(text).map_err(|message| StoreError::Corrupt { id, column: name, message })
}

fn time_of(row: &impl Cells, id: i64, name: &'static str) -> Result<Option<UtcTime>, StoreError> {
    let text = cell(id, name, row.opt_text(name))?;
    text.map(|t| parsed(id, name, &t, UtcTime::from_stored)).transpose()
}

fn numbers_of(row: &impl Cells, id: i64) -> Result<Option<Numbers>, StoreError> {
    let real = |name: &'static str| cell(id, name, row.real(name));
    let Some(x) = cell(id, "center_x_base_mm", row.opt_real("center_x_base_mm"))? else { return Ok(None) };
    Ok(Some(Numbers {
        center_in_base_mm: [x, real("center_y_base_mm")?, real("center_z_base_mm")?],
        diameter_mm: real("diameter_mm")?,
        dev_x_mm: real("dev_x_mm")?,
        dev_y_mm: real("dev_y_mm")?,
        dev_normal_mm: real("dev_normal_mm")?,
        true_position_mm: real("true_position_mm")?,
        diameter_dev_mm: real("diameter_dev_mm")?,
        normal_dev_deg: real("normal_dev_deg")?,
    }))
}

fn created_at_of(row: &impl Cells, id: i64) -> Result<UtcTime, StoreError> {
    time_of(row, id, "created_at")?.ok_or(StoreError::Corrupt { id, column: "created_at", message: "NULL".into() })
}

/// A row of [`MEASURED_COLUMNS`].
pub(super) fn measured_of(row: &impl Cells) -> Result<Measured, StoreError> {
    let id = cell(0, "id", row.int("id"))?;
    let text = |name: &'static str| cell(id, name, row.text(name));
    Ok(Measured {
        inspection_id: id,
        created_at: created_at_of(row, id)?,
        part_serial: cell(id, "part_serial", row.opt_text("part_serial"))?,
        calibration_hash: text("calibration_hash")?,
        software_version: text("software_version")?,
        numbers: numbers_of(row, id)?.ok_or(StoreError::Corrupt {
            id,
            column: "center_x_base_mm",
            message: "a measured inspection without its numbers".into(),
        })?,
    })
}

/// A row of [`COLUMNS`].
pub(super) fn inspection_of(row: &impl Cells) -> Result<StoredInspection, StoreError> {
    let id = cell(0, "id", row.int("id"))?;
    let text = |name: &'static str| cell(id, name, row.text(name));
    let tolerances = match cell(id, "tolerances_json", row.opt_text("tolerances_json"))? {
        Some(t) => Some(parsed(id, "tolerances_json", &t, |t| serde_json::from_str(t).map_err(|e| e.to_string()))?),
        None => None,
    };
    Ok(StoredInspection {
        id,
        response_json: text("response_json")?,
        record: InspectionRecord {
            key: RequestKey { cell: text("cell")?, request_id: text("request_id")? },
            content_hash: text("content_hash")?,
            created_at: created_at_of(row, id)?,
            feature: text("feature")?,
            part_serial: cell(id, "part_serial", row.opt_text("part_serial"))?,
            verdict: parsed(id, "verdict", &text("verdict")?, str::parse)?,
            meta_json: text("meta_json")?,
            calibration_hash: text("calibration_hash")?,
            tolerances,
            method: parsed(id, "method", &text("method")?, str::parse)?,
            software_version: text("software_version")?,
            laser_sha256: text("laser_sha256")?,
            led_sha256: text("led_sha256")?,
            numbers: numbers_of(row, id)?,
        },
    })
}

/// Rows of [`COLUMNS`]: an unreadable row fails them all, never drops from them.
pub(super) fn inspections_of<R: Cells>(rows: &[R]) -> Result<Vec<StoredInspection>, StoreError> {
    rows.iter().map(inspection_of).collect()
}

/// A row of [`Clauses::counts`] into the counts.
pub(super) fn add_count(counts: &mut VerdictCounts, row: &impl Cells) -> Result<(), StoreError> {
    let verdict = parsed(0, "verdict", &row.text("verdict")?, str::parse)?;
    counts.add(verdict, row.int("n")?);
    Ok(())
}

/// A baseline's row, without its limits.
pub(super) struct BaselineRow {
    pub id: i64,
    pub range: BaselineRange,
    pub subgroup_size: i64,
    pub set_at: UtcTime,
    pub set_by: String,
}

impl BaselineRow {
    /// The stored baseline with its limits.
    pub(super) fn with(self, feature: &str, limits: Vec<FrozenLimits>) -> StoredBaseline {
        let BaselineRow { id, range, subgroup_size, set_at, set_by } = self;
        let baseline = NewBaseline { feature: feature.to_string(), range, subgroup_size, set_at, set_by, limits };
        StoredBaseline { id, baseline }
    }
}

/// A baseline row of [`BASELINE_COLUMNS`]; `None` when cleared.
pub(super) fn baseline_of(row: &impl Cells) -> Result<Option<BaselineRow>, StoreError> {
    let id = row.int("id")?;
    if time_of(row, id, "cleared_at")?.is_some() {
        return Ok(None);
    }
    let range = BaselineRange {
        from_id: row.opt_int("from_id")?,
        to_id: row.opt_int("to_id")?,
        window: TimeWindow { since: time_of(row, id, "since")?, until: time_of(row, id, "until")? },
    };
    let set_at =
        time_of(row, id, "set_at")?.ok_or(StoreError::Corrupt { id, column: "set_at", message: "NULL".into() })?;
    Ok(Some(BaselineRow { id, range, subgroup_size: row.int("subgroup_size")?, set_at, set_by: row.text("set_by")? }))
}

/// A row of `baseline_limits`.
pub(super) fn limits_of(r: &impl Cells) -> Result<FrozenLimits, sqlx::Error> {
    Ok(FrozenLimits {
        characteristic: r.text("characteristic")?,
        points: r.int("points")?,
        center: r.real("center")?,
        location_sigma: r.real("location_sigma")?,
        location_lcl: r.real("location_lcl")?,
        location_ucl: r.real("location_ucl")?,
        spread_center: r.real("spread_center")?,
        spread_lcl: r.real("spread_lcl")?,
        spread_ucl: r.real("spread_ucl")?,
        sigma_within: r.real("sigma_within")?,
    })
}

/// The values of a baseline's row, after its id: feature, range, subgroup size, set time and
/// by whom (the order of [`BASELINE_INSERT`]).
pub(super) fn baseline_values(b: &NewBaseline) -> Vec<Value> {
    let time = |t: Option<UtcTime>| Value::Text(t.map(|t| t.to_stored()));
    vec![
        Value::Text(Some(b.feature.clone())),
        Value::Int(b.range.from_id),
        Value::Int(b.range.to_id),
        time(b.range.window.since),
        time(b.range.window.until),
        Value::Int(Some(b.subgroup_size)),
        time(Some(b.set_at)),
        Value::Text(Some(b.set_by.clone())),
    ]
}

/// Inserts a baseline (values of [`baseline_values`]).
pub(super) const BASELINE_INSERT: &str = "INSERT INTO baselines (feature, from_id, to_id, since, until, \
    subgroup_size, set_at, set_by) VALUES (?, ?, ?, {time}, {time}, ?, {time}, ?) RETURNING id";

/// Inserts one characteristic's limits (values of [`limit_values`]).
pub(super) const LIMITS_INSERT: &str = "INSERT INTO baseline_limits (baseline_id, characteristic, points, center, \
    location_sigma, location_lcl, location_ucl, spread_center, spread_lcl, spread_ucl, sigma_within) \
    VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)";

/// The values of [`LIMITS_INSERT`].
pub(super) fn limit_values(baseline_id: i64, l: &FrozenLimits) -> Vec<Value> {
    let mut v =
        vec![Value::Int(Some(baseline_id)), Value::Text(Some(l.characteristic.clone())), Value::Int(Some(l.points))];
    v.extend(
        [
            l.center,
            l.location_sigma,
            l.location_lcl,
            l.location_ucl,
            l.spread_center,
            l.spread_lcl,
            l.spread_ucl,
            l.sigma_within,
        ]
        .map(|x| Value::Real(Some(x))),
    );
    v
}

/// The baseline in force: the newest of the feature.
pub(super) fn baseline_select() -> String {
    format!("SELECT {BASELINE_COLUMNS} FROM baselines WHERE feature = ? ORDER BY id DESC LIMIT 1")
}

/// Stamps the newest baseline of a feature cleared.
pub(super) const BASELINE_CLEAR: &str = "UPDATE baselines SET cleared_at = {time} WHERE cleared_at IS NULL AND id = \
    (SELECT MAX(id) FROM baselines WHERE feature = ?)";

/// Inserts an alignment.
const ALIGNMENT_INSERT: &str = "INSERT INTO alignments (part, part_serial, created_at, aligned, datum_ids, body_json) \
    VALUES (?, ?, {time}, ?, ?, ?) RETURNING id";

/// Inserts an aligned judgement (kept as it is when stored already).
const ALIGNED_INSERT: &str = "INSERT INTO aligned (inspection_id, alignment_id, feature, part_serial, verdict, \
    center_x_base_mm, center_y_base_mm, center_z_base_mm, diameter_mm, dev_x_mm, dev_y_mm, dev_normal_mm, \
    true_position_mm, diameter_dev_mm, normal_dev_deg, body_json) \
    VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?) ON CONFLICT (inspection_id, alignment_id) DO NOTHING";

/// The aligned judgements in force (of the newest alignment of their part serial, when it is
/// aligned), with their alignment's body or without (`{bodies}`), of the inspections `IN`
/// the list that follows.
const ALIGNED_SELECT: &str = "SELECT aligned.inspection_id, aligned.alignment_id, aligned.feature, \
    aligned.part_serial, aligned.verdict, aligned.center_x_base_mm, aligned.center_y_base_mm, \
    aligned.center_z_base_mm, aligned.diameter_mm, aligned.dev_x_mm, aligned.dev_y_mm, aligned.dev_normal_mm, \
    aligned.true_position_mm, aligned.diameter_dev_mm, aligned.normal_dev_deg, {bodies} FROM aligned \
    JOIN alignments ON alignments.id = aligned.alignment_id WHERE alignments.aligned = 1 AND alignments.id = \
    (SELECT MAX(a.id) FROM alignments a WHERE a.part = alignments.part AND a.part_serial = alignments.part_serial) \
    AND aligned.inspection_id IN ";

fn aligned_values(alignment_id: i64, a: &AlignedRow) -> Vec<Value> {
    let mut v = vec![
        Value::Int(Some(a.inspection_id)),
        Value::Int(Some(alignment_id)),
        text(&a.feature),
        text(&a.part_serial),
        text(a.verdict.name()),
    ];
    v.extend(Numbers::COLUMNS.map(|(_, f)| Value::Real(Some(f(&a.numbers)))));
    v.push(text(&a.body_json));
    v
}

fn aligned_of_row(row: &impl Cells) -> Result<StoredAligned, StoreError> {
    let id = cell(0, "inspection_id", row.int("inspection_id"))?;
    let text = |name: &'static str| cell(id, name, row.text(name));
    Ok(StoredAligned {
        alignment_id: cell(id, "alignment_id", row.int("alignment_id"))?,
        row: AlignedRow {
            inspection_id: id,
            feature: text("feature")?,
            part_serial: text("part_serial")?,
            verdict: parsed(id, "verdict", &text("verdict")?, str::parse)?,
            numbers: numbers_of(row, id)?.ok_or(StoreError::Corrupt {
                id,
                column: "center_x_base_mm",
                message: "NULL".into(),
            })?,
            body_json: text("body_json")?,
        },
        alignment_json: text("alignment_json")?,
    })
}

fn alignment_of_row(row: &impl Cells) -> Result<StoredAlignment, StoreError> {
    let id = cell(0, "id", row.int("id"))?;
    let text = |name: &'static str| cell(id, name, row.text(name));
    Ok(StoredAlignment {
        id,
        alignment: NewAlignment {
            part: text("part")?,
            part_serial: text("part_serial")?,
            created_at: created_at_of(row, id)?,
            aligned: cell(id, "aligned", row.int("aligned"))? != 0,
            datum_ids: text("datum_ids")?,
            body_json: text("body_json")?,
        },
    })
}

/// Stores a calibration once.
pub(super) const CALIBRATION_INSERT: &str = "INSERT INTO calibrations (hash, sensor_toml, urdf, created_at) \
    VALUES (?, ?, ?, {time}) ON CONFLICT (hash) DO NOTHING";

/// What a backend does in its own terms: run the shared query text, and the few operations
/// whose SQL differs. Everything else is [`SqlStore`]'s, once for both.
#[async_trait::async_trait]
pub trait Engine: Send + Sync + 'static {
    /// The engine's name, as `/readyz` reports it.
    const NAME: &'static str;
    /// Its row.
    type Row: Cells + Send + Sync;

    /// The rows of a query.
    async fn rows(&self, c: &Clauses) -> Result<Vec<Self::Row>, sqlx::Error>;

    /// Runs a statement; the rows it changed.
    async fn execute(&self, c: &Clauses) -> Result<u64, sqlx::Error>;

    /// In one transaction: `first`, which returns an `id`, then the statements `then(id)`.
    async fn insert_then(
        &self,
        first: &Clauses,
        then: &(dyn Fn(i64) -> Vec<Clauses> + Send + Sync),
    ) -> Result<i64, sqlx::Error>;

    /// See [`InspectionStore::insert`].
    async fn insert(&self, record: &InspectionRecord, render: RenderBody<'_>) -> Result<StoredInspection, StoreError>;

    /// The query of [`COLUMNS`] of the inspection stored under a request key.
    fn by_key(key: &RequestKey) -> Clauses;

    /// A subquery of the id of each cell's newest inspection.
    const LAST_PER_CELL: &'static str;

    /// The query of [`InspectionStore::for_stats`] (rows of [`MEASURED_COLUMNS`]).
    fn for_stats(feature: &str, window: &TimeWindow, ids: IdRange) -> Clauses;

    /// See [`InspectionStore::make_partitions`].
    async fn make_partitions(&self, from: UtcTime) -> Result<(), StoreError>;

    /// See [`InspectionStore::drop_expired`].
    async fn drop_expired(&self, keep: std::time::Duration) -> Result<usize, StoreError>;

    /// See [`InspectionStore::close`].
    async fn close(&self);
}

/// `impl Engine for $engine` with what both backends write alike (running a [`Clauses`] on
/// the engine's `pool`, and a transaction of an insert and its dependants), around the items
/// given for the rest.
macro_rules! engine {
    ($engine:ty, $name:literal, $row:ty, $dialect:expr, { $($own:tt)* }) => {
        #[async_trait::async_trait]
        impl $crate::store::sql::Engine for $engine {
            const NAME: &'static str = $name;
            type Row = $row;

            async fn rows(&self, c: &$crate::store::sql::Clauses) -> Result<Vec<$row>, sqlx::Error> {
                let text = $dialect.render(&c.sql);
                $crate::store::sql::bind_values!(sqlx::query(&text), &c.binds).fetch_all(&self.pool).await
            }

            async fn execute(&self, c: &$crate::store::sql::Clauses) -> Result<u64, sqlx::Error> {
                let text = $dialect.render(&c.sql);
                let done = $crate::store::sql::bind_values!(sqlx::query(&text), &c.binds).execute(&self.pool).await?;
                Ok(done.rows_affected())
            }

            async fn insert_then(
                &self,
                first: &$crate::store::sql::Clauses,
                then: &(dyn Fn(i64) -> Vec<$crate::store::sql::Clauses> + Send + Sync),
            ) -> Result<i64, sqlx::Error> {
                use sqlx::Row as _;
                let mut tx = self.pool.begin().await?;
                let text = $dialect.render(&first.sql);
                let row = $crate::store::sql::bind_values!(sqlx::query(&text), &first.binds).fetch_one(&mut *tx).await?;
                let id: i64 = row.try_get("id")?;
                for c in then(id) {
                    let text = $dialect.render(&c.sql);
                    $crate::store::sql::bind_values!(sqlx::query(&text), &c.binds).execute(&mut *tx).await?;
                }
                tx.commit().await?;
                Ok(id)
            }

            $($own)*
        }
    };
}
pub(super) use engine;

/// A store on an [`Engine`]: [`super::SqliteStore`] or [`super::PgStore`].
#[derive(Clone)]
pub struct SqlStore<E> {
    pub(super) engine: E,
}

impl<E: Engine> SqlStore<E> {
    /// Rows of [`COLUMNS`].
    async fn inspections(&self, c: &Clauses) -> Result<Vec<StoredInspection>, StoreError> {
        inspections_of(&self.engine.rows(c).await?)
    }
}

/// A statement with its values.
pub(super) fn statement(sql: impl Into<String>, binds: Vec<Value>) -> Clauses {
    Clauses { sql: sql.into(), binds }
}

fn text(t: &str) -> Value {
    Value::Text(Some(t.to_string()))
}

#[async_trait::async_trait]
impl<E: Engine> InspectionStore for SqlStore<E> {
    fn backend(&self) -> &'static str {
        E::NAME
    }

    async fn ready(&self) -> Result<(), StoreError> {
        self.engine.execute(&Clauses::new("SELECT 1")).await?;
        Ok(())
    }

    async fn schema_version(&self) -> Result<i64, StoreError> {
        let rows = self.engine.rows(&Clauses::new("SELECT MAX(version) AS v FROM _sqlx_migrations")).await?;
        Ok(rows.first().map(|r| r.opt_int("v")).transpose()?.flatten().unwrap_or(0))
    }

    async fn referenced_images(&self) -> Result<std::collections::HashSet<String>, StoreError> {
        let q = Clauses::new("SELECT laser_sha256 AS sha FROM inspections UNION SELECT led_sha256 FROM inspections");
        self.engine.rows(&q).await?.iter().map(|r| Ok(r.text("sha")?)).collect()
    }

    async fn put_calibration(&self, hash: &str, calibration: &StoredCalibration) -> Result<(), StoreError> {
        let values = vec![
            text(hash),
            text(&calibration.sensor_toml),
            text(&calibration.urdf),
            text(&UtcTime::now().to_stored()),
        ];
        self.engine.execute(&statement(CALIBRATION_INSERT, values)).await?;
        Ok(())
    }

    async fn calibration(&self, hash: &str) -> Result<Option<StoredCalibration>, StoreError> {
        let q = statement("SELECT sensor_toml, urdf FROM calibrations WHERE hash = ?", vec![text(hash)]);
        let rows = self.engine.rows(&q).await?;
        rows.first()
            .map(|r| Ok(StoredCalibration { sensor_toml: r.text("sensor_toml")?, urdf: r.text("urdf")? }))
            .transpose()
    }

    async fn by_key(&self, key: &RequestKey) -> Result<Option<StoredInspection>, StoreError> {
        Ok(self.inspections(&E::by_key(key)).await?.pop())
    }

    async fn get(&self, id: i64) -> Result<Option<StoredInspection>, StoreError> {
        let mut c = Clauses::new(format!("SELECT {COLUMNS} FROM inspections WHERE 1 = 1"));
        c.int(" AND id = ?", Some(id));
        Ok(self.inspections(&c).await?.pop())
    }

    async fn insert(&self, record: &InspectionRecord, render: RenderBody<'_>) -> Result<StoredInspection, StoreError> {
        self.engine.insert(record, render).await
    }

    async fn list(&self, f: &Filter, limit: i64) -> Result<Vec<StoredInspection>, StoreError> {
        self.inspections(&Clauses::list(f, limit)).await
    }

    async fn after(&self, id: i64, limit: i64) -> Result<Vec<StoredInspection>, StoreError> {
        self.inspections(&Clauses::after(id, limit)).await
    }

    async fn for_stats(&self, feature: &str, window: &TimeWindow, ids: IdRange) -> Result<Vec<Measured>, StoreError> {
        self.engine.rows(&E::for_stats(feature, window, ids)).await?.iter().map(measured_of).collect()
    }

    async fn counts(&self, feature: &str, window: &TimeWindow, ids: IdRange) -> Result<VerdictCounts, StoreError> {
        let mut counts = VerdictCounts::default();
        for r in self.engine.rows(&Clauses::counts(feature, window, ids)).await? {
            add_count(&mut counts, &r)?;
        }
        Ok(counts)
    }

    async fn last_per_cell(&self) -> Result<Vec<StoredInspection>, StoreError> {
        let last = E::LAST_PER_CELL;
        self.inspections(&Clauses::new(format!("SELECT {COLUMNS} FROM inspections WHERE id IN ({last}) ORDER BY cell")))
            .await
    }

    async fn set_baseline(&self, b: &NewBaseline) -> Result<StoredBaseline, StoreError> {
        let limits = |id: i64| b.limits.iter().map(|l| statement(LIMITS_INSERT, limit_values(id, l))).collect();
        let id = self.engine.insert_then(&statement(BASELINE_INSERT, baseline_values(b)), &limits).await?;
        Ok(StoredBaseline { id, baseline: b.clone() })
    }

    async fn baseline(&self, feature: &str) -> Result<Option<StoredBaseline>, StoreError> {
        let rows = self.engine.rows(&statement(baseline_select(), vec![text(feature)])).await?;
        let Some(found) = rows.first().map(baseline_of).transpose()?.flatten() else { return Ok(None) };
        let q = statement(
            "SELECT * FROM baseline_limits WHERE baseline_id = ? ORDER BY characteristic",
            vec![Value::Int(Some(found.id))],
        );
        let limits = self.engine.rows(&q).await?.iter().map(limits_of).collect::<Result<Vec<_>, sqlx::Error>>()?;
        Ok(Some(found.with(feature, limits)))
    }

    async fn clear_baseline(&self, feature: &str, at: UtcTime) -> Result<bool, StoreError> {
        let done = self.engine.execute(&statement(BASELINE_CLEAR, vec![text(&at.to_stored()), text(feature)])).await?;
        Ok(done > 0)
    }

    async fn put_alignment(&self, a: &NewAlignment, aligned: &[AlignedRow]) -> Result<i64, StoreError> {
        let conflict = |e: sqlx::Error| match e {
            sqlx::Error::Database(d) if d.is_unique_violation() => StoreError::Conflict,
            e => StoreError::Database(e),
        };
        let values = vec![
            text(&a.part),
            text(&a.part_serial),
            text(&a.created_at.to_stored()),
            Value::Int(Some(i64::from(a.aligned))),
            text(&a.datum_ids),
            text(&a.body_json),
        ];
        let rows = |id: i64| aligned.iter().map(|r| statement(ALIGNED_INSERT, aligned_values(id, r))).collect();
        self.engine.insert_then(&statement(ALIGNMENT_INSERT, values), &rows).await.map_err(conflict)
    }

    async fn put_aligned(&self, alignment_id: i64, aligned: &[AlignedRow]) -> Result<(), StoreError> {
        for r in aligned {
            self.engine.execute(&statement(ALIGNED_INSERT, aligned_values(alignment_id, r))).await?;
        }
        Ok(())
    }

    async fn alignment(&self, part: &str, part_serial: &str) -> Result<Option<StoredAlignment>, StoreError> {
        let q = statement(
            "SELECT id, part, part_serial, {ts:created_at}, aligned, datum_ids, body_json FROM alignments \
             WHERE part = ? AND part_serial = ? ORDER BY id DESC LIMIT 1",
            vec![text(part), text(part_serial)],
        );
        self.engine.rows(&q).await?.first().map(alignment_of_row).transpose()
    }

    async fn aligned_of(&self, inspection_ids: &[i64], bodies: bool) -> Result<Vec<StoredAligned>, StoreError> {
        let columns = if bodies {
            "aligned.body_json, alignments.body_json AS alignment_json"
        } else {
            "'' AS body_json, '' AS alignment_json"
        };
        let select = ALIGNED_SELECT.replace("{bodies}", columns);
        let mut out = Vec::new();
        // A bounded number of placeholders per query (SQLite's default limit is 32 766).
        for chunk in inspection_ids.chunks(1000) {
            let marks = vec!["?"; chunk.len()].join(", ");
            let ids = chunk.iter().map(|&i| Value::Int(Some(i))).collect();
            let q = statement(format!("{select}({marks})"), ids);
            for r in self.engine.rows(&q).await? {
                out.push(aligned_of_row(&r)?);
            }
        }
        Ok(out)
    }

    async fn make_partitions(&self, from: UtcTime) -> Result<(), StoreError> {
        self.engine.make_partitions(from).await
    }

    async fn drop_expired(&self, keep: std::time::Duration) -> Result<usize, StoreError> {
        let dropped = self.engine.drop_expired(keep).await?;
        // The aligned judgements of the inspections dropped.
        self.engine
            .execute(&Clauses::new(
                "DELETE FROM aligned WHERE NOT EXISTS (SELECT 1 FROM inspections i WHERE i.id = aligned.inspection_id)",
            ))
            .await?;
        Ok(dropped)
    }

    async fn close(&self) {
        self.engine.close().await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_numbers_columns_are_read_and_written_by_the_same_names_in_the_same_order() {
        let names: Vec<&str> = Numbers::COLUMNS.iter().map(|(name, _)| *name).collect();
        let tail = |columns: &'static str| -> Vec<&'static str> {
            columns.split(", ").map(str::trim).skip_while(|c| *c != names[0]).collect()
        };
        assert_eq!(tail(COLUMNS), names);
        assert_eq!(tail(MEASURED_COLUMNS), names);
        assert_eq!(tail(INSERT_COLUMNS), names);
        let n = Numbers { dev_y_mm: 0.25, ..Numbers::default() };
        assert_eq!(Numbers::COLUMNS[5].1(&n), 0.25, "dev_y_mm reads its own field");
    }

    #[test]
    fn templates_render_in_each_dialect() {
        let t = "SELECT id, {ts:created_at} FROM t WHERE a = ? AND created_at >= {time} AND b = ? {x}";
        assert_eq!(
            Dialect::Sqlite.render(t),
            "SELECT id, created_at FROM t WHERE a = ? AND created_at >= ? AND b = ? {x}"
        );
        assert_eq!(
            Dialect::Postgres.render(t),
            "SELECT id, to_char(created_at AT TIME ZONE 'UTC', 'YYYY-MM-DD\"T\"HH24:MI:SS.MS\"Z\"') AS created_at \
             FROM t WHERE a = $1 AND created_at >= $2::timestamptz AND b = $3 {x}"
        );
    }
}
