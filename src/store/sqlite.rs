//! The [`InspectionStore`] in SQLite (sqlx, WAL, runtime-checked queries; migrations in
//! `migrations/sqlite/` embedded at build time). The query text is shared with PostgreSQL
//! ([`super::sql`]); what is SQLite's own is the file, its pragmas and the schema check.

use super::sql::{
    COLUMNS, Clauses, Dialect, INSERT_COLUMNS, INSERT_VALUES, MEASURED_COLUMNS, SqlStore, bind_values, engine,
    record_values,
};
use super::{IdRange, InspectionRecord, RenderBody, RequestKey, StoreError, StoredInspection, TimeWindow};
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

/// SQLite's side of the store: its connection pool.
#[derive(Clone)]
pub struct SqliteEngine {
    pool: SqlitePool,
}

/// The SQLite store.
pub type SqliteStore = SqlStore<SqliteEngine>;

/// Renders a template for SQLite.
fn sql(template: &str) -> String {
    Dialect::Sqlite.render(template)
}

impl SqlStore<SqliteEngine> {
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
        Ok(SqlStore { engine: SqliteEngine { pool } })
    }
}

engine!(SqliteEngine, "sqlite", SqliteRow, Dialect::Sqlite, {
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

    fn by_key(key: &RequestKey) -> Clauses {
        let mut c = Clauses::new(format!("SELECT {COLUMNS} FROM inspections WHERE 1 = 1"));
        c.text(" AND cell = ?", Some(&key.cell));
        c.text(" AND request_id = ?", Some(&key.request_id));
        c
    }

    // One pass over the (cell, id) index.
    const LAST_PER_CELL: &'static str = "SELECT MAX(id) FROM inspections GROUP BY cell";

    /// "Per part serial the last measured inspection", in time order: one grouping pass over
    /// the feature's statistics index (which holds the verdict and the part: it never reads
    /// the rows), then the rows of the last ones (a correlated subquery per row took 113 s on
    /// 20 000 rows).
    fn for_stats(feature: &str, window: &TimeWindow, ids: IdRange) -> Clauses {
        let mut c = Clauses::measured_of_feature("SELECT MAX(id)", feature, window, ids);
        c.sql = format!(
            "SELECT {MEASURED_COLUMNS} FROM inspections WHERE id IN ({} GROUP BY COALESCE(part_serial, '#' || id)) \
             ORDER BY created_at, id",
            c.sql
        );
        c
    }

    async fn make_partitions(&self, _from: UtcTime) -> Result<(), StoreError> {
        Ok(())
    }

    async fn drop_expired(&self, keep: std::time::Duration) -> Result<usize, StoreError> {
        let keep_ms = i64::try_from(keep.as_millis()).unwrap_or(i64::MAX);
        let Some(cutoff) = UtcTime::from_millis(UtcTime::now().as_millis().saturating_sub(keep_ms)) else {
            return Ok(0);
        };
        // A few thousand rows a transaction: the first retention of a large file must not hold
        // the write lock past the inserts' busy timeout.
        let mut removed = 0usize;
        loop {
            let done = sqlx::query(
                "DELETE FROM inspections WHERE id IN (SELECT id FROM inspections WHERE created_at < ? LIMIT 2000)",
            )
            .bind(cutoff.to_stored())
            .execute(&self.pool)
            .await?;
            if done.rows_affected() == 0 {
                return Ok(removed);
            }
            removed += usize::try_from(done.rows_affected()).unwrap_or(usize::MAX);
        }
    }

    async fn close(&self) {
        self.pool.close().await;
    }
});

#[cfg(test)]
mod tests {
    use super::*;
    use crate::inspect::Verdict;
    use crate::measure::Method;
    use crate::store::{
        BaselineRange, Filter, FrozenLimits, IdRange, InspectionStore, NewBaseline, Numbers, StoredCalibration,
        TimeWindow, VerdictCounts,
    };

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
    async fn a_retention_of_the_history_deletes_the_older_inspections_only() {
        let (store, _) = fresh("retention").await;
        let now = UtcTime::now();
        let old = UtcTime::from_millis(now.as_millis() - 100 * 86_400_000).unwrap();
        for (id, at) in [("old", old.to_stored()), ("new", now.to_stored())] {
            store.insert(&record(id, Verdict::Pass, &at), &|id| Ok(id.to_string())).await.unwrap();
        }
        let day = std::time::Duration::from_secs(86_400);
        assert_eq!(store.drop_expired(200 * day).await.unwrap(), 0);
        assert_eq!(store.drop_expired(90 * day).await.unwrap(), 1);
        let left: Vec<String> =
            store.list(&Filter::default(), 10).await.unwrap().into_iter().map(|r| r.record.key.request_id).collect();
        assert_eq!(left, ["new"]);
    }

    #[tokio::test]
    async fn every_connection_is_in_wal_mode_with_full_synchronous_commits() {
        let (store, _) = fresh("durability").await;
        // More connections than the pool keeps idle: each is opened with the same pragmas.
        let mut held = Vec::new();
        for _ in 0..4 {
            let mut conn = store.engine.pool.acquire().await.unwrap();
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
            .execute(&store.engine.pool)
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
