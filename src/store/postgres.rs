//! The [`InspectionStore`] in PostgreSQL, for a plant: many cells and several service
//! instances on one database (sqlx, runtime-checked queries; migrations in
//! `migrations/postgres/` embedded at build time; the query text shared with SQLite through
//! [`super::sql`]).
//!
//! What is PostgreSQL's own:
//! - `inspections` is range-partitioned by month on `created_at` (`inspections_YYYY_MM`, and a
//!   default partition that catches what no month holds). The service creates the months
//!   ahead ([`PgStore::make_partitions`]); retention drops whole months.
//! - A unique key cannot span partitions, so the idempotency key (cell, request_id) is the
//!   primary key of its own table, `request_keys`, written in the inspection's transaction:
//!   two instances storing the same key at the same moment get one row and one
//!   [`StoreError::Conflict`] (PostgreSQL waits for the first transaction, then refuses the
//!   second).
//! - `cells` keeps each cell's newest inspection (the overview's table), instead of a
//!   grouping pass over every row.
//! - Images are rows of `images`, content-addressed and range-partitioned by the day they were
//!   stored (`images_YYYYMMDD`; the same bytes are stored once a day), so that every instance
//!   reads every image and retention drops whole days.

use super::sql::{
    COLUMNS, Clauses, Dialect, INSERT_COLUMNS, INSERT_VALUES, MEASURED_COLUMNS, SqlStore, Value, bind_values, engine,
    record_values,
};
use super::{
    IdRange, InspectionRecord, RenderBody, RequestKey, StoreError, StoredInspection, TimeWindow, sqlite::OpenMode,
};
use crate::time::UtcTime;
use sqlx::postgres::{PgConnectOptions, PgPool, PgPoolOptions, PgRow};
use std::str::FromStr;
use std::time::Duration;

/// The migrations this build knows.
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations/postgres");

/// Connections of one instance's pool. Each instance has its own pool and its own limits;
/// PostgreSQL's `max_connections` (100 by default) must cover every instance's.
pub const POOL_CONNECTIONS: u32 = 8;

/// Months of inspection partitions kept ready ahead of the current one.
pub const MONTHS_AHEAD: i32 = 2;

/// Days of image partitions kept ready ahead of today: more than the longest upkeep interval
/// (`prune_interval_s`, at most 30 days), so that no day's images land in the default
/// partition, whose rows would then keep their day's partition from being made.
pub const DAYS_AHEAD: i32 = 35;

/// How long partition upkeep waits for its lock on a parent table (`CREATE … PARTITION OF` and
/// `DROP` take an exclusive one): behind a long reader (a `pg_dump`), every insert would queue
/// behind the waiting upkeep. Past it the upkeep gives up until its next run.
const PARTITION_LOCK_TIMEOUT: &str = "SET LOCAL lock_timeout = '3s'";

/// PostgreSQL's side of the store: its connection pool.
#[derive(Clone)]
pub struct PgEngine {
    pool: PgPool,
}

/// The PostgreSQL store.
pub type PgStore = SqlStore<PgEngine>;

/// A database URL with its password hidden, for messages.
pub fn shown_url(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else { return url.to_string() };
    let (rest, query) = match rest.split_once('?') {
        Some((r, q)) => (r, Some(q)),
        None => (rest, None),
    };
    // The last `@` ends the user part: a password may hold one.
    let mut shown = match rest.rsplit_once('@') {
        Some((user, host)) => match user.split_once(':') {
            Some((name, _)) => format!("{scheme}://{name}:…@{host}"),
            None => format!("{scheme}://{rest}"),
        },
        None => format!("{scheme}://{rest}"),
    };
    if let Some(query) = query {
        let pairs: Vec<String> = query
            .split('&')
            .map(|pair| match pair.split_once('=') {
                Some((key, _)) if key.eq_ignore_ascii_case("password") => format!("{key}=…"),
                _ => pair.to_string(),
            })
            .collect();
        shown = format!("{shown}?{}", pairs.join("&"));
    }
    shown
}

fn sql(template: &str) -> String {
    Dialect::Postgres.render(template)
}

impl SqlStore<PgEngine> {
    /// Connects to a database. [`OpenMode::Migrate`] migrates it (sqlx takes an advisory lock,
    /// so that instances starting together migrate once) and makes the partitions of this
    /// month and the next; [`OpenMode::ReadOnly`] opens every transaction read-only. A
    /// database of a newer schema is refused in either mode.
    ///
    /// # Errors
    /// [`StoreError::NewerSchema`], [`StoreError::OlderSchema`] (read-only), a URL that does
    /// not parse, database errors (the server not reachable, authentication).
    pub async fn open(url: &str, mode: OpenMode) -> Result<Self, StoreError> {
        let shown = shown_url(url);
        let mut options = PgConnectOptions::from_str(url)?.application_name("holesight");
        if mode == OpenMode::ReadOnly {
            options = options.options([("default_transaction_read_only", "on")]);
        }
        // One connection first, for its own error (the pool answers a refused connection with
        // a timeout only).
        sqlx::Connection::close(<sqlx::PgConnection as sqlx::Connection>::connect_with(&options).await?).await?;
        let pool = PgPoolOptions::new()
            .max_connections(POOL_CONNECTIONS)
            .acquire_timeout(super::sqlite::BUSY_TIMEOUT)
            .connect_with(options)
            .await?;
        let known = MIGRATOR.iter().map(|m| m.version).max().unwrap_or(0);
        let has_table: bool =
            sqlx::query_scalar("SELECT to_regclass('_sqlx_migrations') IS NOT NULL").fetch_one(&pool).await?;
        let applied: Option<i64> = if has_table {
            sqlx::query_scalar("SELECT MAX(version) FROM _sqlx_migrations").fetch_one(&pool).await?
        } else {
            None
        };
        let version = applied.unwrap_or(0);
        if version > known {
            pool.close().await;
            return Err(StoreError::NewerSchema { path: shown, version, known });
        }
        let engine = PgEngine { pool };
        match mode {
            OpenMode::Migrate => {
                MIGRATOR.run(&engine.pool).await?;
                // Not fatal: the default partitions take the rows meanwhile, and the upkeep
                // tries again.
                if let Err(e) = engine.make_partitions_ahead(UtcTime::now()).await {
                    tracing::error!(error = %e, "partitions ahead could not be made");
                }
            }
            OpenMode::ReadOnly if version < known => {
                engine.pool.close().await;
                return Err(StoreError::OlderSchema { path: shown, version, known });
            }
            OpenMode::ReadOnly => {}
        }
        Ok(SqlStore { engine })
    }

    /// Stores an image under its sha256 (once a day: the same bytes the same day are one row).
    ///
    /// # Errors
    /// Database errors.
    pub async fn put_image(&self, sha: &str, bytes: &[u8]) -> Result<(), StoreError> {
        sqlx::query(
            "INSERT INTO images (sha256, day, bytes) VALUES ($1, (now() AT TIME ZONE 'UTC')::date, $2) \
             ON CONFLICT (sha256, day) DO NOTHING",
        )
        .bind(sha)
        .bind(bytes)
        .execute(&self.engine.pool)
        .await?;
        Ok(())
    }

    /// Image bytes by sha256 (the newest day's copy); `None` when no longer kept.
    ///
    /// # Errors
    /// Database errors.
    pub async fn image(&self, sha: &str) -> Result<Option<Vec<u8>>, StoreError> {
        Ok(sqlx::query_scalar("SELECT bytes FROM images WHERE sha256 = $1 ORDER BY day DESC LIMIT 1")
            .bind(sha)
            .fetch_optional(&self.engine.pool)
            .await?)
    }

    /// Drops the image days wholly older than `keep`; returns how many images went.
    ///
    /// # Errors
    /// Database errors.
    pub async fn prune_images(&self, keep: Duration) -> Result<usize, StoreError> {
        let mut removed = 0usize;
        for name in self.engine.expired("images", keep).await? {
            removed += self.engine.drop_partition(&name).await?;
        }
        Ok(removed)
    }
}

impl PgEngine {
    /// Makes the monthly inspection partitions from the month of `from` to [`MONTHS_AHEAD`]
    /// after this one, and the daily image partitions from today to [`DAYS_AHEAD`] ahead;
    /// those that exist are left as they are. Instances doing it at once take turns (an
    /// advisory lock in the database).
    ///
    /// # Errors
    /// Database errors, among them a month whose rows are already in the default partition.
    async fn make_partitions_ahead(&self, from: UtcTime) -> Result<(), StoreError> {
        let mut tx = self.pool.begin().await?;
        sqlx::query(PARTITION_LOCK_TIMEOUT).execute(&mut *tx).await?;
        sqlx::query(
            "SELECT holesight_make_partitions(date_trunc('month', $1::timestamptz AT TIME ZONE 'UTC')::date, \
             (date_trunc('month', now() AT TIME ZONE 'UTC') + make_interval(months => $2))::date, \
             (now() AT TIME ZONE 'UTC')::date, (now() AT TIME ZONE 'UTC')::date + $3)",
        )
        .bind(from.to_stored())
        .bind(MONTHS_AHEAD)
        .bind(DAYS_AHEAD)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(())
    }

    /// The partitions of `parent` whose whole range ended `keep` or longer ago, by name.
    async fn expired(&self, parent: &str, keep: Duration) -> Result<Vec<String>, StoreError> {
        Ok(sqlx::query_scalar("SELECT name FROM holesight_partitions($1) WHERE upper_bound <= now() - $2::interval")
            .bind(parent)
            .bind(format!("{} seconds", keep.as_secs()))
            .fetch_all(&self.pool)
            .await?)
    }

    /// Counts and drops one partition (named by [`PgEngine::expired`], never by a user), and
    /// for a month of inspections the request keys of its rows, in one transaction. Instances
    /// take turns, and one that comes second finds the partition gone and drops nothing.
    async fn drop_partition(&self, name: &str) -> Result<usize, StoreError> {
        let mut tx = self.pool.begin().await?;
        sqlx::query(PARTITION_LOCK_TIMEOUT).execute(&mut *tx).await?;
        sqlx::query("SELECT pg_advisory_xact_lock(hashtext('holesight partitions'))").execute(&mut *tx).await?;
        let upper: Option<String> = sqlx::query_scalar(
            "SELECT upper_bound::text FROM holesight_partitions($1) WHERE name = $2 AND to_regclass($2) IS NOT NULL",
        )
        .bind(if name.starts_with("images_") { "images" } else { "inspections" })
        .bind(name)
        .fetch_optional(&mut *tx)
        .await?;
        let Some(upper) = upper else { return Ok(0) };
        let quoted = format!("\"{}\"", name.replace('"', "\"\""));
        let n: i64 = sqlx::query_scalar(&format!("SELECT COUNT(*) FROM {quoted}")).fetch_one(&mut *tx).await?;
        if name.starts_with("inspections_") {
            // A row's key has the row's time: the keys of this month are those of its rows.
            sqlx::query(
                "DELETE FROM request_keys WHERE created_at >= $1::timestamptz - interval '1 month' \
                 AND created_at < $1::timestamptz",
            )
            .bind(&upper)
            .execute(&mut *tx)
            .await?;
        }
        sqlx::query(&format!("DROP TABLE {quoted}")).execute(&mut *tx).await?;
        tx.commit().await?;
        tracing::info!(partition = name, rows = n, "retention: partition dropped");
        Ok(usize::try_from(n).unwrap_or(0))
    }
}

engine!(PgEngine, "postgresql", PgRow, Dialect::Postgres, {
    async fn insert(&self, new: &InspectionRecord, render: RenderBody<'_>) -> Result<StoredInspection, StoreError> {
        let mut tx = self.pool.begin().await?;
        let id: i64 = sqlx::query_scalar("SELECT nextval('inspections_id_seq')").fetch_one(&mut *tx).await?;
        let key = sqlx::query(&sql(
            "INSERT INTO request_keys (cell, request_id, inspection_id, created_at) VALUES (?, ?, ?, {time})",
        ))
        .bind(&new.key.cell)
        .bind(&new.key.request_id)
        .bind(id)
        .bind(new.created_at.to_stored())
        .execute(&mut *tx)
        .await;
        match key {
            Ok(_) => {}
            Err(sqlx::Error::Database(e)) if e.is_unique_violation() => return Err(StoreError::Conflict),
            Err(e) => return Err(e.into()),
        }
        // The id is known before the row: the body goes in with it. On an error the
        // transaction is dropped, and rolled back: no row (and no key) without a body.
        let body = render(id).map_err(StoreError::Body)?;
        let mut values = vec![Value::Int(Some(id))];
        values.extend(record_values(new, &body)?);
        let text = sql(&format!("INSERT INTO inspections (id, {INSERT_COLUMNS}) VALUES (?, {INSERT_VALUES})"));
        bind_values!(sqlx::query(&text), &values).execute(&mut *tx).await?;
        sqlx::query(
            "INSERT INTO cells (cell, last_id) VALUES ($1, $2) \
             ON CONFLICT (cell) DO UPDATE SET last_id = GREATEST(cells.last_id, EXCLUDED.last_id)",
        )
        .bind(&new.key.cell)
        .bind(id)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(StoredInspection { id, response_json: body, record: new.clone() })
    }

    fn by_key(key: &RequestKey) -> Clauses {
        // The time too, so that only its month's partition is searched.
        let mut c = Clauses::new(format!(
            "SELECT {COLUMNS} FROM inspections i JOIN request_keys k \
             ON i.id = k.inspection_id AND i.created_at = k.created_at WHERE 1 = 1"
        ));
        c.text(" AND k.cell = ?", Some(&key.cell));
        c.text(" AND k.request_id = ?", Some(&key.request_id));
        Clauses { sql: qualified(&c.sql), binds: c.binds }
    }

    // Kept by every insert: a grouping pass over ten million rows would read them all.
    const LAST_PER_CELL: &'static str = "SELECT last_id FROM cells";

    /// "Per part serial the last measured inspection", in time order, from the statistics
    /// index alone: it holds every column read here (`INCLUDE`), so the rows of a week, which
    /// lie one per page among every other feature's, are never read. Grouping first and then
    /// fetching the rows by id took 6.6 s for a week of 14 000 parts on ten million rows with
    /// a cold cache; this takes 0.1 s.
    fn for_stats(feature: &str, window: &TimeWindow, ids: IdRange) -> Clauses {
        let select = format!("SELECT DISTINCT ON (COALESCE(part_serial, '#' || id)) {MEASURED_COLUMNS}");
        let mut c = Clauses::measured_of_feature(&select, feature, window, ids);
        c.sql = format!(
            "SELECT * FROM ({} ORDER BY COALESCE(part_serial, '#' || id), id DESC) last ORDER BY created_at, id",
            c.sql
        );
        c
    }

    async fn make_partitions(&self, from: UtcTime) -> Result<(), StoreError> {
        self.make_partitions_ahead(from).await
    }

    /// Drops the months of inspections wholly older than `keep`, each with its request keys.
    async fn drop_expired(&self, keep: Duration) -> Result<usize, StoreError> {
        let mut removed = 0usize;
        for name in self.expired("inspections", keep).await? {
            removed += self.drop_partition(&name).await?;
        }
        Ok(removed)
    }

    async fn close(&self) {
        self.pool.close().await;
    }
});

/// The select list of [`COLUMNS`] qualified with the inspections' alias `i` (for a join).
fn qualified(text: &str) -> String {
    let (select, rest) = text.split_once(" FROM ").expect("a SELECT … FROM");
    let columns: Vec<String> = select
        .trim_start_matches("SELECT ")
        .split(", ")
        .map(|c| match c.strip_prefix("{ts:") {
            Some(ts) => format!("{{ts:i.{ts}"),
            None => format!("i.{c}"),
        })
        .collect();
    format!("SELECT {} FROM {rest}", columns.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_password_is_never_shown() {
        assert_eq!(shown_url("postgres://hs:secret@db:5432/holesight"), "postgres://hs:…@db:5432/holesight");
        assert_eq!(shown_url("postgres://hs@db/holesight"), "postgres://hs@db/holesight");
        assert_eq!(shown_url("postgres://hs:p@ss@db/x"), "postgres://hs:…@db/x", "an @ in the password");
        assert_eq!(shown_url("postgres://db/x?user=hs&password=secret"), "postgres://db/x?user=hs&password=…");
    }

    #[test]
    fn a_join_reads_the_inspections_columns() {
        let q = qualified(&format!("SELECT {COLUMNS} FROM inspections i JOIN k"));
        assert!(
            q.starts_with("SELECT i.id, i.cell, i.request_id, i.content_hash, {ts:i.created_at}, i.feature"),
            "{q}"
        );
        assert!(Dialect::Postgres.render(&q).contains("to_char(i.created_at AT TIME ZONE 'UTC', "), "{q}");
    }
}
