//! The service configuration (`holesight.toml`), with environment overrides.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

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

/// A bearer token.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Token {
    /// The secret, as sent in `Authorization: Bearer …`.
    pub token: String,
    /// What it may do.
    pub role: Role,
    /// Who it is (for logs).
    #[serde(default)]
    pub name: String,
}

/// All settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Address to bind (`HOLESIGHT_BIND`).
    pub bind: String,
    /// SQLite database file (`HOLESIGHT_DATABASE`).
    pub database: PathBuf,
    /// Folder of the content-addressed images (`HOLESIGHT_IMAGES`); default: `images/` beside the database.
    pub images_dir: Option<PathBuf>,
    /// Days images are kept.
    pub image_retention_days: f64,
    /// Sensor calibration.
    pub sensor: PathBuf,
    /// Robot URDF.
    pub urdf: PathBuf,
    /// Feature plan.
    pub features: PathBuf,
    /// Base link.
    pub base_link: String,
    /// Sensor link.
    pub sensor_link: String,
    /// Flange link.
    pub flange_link: String,
    /// Largest request body, MiB.
    pub max_body_mib: usize,
    /// Largest image, pixels (checked before decoding).
    pub max_image_pixels: u64,
    /// Measurements running at once; more are answered 503.
    pub workers: usize,
    /// Time limit of one request, s.
    pub request_timeout_s: f64,
    /// Bearer tokens; none: open, and only loopback addresses may be bound.
    pub tokens: Vec<Token>,
    /// Quality gates of the measurement (`[gates]`, see `QualityGates`).
    pub gates: crate::measure::QualityGates,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            bind: "127.0.0.1:8080".into(),
            database: PathBuf::from("data/holesight.db"),
            images_dir: None,
            image_retention_days: 90.0,
            sensor: PathBuf::from("calib/sensor.toml"),
            urdf: PathBuf::from("calib/robot.urdf"),
            features: PathBuf::from("calib/features.toml"),
            base_link: "base_link".into(),
            sensor_link: "sensor_optical_frame".into(),
            flange_link: "tool0".into(),
            max_body_mib: 32,
            max_image_pixels: 4 * 1300 * 1030,
            workers: 2,
            request_timeout_s: 10.0,
            tokens: Vec::new(),
            gates: crate::measure::QualityGates::default(),
        }
    }
}

impl Config {
    /// Reads the file (when given), then applies `HOLESIGHT_BIND`, `HOLESIGHT_DATABASE`,
    /// `HOLESIGHT_IMAGES`, `HOLESIGHT_WORKERS`.
    ///
    /// # Errors
    /// A message naming the file or variable.
    pub fn load(path: Option<&std::path::Path>) -> Result<Self, String> {
        let mut config = match path {
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|e| format!("config {}: {e}", p.display()))?;
                toml::from_str(&text).map_err(|e| format!("config {}: {}", p.display(), e.message()))?
            }
            None => Config::default(),
        };
        if let Ok(v) = std::env::var("HOLESIGHT_BIND") {
            config.bind = v;
        }
        if let Ok(v) = std::env::var("HOLESIGHT_DATABASE") {
            config.database = v.into();
        }
        if let Ok(v) = std::env::var("HOLESIGHT_IMAGES") {
            config.images_dir = Some(v.into());
        }
        if let Ok(v) = std::env::var("HOLESIGHT_WORKERS") {
            config.workers = v.parse().map_err(|_| format!("HOLESIGHT_WORKERS={v:?} is not a number"))?;
        }
        if config.workers == 0 {
            return Err("workers must be at least 1".into());
        }
        Ok(config)
    }

    /// The images folder.
    pub fn images_dir(&self) -> PathBuf {
        self.images_dir
            .clone()
            .unwrap_or_else(|| self.database.parent().map(|p| p.join("images")).unwrap_or_else(|| "images".into()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_readme_example_is_a_valid_configuration_with_the_defaults() {
        let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md")).unwrap();
        let start = readme.find("```toml\nbind =").expect("the settings example") + "```toml\n".len();
        let end = start + readme[start..].find("```").unwrap();
        let config: Config = toml::from_str(&readme[start..end]).unwrap();
        let defaults = Config::default();
        assert_eq!(config.tokens.len(), 3);
        assert_eq!(Config { tokens: Vec::new(), ..config }, defaults, "the example shows the defaults");
    }

    #[test]
    fn a_misspelt_setting_is_refused() {
        assert!(toml::from_str::<Config>("wokers = 3").is_err());
    }
}
