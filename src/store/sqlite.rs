//! The [`InspectionStore`] in SQLite (sqlx, WAL, runtime-checked queries; migrations in
//! `migrations/` embedded at build time). The SQL keeps to what SQLite and PostgreSQL both
//! speak (`ON CONFLICT … DO NOTHING`, `RETURNING`, no untyped `? IS NULL`), so that a second
//! backend can share its text.

use super::{
    BaselineRange, Filter, FrozenLimits, IdRange, InspectionRecord, InspectionStore, Measured, NewBaseline, Numbers,
    RenderBody, RequestKey, StoreError, StoredBaseline, StoredCalibration, StoredInspection, TimeWindow, VerdictCounts,
};
use crate::time::UtcTime;
use sqlx::Row;
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteRow, SqliteSynchronous,
};
use std::path::Path;

/// The migrations this build knows.
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations");

/// How long a statement waits for a lock another connection or process holds, and a request
/// for a connection of the pool, before the store answers a resource fault (503).
pub const BUSY_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(5);

/// How to open a database.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OpenMode {
    /// Create the file when missing and migrate it to this build's schema (the service).
    Migrate,
    /// Never create, never migrate, never write (`PRAGMA query_only`): for export and other
    /// readers that may run beside a live service.
    ReadOnly,
}

/// The SQLite store.
#[derive(Clone)]
pub struct SqliteStore {
    pool: SqlitePool,
}

const COLUMNS: &str = "id, cell, request_id, content_hash, created_at, feature, part_serial, verdict, \
    response_json, meta_json, calibration_hash, tolerances_json, method, software_version, laser_sha256, led_sha256, \
    center_x_base_mm, center_y_base_mm, center_z_base_mm, diameter_mm, dev_x_mm, dev_y_mm, dev_normal_mm, \
    true_position_mm, diameter_dev_mm, normal_dev_deg";

/// What statistics read of a row ([`Measured`]): not the bodies (kilobytes a row).
const MEASURED_COLUMNS: &str = "id, created_at, part_serial, calibration_hash, software_version, \
    center_x_base_mm, center_y_base_mm, center_z_base_mm, diameter_mm, dev_x_mm, dev_y_mm, dev_normal_mm, \
    true_position_mm, diameter_dev_mm, normal_dev_deg";

/// Reads one column, naming the row and column when it cannot be read.
fn column<'r, T: sqlx::Decode<'r, sqlx::Sqlite> + sqlx::Type<sqlx::Sqlite>>(
    row: &'r SqliteRow,
    id: i64,
    name: &'static str,
) -> Result<T, StoreError> {
    row.try_get(name).map_err(|e| StoreError::Corrupt { id, column: name, message: e.to_string() })
}

/// Parses a text column into a domain value.
fn parsed<T>(
    id: i64,
    name: &'static str,
    text: &str,
    parse: impl FnOnce(&str) -> Result<T, String>,
) -> Result<T, StoreError> {
    parse(text).map_err(|message| StoreError::Corrupt { id, column: name, message })
}

fn numbers_of(row: &SqliteRow, id: i64) -> Result<Option<Numbers>, StoreError> {
    let Some(x) = column::<Option<f64>>(row, id, "center_x_base_mm")? else { return Ok(None) };
    Ok(Some(Numbers {
        center_in_base_mm: [x, column(row, id, "center_y_base_mm")?, column(row, id, "center_z_base_mm")?],
        diameter_mm: column(row, id, "diameter_mm")?,
        dev_x_mm: column(row, id, "dev_x_mm")?,
        dev_y_mm: column(row, id, "dev_y_mm")?,
        dev_normal_mm: column(row, id, "dev_normal_mm")?,
        true_position_mm: column(row, id, "true_position_mm")?,
        diameter_dev_mm: column(row, id, "diameter_dev_mm")?,
        normal_dev_deg: column(row, id, "normal_dev_deg")?,
    }))
}

fn measured_of(row: &SqliteRow) -> Result<Measured, StoreError> {
    let id: i64 = column(row, 0, "id")?;
    let text = |name: &'static str| column::<String>(row, id, name);
    Ok(Measured {
        inspection_id: id,
        created_at: parsed(id, "created_at", &text("created_at")?, UtcTime::from_stored)?,
        part_serial: column(row, id, "part_serial")?,
        calibration_hash: text("calibration_hash")?,
        software_version: text("software_version")?,
        numbers: numbers_of(row, id)?.ok_or(StoreError::Corrupt {
            id,
            column: "center_x_base_mm",
            message: "a measured inspection without its numbers".into(),
        })?,
    })
}

fn inspection_of(row: &SqliteRow) -> Result<StoredInspection, StoreError> {
    let id: i64 = column(row, 0, "id")?;
    let text = |name: &'static str| column::<String>(row, id, name);
    let tolerances = match column::<Option<String>>(row, id, "tolerances_json")? {
        Some(t) => Some(parsed(id, "tolerances_json", &t, |t| serde_json::from_str(t).map_err(|e| e.to_string()))?),
        None => None,
    };
    Ok(StoredInspection {
        id,
        response_json: text("response_json")?,
        record: InspectionRecord {
            key: RequestKey { cell: text("cell")?, request_id: text("request_id")? },
            content_hash: text("content_hash")?,
            created_at: parsed(id, "created_at", &text("created_at")?, UtcTime::from_stored)?,
            feature: text("feature")?,
            part_serial: column(row, id, "part_serial")?,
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

fn inspections_of(rows: &[SqliteRow]) -> Result<Vec<StoredInspection>, StoreError> {
    rows.iter().map(inspection_of).collect()
}

/// A query's text with its bound text values, built clause by clause so that no clause
/// needs an untyped `? IS NULL`.
struct Clauses {
    sql: String,
    binds: Vec<String>,
}

impl Clauses {
    fn text(&mut self, clause: &str, value: Option<&str>) {
        if let Some(v) = value {
            self.sql.push_str(clause);
            self.binds.push(v.to_string());
        }
    }

    /// Id bounds, written into the text (integers need no binding, and a text bind would not
    /// compare as a number in PostgreSQL).
    fn ids(&mut self, prefix: &str, ids: IdRange) {
        if let Some(from) = ids.from {
            self.sql.push_str(&format!(" AND {prefix}id >= {from}"));
        }
        if let Some(to) = ids.to {
            self.sql.push_str(&format!(" AND {prefix}id <= {to}"));
        }
    }

    /// The query with its text values bound.
    fn query(&self) -> sqlx::query::Query<'_, sqlx::Sqlite, sqlx::sqlite::SqliteArguments<'_>> {
        self.binds.iter().fold(sqlx::query(&self.sql), |q, b| q.bind(b))
    }

    fn window(&mut self, prefix: &str, w: &TimeWindow) {
        self.text(&format!(" AND {prefix}created_at >= ?"), w.since.map(|t| t.to_stored()).as_deref());
        self.text(&format!(" AND {prefix}created_at < ?"), w.until.map(|t| t.to_stored()).as_deref());
    }
}

impl SqliteStore {
    /// Opens a database file. [`OpenMode::Migrate`] creates it (and its folder) when missing,
    /// in WAL mode with `synchronous = FULL`, and migrates it; a database of a newer schema is
    /// refused in either mode.
    ///
    /// # Errors
    /// [`StoreError::NewerSchema`], [`StoreError::OlderSchema`] (read-only),
    /// [`StoreError::Missing`] (read-only), database and I/O errors.
    pub async fn open(database: &Path, mode: OpenMode) -> Result<Self, StoreError> {
        let path = database.display().to_string();
        if mode == OpenMode::ReadOnly && !database.is_file() {
            return Err(StoreError::Missing(path));
        }
        if let Some(parent) = database.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)?;
        }
        // FULL: in WAL mode a commit is then durable on power loss, not only on a crash of
        // the process (NORMAL may lose the last transactions on power loss).
        let mut options = SqliteConnectOptions::new()
            .filename(database)
            .create_if_missing(mode == OpenMode::Migrate)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Full)
            .foreign_keys(true)
            .busy_timeout(BUSY_TIMEOUT)
            // A page cache of 32 MiB a connection (SQLite's default is 2 MiB): the statistics
            // of a feature read thousands of rows, each a few pages with its bodies, and every
            // page missed is a pread through the kernel.
            .pragma("cache_size", "-32768");
        if mode == OpenMode::ReadOnly {
            options = options.pragma("query_only", "ON");
        }
        let unreadable = |e: sqlx::Error| match &e {
            // SQLITE_NOTADB (26) and SQLITE_CORRUPT (11, with its extended codes).
            sqlx::Error::Database(d)
                if d.code().and_then(|c| c.parse::<i32>().ok()).is_some_and(|c| matches!(c & 0xff, 11 | 26)) =>
            {
                StoreError::Unreadable { path: path.clone(), message: d.message().to_string() }
            }
            _ => StoreError::Database(e),
        };
        let pool = SqlitePoolOptions::new()
            .max_connections(4)
            .acquire_timeout(BUSY_TIMEOUT)
            .connect_with(options)
            .await
            .map_err(unreadable)?;
        let known = MIGRATOR.iter().map(|m| m.version).max().unwrap_or(0);
        let has_table: i64 =
            sqlx::query_scalar("SELECT COUNT(*) FROM sqlite_master WHERE type = 'table' AND name = '_sqlx_migrations'")
                .fetch_one(&pool)
                .await
                .map_err(unreadable)?;
        let applied: Option<i64> = if has_table > 0 {
            sqlx::query_scalar("SELECT MAX(version) FROM _sqlx_migrations").fetch_one(&pool).await?
        } else {
            None
        };
        let version = applied.unwrap_or(0);
        if version > known {
            pool.close().await;
            return Err(StoreError::NewerSchema { path, version, known });
        }
        match mode {
            OpenMode::Migrate => MIGRATOR.run(&pool).await?,
            OpenMode::ReadOnly if version < known => {
                pool.close().await;
                return Err(StoreError::OlderSchema { path, version, known });
            }
            OpenMode::ReadOnly => {}
        }
        Ok(Self { pool })
    }
}

#[async_trait::async_trait]
impl InspectionStore for SqliteStore {
    async fn ready(&self) -> Result<(), StoreError> {
        sqlx::query("SELECT 1").execute(&self.pool).await?;
        Ok(())
    }

    async fn referenced_images(&self) -> Result<std::collections::HashSet<String>, StoreError> {
        let shas: Vec<String> =
            sqlx::query_scalar("SELECT laser_sha256 FROM inspections UNION SELECT led_sha256 FROM inspections")
                .fetch_all(&self.pool)
                .await?;
        Ok(shas.into_iter().collect())
    }

    async fn put_calibration(&self, hash: &str, calibration: &StoredCalibration) -> Result<(), StoreError> {
        sqlx::query(
            "INSERT INTO calibrations (hash, sensor_toml, urdf, created_at) VALUES (?, ?, ?, ?) \
             ON CONFLICT (hash) DO NOTHING",
        )
        .bind(hash)
        .bind(&calibration.sensor_toml)
        .bind(&calibration.urdf)
        .bind(UtcTime::now().to_stored())
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    async fn calibration(&self, hash: &str) -> Result<Option<StoredCalibration>, StoreError> {
        let row = sqlx::query("SELECT sensor_toml, urdf FROM calibrations WHERE hash = ?")
            .bind(hash)
            .fetch_optional(&self.pool)
            .await?;
        row.map(|r| Ok(StoredCalibration { sensor_toml: r.try_get("sensor_toml")?, urdf: r.try_get("urdf")? }))
            .transpose()
    }

    async fn by_key(&self, key: &RequestKey) -> Result<Option<StoredInspection>, StoreError> {
        let sql = format!("SELECT {COLUMNS} FROM inspections WHERE cell = ? AND request_id = ?");
        let row = sqlx::query(&sql).bind(&key.cell).bind(&key.request_id).fetch_optional(&self.pool).await?;
        row.as_ref().map(inspection_of).transpose()
    }

    async fn get(&self, id: i64) -> Result<Option<StoredInspection>, StoreError> {
        let sql = format!("SELECT {COLUMNS} FROM inspections WHERE id = ?");
        let row = sqlx::query(&sql).bind(id).fetch_optional(&self.pool).await?;
        row.as_ref().map(inspection_of).transpose()
    }

    async fn insert(&self, new: &InspectionRecord, render: RenderBody<'_>) -> Result<StoredInspection, StoreError> {
        let tolerances = new
            .tolerances
            .as_ref()
            .map(serde_json::to_string)
            .transpose()
            .map_err(|e| StoreError::Body(format!("tolerances: {e}")))?;
        let n = new.numbers;
        let mut tx = self.pool.begin().await?;
        let inserted = sqlx::query(
            "INSERT INTO inspections (cell, request_id, content_hash, created_at, feature, part_serial, verdict, \
             response_json, meta_json, calibration_hash, tolerances_json, method, software_version, laser_sha256, \
             led_sha256, center_x_base_mm, center_y_base_mm, center_z_base_mm, diameter_mm, dev_x_mm, dev_y_mm, \
             dev_normal_mm, true_position_mm, diameter_dev_mm, normal_dev_deg) \
             VALUES (?, ?, ?, ?, ?, ?, ?, '', ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?) RETURNING id",
        )
        .bind(&new.key.cell)
        .bind(&new.key.request_id)
        .bind(&new.content_hash)
        .bind(new.created_at.to_stored())
        .bind(&new.feature)
        .bind(&new.part_serial)
        .bind(new.verdict.name())
        .bind(&new.meta_json)
        .bind(&new.calibration_hash)
        .bind(&tolerances)
        .bind(new.method.name())
        .bind(&new.software_version)
        .bind(&new.laser_sha256)
        .bind(&new.led_sha256)
        .bind(n.map(|n| n.center_in_base_mm[0]))
        .bind(n.map(|n| n.center_in_base_mm[1]))
        .bind(n.map(|n| n.center_in_base_mm[2]))
        .bind(n.map(|n| n.diameter_mm))
        .bind(n.map(|n| n.dev_x_mm))
        .bind(n.map(|n| n.dev_y_mm))
        .bind(n.map(|n| n.dev_normal_mm))
        .bind(n.map(|n| n.true_position_mm))
        .bind(n.map(|n| n.diameter_dev_mm))
        .bind(n.map(|n| n.normal_dev_deg))
        .fetch_one(&mut *tx)
        .await;
        let id: i64 = match inserted {
            Ok(row) => row.try_get("id")?,
            Err(sqlx::Error::Database(e)) if e.is_unique_violation() => return Err(StoreError::Conflict),
            Err(e) => return Err(e.into()),
        };
        // On an error here the transaction is dropped, and rolled back: no row without a body.
        let body = render(id).map_err(StoreError::Body)?;
        sqlx::query("UPDATE inspections SET response_json = ? WHERE id = ?")
            .bind(&body)
            .bind(id)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(StoredInspection { id, response_json: body, record: new.clone() })
    }

    async fn list(&self, f: &Filter, limit: i64) -> Result<Vec<StoredInspection>, StoreError> {
        let mut c = Clauses { sql: format!("SELECT {COLUMNS} FROM inspections WHERE 1 = 1"), binds: Vec::new() };
        c.text(" AND feature = ?", f.feature.as_deref());
        c.text(" AND part_serial = ?", f.part_serial.as_deref());
        c.text(" AND cell = ?", f.cell.as_deref());
        c.text(" AND verdict = ?", f.verdict.map(|v| v.name()));
        c.window("", &f.window);
        if f.before_id.is_some() {
            c.sql.push_str(" AND id < ?");
        }
        c.sql.push_str(" ORDER BY id DESC LIMIT ?");
        let mut q = c.query();
        if let Some(id) = f.before_id {
            q = q.bind(id);
        }
        let rows = q.bind(limit).fetch_all(&self.pool).await?;
        inspections_of(&rows)
    }

    async fn for_stats(&self, feature: &str, window: &TimeWindow, ids: IdRange) -> Result<Vec<Measured>, StoreError> {
        // "The last inspection of a part within the window and the ids": one grouping pass
        // over the feature's index (a correlated subquery per row took 113 s on 20 000 rows).
        let mut c = Clauses {
            sql: format!(
                "SELECT {MEASURED_COLUMNS} FROM inspections WHERE id IN \
                 (SELECT MAX(id) FROM inspections WHERE feature = ? AND verdict <> 'error'"
            ),
            binds: vec![feature.to_string()],
        };
        c.window("", window);
        c.ids("", ids);
        c.sql.push_str(" GROUP BY COALESCE(part_serial, '#' || id)) ORDER BY created_at, id");
        c.query().fetch_all(&self.pool).await?.iter().map(measured_of).collect()
    }

    async fn counts(&self, feature: &str, window: &TimeWindow, ids: IdRange) -> Result<VerdictCounts, StoreError> {
        let mut k = Clauses {
            sql: "SELECT verdict, COUNT(*) AS n FROM inspections WHERE feature = ?".into(),
            binds: vec![feature.to_string()],
        };
        k.window("", window);
        k.ids("", ids);
        k.sql.push_str(" GROUP BY verdict");
        let mut counts = VerdictCounts::default();
        for r in k.query().fetch_all(&self.pool).await? {
            let verdict: String = r.try_get("verdict")?;
            let verdict = parsed(0, "verdict", &verdict, str::parse)?;
            counts.add(verdict, r.try_get("n")?);
        }
        Ok(counts)
    }

    async fn last_per_cell(&self) -> Result<Vec<StoredInspection>, StoreError> {
        let sql = format!(
            "SELECT {COLUMNS} FROM inspections WHERE id IN (SELECT MAX(id) FROM inspections GROUP BY cell) ORDER BY cell"
        );
        inspections_of(&sqlx::query(&sql).fetch_all(&self.pool).await?)
    }

    async fn set_baseline(&self, b: &NewBaseline) -> Result<StoredBaseline, StoreError> {
        let time = |t: Option<UtcTime>| t.map(|t| t.to_stored());
        let mut tx = self.pool.begin().await?;
        let row = sqlx::query(
            "INSERT INTO baselines (feature, from_id, to_id, since, until, subgroup_size, set_at, set_by) \
             VALUES (?, ?, ?, ?, ?, ?, ?, ?) RETURNING id",
        )
        .bind(&b.feature)
        .bind(b.range.from_id)
        .bind(b.range.to_id)
        .bind(time(b.range.window.since))
        .bind(time(b.range.window.until))
        .bind(b.subgroup_size)
        .bind(b.set_at.to_stored())
        .bind(&b.set_by)
        .fetch_one(&mut *tx)
        .await?;
        let id: i64 = row.try_get("id")?;
        for l in &b.limits {
            sqlx::query(
                "INSERT INTO baseline_limits (baseline_id, characteristic, points, center, location_sigma, \
                 location_lcl, location_ucl, spread_center, spread_lcl, spread_ucl, sigma_within) \
                 VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            )
            .bind(id)
            .bind(&l.characteristic)
            .bind(l.points)
            .bind(l.center)
            .bind(l.location_sigma)
            .bind(l.location_lcl)
            .bind(l.location_ucl)
            .bind(l.spread_center)
            .bind(l.spread_lcl)
            .bind(l.spread_ucl)
            .bind(l.sigma_within)
            .execute(&mut *tx)
            .await?;
        }
        tx.commit().await?;
        Ok(StoredBaseline { id, baseline: b.clone() })
    }

    async fn baseline(&self, feature: &str) -> Result<Option<StoredBaseline>, StoreError> {
        let Some(row) = sqlx::query(
            "SELECT id, from_id, to_id, since, until, subgroup_size, set_at, set_by, cleared_at FROM baselines \
             WHERE feature = ? ORDER BY id DESC LIMIT 1",
        )
        .bind(feature)
        .fetch_optional(&self.pool)
        .await?
        else {
            return Ok(None);
        };
        let id: i64 = row.try_get("id")?;
        if row.try_get::<Option<String>, _>("cleared_at")?.is_some() {
            return Ok(None);
        }
        let time = |name: &'static str| -> Result<Option<UtcTime>, StoreError> {
            let text: Option<String> = row.try_get(name)?;
            text.map(|t| parsed(id, name, &t, UtcTime::from_stored)).transpose()
        };
        let range = BaselineRange {
            from_id: row.try_get("from_id")?,
            to_id: row.try_get("to_id")?,
            window: TimeWindow { since: time("since")?, until: time("until")? },
        };
        let set_at = time("set_at")?.ok_or(StoreError::Corrupt { id, column: "set_at", message: "NULL".into() })?;
        let limits = sqlx::query("SELECT * FROM baseline_limits WHERE baseline_id = ? ORDER BY characteristic")
            .bind(id)
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(|r| {
                Ok(FrozenLimits {
                    characteristic: r.try_get("characteristic")?,
                    points: r.try_get("points")?,
                    center: r.try_get("center")?,
                    location_sigma: r.try_get("location_sigma")?,
                    location_lcl: r.try_get("location_lcl")?,
                    location_ucl: r.try_get("location_ucl")?,
                    spread_center: r.try_get("spread_center")?,
                    spread_lcl: r.try_get("spread_lcl")?,
                    spread_ucl: r.try_get("spread_ucl")?,
                    sigma_within: r.try_get("sigma_within")?,
                })
            })
            .collect::<Result<Vec<_>, sqlx::Error>>()?;
        let baseline = NewBaseline {
            feature: feature.to_string(),
            range,
            subgroup_size: row.try_get("subgroup_size")?,
            set_at,
            set_by: row.try_get("set_by")?,
            limits,
        };
        Ok(Some(StoredBaseline { id, baseline }))
    }

    async fn clear_baseline(&self, feature: &str, at: UtcTime) -> Result<bool, StoreError> {
        let done = sqlx::query(
            "UPDATE baselines SET cleared_at = ? WHERE cleared_at IS NULL AND id = \
             (SELECT MAX(id) FROM baselines WHERE feature = ?)",
        )
        .bind(at.to_stored())
        .bind(feature)
        .execute(&self.pool)
        .await?;
        Ok(done.rows_affected() > 0)
    }

    async fn close(&self) {
        self.pool.close().await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::inspect::Verdict;
    use crate::measure::Method;

    fn record(request_id: &str, verdict: Verdict, at: &str) -> InspectionRecord {
        InspectionRecord {
            key: RequestKey { cell: "c1".into(), request_id: request_id.into() },
            content_hash: "h".into(),
            created_at: UtcTime::parse_rfc3339(at).unwrap(),
            feature: "PH001".into(),
            part_serial: Some(format!("S-{request_id}")),
            verdict,
            meta_json: "{}".into(),
            calibration_hash: "cal".into(),
            tolerances: None,
            method: Method::Robust,
            software_version: "test".into(),
            laser_sha256: "aa".into(),
            led_sha256: "bb".into(),
            numbers: (verdict != Verdict::Error).then(Numbers::default),
        }
    }

    async fn fresh(name: &str) -> (SqliteStore, std::path::PathBuf) {
        let dir = std::env::temp_dir().join(format!("holesight-store-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let db = dir.join("h.db");
        let store = SqliteStore::open(&db, OpenMode::Migrate).await.unwrap();
        let cal = StoredCalibration { sensor_toml: "s".into(), urdf: "u".into() };
        store.put_calibration("cal", &cal).await.unwrap();
        store.put_calibration("cal", &cal).await.unwrap();
        (store, db)
    }

    #[tokio::test]
    async fn rows_round_trip_and_a_failing_body_stores_nothing() {
        let (store, _) = fresh("round-trip").await;
        let r = record("r1", Verdict::Pass, "2026-12-16T08:00:00.000Z");
        let stored = store.insert(&r, &|id| Ok(format!("{{\"id\":{id}}}"))).await.unwrap();
        assert_eq!(store.get(stored.id).await.unwrap(), Some(stored.clone()));
        assert_eq!(store.by_key(&r.key).await.unwrap().map(|s| s.id), Some(stored.id));
        assert!(matches!(store.insert(&r, &|_| Ok(String::new())).await, Err(StoreError::Conflict)));
        let r2 = record("r2", Verdict::Error, "2026-12-16T09:00:00.000Z");
        let refused = store.insert(&r2, &|_| Err("no body".into())).await;
        assert!(matches!(refused, Err(StoreError::Body(_))), "{refused:?}");
        assert_eq!(store.by_key(&r2.key).await.unwrap(), None, "rolled back");
        let window = TimeWindow { since: Some(UtcTime::parse_rfc3339("2026-12-16T08:00:00Z").unwrap()), until: None };
        let rows = store.for_stats("PH001", &window, IdRange::default()).await.unwrap();
        let counts = store.counts("PH001", &window, IdRange::default()).await.unwrap();
        assert_eq!((rows.len(), counts), (1, VerdictCounts { pass: 1, fail: 0, error: 0 }));
    }

    #[tokio::test]
    async fn every_connection_is_in_wal_mode_with_full_synchronous_commits() {
        let (store, _) = fresh("durability").await;
        // More connections than the pool keeps idle: each is opened with the same pragmas.
        let mut held = Vec::new();
        for _ in 0..4 {
            let mut conn = store.pool.acquire().await.unwrap();
            let mode: String = sqlx::query_scalar("PRAGMA journal_mode").fetch_one(&mut *conn).await.unwrap();
            let sync: i64 = sqlx::query_scalar("PRAGMA synchronous").fetch_one(&mut *conn).await.unwrap();
            assert_eq!((mode.as_str(), sync), ("wal", 2), "WAL with synchronous = FULL (2)");
            held.push(conn);
        }
        // The database is locked for no longer than the busy timeout: a bounded wait.
        let busy: i64 = sqlx::query_scalar("PRAGMA busy_timeout").fetch_one(&mut *held[0]).await.unwrap();
        assert_eq!(busy, BUSY_TIMEOUT.as_millis() as i64);
    }

    #[test]
    fn resource_faults_are_told_from_defects() {
        use std::io::{Error, ErrorKind};
        assert!(StoreError::Io(Error::from_raw_os_error(28)).is_resource_fault(), "ENOSPC");
        assert!(StoreError::Io(Error::from(ErrorKind::PermissionDenied)).is_resource_fault());
        assert!(!StoreError::Io(Error::from(ErrorKind::InvalidInput)).is_resource_fault(), "a bad name is a defect");
        assert!(StoreError::Database(sqlx::Error::PoolTimedOut).is_resource_fault());
        assert!(!StoreError::Conflict.is_resource_fault());
        assert!(!StoreError::Body("x".into()).is_resource_fault());
    }

    #[tokio::test]
    async fn a_baseline_round_trips_is_superseded_and_cleared_but_kept() {
        let (store, db) = fresh("baseline").await;
        assert_eq!(store.baseline("PH001").await.unwrap(), None);
        let at = UtcTime::parse_rfc3339("2026-12-16T08:00:00Z").unwrap();
        let limits = |center: f64| FrozenLimits {
            characteristic: "dev_x_mm".into(),
            points: 25,
            center,
            location_sigma: 0.002,
            location_lcl: center - 0.006,
            location_ucl: center + 0.006,
            spread_center: 0.00226,
            spread_lcl: 0.0,
            spread_ucl: 0.00739,
            sigma_within: 0.002,
        };
        let mut b = NewBaseline {
            feature: "PH001".into(),
            range: BaselineRange { from_id: Some(3), to_id: None, window: TimeWindow { since: Some(at), until: None } },
            subgroup_size: 1,
            set_at: at,
            set_by: "admin".into(),
            limits: vec![limits(0.001)],
        };
        let first = store.set_baseline(&b).await.unwrap();
        assert_eq!(store.baseline("PH001").await.unwrap(), Some(first.clone()));
        assert_eq!(store.baseline("PH002").await.unwrap(), None, "per feature");
        b.limits = vec![limits(0.004)];
        let second = store.set_baseline(&b).await.unwrap();
        assert!(second.id > first.id);
        assert_eq!(store.baseline("PH001").await.unwrap().unwrap().baseline.limits[0].center, 0.004, "superseded");
        assert!(store.clear_baseline("PH001", at).await.unwrap());
        assert_eq!(store.baseline("PH001").await.unwrap(), None, "cleared: no baseline, not the older one");
        assert!(!store.clear_baseline("PH001", at).await.unwrap());
        let pool = store_pool(&db).await;
        let kept: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM baselines").fetch_one(&pool).await.unwrap();
        assert_eq!(kept, 2, "baselines are kept for the record");
    }

    #[tokio::test]
    async fn an_unreadable_row_fails_the_page_instead_of_vanishing_from_it() {
        let (store, _) = fresh("corrupt").await;
        for k in 0..3 {
            let r = record(&format!("r{k}"), Verdict::Pass, "2026-12-16T08:00:00.000Z");
            store.insert(&r, &|id| Ok(id.to_string())).await.unwrap();
        }
        sqlx::query("UPDATE inspections SET created_at = 'yesterday' WHERE request_id = 'r1'")
            .execute(&store.pool)
            .await
            .unwrap();
        let page = store.list(&Filter::default(), 10).await;
        assert!(
            matches!(&page, Err(StoreError::Corrupt { column: "created_at", .. })),
            "the old code dropped the row silently: {page:?}"
        );
    }

    #[tokio::test]
    async fn a_read_only_open_never_creates_migrates_or_writes() {
        let dir = std::env::temp_dir().join(format!("holesight-store-ro-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let missing = SqliteStore::open(&dir.join("none.db"), OpenMode::ReadOnly).await;
        assert!(matches!(missing, Err(StoreError::Missing(_))));
        assert!(!dir.join("none.db").exists());
        let (store, db) = fresh("ro").await;
        store.close().await;
        let ro = SqliteStore::open(&db, OpenMode::ReadOnly).await.unwrap();
        let r = record("r1", Verdict::Pass, "2026-12-16T08:00:00.000Z");
        assert!(ro.insert(&r, &|id| Ok(id.to_string())).await.is_err(), "query_only");
        // A database at an older schema is not migrated by a reader.
        sqlx::query("DELETE FROM _sqlx_migrations WHERE version > 1").execute(&store_pool(&db).await).await.unwrap();
        let older = SqliteStore::open(&db, OpenMode::ReadOnly).await;
        assert!(matches!(older, Err(StoreError::OlderSchema { version: 1, .. })), "{:?}", older.err());
    }

    async fn store_pool(db: &Path) -> SqlitePool {
        SqlitePool::connect_with(SqliteConnectOptions::new().filename(db)).await.unwrap()
    }
}
