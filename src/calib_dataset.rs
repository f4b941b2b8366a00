//! Sensor calibration datasets, `calib-dataset/1` (`shared/spec/calib-dataset.md`): images
//! of a checkerboard, some with the laser lines on a plain surface in the target's plane at
//! the same pose, and the nominal sensor they start from. Read exactly as specified (unknown
//! fields ignored) and written by the renderer.

use crate::dataset::{DatasetError, check_format, check_unique_ids, read_dataset_json};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The format this code reads and writes.
pub const CALIB_DATASET_FORMAT: &str = "calib-dataset/1";

/// `dataset.json` of a calibration dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibDataset {
    /// `calib-dataset/1`.
    pub format: String,
    /// Dataset name (written into the calibration).
    pub name: String,
    /// The nominal sensor file, relative to the folder.
    pub nominal: String,
    /// The target.
    pub target: TargetSpec,
    /// The views, in the order taken.
    pub views: Vec<CalibView>,
}

/// The calibration target.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetSpec {
    /// `checkerboard`.
    pub kind: String,
    /// `[cols, rows]` of inner corners.
    pub inner_corners: [usize; 2],
    /// Side of a square, mm.
    pub square_mm: f64,
}

/// One view: the target lit by the LED, and at the same pose (when given) the laser lines on
/// a plain surface in the target's plane.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibView {
    /// View id.
    pub id: String,
    /// The LED image of the target, relative path.
    pub led_image: String,
    /// The laser image, relative path.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub laser_image: Option<String>,
    /// Offset of the laser surface along the target's z, mm (default 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub laser_surface_offset_mm: Option<f64>,
}

/// A calibration dataset with the folder it was read from.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibDatasetDir {
    /// The folder.
    pub dir: PathBuf,
    /// Its `dataset.json`.
    pub dataset: CalibDataset,
}

impl CalibDatasetDir {
    /// Reads `DIR/dataset.json` and checks the dataset as a whole: the format, the target
    /// (a checkerboard of at least 3 x 3 inner corners and a positive square), unique view
    /// ids, finite surface offsets, and that the nominal file exists.
    ///
    /// # Errors
    /// A [`DatasetError`] naming the file and field.
    pub fn open(dir: &Path) -> Result<Self, DatasetError> {
        let (dataset, p): (CalibDataset, String) = read_dataset_json(dir)?;
        check_format(&p, &dataset.format, CALIB_DATASET_FORMAT)?;
        let field =
            |field: &str, message: String| DatasetError::Field { path: p.clone(), field: field.into(), message };
        let t = &dataset.target;
        if t.kind != "checkerboard" {
            return Err(field("target.kind", format!("{:?}: this build calibrates from a \"checkerboard\"", t.kind)));
        }
        if t.inner_corners.iter().any(|&n| n < 3) {
            return Err(field("target.inner_corners", format!("{:?}: at least 3 x 3 inner corners", t.inner_corners)));
        }
        if !(t.square_mm.is_finite() && t.square_mm > 0.0) {
            return Err(field("target.square_mm", format!("{} must be a positive length", t.square_mm)));
        }
        let nominal = dir.join(&dataset.nominal);
        if !nominal.is_file() {
            return Err(field("nominal", format!("nominal sensor file {} not found", nominal.display())));
        }
        check_unique_ids(&p, "views", "view", dataset.views.iter().map(|v| v.id.as_str()))?;
        for (i, v) in dataset.views.iter().enumerate() {
            if v.laser_surface_offset_mm.is_some_and(|o| !o.is_finite()) {
                return Err(field(&format!("views[{i}].laser_surface_offset_mm"), "must be a finite length".into()));
            }
        }
        Ok(Self { dir: dir.to_path_buf(), dataset })
    }

    /// Path of a file named in the dataset.
    pub fn path(&self, relative: &str) -> PathBuf {
        self.dir.join(relative)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/datasets/sample-mitsuba/calib")
    }

    #[test]
    fn the_independent_sample_reads_as_specified() {
        let ds = CalibDatasetDir::open(&sample()).unwrap();
        assert_eq!((ds.dataset.name.as_str(), ds.dataset.views.len()), ("sample-mitsuba-calib", 12));
        assert_eq!((ds.dataset.target.inner_corners, ds.dataset.target.square_mm), ([9, 7], 2.0));
        assert_eq!(ds.dataset.views.iter().filter(|v| v.laser_image.is_some()).count(), 4);
    }

    #[test]
    fn a_bad_dataset_is_refused_naming_its_field() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("nominal.toml"), "").unwrap();
        let write = |json: &str| std::fs::write(dir.path().join("dataset.json"), json).unwrap();
        let base = r#"{"format": "calib-dataset/1", "name": "n", "nominal": "nominal.toml",
            "target": {"kind": "checkerboard", "inner_corners": [9, 7], "square_mm": 2.0}, "views": VIEWS}"#;
        write(&base.replace("VIEWS", r#"[{"id": "a", "led_image": "a.png"}, {"id": "a", "led_image": "b.png"}]"#));
        let err = CalibDatasetDir::open(dir.path()).unwrap_err().to_string();
        assert!(err.contains("views[1].id") && err.contains("not unique"), "{err}");
        write(&base.replace("VIEWS", "[]").replace("\"square_mm\": 2.0", "\"square_mm\": -2.0"));
        let err = CalibDatasetDir::open(dir.path()).unwrap_err().to_string();
        assert!(err.contains("target.square_mm"), "{err}");
        write(&base.replace("VIEWS", "[]").replace("calib-dataset/1", "calib-dataset/9"));
        assert!(CalibDatasetDir::open(dir.path()).unwrap_err().to_string().contains("unknown format"));
    }
}
