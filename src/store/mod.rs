//! The inspection history in SQLite (sqlx, WAL) and the content-addressed image files beside
//! it. The only place that knows SQL: rows become domain values here, and sqlx errors become
//! [`StoreError`]s (a unique-key violation is a [`StoreError::Conflict`]).

use sha2::{Digest, Sha256};
use sqlx::Row;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous};
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// The migrations this build knows.
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations");

/// Store failures.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The database was made by a newer version of holesight.
    #[error(
        "database {path} has schema version {version}, newer than this build knows ({known}): refusing to touch it"
    )]
    NewerSchema {
        /// The file.
        path: String,
        /// Its version.
        version: i64,
        /// The newest this build knows.
        known: i64,
    },
    /// The same (cell, request_id) was stored meanwhile.
    #[error("an inspection with this cell and request_id exists")]
    Conflict,
    /// Any other database error.
    #[error("database: {0}")]
    Database(#[from] sqlx::Error),
    /// Migrations failed.
    #[error("database migration: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    /// Image files.
    #[error("image store: {0}")]
    Io(#[from] std::io::Error),
}

/// Hex sha256 of some bytes.
pub fn sha256_hex(parts: &[&[u8]]) -> String {
    let mut h = Sha256::new();
    for p in parts {
        h.update(p);
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// An inspection's record: what is stored about it, besides its id and response body.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct InspectionRecord {
    /// Cell name.
    pub cell: String,
    /// Client request id.
    pub request_id: String,
    /// Hash of both images and the meta JSON.
    pub content_hash: String,
    /// RFC 3339 UTC.
    pub created_at: String,
    /// Feature id.
    pub feature: String,
    /// Part serial.
    pub part_serial: Option<String>,
    /// `pass`, `fail`, `error`.
    pub verdict: String,
    /// HTTP status answered.
    pub http_status: u16,
    /// The meta part as it came.
    pub meta_json: String,
    /// Calibration hash.
    pub calibration_hash: String,
    /// Tolerances in force, JSON.
    pub tolerances_json: Option<String>,
    /// `robust` or `paper`.
    pub method: String,
    /// Software version.
    pub software_version: String,
    /// Laser image sha256.
    pub laser_sha256: String,
    /// LED image sha256.
    pub led_sha256: String,
    /// Numeric results (NULL when not measured).
    pub numbers: Option<Numbers>,
}

/// The numeric results kept in columns.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Numbers {
    /// Centre, base frame, mm.
    pub center_base_mm: [f64; 3],
    /// Diameter, mm.
    pub diameter_mm: f64,
    /// Deviation along the feature x axis, mm.
    pub dev_x_mm: f64,
    /// Deviation along the feature y axis, mm.
    pub dev_y_mm: f64,
    /// Deviation along the normal, mm.
    pub dev_normal_mm: f64,
    /// True position, mm.
    pub true_position_mm: f64,
    /// Diameter deviation, mm.
    pub diameter_dev_mm: f64,
    /// Normal deviation, deg.
    pub normal_dev_deg: f64,
}

/// A stored inspection.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredInspection {
    /// Id.
    pub id: i64,
    /// Body answered (JSON), returned again on a retry.
    pub response_json: String,
    /// What is stored about it.
    pub record: InspectionRecord,
}

/// Filters of the history.
#[derive(Debug, Clone, Default)]
pub struct Filter {
    /// Feature id.
    pub feature: Option<String>,
    /// Part serial.
    pub part_serial: Option<String>,
    /// Cell.
    pub cell: Option<String>,
    /// Verdict.
    pub verdict: Option<String>,
    /// Inclusive lower bound, RFC 3339 UTC (canonical form).
    pub since: Option<String>,
    /// Exclusive upper bound, RFC 3339 UTC (canonical form).
    pub until: Option<String>,
    /// Only ids below this (keyset pagination, newest first).
    pub before_id: Option<i64>,
}

/// The store: database and image folder.
#[derive(Clone)]
pub struct Store {
    pool: SqlitePool,
    images_dir: PathBuf,
}

const COLUMNS: &str = "id, cell, request_id, content_hash, created_at, feature, part_serial, verdict, http_status, \
    response_json, meta_json, calibration_hash, tolerances_json, method, software_version, laser_sha256, led_sha256, \
    center_x_base_mm, center_y_base_mm, \
    center_z_base_mm, diameter_mm, dev_x_mm, dev_y_mm, dev_normal_mm, true_position_mm, diameter_dev_mm, normal_dev_deg";

fn row_to_inspection(row: &sqlx::sqlite::SqliteRow) -> Result<StoredInspection, sqlx::Error> {
    let x: Option<f64> = row.try_get("center_x_base_mm")?;
    let numbers = match x {
        Some(x) => Some(Numbers {
            center_base_mm: [x, row.try_get("center_y_base_mm")?, row.try_get("center_z_base_mm")?],
            diameter_mm: row.try_get("diameter_mm")?,
            dev_x_mm: row.try_get("dev_x_mm")?,
            dev_y_mm: row.try_get("dev_y_mm")?,
            dev_normal_mm: row.try_get("dev_normal_mm")?,
            true_position_mm: row.try_get("true_position_mm")?,
            diameter_dev_mm: row.try_get("diameter_dev_mm")?,
            normal_dev_deg: row.try_get("normal_dev_deg")?,
        }),
        None => None,
    };
    Ok(StoredInspection {
        id: row.try_get("id")?,
        response_json: row.try_get("response_json")?,
        record: InspectionRecord {
            cell: row.try_get("cell")?,
            request_id: row.try_get("request_id")?,
            content_hash: row.try_get("content_hash")?,
            created_at: row.try_get("created_at")?,
            feature: row.try_get("feature")?,
            part_serial: row.try_get("part_serial")?,
            verdict: row.try_get("verdict")?,
            http_status: row.try_get::<i64, _>("http_status")? as u16,
            meta_json: row.try_get("meta_json")?,
            calibration_hash: row.try_get("calibration_hash")?,
            tolerances_json: row.try_get("tolerances_json")?,
            method: row.try_get("method")?,
            software_version: row.try_get("software_version")?,
            laser_sha256: row.try_get("laser_sha256")?,
            led_sha256: row.try_get("led_sha256")?,
            numbers,
        },
    })
}

impl Store {
    /// Opens (creating and migrating) the database in WAL mode; refuses a database made by a
    /// newer schema.
    ///
    /// # Errors
    /// [`StoreError::NewerSchema`], database and I/O errors.
    pub async fn open(database: &Path, images_dir: &Path) -> Result<Self, StoreError> {
        if let Some(parent) = database.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)?;
        }
        std::fs::create_dir_all(images_dir)?;
        let options = SqliteConnectOptions::from_str(&format!("sqlite://{}", database.display()))?
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .foreign_keys(true)
            .busy_timeout(std::time::Duration::from_secs(5));
        let pool = SqlitePoolOptions::new().max_connections(4).connect_with(options).await?;
        let known = MIGRATOR.iter().map(|m| m.version).max().unwrap_or(0);
        let applied: Option<i64> =
            sqlx::query_scalar("SELECT MAX(version) FROM _sqlx_migrations").fetch_one(&pool).await.unwrap_or(None);
        if let Some(version) = applied.filter(|v| *v > known) {
            return Err(StoreError::NewerSchema { path: database.display().to_string(), version, known });
        }
        MIGRATOR.run(&pool).await?;
        Ok(Self { pool, images_dir: images_dir.to_path_buf() })
    }

    /// True when the database answers.
    pub async fn ready(&self) -> bool {
        sqlx::query("SELECT 1").execute(&self.pool).await.is_ok()
    }

    /// Stores a calibration once, by hash.
    ///
    /// # Errors
    /// Database errors.
    pub async fn put_calibration(&self, hash: &str, sensor_toml: &str, urdf: &str) -> Result<(), StoreError> {
        sqlx::query("INSERT OR IGNORE INTO calibrations (hash, sensor_toml, urdf, created_at) VALUES (?, ?, ?, ?)")
            .bind(hash)
            .bind(sensor_toml)
            .bind(urdf)
            .bind(crate::time::format_ms(crate::time::now_ms()))
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    /// A stored calibration `(sensor_toml, urdf)`.
    ///
    /// # Errors
    /// Database errors.
    pub async fn calibration(&self, hash: &str) -> Result<Option<(String, String)>, StoreError> {
        let row = sqlx::query("SELECT sensor_toml, urdf FROM calibrations WHERE hash = ?")
            .bind(hash)
            .fetch_optional(&self.pool)
            .await?;
        Ok(row.map(|r| (r.get("sensor_toml"), r.get("urdf"))))
    }

    /// The inspection stored under (cell, request_id).
    ///
    /// # Errors
    /// Database errors.
    pub async fn by_key(&self, cell: &str, request_id: &str) -> Result<Option<StoredInspection>, StoreError> {
        let sql = format!("SELECT {COLUMNS} FROM inspections WHERE cell = ? AND request_id = ?");
        let row = sqlx::query(&sql).bind(cell).bind(request_id).fetch_optional(&self.pool).await?;
        Ok(row.map(|r| row_to_inspection(&r)).transpose()?)
    }

    /// An inspection by id.
    ///
    /// # Errors
    /// Database errors.
    pub async fn get(&self, id: i64) -> Result<Option<StoredInspection>, StoreError> {
        let sql = format!("SELECT {COLUMNS} FROM inspections WHERE id = ?");
        let row = sqlx::query(&sql).bind(id).fetch_optional(&self.pool).await?;
        Ok(row.map(|r| row_to_inspection(&r)).transpose()?)
    }

    /// Inserts an inspection; `respond` makes the response body from the new id. One
    /// transaction: the row never exists without its response.
    ///
    /// # Errors
    /// [`StoreError::Conflict`] when (cell, request_id) exists; database errors.
    pub async fn insert(
        &self,
        new: &InspectionRecord,
        respond: impl FnOnce(i64) -> String,
    ) -> Result<(i64, String), StoreError> {
        let mut tx = self.pool.begin().await?;
        let n = new.numbers;
        let result = sqlx::query(
            "INSERT INTO inspections (cell, request_id, content_hash, created_at, feature, part_serial, verdict, http_status, \
             response_json, meta_json, calibration_hash, tolerances_json, method, software_version, laser_sha256, led_sha256, \
             center_x_base_mm, center_y_base_mm, center_z_base_mm, diameter_mm, dev_x_mm, dev_y_mm, dev_normal_mm, \
             true_position_mm, diameter_dev_mm, normal_dev_deg) \
             VALUES (?, ?, ?, ?, ?, ?, ?, ?, '', ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
        )
        .bind(&new.cell)
        .bind(&new.request_id)
        .bind(&new.content_hash)
        .bind(&new.created_at)
        .bind(&new.feature)
        .bind(&new.part_serial)
        .bind(&new.verdict)
        .bind(i64::from(new.http_status))
        .bind(&new.meta_json)
        .bind(&new.calibration_hash)
        .bind(&new.tolerances_json)
        .bind(&new.method)
        .bind(&new.software_version)
        .bind(&new.laser_sha256)
        .bind(&new.led_sha256)
        .bind(n.map(|n| n.center_base_mm[0]))
        .bind(n.map(|n| n.center_base_mm[1]))
        .bind(n.map(|n| n.center_base_mm[2]))
        .bind(n.map(|n| n.diameter_mm))
        .bind(n.map(|n| n.dev_x_mm))
        .bind(n.map(|n| n.dev_y_mm))
        .bind(n.map(|n| n.dev_normal_mm))
        .bind(n.map(|n| n.true_position_mm))
        .bind(n.map(|n| n.diameter_dev_mm))
        .bind(n.map(|n| n.normal_dev_deg))
        .execute(&mut *tx)
        .await;
        let id = match result {
            Ok(r) => r.last_insert_rowid(),
            Err(sqlx::Error::Database(e)) if e.is_unique_violation() => return Err(StoreError::Conflict),
            Err(e) => return Err(e.into()),
        };
        let body = respond(id);
        sqlx::query("UPDATE inspections SET response_json = ? WHERE id = ?")
            .bind(&body)
            .bind(id)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok((id, body))
    }

    /// Inspections matching a filter, newest first, at most `limit`.
    ///
    /// # Errors
    /// Database errors.
    pub async fn list(&self, f: &Filter, limit: i64) -> Result<Vec<StoredInspection>, StoreError> {
        let mut sql = format!("SELECT {COLUMNS} FROM inspections WHERE 1 = 1");
        let mut binds: Vec<String> = Vec::new();
        let mut add = |clause: &str, v: &Option<String>| {
            if let Some(v) = v {
                sql.push_str(clause);
                binds.push(v.clone());
            }
        };
        add(" AND feature = ?", &f.feature);
        add(" AND part_serial = ?", &f.part_serial);
        add(" AND cell = ?", &f.cell);
        add(" AND verdict = ?", &f.verdict);
        add(" AND created_at >= ?", &f.since);
        add(" AND created_at < ?", &f.until);
        if f.before_id.is_some() {
            sql.push_str(" AND id < ?");
        }
        sql.push_str(" ORDER BY id DESC LIMIT ?");
        let mut q = sqlx::query(&sql);
        for b in &binds {
            q = q.bind(b);
        }
        if let Some(id) = f.before_id {
            q = q.bind(id);
        }
        let rows = q.bind(limit).fetch_all(&self.pool).await?;
        Ok(rows.iter().map(row_to_inspection).collect::<Result<_, _>>()?)
    }

    /// For statistics: per (part_serial, feature) the last inspection that was measured
    /// (verdict pass or fail), in time order; and the counts of all verdicts.
    ///
    /// # Errors
    /// Database errors.
    pub async fn for_stats(
        &self,
        feature: &str,
        since: Option<&str>,
        until: Option<&str>,
    ) -> Result<(Vec<StoredInspection>, [i64; 3]), StoreError> {
        let window = " AND (? IS NULL OR created_at >= ?) AND (? IS NULL OR created_at < ?)";
        let sql = format!(
            "SELECT {COLUMNS} FROM inspections i WHERE feature = ? AND verdict != 'error'{window} AND id = (
                SELECT MAX(id) FROM inspections j WHERE j.feature = i.feature AND j.verdict != 'error'
                AND COALESCE(j.part_serial, '#' || j.id) = COALESCE(i.part_serial, '#' || i.id){window})
             ORDER BY created_at, id"
        );
        let rows = sqlx::query(&sql)
            .bind(feature)
            .bind(since)
            .bind(since)
            .bind(until)
            .bind(until)
            .bind(since)
            .bind(since)
            .bind(until)
            .bind(until)
            .fetch_all(&self.pool)
            .await?;
        let counts_sql =
            format!("SELECT verdict, COUNT(*) AS n FROM inspections WHERE feature = ?{window} GROUP BY verdict");
        let counts = sqlx::query(&counts_sql)
            .bind(feature)
            .bind(since)
            .bind(since)
            .bind(until)
            .bind(until)
            .fetch_all(&self.pool)
            .await?;
        let mut c = [0i64; 3];
        for r in counts {
            let v: String = r.get("verdict");
            let n: i64 = r.get("n");
            match v.as_str() {
                "pass" => c[0] = n,
                "fail" => c[1] = n,
                _ => c[2] = n,
            }
        }
        Ok((rows.iter().map(row_to_inspection).collect::<Result<_, _>>()?, c))
    }

    fn image_path(&self, sha: &str) -> PathBuf {
        self.images_dir.join(&sha[..2.min(sha.len())]).join(format!("{sha}.img"))
    }

    /// Stores image bytes under their sha256 (write to a temporary file, then rename).
    ///
    /// # Errors
    /// I/O errors.
    pub fn put_image(&self, sha: &str, bytes: &[u8]) -> Result<(), StoreError> {
        let path = self.image_path(sha);
        if path.exists() {
            return Ok(());
        }
        std::fs::create_dir_all(path.parent().unwrap_or(&self.images_dir))?;
        let tmp = path.with_extension(format!("tmp{}", std::process::id()));
        std::fs::write(&tmp, bytes)?;
        std::fs::rename(&tmp, &path)?;
        Ok(())
    }

    /// Image bytes by sha256; `None` when not (or no longer) kept.
    pub fn image(&self, sha: &str) -> Option<Vec<u8>> {
        if sha.len() < 2 || !sha.bytes().all(|b| b.is_ascii_hexdigit()) {
            return None;
        }
        std::fs::read(self.image_path(sha)).ok()
    }

    /// Deletes image files older than `days`; returns how many.
    ///
    /// # Errors
    /// I/O errors reading the folder.
    pub fn prune_images(&self, days: f64) -> Result<usize, StoreError> {
        let limit = std::time::Duration::from_secs_f64(days * 86_400.0);
        let mut removed = 0;
        for dir in std::fs::read_dir(&self.images_dir)? {
            let dir = dir?.path();
            if !dir.is_dir() {
                continue;
            }
            for f in std::fs::read_dir(&dir)? {
                let f = f?;
                let old = f.metadata()?.modified()?.elapsed().map(|e| e > limit).unwrap_or(false);
                if old && std::fs::remove_file(f.path()).is_ok() {
                    removed += 1;
                }
            }
        }
        Ok(removed)
    }
}
