//! The [`InspectionStore`] in SQLite (sqlx, WAL, runtime-checked queries; migrations in
//! `migrations/sqlite/` embedded at build time). The query text is shared with PostgreSQL
//! ([`super::sql`]); what is SQLite's own is the file, its pragmas and the schema check.

use super::sql::{
    BASELINE_CLEAR, BASELINE_INSERT, CALIBRATION_INSERT, COLUMNS, Clauses, Dialect, INSERT_COLUMNS, INSERT_VALUES,
    LIMITS_INSERT, add_count, baseline_of, baseline_select, baseline_values, bind_values, inspections_of, limit_values,
    measured_of, record_values,
};
use super::{
    Filter, IdRange, InspectionRecord, InspectionStore, Measured, NewBaseline, RenderBody, RequestKey, StoreError,
    StoredBaseline, StoredCalibration, StoredInspection, TimeWindow, VerdictCounts,
};
use crate::time::UtcTime;
use sqlx::Row;
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteRow, SqliteSynchronous,
};
use std::path::Path;

/// The migrations this build knows.
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations/sqlite");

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

/// Renders a template for SQLite.
fn sql(template: &str) -> String {
    Dialect::Sqlite.render(template)
}

/// The query of [`Clauses`], with its values bound.
async fn fetch(pool: &SqlitePool, c: &Clauses) -> Result<Vec<SqliteRow>, sqlx::Error> {
    let text = sql(&c.sql);
    bind_values!(sqlx::query(&text), &c.binds).fetch_all(pool).await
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
    fn backend(&self) -> &'static str {
        "sqlite"
    }

    async fn ready(&self) -> Result<(), StoreError> {
        sqlx::query("SELECT 1").execute(&self.pool).await?;
        Ok(())
    }

    async fn schema_version(&self) -> Result<i64, StoreError> {
        Ok(sqlx::query_scalar("SELECT MAX(version) FROM _sqlx_migrations").fetch_one(&self.pool).await?)
    }

    async fn referenced_images(&self) -> Result<std::collections::HashSet<String>, StoreError> {
        let shas: Vec<String> =
            sqlx::query_scalar("SELECT laser_sha256 FROM inspections UNION SELECT led_sha256 FROM inspections")
                .fetch_all(&self.pool)
                .await?;
        Ok(shas.into_iter().collect())
    }

    async fn put_calibration(&self, hash: &str, calibration: &StoredCalibration) -> Result<(), StoreError> {
        sqlx::query(&sql(CALIBRATION_INSERT))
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
        let mut c = Clauses::new(format!("SELECT {COLUMNS} FROM inspections WHERE 1 = 1"));
        c.text(" AND cell = ?", Some(&key.cell));
        c.text(" AND request_id = ?", Some(&key.request_id));
        Ok(inspections_of(&fetch(&self.pool, &c).await?)?.pop())
    }

    async fn get(&self, id: i64) -> Result<Option<StoredInspection>, StoreError> {
        let mut c = Clauses::new(format!("SELECT {COLUMNS} FROM inspections WHERE 1 = 1"));
        c.int(" AND id = ?", Some(id));
        Ok(inspections_of(&fetch(&self.pool, &c).await?)?.pop())
    }

    async fn insert(&self, new: &InspectionRecord, render: RenderBody<'_>) -> Result<StoredInspection, StoreError> {
        let values = record_values(new, "")?;
        let mut tx = self.pool.begin().await?;
        let text = sql(&format!("INSERT INTO inspections ({INSERT_COLUMNS}) VALUES ({INSERT_VALUES}) RETURNING id"));
        let inserted = bind_values!(sqlx::query(&text), &values).fetch_one(&mut *tx).await;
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
        inspections_of(&fetch(&self.pool, &Clauses::list(f, limit)).await?)
    }

    async fn after(&self, id: i64, limit: i64) -> Result<Vec<StoredInspection>, StoreError> {
        inspections_of(&fetch(&self.pool, &Clauses::after(id, limit)).await?)
    }

    async fn for_stats(&self, feature: &str, window: &TimeWindow, ids: IdRange) -> Result<Vec<Measured>, StoreError> {
        fetch(&self.pool, &Clauses::for_stats(feature, window, ids)).await?.iter().map(measured_of).collect()
    }

    async fn counts(&self, feature: &str, window: &TimeWindow, ids: IdRange) -> Result<VerdictCounts, StoreError> {
        let mut counts = VerdictCounts::default();
        for r in fetch(&self.pool, &Clauses::counts(feature, window, ids)).await? {
            add_count(&mut counts, &r)?;
        }
        Ok(counts)
    }

    async fn last_per_cell(&self) -> Result<Vec<StoredInspection>, StoreError> {
        let text = sql(&format!(
            "SELECT {COLUMNS} FROM inspections WHERE id IN (SELECT MAX(id) FROM inspections GROUP BY cell) ORDER BY cell"
        ));
        inspections_of(&sqlx::query(&text).fetch_all(&self.pool).await?)
    }

    async fn set_baseline(&self, b: &NewBaseline) -> Result<StoredBaseline, StoreError> {
        let mut tx = self.pool.begin().await?;
        let (insert, values) = (sql(BASELINE_INSERT), baseline_values(b));
        let row = bind_values!(sqlx::query(&insert), &values).fetch_one(&mut *tx).await?;
        let id: i64 = row.try_get("id")?;
        let insert = sql(LIMITS_INSERT);
        for l in &b.limits {
            let values = limit_values(id, l);
            bind_values!(sqlx::query(&insert), &values).execute(&mut *tx).await?;
        }
        tx.commit().await?;
        Ok(StoredBaseline { id, baseline: b.clone() })
    }

    async fn baseline(&self, feature: &str) -> Result<Option<StoredBaseline>, StoreError> {
        let row = sqlx::query(&sql(&baseline_select())).bind(feature).fetch_optional(&self.pool).await?;
        let Some(found) = row.as_ref().map(baseline_of).transpose()?.flatten() else { return Ok(None) };
        let limits = sqlx::query("SELECT * FROM baseline_limits WHERE baseline_id = ? ORDER BY characteristic")
            .bind(found.id)
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(super::sql::limits_of)
            .collect::<Result<Vec<_>, sqlx::Error>>()?;
        Ok(Some(found.with(feature, limits)))
    }

    async fn clear_baseline(&self, feature: &str, at: UtcTime) -> Result<bool, StoreError> {
        let done = sqlx::query(&sql(BASELINE_CLEAR)).bind(at.to_stored()).bind(feature).execute(&self.pool).await?;
        Ok(done.rows_affected() > 0)
    }

    async fn drop_expired(&self, keep: std::time::Duration) -> Result<usize, StoreError> {
        let keep_ms = i64::try_from(keep.as_millis()).unwrap_or(i64::MAX);
        let Some(cutoff) = UtcTime::from_millis(UtcTime::now().as_millis().saturating_sub(keep_ms)) else {
            return Ok(0);
        };
        let done = sqlx::query("DELETE FROM inspections WHERE created_at < ?")
            .bind(cutoff.to_stored())
            .execute(&self.pool)
            .await?;
        Ok(usize::try_from(done.rows_affected()).unwrap_or(usize::MAX))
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
    use crate::store::{BaselineRange, FrozenLimits, Numbers};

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
