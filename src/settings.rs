//! Typed, validated settings of the service and the commands that share them (`holesight.toml`).
//!
//! Every setting comes from four layers, each overriding the one before: the defaults, the
//! settings file, the environment (`HOLESIGHT_BIND`, `HOLESIGHT_DATABASE`, `HOLESIGHT_IMAGES`,
//! `HOLESIGHT_WORKERS`) and the command-line flags (`--bind`, `--database`). [`Settings::load`]
//! checks everything once, so that the rest of the program can trust the types: a duration is
//! a positive [`Duration`], the workers a [`NonZeroUsize`], the database a [`DatabaseLocation`].
//! Every [`SettingsError`] names the setting, where its value came from and what is wrong.
//!
//! Two checks need what the settings point to and are separate: [`Settings::check_against`]
//! (the sensor's image size) and [`Settings::check_links`] (the URDF's links).

use crate::measure::QualityGates;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::num::NonZeroUsize;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Default root link of the robot chain.
pub const DEFAULT_BASE_LINK: &str = LinkNames::BASE;
/// Default link of the sensor's optical frame.
pub const DEFAULT_SENSOR_LINK: &str = LinkNames::SENSOR;
/// Default flange link, the link a flange pose gives (the controller's TCP set to zero).
pub const DEFAULT_FLANGE_LINK: &str = LinkNames::FLANGE;

/// Default address to bind.
pub const DEFAULT_BIND: &str = "127.0.0.1:8080";
/// Default database file.
pub const DEFAULT_DATABASE: &str = "data/holesight.db";
/// Default time images are kept, days.
pub const DEFAULT_IMAGE_RETENTION_DAYS: f64 = 90.0;
/// Default sensor calibration file.
pub const DEFAULT_SENSOR: &str = "calib/sensor.toml";
/// Default robot URDF file.
pub const DEFAULT_URDF: &str = "calib/robot.urdf";
/// Default feature plan file.
pub const DEFAULT_FEATURES: &str = "calib/features.toml";
/// Default largest request body, MiB.
pub const DEFAULT_MAX_BODY_MIB: i64 = 32;
/// Default largest image, pixels: four times the reference sensor's 1300 x 1030.
pub const DEFAULT_MAX_IMAGE_PIXELS: i64 = 4 * 1300 * 1030;
/// Default number of measurements at once.
pub const DEFAULT_WORKERS: i64 = 2;
/// Default time limit of one request, s.
pub const DEFAULT_REQUEST_TIMEOUT_S: f64 = 10.0;
/// Default time between two prunings of expired images, s.
pub const DEFAULT_PRUNE_INTERVAL_S: f64 = 3600.0;

/// Largest `request_timeout_s`: one day.
pub const MAX_REQUEST_TIMEOUT_S: f64 = 86_400.0;
/// Largest `image_retention_days`: a hundred years.
pub const MAX_IMAGE_RETENTION_DAYS: f64 = 36_500.0;
/// Largest `prune_interval_s`: thirty days.
pub const MAX_PRUNE_INTERVAL_S: f64 = 30.0 * 86_400.0;
/// Largest `max_body_mib`: 1 GiB.
pub const MAX_BODY_MIB: i64 = 1024;
/// Largest `workers` (a semaphore of more permits would only hide a typo).
pub const MAX_WORKERS: i64 = 1024;

pub use crate::robot::LinkNames;

/// A role of a bearer token.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// May post inspections.
    Cell,
    /// May read.
    Viewer,
    /// Everything.
    Admin,
}

/// A bearer token. Its `Debug` form leaves out the secret, so that settings can be logged.
#[derive(Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Token {
    /// The secret, as sent in `Authorization: Bearer …`: not empty, without spaces or control
    /// characters.
    pub token: String,
    /// What it may do.
    pub role: Role,
    /// Who it is (for logs).
    #[serde(default)]
    pub name: String,
}

impl std::fmt::Debug for Token {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Token").field("token", &"…").field("role", &self.role).field("name", &self.name).finish()
    }
}

/// Where the database is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DatabaseLocation {
    /// A SQLite file, from a path or a `sqlite:` / `sqlite://` URL.
    Sqlite(PathBuf),
    /// A PostgreSQL database, by its `postgres://` (or `postgresql://`) URL as given.
    Postgres(String),
}

impl DatabaseLocation {
    /// Reads a database setting: a file path, `sqlite:PATH`, `sqlite://PATH` or
    /// `sqlite:///ABSOLUTE/PATH` (as sqlx reads them). Any other `scheme://` is refused, never
    /// taken for a path.
    ///
    /// # Errors
    /// A sentence saying what is wrong: a PostgreSQL URL without `//` and a host; an unknown
    /// URL scheme; an empty path; an in-memory database (it would be
    /// lost, and every connection would see its own); URL query parameters.
    pub fn parse(text: &str) -> Result<Self, String> {
        let lower = text.to_ascii_lowercase();
        if lower.starts_with("postgres:") || lower.starts_with("postgresql:") {
            let rest = text.split_once(':').map_or("", |(_, r)| r);
            return match rest.strip_prefix("//") {
                Some(r) if !r.is_empty() => Ok(DatabaseLocation::Postgres(text.to_string())),
                _ => Err("a PostgreSQL database is a URL like postgres://user@host:5432/holesight".into()),
            };
        }
        let path = if let Some(rest) =
            strip_prefix_ignore_case(text, "sqlite://").or_else(|| strip_prefix_ignore_case(text, "sqlite:"))
        {
            if rest.contains('?') {
                return Err("URL query parameters are not supported; give the file only".into());
            }
            rest
        } else if let Some(scheme) = url_scheme(text) {
            return Err(format!("unknown database URL scheme {scheme:?}; give a SQLite file or a sqlite: URL"));
        } else {
            text
        };
        if path.is_empty() {
            return Err("the database file is empty".into());
        }
        if path == ":memory:" || path.starts_with(":memory:") {
            return Err("an in-memory database would be lost; give a file".into());
        }
        Ok(DatabaseLocation::Sqlite(PathBuf::from(path)))
    }

    /// Where the images are when no folder is named: `images/` beside a SQLite file; `None`
    /// (in the database) for PostgreSQL.
    pub fn default_images_dir(&self) -> Option<PathBuf> {
        self.sqlite_path().map(|db| db.parent().map_or_else(|| PathBuf::from("images"), |dir| dir.join("images")))
    }

    /// The SQLite file; `None` for PostgreSQL.
    pub fn sqlite_path(&self) -> Option<&Path> {
        match self {
            DatabaseLocation::Sqlite(p) => Some(p),
            DatabaseLocation::Postgres(_) => None,
        }
    }
}

fn strip_prefix_ignore_case<'a>(text: &'a str, prefix: &str) -> Option<&'a str> {
    let head = text.get(..prefix.len())?;
    head.eq_ignore_ascii_case(prefix).then(|| &text[prefix.len()..])
}

/// The scheme of `scheme://…` (RFC 3986: a letter, then letters, digits, `+`, `-`, `.`).
fn url_scheme(text: &str) -> Option<&str> {
    let (scheme, _) = text.split_once("://")?;
    let mut chars = scheme.chars();
    let first_ok = chars.next().is_some_and(|c| c.is_ascii_alphabetic());
    (first_ok && chars.all(|c| c.is_ascii_alphanumeric() || matches!(c, '+' | '-' | '.'))).then_some(scheme)
}

/// The database setting as it may be shown: a URL of another scheme may carry a password, so
/// only its scheme is shown.
fn shown_database(text: &str) -> String {
    let lower = text.to_ascii_lowercase();
    if lower.starts_with("sqlite:") {
        return format!("{text:?}");
    }
    match url_scheme(text) {
        Some(scheme) => format!("\"{scheme}://…\""),
        None if lower.starts_with("postgres") => "\"postgres:…\"".into(),
        None => format!("{text:?}"),
    }
}

/// Where a setting's value came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Origin {
    /// The built-in default.
    Default,
    /// The settings file of this name.
    File(String),
    /// This environment variable.
    Env(&'static str),
    /// This command-line flag.
    Flag(&'static str),
}

impl std::fmt::Display for Origin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Origin::Default => f.write_str("(the default)"),
            Origin::File(name) => write!(f, "in {name}"),
            Origin::Env(var) => write!(f, "from {var}"),
            Origin::Flag(flag) => write!(f, "from {flag}"),
        }
    }
}

/// A setting that cannot be used; every message names the setting, where its value came from
/// and what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    /// The settings file cannot be read.
    #[error("settings file {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The settings file is not TOML of the expected keys and types (an unknown key, a string
    /// for a number, …); the message shows the line.
    #[error("settings file {origin}: {source}")]
    Parse {
        /// The file's name.
        origin: String,
        /// The parser's message, with line and column.
        #[source]
        source: Box<toml::de::Error>,
    },
    /// A value outside what the setting allows.
    #[error("{setting} = {value} {origin}: {problem}")]
    Invalid {
        /// The setting's key in the file (`request_timeout_s`, `gates.min_rim_coverage`,
        /// `tokens[2].token`).
        setting: String,
        /// The value as given (quoted when text; only the scheme of a database URL).
        value: String,
        /// Where it came from.
        origin: Origin,
        /// What is wrong, as a sentence fragment (`must be a positive number of seconds`).
        problem: String,
    },
    /// Two tokens with the same secret: their roles would be ambiguous.
    #[error("tokens[{first}] and tokens[{second}] {origin} are the same token: each token must be unique")]
    DuplicateToken {
        /// Index of the first.
        first: usize,
        /// Index of the second.
        second: usize,
        /// Where they came from.
        origin: Origin,
    },
    /// Without tokens the service is open, so only a loopback address may be bound.
    #[error(
        "bind = \"{bind}\" {origin}: no bearer tokens are configured: refusing to bind {bind} without tokens, \
         since it is not a loopback address (configure tokens, or bind 127.0.0.1)"
    )]
    OpenOnNonLoopback {
        /// The address.
        bind: SocketAddr,
        /// Where it came from.
        origin: Origin,
    },
    /// `max_image_pixels` is below the size of the sensor's images: every capture would be
    /// refused.
    #[error(
        "max_image_pixels = {max_image_pixels} {origin}: below the sensor's {width} x {height} = {pixels} pixels, \
         so every capture would be refused"
    )]
    ImageLimitBelowSensor {
        /// The setting.
        max_image_pixels: u64,
        /// Where it came from.
        origin: Origin,
        /// The sensor's image width, px.
        width: u32,
        /// The sensor's image height, px.
        height: u32,
        /// `width * height`.
        pixels: u64,
    },
    /// A link setting names no link of the URDF.
    #[error("{setting} = {name:?} {origin}: the robot has no link {name:?}")]
    UnknownLink {
        /// `base_link`, `sensor_link` or `flange_link`.
        setting: &'static str,
        /// The name given.
        name: String,
        /// Where it came from.
        origin: Origin,
    },
}

/// The settings file as written: the same keys as `holesight.toml` in the README, all
/// optional. Read by [`Settings::load`]; use [`Settings`], never this.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SettingsFile {
    /// `bind`: address and port.
    pub bind: Option<String>,
    /// `database`: SQLite file, `sqlite:` URL or `postgres://` URL.
    pub database: Option<String>,
    /// `images_dir`: folder of the images.
    pub images_dir: Option<PathBuf>,
    /// `image_retention_days`: days images are kept.
    pub image_retention_days: Option<f64>,
    /// `inspection_retention_days`: days inspections are kept (default: for ever).
    pub inspection_retention_days: Option<f64>,
    /// `sensor`: sensor calibration file.
    pub sensor: Option<PathBuf>,
    /// `urdf`: robot URDF file.
    pub urdf: Option<PathBuf>,
    /// `robot_report`: the robot calibration's report (its stated pose uncertainty).
    pub robot_report: Option<PathBuf>,
    /// `features`: feature plan file.
    pub features: Option<PathBuf>,
    /// `base_link`.
    pub base_link: Option<String>,
    /// `sensor_link`.
    pub sensor_link: Option<String>,
    /// `flange_link`.
    pub flange_link: Option<String>,
    /// `max_body_mib`: largest request body, MiB.
    pub max_body_mib: Option<i64>,
    /// `max_image_pixels`: largest image, pixels.
    pub max_image_pixels: Option<i64>,
    /// `workers`: measurements at once.
    pub workers: Option<i64>,
    /// `request_timeout_s`: time limit of one request, s.
    pub request_timeout_s: Option<f64>,
    /// `prune_interval_s`: time between two prunings of expired images, s.
    pub prune_interval_s: Option<f64>,
    /// `tokens`: bearer tokens.
    pub tokens: Option<Vec<Token>>,
    /// `[gates]`: quality gates; keys left out keep their defaults.
    pub gates: Option<GatesFile>,
}

/// Settings given on the command line, which override the file and the environment.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Overrides {
    /// `--bind`.
    pub bind: Option<String>,
    /// `--database`.
    pub database: Option<String>,
}

/// Where each setting that differs from its default came from. Not part of a setting's value:
/// two `Settings` with the same values are equal wherever they came from.
#[derive(Debug, Clone, Default)]
struct Origins(BTreeMap<&'static str, Origin>);

impl PartialEq for Origins {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// All settings, checked.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// Address to bind (`bind`, `HOLESIGHT_BIND`, `--bind`); loopback unless there are tokens.
    pub bind: SocketAddr,
    /// The database as given (`database`, `HOLESIGHT_DATABASE`, `--database`): a path, a
    /// `sqlite:` URL or a `postgres://` URL.
    pub database: String,
    /// Where the database is, read from [`Settings::database`].
    pub database_location: DatabaseLocation,
    /// Folder of the content-addressed images (`images_dir`, `HOLESIGHT_IMAGES`); default:
    /// `images/` beside a SQLite file. `None`: in the PostgreSQL database (its default, since
    /// instances share no disk); a folder given with PostgreSQL must be shared by every
    /// instance.
    pub images_dir: Option<PathBuf>,
    /// How long images are kept (`image_retention_days`, default 90; more than 0 and at most
    /// [`MAX_IMAGE_RETENTION_DAYS`]: images cannot be kept forever, only for a long time).
    pub image_retention: Duration,
    /// How long inspections are kept (`inspection_retention_days`; default `None`: for ever).
    /// PostgreSQL drops whole months, SQLite deletes rows.
    pub inspection_retention: Option<Duration>,
    /// Sensor calibration file (`sensor`).
    pub sensor: PathBuf,
    /// Robot URDF file (`urdf`).
    pub urdf: PathBuf,
    /// The robot calibration's report (`robot_report`, `calibration-report/1` of kind robot):
    /// its pose uncertainty enters every measurement's uncertainty in the base frame; none by
    /// default (a nominal robot states none).
    pub robot_report: Option<PathBuf>,
    /// Feature plan file (`features`).
    pub features: PathBuf,
    /// The links of the chain (`base_link`, `sensor_link`, `flange_link`).
    pub links: LinkNames,
    /// Largest request body, bytes (`max_body_mib`, 1 to 1024 MiB).
    pub max_body_bytes: usize,
    /// Largest image, pixels, checked before decoding (`max_image_pixels`, at least 1).
    pub max_image_pixels: u64,
    /// Measurements at once; more are answered 503 (`workers`, `HOLESIGHT_WORKERS`, 1 to
    /// [`MAX_WORKERS`]).
    pub workers: NonZeroUsize,
    /// Time limit of one request (`request_timeout_s`, more than 0 and at most a day).
    pub request_timeout: Duration,
    /// Time between two prunings of expired images (`prune_interval_s`, default 3600; more
    /// than 0 and at most thirty days).
    pub prune_interval: Duration,
    /// Bearer tokens, each unique and not empty; none: open, and only loopback addresses may
    /// be bound.
    pub tokens: Vec<Token>,
    /// Quality gates of the measurement (`[gates]`), each finite and in its range.
    pub gates: QualityGates,
    origins: Origins,
}

impl Default for Settings {
    /// The defaults: what an empty settings file gives without environment or flags.
    fn default() -> Self {
        // The defaults are valid: `the_defaults_are_valid` checks it.
        Settings::from_sources(None, &|_| None, &Overrides::default()).expect("the default settings are valid")
    }
}

/// TOML's spelling of a float, for messages.
fn toml_float(x: f64) -> String {
    if x.is_nan() {
        "nan".into()
    } else if x.is_infinite() {
        if x > 0.0 { "inf".into() } else { "-inf".into() }
    } else {
        x.to_string()
    }
}

/// Resolves the layers of one setting: the last one given wins.
struct Layers<'a> {
    file: Origin,
    env: &'a dyn Fn(&str) -> Option<String>,
    origins: Origins,
}

impl Layers<'_> {
    /// The file's value over the default.
    fn file<T>(&mut self, key: &'static str, default: T, file: Option<T>) -> (T, Origin) {
        match file {
            Some(v) => {
                self.origins.0.insert(key, self.file.clone());
                (v, self.file.clone())
            }
            None => (default, Origin::Default),
        }
    }

    /// The environment's value, when set, over `below`.
    fn env(&mut self, key: &'static str, var: &'static str, below: (String, Origin)) -> (String, Origin) {
        match (self.env)(var) {
            Some(v) => {
                self.origins.0.insert(key, Origin::Env(var));
                (v, Origin::Env(var))
            }
            None => below,
        }
    }

    /// The flag's value, when given, over `below`.
    fn flag(
        &mut self,
        key: &'static str,
        flag: &'static str,
        given: &Option<String>,
        below: (String, Origin),
    ) -> (String, Origin) {
        match given {
            Some(v) => {
                self.origins.0.insert(key, Origin::Flag(flag));
                (v.clone(), Origin::Flag(flag))
            }
            None => below,
        }
    }
}

fn invalid(setting: impl Into<String>, value: String, origin: &Origin, problem: impl Into<String>) -> SettingsError {
    SettingsError::Invalid { setting: setting.into(), value, origin: origin.clone(), problem: problem.into() }
}

/// A number of seconds in `(0, max_s]`, at least a nanosecond.
fn positive_seconds(
    setting: &str,
    (value, origin): (f64, Origin),
    max_s: f64,
    unit: &str,
) -> Result<Duration, SettingsError> {
    if !(value > 0.0 && value <= max_s) {
        let problem = format!("must be a positive number of {unit} (at most {})", toml_float(max_s));
        return Err(invalid(setting, toml_float(value), &origin, problem));
    }
    let seconds = if unit == "days" { value * 86_400.0 } else { value };
    let duration = Duration::try_from_secs_f64(seconds)
        .map_err(|e| invalid(setting, toml_float(value), &origin, e.to_string()))?;
    // A positive value below a nanosecond would be a zero duration: a time limit that every
    // request exceeds, or an interval that tokio refuses with a panic.
    if duration.is_zero() {
        return Err(invalid(setting, toml_float(value), &origin, format!("must be at least a nanosecond ({unit})")));
    }
    Ok(duration)
}

/// A whole number in `[min, max]`.
fn whole_in(setting: &str, (value, origin): (i64, Origin), min: i64, max: i64) -> Result<i64, SettingsError> {
    if value < min || value > max {
        let problem = if max == i64::MAX {
            format!("must be a whole number of at least {min}")
        } else {
            format!("must be a whole number from {min} to {max}")
        };
        return Err(invalid(setting, value.to_string(), &origin, problem));
    }
    Ok(value)
}

/// A path that is not empty.
fn path_given(setting: &str, (value, origin): (PathBuf, Origin)) -> Result<PathBuf, SettingsError> {
    if value.as_os_str().is_empty() {
        return Err(invalid(setting, "\"\"".into(), &origin, "must not be empty"));
    }
    Ok(value)
}

/// A link name that is not empty.
fn link_given(setting: &str, (value, origin): (String, Origin)) -> Result<String, SettingsError> {
    if value.is_empty() {
        return Err(invalid(setting, "\"\"".into(), &origin, "must name a link of the robot"));
    }
    Ok(value)
}

/// The `[gates]` table: the wire form of [`QualityGates`] (which knows no serde); keys left
/// out keep their defaults.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GatesFile {
    /// Largest RMS of the laser points about the surface plane, µm.
    pub max_plane_rms_um: Option<f64>,
    /// Largest RMS of the rim points about the fitted circle, µm.
    pub max_circle_rms_um: Option<f64>,
    /// Smallest fraction of 10° rim sectors with used rim points.
    pub min_rim_coverage: Option<f64>,
    /// Largest fraction of rim edgels whose lit side is clipped.
    pub max_rim_clipped_fraction: Option<f64>,
    /// Smallest rim contrast, as a fraction of full scale.
    pub min_rim_contrast_fraction: Option<f64>,
    /// Deepest a laser stripe on the surface may lie inside the LED rim, px.
    pub max_gap_mismatch_px: Option<f64>,
    /// Fewest laser points per line on the surface plane.
    pub min_points_per_line: Option<usize>,
}

impl GatesFile {
    /// The gates, defaults where a key is left out.
    pub fn into_gates(self) -> QualityGates {
        let d = QualityGates::default();
        QualityGates {
            max_plane_rms_um: self.max_plane_rms_um.unwrap_or(d.max_plane_rms_um),
            max_circle_rms_um: self.max_circle_rms_um.unwrap_or(d.max_circle_rms_um),
            min_rim_coverage: self.min_rim_coverage.unwrap_or(d.min_rim_coverage),
            max_rim_clipped_fraction: self.max_rim_clipped_fraction.unwrap_or(d.max_rim_clipped_fraction),
            min_rim_contrast_fraction: self.min_rim_contrast_fraction.unwrap_or(d.min_rim_contrast_fraction),
            max_gap_mismatch_px: self.max_gap_mismatch_px.unwrap_or(d.max_gap_mismatch_px),
            min_points_per_line: self.min_points_per_line.unwrap_or(d.min_points_per_line),
        }
    }
}

/// Checks each quality gate: finite and in its range.
fn check_gates(gates: &QualityGates, origin: &Origin) -> Result<(), SettingsError> {
    let positive = [("max_plane_rms_um", gates.max_plane_rms_um), ("max_circle_rms_um", gates.max_circle_rms_um)];
    for (key, v) in positive {
        if !(v > 0.0 && v.is_finite()) {
            return Err(invalid(format!("gates.{key}"), toml_float(v), origin, "must be a positive number of µm"));
        }
    }
    if !(gates.max_gap_mismatch_px > 0.0 && gates.max_gap_mismatch_px.is_finite()) {
        let v = toml_float(gates.max_gap_mismatch_px);
        return Err(invalid("gates.max_gap_mismatch_px", v, origin, "must be a positive number of pixels"));
    }
    let fractions = [
        ("min_rim_coverage", gates.min_rim_coverage),
        ("max_rim_clipped_fraction", gates.max_rim_clipped_fraction),
        ("min_rim_contrast_fraction", gates.min_rim_contrast_fraction),
    ];
    for (key, v) in fractions {
        if !(0.0..=1.0).contains(&v) {
            return Err(invalid(format!("gates.{key}"), toml_float(v), origin, "must be a fraction from 0 to 1"));
        }
    }
    if gates.min_points_per_line < 3 {
        let v = gates.min_points_per_line.to_string();
        return Err(invalid("gates.min_points_per_line", v, origin, "must be at least 3 (a line needs 3 points)"));
    }
    Ok(())
}

/// Checks the tokens: each a non-empty string without spaces or control characters, no two
/// alike.
fn check_tokens(tokens: &[Token], origin: &Origin) -> Result<(), SettingsError> {
    for (i, t) in tokens.iter().enumerate() {
        if t.token.is_empty() || t.token.chars().any(|c| c.is_whitespace() || c.is_control()) {
            let problem = "must be a non-empty string without spaces or control characters";
            // The secret is not repeated in the message.
            return Err(invalid(format!("tokens[{i}].token"), "\"…\"".into(), origin, problem));
        }
        if let Some(first) = tokens[..i].iter().position(|u| u.token == t.token) {
            return Err(SettingsError::DuplicateToken { first, second: i, origin: origin.clone() });
        }
    }
    Ok(())
}

impl Settings {
    /// Reads the settings file (when given), then the environment (`HOLESIGHT_BIND`,
    /// `HOLESIGHT_DATABASE`, `HOLESIGHT_IMAGES`, `HOLESIGHT_WORKERS`), then the flags, and
    /// checks every setting.
    ///
    /// # Errors
    /// [`SettingsError::Read`] when the file cannot be read; otherwise as
    /// [`Settings::from_sources`].
    pub fn load(path: Option<&Path>, overrides: &Overrides) -> Result<Settings, SettingsError> {
        let text = path
            .map(|p| std::fs::read_to_string(p).map_err(|source| SettingsError::Read { path: p.to_path_buf(), source }))
            .transpose()?;
        let name = path.map(|p| p.display().to_string());
        let file = name.as_deref().zip(text.as_deref());
        let env = |var: &str| std::env::var_os(var).map(|v| v.to_string_lossy().into_owned());
        Settings::from_sources(file, &env, overrides)
    }

    /// The settings from a file's text (`(name, toml)`, the name used in messages), an
    /// environment lookup and the flags: defaults < file < environment < flags.
    ///
    /// # Errors
    /// [`SettingsError::Parse`] for text that is not TOML of the known keys and types, and
    /// one of the other variants for the first setting that cannot be used.
    // Long: one short validation per setting, in the order of the settings file; split up,
    // the layering of defaults, file, environment and flags would be scattered.
    pub fn from_sources(
        file_text: Option<(&str, &str)>,
        env: &dyn Fn(&str) -> Option<String>,
        overrides: &Overrides,
    ) -> Result<Settings, SettingsError> {
        let (file, file_origin) = match file_text {
            Some((name, text)) => {
                let file = toml::from_str::<SettingsFile>(text)
                    .map_err(|e| SettingsError::Parse { origin: name.to_string(), source: Box::new(e) })?;
                (file, Origin::File(name.to_string()))
            }
            None => (SettingsFile::default(), Origin::Default),
        };
        let mut l = Layers { file: file_origin.clone(), env, origins: Origins::default() };

        let bind = l.file("bind", DEFAULT_BIND.to_string(), file.bind);
        let bind = l.env("bind", "HOLESIGHT_BIND", bind);
        let (bind_text, bind_origin) = l.flag("bind", "--bind", &overrides.bind, bind);
        let bind: SocketAddr = bind_text.parse().map_err(|_| {
            invalid(
                "bind",
                format!("{bind_text:?}"),
                &bind_origin,
                "must be an IP address and a port, like 127.0.0.1:8080",
            )
        })?;

        let database = l.file("database", DEFAULT_DATABASE.to_string(), file.database);
        let database = l.env("database", "HOLESIGHT_DATABASE", database);
        let (database, database_origin) = l.flag("database", "--database", &overrides.database, database);
        let database_location = DatabaseLocation::parse(&database)
            .map_err(|problem| invalid("database", shown_database(&database), &database_origin, problem))?;

        let images_dir = match (env("HOLESIGHT_IMAGES"), file.images_dir) {
            (Some(v), _) => {
                l.origins.0.insert("images_dir", Origin::Env("HOLESIGHT_IMAGES"));
                Some(path_given("images_dir", (PathBuf::from(v), Origin::Env("HOLESIGHT_IMAGES")))?)
            }
            (None, Some(v)) => {
                l.origins.0.insert("images_dir", file_origin.clone());
                Some(path_given("images_dir", (v, file_origin.clone()))?)
            }
            (None, None) => database_location.default_images_dir(),
        };

        let retention = l.file("image_retention_days", DEFAULT_IMAGE_RETENTION_DAYS, file.image_retention_days);
        let image_retention = positive_seconds("image_retention_days", retention, MAX_IMAGE_RETENTION_DAYS, "days")?;
        let inspection_retention = match file.inspection_retention_days {
            Some(days) => Some(positive_seconds(
                "inspection_retention_days",
                (days, file_origin.clone()),
                MAX_IMAGE_RETENTION_DAYS,
                "days",
            )?),
            None => None,
        };

        let sensor = path_given("sensor", l.file("sensor", DEFAULT_SENSOR.into(), file.sensor))?;
        let urdf = path_given("urdf", l.file("urdf", DEFAULT_URDF.into(), file.urdf))?;
        let robot_report = match file.robot_report {
            Some(p) => {
                let (p, origin) = l.file("robot_report", PathBuf::new(), Some(p));
                Some(path_given("robot_report", (p, origin))?)
            }
            None => None,
        };
        let features = path_given("features", l.file("features", DEFAULT_FEATURES.into(), file.features))?;

        let links = LinkNames {
            base_link: link_given("base_link", l.file("base_link", DEFAULT_BASE_LINK.into(), file.base_link))?,
            sensor_link: link_given(
                "sensor_link",
                l.file("sensor_link", DEFAULT_SENSOR_LINK.into(), file.sensor_link),
            )?,
            flange_link: link_given(
                "flange_link",
                l.file("flange_link", DEFAULT_FLANGE_LINK.into(), file.flange_link),
            )?,
        };

        let body_mib =
            whole_in("max_body_mib", l.file("max_body_mib", DEFAULT_MAX_BODY_MIB, file.max_body_mib), 1, MAX_BODY_MIB)?;
        let max_body_bytes = usize::try_from(body_mib).unwrap_or(usize::MAX).saturating_mul(1 << 20);

        let pixels = l.file("max_image_pixels", DEFAULT_MAX_IMAGE_PIXELS, file.max_image_pixels);
        let max_image_pixels = whole_in("max_image_pixels", pixels, 1, i64::MAX)?.unsigned_abs();

        let workers = match (env("HOLESIGHT_WORKERS"), file.workers) {
            (Some(text), _) => {
                let origin = Origin::Env("HOLESIGHT_WORKERS");
                l.origins.0.insert("workers", origin.clone());
                let n = text.trim().parse::<i64>().map_err(|_| {
                    let problem = format!("must be a whole number from 1 to {MAX_WORKERS}");
                    invalid("workers", format!("{text:?}"), &origin, problem)
                })?;
                whole_in("workers", (n, origin), 1, MAX_WORKERS)?
            }
            (None, file_workers) => {
                whole_in("workers", l.file("workers", DEFAULT_WORKERS, file_workers), 1, MAX_WORKERS)?
            }
        };
        let workers = usize::try_from(workers).ok().and_then(NonZeroUsize::new).unwrap_or(NonZeroUsize::MIN);

        let timeout = l.file("request_timeout_s", DEFAULT_REQUEST_TIMEOUT_S, file.request_timeout_s);
        let request_timeout = positive_seconds("request_timeout_s", timeout, MAX_REQUEST_TIMEOUT_S, "seconds")?;
        let prune = l.file("prune_interval_s", DEFAULT_PRUNE_INTERVAL_S, file.prune_interval_s);
        let prune_interval = positive_seconds("prune_interval_s", prune, MAX_PRUNE_INTERVAL_S, "seconds")?;

        let (tokens, tokens_origin) = l.file("tokens", Vec::new(), file.tokens);
        check_tokens(&tokens, &tokens_origin)?;
        if tokens.is_empty() && !bind.ip().is_loopback() {
            return Err(SettingsError::OpenOnNonLoopback { bind, origin: bind_origin });
        }

        let (gates, gates_origin) = l.file("gates", QualityGates::default(), file.gates.map(GatesFile::into_gates));
        check_gates(&gates, &gates_origin)?;

        Ok(Settings {
            bind,
            database,
            database_location,
            images_dir,
            image_retention,
            inspection_retention,
            sensor,
            urdf,
            robot_report,
            features,
            links,
            max_body_bytes,
            max_image_pixels,
            workers,
            request_timeout,
            prune_interval,
            tokens,
            gates,
            origins: l.origins,
        })
    }

    /// Where a setting (its key in the file: `bind`, `workers`, `base_link`, `gates`, …) came
    /// from: [`Origin::Default`] when nothing set it.
    pub fn origin_of(&self, setting: &str) -> Origin {
        self.origins.0.get(setting).cloned().unwrap_or(Origin::Default)
    }

    /// Checks the image limit against the sensor's images, `camera_width` x `camera_height` px.
    ///
    /// # Errors
    /// [`SettingsError::ImageLimitBelowSensor`] when `max_image_pixels` is below one image of
    /// the sensor: every capture would be refused.
    pub fn check_against(&self, camera_width: u32, camera_height: u32) -> Result<(), SettingsError> {
        let pixels = u64::from(camera_width) * u64::from(camera_height);
        if self.max_image_pixels < pixels {
            return Err(SettingsError::ImageLimitBelowSensor {
                max_image_pixels: self.max_image_pixels,
                origin: self.origin_of("max_image_pixels"),
                width: camera_width,
                height: camera_height,
                pixels,
            });
        }
        Ok(())
    }

    /// Checks that the base, sensor and flange links name links of the robot.
    ///
    /// # Errors
    /// [`SettingsError::UnknownLink`] naming the first link setting for which `link_exists`
    /// is false (a misspelt link).
    pub fn check_links(&self, link_exists: &dyn Fn(&str) -> bool) -> Result<(), SettingsError> {
        let links = [
            ("base_link", &self.links.base_link),
            ("sensor_link", &self.links.sensor_link),
            ("flange_link", &self.links.flange_link),
        ];
        for (setting, name) in links {
            if !link_exists(name) {
                return Err(SettingsError::UnknownLink {
                    setting,
                    name: name.clone(),
                    origin: self.origin_of(setting),
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = "holesight.toml";

    fn no_env(_: &str) -> Option<String> {
        None
    }

    /// The settings from a file's text alone.
    fn from_file(text: &str) -> Result<Settings, SettingsError> {
        Settings::from_sources(Some((FILE, text)), &no_env, &Overrides::default())
    }

    /// The message of the error `text` gives.
    fn refusal(text: &str) -> String {
        from_file(text).expect_err(text).to_string()
    }

    #[test]
    fn the_defaults_are_valid() {
        let s = Settings::default();
        assert_eq!(s.bind, "127.0.0.1:8080".parse().unwrap());
        assert_eq!(s.database_location, DatabaseLocation::Sqlite("data/holesight.db".into()));
        assert_eq!(s.images_dir, Some(PathBuf::from("data/images")));
        assert_eq!(s.image_retention, Duration::from_secs(90 * 86_400));
        assert_eq!(s.links, LinkNames::default());
        assert_eq!(s.links.flange_link, "tool0");
        assert_eq!(s.max_body_bytes, 32 << 20);
        assert_eq!(s.max_image_pixels, 4 * 1300 * 1030);
        assert_eq!(s.workers.get(), 2);
        assert_eq!(s.request_timeout, Duration::from_secs(10));
        assert_eq!(s.prune_interval, Duration::from_secs(3600));
        assert!(s.tokens.is_empty());
        assert_eq!(s.gates, QualityGates::default());
        assert_eq!(from_file("").unwrap(), s);
        assert_eq!(s.origin_of("workers"), Origin::Default);
    }

    #[test]
    fn the_readme_example_is_valid_and_shows_the_defaults() {
        let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md")).unwrap();
        let start = readme.find("```toml\nbind =").expect("the settings example") + "```toml\n".len();
        let end = start + readme[start..].find("```").unwrap();
        let example = &readme[start..end];
        let settings = Settings::from_sources(Some(("README.md", example)), &no_env, &Overrides::default()).unwrap();
        assert_eq!(settings.tokens.len(), 3);
        assert_eq!(settings.tokens[0].role, Role::Cell);
        // With or without `prune_interval_s` in the example, the rest shows the defaults.
        assert_eq!(Settings { tokens: Vec::new(), ..settings }, Settings::default(), "the example shows the defaults");
        // Every key of the example is a setting, and every setting is in the example.
        let file: SettingsFile = toml::from_str(example).unwrap();
        assert!(file.images_dir.is_none(), "images_dir is commented out: its default depends on the database");
        assert!(file.robot_report.is_none(), "robot_report is commented out: a nominal robot has none");
        let given = [
            file.bind.is_some(),
            file.database.is_some(),
            file.image_retention_days.is_some(),
            file.sensor.is_some(),
            file.urdf.is_some(),
            file.features.is_some(),
            file.base_link.is_some(),
            file.sensor_link.is_some(),
            file.flange_link.is_some(),
            file.max_body_mib.is_some(),
            file.max_image_pixels.is_some(),
            file.workers.is_some(),
            file.request_timeout_s.is_some(),
            file.tokens.is_some(),
            file.gates.is_some(),
        ];
        assert!(given.iter().all(|g| *g), "{file:?}");
    }

    #[test]
    fn a_negative_or_nan_request_timeout_is_refused() {
        for (text, shown) in
            [("request_timeout_s = -1", "-1"), ("request_timeout_s = nan", "nan"), ("request_timeout_s = 0", "0")]
        {
            assert_eq!(
                refusal(text),
                format!(
                    "request_timeout_s = {shown} in holesight.toml: must be a positive number of seconds (at most 86400)"
                )
            );
        }
        assert!(refusal("request_timeout_s = inf").contains("request_timeout_s = inf in holesight.toml"));
        assert!(refusal("request_timeout_s = 86401").contains("at most 86400"));
        assert_eq!(from_file("request_timeout_s = 2.5").unwrap().request_timeout, Duration::from_millis(2500));
        assert_eq!(from_file("request_timeout_s = 3").unwrap().request_timeout, Duration::from_secs(3));
    }

    #[test]
    fn a_negative_or_zero_retention_is_refused() {
        for text in ["image_retention_days = -1.0", "image_retention_days = 0", "image_retention_days = nan"] {
            let m = refusal(text);
            assert!(
                m.starts_with("image_retention_days = ")
                    && m.contains("in holesight.toml: must be a positive number of days"),
                "{m}"
            );
        }
        assert!(refusal("image_retention_days = 1e300").contains("at most 36500"));
        assert_eq!(from_file("image_retention_days = 0.5").unwrap().image_retention, Duration::from_secs(43_200));
    }

    #[test]
    fn zero_workers_are_refused_from_the_file_and_the_environment() {
        assert_eq!(refusal("workers = 0"), "workers = 0 in holesight.toml: must be a whole number from 1 to 1024");
        assert!(refusal("workers = -2").starts_with("workers = -2 in holesight.toml"));
        let env = |var: &str| (var == "HOLESIGHT_WORKERS").then(|| "0".to_string());
        let e = Settings::from_sources(None, &env, &Overrides::default()).unwrap_err().to_string();
        assert_eq!(e, "workers = 0 from HOLESIGHT_WORKERS: must be a whole number from 1 to 1024");
    }

    #[test]
    fn a_non_number_in_holesight_workers_is_refused_naming_the_variable() {
        let env = |var: &str| (var == "HOLESIGHT_WORKERS").then(|| "abc".to_string());
        let e = Settings::from_sources(Some((FILE, "workers = 4")), &env, &Overrides::default()).unwrap_err();
        assert_eq!(e.to_string(), "workers = \"abc\" from HOLESIGHT_WORKERS: must be a whole number from 1 to 1024");
        let env = |var: &str| (var == "HOLESIGHT_WORKERS").then(|| "3".to_string());
        let s = Settings::from_sources(Some((FILE, "workers = 4")), &env, &Overrides::default()).unwrap();
        assert_eq!((s.workers.get(), s.origin_of("workers")), (3, Origin::Env("HOLESIGHT_WORKERS")));
    }

    #[test]
    fn an_image_limit_below_the_sensor_is_refused_naming_both_numbers() {
        let text = "max_image_pixels = 1000000";
        let s = from_file(text).unwrap();
        let e = s.check_against(1300, 1030).unwrap_err().to_string();
        assert_eq!(
            e,
            "max_image_pixels = 1000000 in holesight.toml: below the sensor's 1300 x 1030 = 1339000 pixels, \
             so every capture would be refused"
        );
        assert!(from_file("max_image_pixels = 1339000").unwrap().check_against(1300, 1030).is_ok());
        assert!(Settings::default().check_against(1300, 1030).is_ok());
        assert!(Settings::default().check_against(4000, 3000).unwrap_err().to_string().contains("(the default)"));
        let e = refusal("max_image_pixels = 0");
        assert_eq!(e, "max_image_pixels = 0 in holesight.toml: must be a whole number of at least 1");
    }

    #[test]
    fn a_postgres_url_is_postgres_and_an_unknown_url_is_refused_never_taken_for_a_path() {
        for url in ["postgres://holesight:secret@db/holesight", "postgresql://db/holesight", "POSTGRES://db/holesight"]
        {
            let s = from_file(&format!("database = {url:?}")).unwrap();
            assert_eq!(s.database_location, DatabaseLocation::Postgres(url.into()));
            assert_eq!(s.images_dir, None, "images go into the database: instances share no disk");
        }
        let shared = from_file("database = \"postgres://db/h\"\nimages_dir = \"/mnt/shared\"").unwrap();
        assert_eq!(shared.images_dir, Some(PathBuf::from("/mnt/shared")), "a shared folder when named");
        for (url, problem) in [
            ("postgres:holesight", "a PostgreSQL database is a URL like postgres://"),
            ("mysql://db/holesight", "unknown database URL scheme \"mysql\""),
            ("file:///data/holesight.db", "unknown database URL scheme \"file\""),
        ] {
            let text = format!("database = {url:?}");
            let e = refusal(&text);
            assert!(e.starts_with("database = ") && e.contains("in holesight.toml: ") && e.contains(problem), "{e}");
        }
        let e = refusal("database = \"postgres:secret\"");
        assert!(!e.contains("secret"), "a password is never shown: {e}");
        let from_flag = Overrides { database: Some("postgres:x".into()), ..Overrides::default() };
        let e = Settings::from_sources(None, &no_env, &from_flag).unwrap_err().to_string();
        assert!(e.contains("from --database: a PostgreSQL database is a URL"), "{e}");
    }

    #[test]
    fn the_history_is_kept_for_ever_unless_a_retention_is_set() {
        assert_eq!(Settings::default().inspection_retention, None);
        let s = from_file("inspection_retention_days = 730.0").unwrap();
        assert_eq!(s.inspection_retention, Some(Duration::from_secs(730 * 86_400)));
        let e = refusal("inspection_retention_days = -1.0");
        assert!(
            e.starts_with("inspection_retention_days = -1 in holesight.toml: must be a positive number of days"),
            "{e}"
        );
    }

    #[test]
    fn sqlite_urls_and_paths_are_sqlite_files() {
        for (given, path) in [
            ("data/x.db", "data/x.db"),
            ("/var/lib/holesight/x.db", "/var/lib/holesight/x.db"),
            ("sqlite:data/x.db", "data/x.db"),
            ("sqlite://data/x.db", "data/x.db"),
            ("sqlite:///var/lib/x.db", "/var/lib/x.db"),
            ("SQLite://x.db", "x.db"),
        ] {
            assert_eq!(DatabaseLocation::parse(given), Ok(DatabaseLocation::Sqlite(path.into())), "{given}");
        }
        for bad in ["", "sqlite://", ":memory:", "sqlite::memory:", "sqlite://x.db?mode=ro"] {
            assert!(DatabaseLocation::parse(bad).is_err(), "{bad}");
        }
        let s = from_file("database = \"sqlite:///srv/h.db\"").unwrap();
        assert_eq!(
            (s.database.as_str(), s.images_dir.as_deref()),
            ("sqlite:///srv/h.db", Some(Path::new("/srv/images")))
        );
        assert_eq!(from_file("database = \"h.db\"").unwrap().images_dir, Some(PathBuf::from("images")));
    }

    #[test]
    fn a_misspelt_setting_is_refused_naming_it() {
        let e = refusal("wokers = 3");
        assert!(e.starts_with("settings file holesight.toml: ") && e.contains("wokers"), "{e}");
        assert!(refusal("[gates]\nmax_plane_rms = 3.0").contains("max_plane_rms"));
        assert!(refusal("workers = \"three\"").contains("workers = \"three\""), "the line is shown");
    }

    #[test]
    fn a_bad_bind_address_is_refused_naming_its_origin() {
        let e = refusal("bind = \"localhost:80800\"");
        assert_eq!(
            e,
            "bind = \"localhost:80800\" in holesight.toml: must be an IP address and a port, like 127.0.0.1:8080"
        );
        let env = |var: &str| (var == "HOLESIGHT_BIND").then(|| "127.0.0.1".to_string());
        let e = Settings::from_sources(None, &env, &Overrides::default()).unwrap_err().to_string();
        assert!(e.starts_with("bind = \"127.0.0.1\" from HOLESIGHT_BIND: "), "{e}");
    }

    #[test]
    fn a_non_loopback_address_without_tokens_is_refused() {
        let flags = Overrides { bind: Some("0.0.0.0:0".into()), ..Overrides::default() };
        let e = Settings::from_sources(None, &no_env, &flags).unwrap_err().to_string();
        assert!(e.contains("refusing to bind 0.0.0.0:0") && e.contains("from --bind"), "{e}");
        assert!(refusal("bind = \"[::]:8080\"").contains("refusing to bind [::]:8080"));
        let with_token = "bind = \"0.0.0.0:8080\"\ntokens = [{ token = \"t1\", role = \"viewer\" }]";
        assert_eq!(from_file(with_token).unwrap().bind, "0.0.0.0:8080".parse().unwrap());
        assert!(from_file("bind = \"[::1]:0\"").is_ok());
    }

    #[test]
    fn duplicate_or_empty_tokens_are_refused() {
        let dup = "tokens = [{ token = \"a\", role = \"cell\" }, { token = \"b\", role = \"viewer\" }, { token = \"a\", role = \"admin\" }]";
        assert_eq!(
            refusal(dup),
            "tokens[0] and tokens[2] in holesight.toml are the same token: each token must be unique"
        );
        for bad in ["\"\"", "\"two words\"", "\" padded\""] {
            let text = format!("tokens = [{{ token = {bad}, role = \"cell\" }}]");
            assert_eq!(
                refusal(&text),
                "tokens[0].token = \"…\" in holesight.toml: must be a non-empty string without spaces or control characters"
            );
        }
        let t = &from_file("tokens = [{ token = \"s3cret\", role = \"admin\", name = \"ops\" }]").unwrap().tokens[0];
        assert!(!format!("{t:?}").contains("s3cret"), "the secret is not logged");
    }

    #[test]
    fn each_bad_gate_is_refused_naming_it() {
        for (text, key) in [
            ("max_plane_rms_um = 0", "gates.max_plane_rms_um"),
            ("max_circle_rms_um = -5", "gates.max_circle_rms_um"),
            ("max_circle_rms_um = inf", "gates.max_circle_rms_um"),
            ("min_rim_coverage = 1.5", "gates.min_rim_coverage"),
            ("max_rim_clipped_fraction = -0.1", "gates.max_rim_clipped_fraction"),
            ("min_rim_contrast_fraction = nan", "gates.min_rim_contrast_fraction"),
            ("max_gap_mismatch_px = nan", "gates.max_gap_mismatch_px"),
            ("min_points_per_line = 2", "gates.min_points_per_line"),
        ] {
            let file = format!("[gates]\n{text}");
            let e = refusal(&file);
            assert!(e.starts_with(&format!("{key} = ")) && e.contains(" in holesight.toml: must be"), "{e}");
        }
        let s = from_file("[gates]\nmin_rim_coverage = 0.8").unwrap();
        assert_eq!(s.gates, QualityGates { min_rim_coverage: 0.8, ..QualityGates::default() });
    }

    #[test]
    fn other_limits_are_checked() {
        assert!(
            refusal("max_body_mib = 0")
                .starts_with("max_body_mib = 0 in holesight.toml: must be a whole number from 1 to 1024")
        );
        assert!(refusal("max_body_mib = 2048").contains("from 1 to 1024"));
        assert!(
            refusal("prune_interval_s = 0")
                .starts_with("prune_interval_s = 0 in holesight.toml: must be a positive number")
        );
        assert!(refusal("sensor = \"\"").starts_with("sensor = \"\" in holesight.toml: must not be empty"));
        assert!(refusal("flange_link = \"\"").starts_with("flange_link = \"\" in holesight.toml"));
        assert_eq!(from_file("prune_interval_s = 60").unwrap().prune_interval, Duration::from_secs(60));
        assert_eq!(from_file("max_body_mib = 1").unwrap().max_body_bytes, 1 << 20);
    }

    #[test]
    fn layers_override_in_order_defaults_file_environment_flags() {
        let file = "bind = \"127.0.0.1:1\"\ndatabase = \"file.db\"\nimages_dir = \"file-images\"";
        let s = from_file(file).unwrap();
        assert_eq!(
            (s.bind.port(), s.database.as_str(), s.images_dir.as_deref().unwrap()),
            (1, "file.db", Path::new("file-images"))
        );
        assert_eq!(s.origin_of("bind"), Origin::File(FILE.into()));
        let env = |var: &str| match var {
            "HOLESIGHT_BIND" => Some("127.0.0.1:2".to_string()),
            "HOLESIGHT_DATABASE" => Some("env/env.db".to_string()),
            "HOLESIGHT_IMAGES" => Some("env-images".to_string()),
            _ => None,
        };
        let s = Settings::from_sources(Some((FILE, file)), &env, &Overrides::default()).unwrap();
        assert_eq!(
            (s.bind.port(), s.database.as_str(), s.images_dir.as_deref().unwrap()),
            (2, "env/env.db", Path::new("env-images"))
        );
        let flags = Overrides { bind: Some("127.0.0.1:3".into()), database: Some("flag.db".into()) };
        let s = Settings::from_sources(Some((FILE, file)), &env, &flags).unwrap();
        assert_eq!((s.bind.port(), s.database.as_str()), (3, "flag.db"));
        assert_eq!(
            (s.origin_of("bind"), s.origin_of("images_dir")),
            (Origin::Flag("--bind"), Origin::Env("HOLESIGHT_IMAGES"))
        );
        // Without an images folder anywhere, it follows the database from wherever that came.
        let s = Settings::from_sources(None, &|v: &str| (v == "HOLESIGHT_DATABASE").then(|| "env/x.db".into()), &flags)
            .unwrap();
        assert_eq!(s.images_dir, Some(PathBuf::from("images")), "flag.db has no folder");
    }

    #[test]
    fn a_misspelt_link_is_named() {
        let s = from_file("flange_link = \"tool_0\"").unwrap();
        let links = ["base_link", "sensor_optical_frame", "tool0"];
        let e = s.check_links(&|name| links.contains(&name)).unwrap_err().to_string();
        assert_eq!(e, "flange_link = \"tool_0\" in holesight.toml: the robot has no link \"tool_0\"");
        assert!(Settings::default().check_links(&|name| links.contains(&name)).is_ok());
        let e = Settings::default().check_links(&|name| name != "base_link").unwrap_err().to_string();
        assert_eq!(e, "base_link = \"base_link\" (the default): the robot has no link \"base_link\"");
    }

    #[test]
    fn a_missing_file_is_named() {
        let e = Settings::load(Some(Path::new("/nowhere/holesight.toml")), &Overrides::default()).unwrap_err();
        assert!(matches!(e, SettingsError::Read { .. }));
        assert!(e.to_string().starts_with("settings file /nowhere/holesight.toml: "), "{e}");
    }
}
