//! The inspection history: an [`InspectionStore`] (rows of domain values; the SQLite
//! implementation is [`sqlite::SqliteStore`]) and the content-addressed image files
//! ([`images::ImageStore`]). The only place that knows SQL: rows become domain values here,
//! and database errors become [`StoreError`]s (a unique-key violation is a
//! [`StoreError::Conflict`]). A second backend is a second implementation of the trait.

pub mod images;
pub mod postgres;
mod sql;
pub mod sqlite;

pub use images::{ImageStore, Images};
pub use postgres::PgStore;
pub use sqlite::SqliteStore;

use crate::inspect::Verdict;
use crate::measure::Method;
use crate::plan::Tolerances;
use crate::time::UtcTime;
use sha2::{Digest, Sha256};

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
    /// A read-only open found a database whose schema is not this build's.
    #[error(
        "database {path} has schema version {version}, this build reads version {known}: start `holesight serve` on it once to migrate it"
    )]
    OlderSchema {
        /// The file.
        path: String,
        /// Its version.
        version: i64,
        /// The version this build reads.
        known: i64,
    },
    /// The file is not a SQLite database, or it is corrupt: nothing is written to it.
    #[error(
        "database {path} is not a readable SQLite database ({message}): nothing was written to it; restore it from a backup or move it away"
    )]
    Unreadable {
        /// The file.
        path: String,
        /// What SQLite said.
        message: String,
    },
    /// The database file does not exist (read-only opens never create one).
    #[error("database {0} not found")]
    Missing(String),
    /// The same (cell, request_id) was stored meanwhile.
    #[error("an inspection with this cell and request_id exists")]
    Conflict,
    /// A stored row cannot be read back as a domain value.
    #[error("inspection {id}: stored column {column} is unreadable: {message}")]
    Corrupt {
        /// The row id.
        id: i64,
        /// The column.
        column: &'static str,
        /// What was wrong.
        message: String,
    },
    /// The response body of a new inspection could not be made.
    #[error("response body of the new inspection: {0}")]
    Body(String),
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

impl StoreError {
    /// A fault of the storage's resources that may pass by itself: a full disk, a folder not
    /// writable, the database locked by another process or not reachable. The request may be
    /// retried later, and the service is not ready meanwhile; anything else is a defect.
    pub fn is_resource_fault(&self) -> bool {
        match self {
            StoreError::Io(e) => io_resource_fault(e),
            StoreError::Database(e) => database_resource_fault(e),
            _ => false,
        }
    }
}

/// The I/O errors of a resource that may come back: a full disk or quota, a folder not
/// writable, read-only, gone or not a folder, an I/O error of the device, a timeout.
fn io_resource_fault(e: &std::io::Error) -> bool {
    use std::io::ErrorKind as K;
    // ENOSPC, EDQUOT, EIO, ENOTDIR, EROFS, EACCES, EPERM by number too.
    matches!(e.raw_os_error(), Some(28 | 122 | 5 | 20 | 30 | 13 | 1))
        || matches!(
            e.kind(),
            K::PermissionDenied | K::NotFound | K::TimedOut | K::StorageFull | K::ReadOnlyFilesystem | K::NotADirectory
        )
}

/// SQLite's primary result codes (the low byte of the extended code) and PostgreSQL's SQLSTATEs
/// of a resource fault: SQLITE_BUSY, LOCKED, READONLY, IOERR, FULL, CANTOPEN; classes 08
/// (connection), 53 (insufficient resources), 57P (operator intervention), and the codes below.
fn database_resource_fault(e: &sqlx::Error) -> bool {
    match e {
        sqlx::Error::Io(_) | sqlx::Error::PoolTimedOut | sqlx::Error::PoolClosed => true,
        // SQLite's codes are numbers, PostgreSQL's SQLSTATEs five characters (often digits too).
        sqlx::Error::Database(d) => {
            d.code().is_some_and(|code| match d.try_downcast_ref::<sqlx::sqlite::SqliteError>() {
                Some(_) => code.parse::<i32>().is_ok_and(|c| matches!(c & 0xff, 5 | 6 | 8 | 10 | 13 | 14)),
                // 25006: a read-only transaction (the URL names a standby, or after a
                // failover); 57014: cancelled; 40001/40P01: serialization, deadlock; 55P03:
                // a lock not granted in time.
                None => {
                    code.starts_with("08")
                        || code.starts_with("53")
                        || code.starts_with("57P")
                        || matches!(code.as_ref(), "25006" | "57014" | "40001" | "40P01" | "55P03")
                }
            })
        }
        _ => false,
    }
}

/// Hex sha256 of some bytes, concatenated.
pub fn sha256_hex(parts: &[&[u8]]) -> String {
    let mut h = Sha256::new();
    for p in parts {
        h.update(p);
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// The client's key of an inspection: one request per (cell, request_id).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct RequestKey {
    /// Cell name.
    pub cell: String,
    /// The client's request id.
    pub request_id: String,
}

/// The numeric results kept in columns (for filters, statistics and CSV).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Numbers {
    /// Centre, base frame, mm.
    pub center_in_base_mm: [f64; 3],
    /// Diameter, mm.
    pub diameter_mm: f64,
    /// Deviation along the feature's in-plane x axis, mm.
    pub dev_x_mm: f64,
    /// Deviation along the feature's in-plane y axis, mm.
    pub dev_y_mm: f64,
    /// Deviation along the nominal normal, mm.
    pub dev_normal_mm: f64,
    /// True position, mm.
    pub true_position_mm: f64,
    /// Measured minus nominal diameter, mm.
    pub diameter_dev_mm: f64,
    /// Angle between measured and nominal normal, deg.
    pub normal_dev_deg: f64,
}

impl Numbers {
    /// The numbers of a measured hole judged with deviations `dev`.
    pub fn judged(center_in_base_mm: [f64; 3], diameter_mm: f64, dev: &crate::inspect::Deviations) -> Self {
        Self {
            center_in_base_mm,
            diameter_mm,
            dev_x_mm: dev.dx_mm,
            dev_y_mm: dev.dy_mm,
            dev_normal_mm: dev.dn_mm,
            true_position_mm: dev.true_position_mm,
            diameter_dev_mm: dev.diameter_mm,
            normal_dev_deg: dev.normal_deg,
        }
    }
}

/// A column of [`Numbers`]: its name, and how it is read.
pub type NumberColumn = (&'static str, fn(&Numbers) -> f64);

impl Numbers {
    /// The columns, in their stored (and CSV) order, with how each is read.
    pub const COLUMNS: [NumberColumn; 10] = [
        ("center_x_base_mm", |n| n.center_in_base_mm[0]),
        ("center_y_base_mm", |n| n.center_in_base_mm[1]),
        ("center_z_base_mm", |n| n.center_in_base_mm[2]),
        ("diameter_mm", |n| n.diameter_mm),
        ("dev_x_mm", |n| n.dev_x_mm),
        ("dev_y_mm", |n| n.dev_y_mm),
        ("dev_normal_mm", |n| n.dev_normal_mm),
        ("true_position_mm", |n| n.true_position_mm),
        ("diameter_dev_mm", |n| n.diameter_dev_mm),
        ("normal_dev_deg", |n| n.normal_dev_deg),
    ];
}

/// What is stored about an inspection, besides its id and response body.
#[derive(Debug, Clone, PartialEq)]
pub struct InspectionRecord {
    /// Who sent it, and its request id.
    pub key: RequestKey,
    /// sha256 of the hashes of both images and the meta JSON.
    pub content_hash: String,
    /// When it was received.
    pub created_at: UtcTime,
    /// Feature id.
    pub feature: String,
    /// Part serial.
    pub part_serial: Option<String>,
    /// Pass, fail, or error (not measured).
    pub verdict: Verdict,
    /// The meta part as it came (JSON text).
    pub meta_json: String,
    /// Hash of the calibration (sensor file and URDF) it was measured with.
    pub calibration_hash: String,
    /// The tolerances in force.
    pub tolerances: Option<Tolerances>,
    /// The measurement method.
    pub method: Method,
    /// Software version.
    pub software_version: String,
    /// sha256 of the laser image file.
    pub laser_sha256: String,
    /// sha256 of the LED image file.
    pub led_sha256: String,
    /// Numeric results (`None` when not measured).
    pub numbers: Option<Numbers>,
}

/// A stored inspection.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredInspection {
    /// Id, increasing with insertion.
    pub id: i64,
    /// The body answered (JSON), returned again on a retry.
    pub response_json: String,
    /// What is stored about it.
    pub record: InspectionRecord,
}

impl StoredInspection {
    /// Its measurement as statistics read it; `None` for a refusal.
    pub fn measured(&self) -> Option<Measured> {
        Some(Measured {
            inspection_id: self.id,
            created_at: self.record.created_at,
            part_serial: self.record.part_serial.clone(),
            calibration_hash: self.record.calibration_hash.clone(),
            software_version: self.record.software_version.clone(),
            numbers: self.record.numbers?,
        })
    }
}

/// A measured inspection (pass or fail) as statistics read it: its numbers and what tells
/// parts, calibrations and software apart, without its bodies.
#[derive(Debug, Clone, PartialEq)]
pub struct Measured {
    /// The inspection.
    pub inspection_id: i64,
    /// When it was received.
    pub created_at: UtcTime,
    /// The part.
    pub part_serial: Option<String>,
    /// The calibration it was measured with.
    pub calibration_hash: String,
    /// The software that measured it.
    pub software_version: String,
    /// The results.
    pub numbers: Numbers,
}

/// A part serial's alignment to store (`feature-plan/2`): computed from its datum
/// inspections, or why it could not be (a datum refused).
#[derive(Debug, Clone, PartialEq)]
pub struct NewAlignment {
    /// The plan's part.
    pub part: String,
    /// The part serial.
    pub part_serial: String,
    /// When it was computed.
    pub created_at: UtcTime,
    /// Whether the part is aligned (`false`: a datum failed).
    pub aligned: bool,
    /// What it was computed from: the datum inspections' ids (a refused one marked), so that
    /// the same datums are never aligned twice.
    pub datum_ids: String,
    /// The alignment as the API shows it (JSON).
    pub body_json: String,
}

/// A stored alignment.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredAlignment {
    /// Its id.
    pub id: i64,
    /// What was stored.
    pub alignment: NewAlignment,
}

/// An inspection of an aligned feature judged in its part's aligned frame.
#[derive(Debug, Clone, PartialEq)]
pub struct AlignedRow {
    /// The inspection.
    pub inspection_id: i64,
    /// Its feature.
    pub feature: String,
    /// Its part serial.
    pub part_serial: String,
    /// Pass or fail in the aligned frame.
    pub verdict: Verdict,
    /// The inspection's numbers with the deviations in the aligned frame.
    pub numbers: Numbers,
    /// The aligned judgement as the API shows it (JSON).
    pub body_json: String,
}

/// A stored aligned judgement, with its alignment's body.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredAligned {
    /// The alignment it was judged in.
    pub alignment_id: i64,
    /// What was stored.
    pub row: AlignedRow,
    /// Its alignment's body (JSON).
    pub alignment_json: String,
}

/// The aligned judgements by inspection.
pub fn by_inspection(rows: Vec<StoredAligned>) -> std::collections::BTreeMap<i64, StoredAligned> {
    rows.into_iter().map(|r| (r.row.inspection_id, r)).collect()
}

/// A calibration as stored: the files' text.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StoredCalibration {
    /// The sensor calibration file (`sensor-calibration/1` TOML).
    pub sensor_toml: String,
    /// The robot URDF.
    pub urdf: String,
}

/// A time window: `since` inclusive, `until` exclusive.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TimeWindow {
    /// Inclusive lower bound.
    pub since: Option<UtcTime>,
    /// Exclusive upper bound.
    pub until: Option<UtcTime>,
}

impl TimeWindow {
    /// Parses RFC 3339 bounds (with an offset); the error names the bound (`since` or
    /// `until`) beside what was wrong, for each front end to word in its own terms.
    ///
    /// # Errors
    /// `(bound, message)` of the first bound that does not parse.
    pub fn parse(since: Option<&str>, until: Option<&str>) -> Result<Self, (&'static str, String)> {
        let time = |name: &'static str, v: Option<&str>| {
            v.map(|t| UtcTime::parse_rfc3339(t).map_err(|e| (name, e))).transpose()
        };
        Ok(Self { since: time("since", since)?, until: time("until", until)? })
    }
}

/// A range of inspection ids, both ends inclusive and either open.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct IdRange {
    /// First id.
    pub from: Option<i64>,
    /// Last id.
    pub to: Option<i64>,
}

/// Filters of the history.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Filter {
    /// Feature id.
    pub feature: Option<String>,
    /// Part serial.
    pub part_serial: Option<String>,
    /// Cell.
    pub cell: Option<String>,
    /// Verdict.
    pub verdict: Option<Verdict>,
    /// Time window of `created_at`.
    pub window: TimeWindow,
    /// Only ids below this (keyset pagination, newest first).
    pub before_id: Option<i64>,
}

/// Counts of inspections by verdict.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct VerdictCounts {
    /// Within every tolerance.
    pub pass: i64,
    /// Outside at least one.
    pub fail: i64,
    /// Not measured.
    pub error: i64,
}

impl VerdictCounts {
    /// All inspections.
    pub fn total(&self) -> i64 {
        self.pass + self.fail + self.error
    }

    /// Adds `n` inspections of a verdict.
    pub fn add(&mut self, verdict: Verdict, n: i64) {
        match verdict {
            Verdict::Pass => self.pass += n,
            Verdict::Fail => self.fail += n,
            Verdict::Error => self.error += n,
        }
    }
}

/// The range of inspections a baseline is computed from: ids (inclusive) and times (`since`
/// inclusive, `until` exclusive); every bound may be open.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BaselineRange {
    /// First inspection id.
    pub from_id: Option<i64>,
    /// Last inspection id.
    pub to_id: Option<i64>,
    /// The time window.
    pub window: TimeWindow,
}

impl BaselineRange {
    /// Its ids.
    pub fn ids(&self) -> IdRange {
        IdRange { from: self.from_id, to: self.to_id }
    }

    /// Whether an inspection lies in the range.
    pub fn holds(&self, id: i64, at: UtcTime) -> bool {
        self.from_id.is_none_or(|f| id >= f)
            && self.to_id.is_none_or(|t| id <= t)
            && self.window.since.is_none_or(|s| at >= s)
            && self.window.until.is_none_or(|u| at < u)
    }
}

/// The frozen limits of one characteristic (in its unit: mm or deg).
#[derive(Debug, Clone, PartialEq)]
pub struct FrozenLimits {
    /// The characteristic (a CSV column name).
    pub characteristic: String,
    /// Parts they were computed from.
    pub points: i64,
    /// Centre line of the location chart.
    pub center: f64,
    /// σ of a plotted point.
    pub location_sigma: f64,
    /// Lower control limit of the location chart.
    pub location_lcl: f64,
    /// Upper control limit.
    pub location_ucl: f64,
    /// Centre line of the spread chart (MR̄, R̄ or S̄).
    pub spread_center: f64,
    /// Its lower control limit.
    pub spread_lcl: f64,
    /// Its upper control limit.
    pub spread_ucl: f64,
    /// σ of one value within subgroups.
    pub sigma_within: f64,
}

/// A baseline to store: Phase I limits frozen for Phase II.
#[derive(Debug, Clone, PartialEq)]
pub struct NewBaseline {
    /// Feature id.
    pub feature: String,
    /// Where the limits come from.
    pub range: BaselineRange,
    /// The subgroup size they are for.
    pub subgroup_size: i64,
    /// When it was set.
    pub set_at: UtcTime,
    /// Who set it (the token's name).
    pub set_by: String,
    /// Per characteristic.
    pub limits: Vec<FrozenLimits>,
}

/// A stored baseline.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredBaseline {
    /// Its id.
    pub id: i64,
    /// What was stored.
    pub baseline: NewBaseline,
}

/// Makes the response body of a new inspection from its id (inside the insert's
/// transaction, so that a row never exists without its body).
pub type RenderBody<'a> = &'a (dyn Fn(i64) -> Result<String, String> + Send + Sync);

/// The inspection history, whatever the database.
#[async_trait::async_trait]
pub trait InspectionStore: Send + Sync {
    /// The database engine: `sqlite` or `postgresql`.
    fn backend(&self) -> &'static str;

    /// `Ok` when the database answers.
    ///
    /// # Errors
    /// The database error.
    async fn ready(&self) -> Result<(), StoreError>;

    /// The schema version (the newest migration applied).
    ///
    /// # Errors
    /// The database error.
    async fn schema_version(&self) -> Result<i64, StoreError>;

    /// The sha256 of every image a stored inspection refers to (for the orphan sweep).
    ///
    /// # Errors
    /// The database error.
    async fn referenced_images(&self) -> Result<std::collections::HashSet<String>, StoreError>;

    /// Stores a calibration once, by hash (a second call with the same hash does nothing).
    ///
    /// # Errors
    /// Database errors.
    async fn put_calibration(&self, hash: &str, calibration: &StoredCalibration) -> Result<(), StoreError>;

    /// A stored calibration by hash.
    ///
    /// # Errors
    /// Database errors.
    async fn calibration(&self, hash: &str) -> Result<Option<StoredCalibration>, StoreError>;

    /// The inspection stored under a request key.
    ///
    /// # Errors
    /// Database errors; [`StoreError::Corrupt`] for an unreadable row.
    async fn by_key(&self, key: &RequestKey) -> Result<Option<StoredInspection>, StoreError>;

    /// An inspection by id.
    ///
    /// # Errors
    /// As [`InspectionStore::by_key`].
    async fn get(&self, id: i64) -> Result<Option<StoredInspection>, StoreError>;

    /// Inserts an inspection with the body `render` makes from its new id, in one transaction.
    ///
    /// # Errors
    /// [`StoreError::Conflict`] when the request key exists; [`StoreError::Body`] when
    /// `render` fails (nothing is stored); database errors.
    async fn insert(&self, record: &InspectionRecord, render: RenderBody<'_>) -> Result<StoredInspection, StoreError>;

    /// Inspections matching a filter, newest first, at most `limit`.
    ///
    /// # Errors
    /// As [`InspectionStore::by_key`]: an unreadable row fails the page, never drops from it.
    async fn list(&self, filter: &Filter, limit: i64) -> Result<Vec<StoredInspection>, StoreError>;

    /// Inspections after an id, oldest first, at most `limit` (for copying a history).
    ///
    /// # Errors
    /// As [`InspectionStore::list`].
    async fn after(&self, id: i64, limit: i64) -> Result<Vec<StoredInspection>, StoreError>;

    /// For statistics of a feature: per part serial the last measured inspection (pass or
    /// fail) in the window and the id range, in time order (the counts of every verdict are
    /// [`InspectionStore::counts`], for the callers that show them).
    ///
    /// # Errors
    /// As [`InspectionStore::list`].
    async fn for_stats(&self, feature: &str, window: &TimeWindow, ids: IdRange) -> Result<Vec<Measured>, StoreError>;

    /// The counts of every verdict of a feature in the window and the id range.
    ///
    /// # Errors
    /// Database errors; [`StoreError::Corrupt`] for an unknown verdict.
    async fn counts(&self, feature: &str, window: &TimeWindow, ids: IdRange) -> Result<VerdictCounts, StoreError>;

    /// Per cell its newest inspection, by cell name.
    ///
    /// # Errors
    /// As [`InspectionStore::list`].
    async fn last_per_cell(&self) -> Result<Vec<StoredInspection>, StoreError>;

    /// Stores a baseline; it supersedes the feature's baseline in force.
    ///
    /// # Errors
    /// Database errors.
    async fn set_baseline(&self, baseline: &NewBaseline) -> Result<StoredBaseline, StoreError>;

    /// The baseline in force for a feature (the newest, unless cleared).
    ///
    /// # Errors
    /// Database errors; [`StoreError::Corrupt`] for an unreadable row.
    async fn baseline(&self, feature: &str) -> Result<Option<StoredBaseline>, StoreError>;

    /// Clears the baseline in force for a feature (kept, stamped `cleared_at`); `false` when
    /// there was none.
    ///
    /// # Errors
    /// Database errors.
    async fn clear_baseline(&self, feature: &str, at: UtcTime) -> Result<bool, StoreError>;

    /// Stores a part serial's alignment and the inspections judged in it, in one transaction;
    /// returns its id.
    ///
    /// # Errors
    /// [`StoreError::Conflict`] when an alignment of the same part serial and datum
    /// inspections is stored (by a request alongside); database errors.
    async fn put_alignment(&self, alignment: &NewAlignment, aligned: &[AlignedRow]) -> Result<i64, StoreError>;

    /// Stores inspections judged in a stored alignment (a row already stored is kept as it is).
    ///
    /// # Errors
    /// Database errors.
    async fn put_aligned(&self, alignment_id: i64, aligned: &[AlignedRow]) -> Result<(), StoreError>;

    /// The newest alignment of a part serial.
    ///
    /// # Errors
    /// Database errors; [`StoreError::Corrupt`] for an unreadable row.
    async fn alignment(&self, part: &str, part_serial: &str) -> Result<Option<StoredAlignment>, StoreError>;

    /// The aligned judgements of some inspections in force: those of their part serial's
    /// newest alignment, when it is aligned (one per inspection at most; a part serial whose
    /// newest alignment is not aligned has none). Without `bodies` their JSON is left empty
    /// (statistics read numbers only).
    ///
    /// # Errors
    /// As [`InspectionStore::alignment`].
    async fn aligned_of(&self, inspection_ids: &[i64], bodies: bool) -> Result<Vec<StoredAligned>, StoreError>;

    /// Makes room for inspections from `from` on: PostgreSQL's monthly partitions from that
    /// month to a little ahead of now (run at start-up, by the service's upkeep and before a
    /// copy). Nothing to do in SQLite.
    ///
    /// # Errors
    /// Database errors.
    async fn make_partitions(&self, from: UtcTime) -> Result<(), StoreError> {
        let _ = from;
        Ok(())
    }

    /// Removes the inspections older than `keep` (retention of the history, when configured);
    /// returns how many. PostgreSQL drops whole months.
    ///
    /// # Errors
    /// Database errors.
    async fn drop_expired(&self, keep: std::time::Duration) -> Result<usize, StoreError>;

    /// Closes the connections (a clean shutdown: SQLite then checkpoints its WAL).
    async fn close(&self);
}
