//! Stored inspections as a replayable gauge dataset (`gauge-dataset/1`): the images as
//! received, the poses as sent, and the calibration each was measured with (one dataset per
//! calibration, since a dataset has one sensor file and one URDF).

use super::Meta;
use crate::dataset::{Capture, DATASET_FORMAT, Dataset, DatasetDir, RobotRef};
use crate::robot::{LinkNames, Robot, UrdfModel};
use crate::store::{Filter, Images, InspectionStore, StoreError, StoredCalibration, StoredInspection};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Why an export failed. Nothing is skipped silently: an inspection that cannot be exported
/// fails the export, naming it.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The history.
    #[error("{0}")]
    Store(#[from] StoreError),
    /// A stored inspection cannot be turned into a capture.
    #[error("inspection {id}: {message}")]
    Inspection {
        /// Its id.
        id: i64,
        /// What was wrong.
        message: String,
    },
    /// Writing the dataset.
    #[error("writing {path}: {source}")]
    Write {
        /// The file.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
}

/// What an export wrote.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ExportSummary {
    /// Dataset folders written, with their capture counts.
    pub datasets: Vec<(PathBuf, usize)>,
    /// Inspections left out because their images are no longer kept (retention).
    pub images_gone: Vec<i64>,
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), ExportError> {
    std::fs::write(path, bytes).map_err(|source| ExportError::Write { path: path.display().to_string(), source })
}

/// Writes the inspections matching `filter` under `out`: one dataset there, or one per
/// calibration in subfolders named by the calibration hash when there are several.
///
/// # Errors
/// [`ExportError`]: the store, an inspection whose meta or pose cannot be read back, a
/// calibration that is not stored, a file that cannot be written.
pub async fn export(
    store: &dyn InspectionStore,
    images: &Images,
    filter: &Filter,
    links: &LinkNames,
    out: &Path,
) -> Result<ExportSummary, ExportError> {
    let mut rows = store.list(filter, i64::MAX).await?;
    rows.reverse();
    let mut calibrations: BTreeMap<String, StoredCalibration> = BTreeMap::new();
    for r in &rows {
        let hash = &r.record.calibration_hash;
        if !calibrations.contains_key(hash) {
            let c = store.calibration(hash).await?.ok_or_else(|| ExportError::Inspection {
                id: r.id,
                message: format!("its calibration {hash} is not stored"),
            })?;
            calibrations.insert(hash.clone(), c);
        }
    }
    let mut summary = ExportSummary::default();
    let several = calibrations.len() > 1;
    for (hash, calibration) in &calibrations {
        let dir = if several { out.join(&hash[..12.min(hash.len())]) } else { out.to_path_buf() };
        let of_this: Vec<&StoredInspection> = rows.iter().filter(|r| &r.record.calibration_hash == hash).collect();
        let n = export_one(images, calibration, hash, &of_this, links, &dir, &mut summary.images_gone).await?;
        summary.datasets.push((dir, n));
    }
    Ok(summary)
}

async fn export_one(
    images: &Images,
    calibration: &StoredCalibration,
    hash: &str,
    rows: &[&StoredInspection],
    links: &LinkNames,
    dir: &Path,
    images_gone: &mut Vec<i64>,
) -> Result<usize, ExportError> {
    let images_dir = dir.join("images");
    std::fs::create_dir_all(&images_dir)
        .map_err(|source| ExportError::Write { path: images_dir.display().to_string(), source })?;
    write(&dir.join("sensor.toml"), calibration.sensor_toml.as_bytes())?;
    write(&dir.join("robot.urdf"), calibration.urdf.as_bytes())?;
    let robot = UrdfModel::from_str(&calibration.urdf, "stored URDF")
        .and_then(|m| Robot::from_model(m, &links.base_link, &links.sensor_link, &links.flange_link))
        .map_err(|e| ExportError::Inspection { id: rows.first().map_or(0, |r| r.id), message: e.to_string() })?;
    let mut captures = Vec::new();
    for r in rows {
        let read = async |sha: &str| {
            images.get(sha).await.map_err(|e| ExportError::Inspection { id: r.id, message: e.to_string() })
        };
        let (Some(laser), Some(led)) = (read(&r.record.laser_sha256).await?, read(&r.record.led_sha256).await?) else {
            images_gone.push(r.id);
            continue;
        };
        let capture = capture_of(r, &robot)?;
        write(&dir.join(&capture.laser_image), &laser)?;
        write(&dir.join(&capture.led_image), &led)?;
        captures.push(capture);
    }
    let dataset = Dataset {
        format: DATASET_FORMAT.into(),
        name: format!("holesight-export-{}", &hash[..12.min(hash.len())]),
        sensor: "sensor.toml".into(),
        robot: Some(RobotRef {
            urdf: "robot.urdf".into(),
            base_link: links.base_link.clone(),
            sensor_link: links.sensor_link.clone(),
        }),
        captures,
    };
    DatasetDir::write_json(dir, &dataset)
        .map_err(|source| ExportError::Write { path: dir.join("dataset.json").display().to_string(), source })?;
    Ok(dataset.captures.len())
}

/// The capture of a stored inspection, its pose as sent (degrees become radians).
fn capture_of(r: &StoredInspection, robot: &Robot) -> Result<Capture, ExportError> {
    let meta = Meta::parse(r.record.meta_json.as_bytes())
        .map_err(|e| ExportError::Inspection { id: r.id, message: format!("stored meta: {e}") })?;
    let id = format!("{}-{}", r.record.feature, r.id);
    let joints = match (&meta.joints, &meta.joints_deg) {
        (Some(j), _) => Some(j.clone()),
        (None, Some(j)) => Some(robot.joints_from_deg(j)),
        (None, None) => None,
    };
    Ok(Capture {
        laser_image: format!("images/{id}-laser.png"),
        led_image: format!("images/{id}-led.png"),
        id,
        feature: r.record.feature.clone(),
        joints,
        flange_pose: meta.flange_pose,
        truth: None,
    })
}
