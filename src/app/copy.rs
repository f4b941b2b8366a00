//! A history copied from one store to another (`holesight db copy`, e.g. a cell's SQLite file
//! into the plant's PostgreSQL database): every inspection with its calibration and images,
//! oldest first, each once, then verified row by row and image by image.
//!
//! An inspection is the same one in both stores when its request key (cell, request_id) is:
//! one that is already in the target (copied before, or stored there by the cell itself) is
//! not copied again, and must have the same content hash. The target gives copied rows new
//! ids (the target's id sequence is shared by every cell), so a copied history lists as newer
//! than what the target stored before it; the body answered keeps its content, with its `id`
//! set to the new id. The source should be at rest (a cell's file after the cell moved to the
//! plant database): a row committed in it during the copy may be missed, and the verification
//! then fails, naming it. Baselines (frozen control limits) are not copied:
//! they name the source's inspection ids, and are set again on the target's history.

use crate::store::{Images, InspectionStore, StoreError, StoredInspection, sha256_hex};
use std::collections::HashSet;

/// Inspections read at a time.
const PAGE: i64 = 500;

/// Why a copy stopped.
#[derive(Debug, thiserror::Error)]
pub enum CopyError {
    /// Either store.
    #[error("{0}")]
    Store(#[from] StoreError),
    /// The target holds the request key with other content.
    #[error(
        "inspection {id} ({cell}, {request_id}): the target holds this request with other content; nothing of it was copied"
    )]
    Differs {
        /// The source's id.
        id: i64,
        /// Its cell.
        cell: String,
        /// Its request id.
        request_id: String,
    },
    /// The source's row cannot be copied as it is.
    #[error("inspection {id}: {message}")]
    Source {
        /// The source's id.
        id: i64,
        /// What is wrong.
        message: String,
    },
    /// The verification after the copy found a difference.
    #[error("verification: inspection {id}: {message}")]
    Verify {
        /// The source's id.
        id: i64,
        /// What differs.
        message: String,
    },
}

/// What a copy did and verified.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CopySummary {
    /// Inspections in the source.
    pub inspections: usize,
    /// Of them, copied now.
    pub copied: usize,
    /// Of them, in the target already (the same content).
    pub present: usize,
    /// Calibrations put to the target (already there: nothing changes).
    pub calibrations: usize,
    /// Images copied (each sha256 once).
    pub images: usize,
    /// Images (each sha256 once) the source no longer keeps (retention): their rows are
    /// copied without them.
    pub images_gone: usize,
    /// Inspections and images checked in the target after the copy.
    pub verified_inspections: usize,
    /// Images read back from the target and hashed.
    pub verified_images: usize,
}

/// The body answered, with its `id` set to the target's.
fn with_id(body: &str, id: i64) -> Result<String, String> {
    let mut value: serde_json::Value = serde_json::from_str(body).map_err(|e| format!("stored body: {e}"))?;
    match value.as_object_mut() {
        Some(object) => {
            object.insert("id".into(), id.into());
            serde_json::to_string(&value).map_err(|e| e.to_string())
        }
        None => Err("stored body is not a JSON object".into()),
    }
}

/// Every inspection of a store, oldest first, a page at a time.
async fn for_each_page<F>(store: &dyn InspectionStore, mut f: F) -> Result<(), CopyError>
where
    F: AsyncFnMut(Vec<StoredInspection>) -> Result<(), CopyError>,
{
    let mut last = 0;
    loop {
        let page = store.after(last, PAGE).await?;
        let Some(tail) = page.last() else { return Ok(()) };
        last = tail.id;
        f(page).await?;
    }
}

/// Copies `from` into `to` (see the module), calling `progress` with the inspections done.
///
/// # Errors
/// [`CopyError`]: a store; a request key in the target with other content; a source row
/// without its calibration or with a body that is not JSON; a difference found verifying.
pub async fn copy(
    from: (&dyn InspectionStore, &Images),
    to: (&dyn InspectionStore, &Images),
    progress: &(dyn Fn(usize) + Sync),
) -> Result<CopySummary, CopyError> {
    let ((source, source_images), (target, target_images)) = (from, to);
    let mut summary = CopySummary::default();
    if let Some(first) = source.after(0, 1).await?.first() {
        target.make_partitions(first.record.created_at).await?;
    }
    let mut calibrations = HashSet::new();
    let mut images = HashSet::new();
    let mut gone = HashSet::new();
    // The keys this run copied: verified in full (a row the target held already, stored by
    // the cell itself, has its own time and software version, and is checked by its content).
    let mut copied = HashSet::new();
    for_each_page(source, async |page| {
        for r in page {
            summary.inspections += 1;
            if let Some(there) = target.by_key(&r.record.key).await? {
                same_content(&r, &there)?;
                summary.present += 1;
                continue;
            }
            let hash = &r.record.calibration_hash;
            if calibrations.insert(hash.clone()) {
                let calibration = source.calibration(hash).await?.ok_or_else(|| CopyError::Source {
                    id: r.id,
                    message: format!("calibration {hash} is not stored"),
                })?;
                target.put_calibration(hash, &calibration).await?;
                summary.calibrations += 1;
            }
            for sha in [&r.record.laser_sha256, &r.record.led_sha256] {
                if images.contains(sha) || gone.contains(sha) {
                    continue;
                }
                match source_images.get(sha).await? {
                    Some(bytes) => {
                        target_images.put_all(vec![(sha.clone(), bytes.into())]).await?;
                        images.insert(sha.clone());
                    }
                    None => {
                        gone.insert(sha.clone());
                    }
                }
            }
            let body = r.response_json.clone();
            match target.insert(&r.record, &|id| with_id(&body, id)).await {
                Ok(_) => {
                    summary.copied += 1;
                    copied.insert(r.record.key.clone());
                }
                // Stored by a live instance meanwhile: the same request, if the same content.
                Err(StoreError::Conflict) => {
                    let there = target.by_key(&r.record.key).await?.ok_or(StoreError::Conflict)?;
                    same_content(&r, &there)?;
                    summary.present += 1;
                }
                Err(StoreError::Body(message)) => return Err(CopyError::Source { id: r.id, message }),
                Err(e) => return Err(e.into()),
            }
            progress(summary.inspections);
        }
        Ok(())
    })
    .await?;
    (summary.images, summary.images_gone) = (images.len(), gone.len());
    verify((source, source_images), (target, target_images), &copied, &mut summary).await?;
    Ok(summary)
}

fn same_content(source: &StoredInspection, target: &StoredInspection) -> Result<(), CopyError> {
    if source.record.content_hash == target.record.content_hash {
        return Ok(());
    }
    Err(CopyError::Differs {
        id: source.id,
        cell: source.record.key.cell.clone(),
        request_id: source.record.key.request_id.clone(),
    })
}

/// Every source row is in the target: a row copied by this run with the same record and body
/// (but for the id), one the target held already with the same content; and every image the
/// source keeps reads back from the target with its sha256.
async fn verify(
    (source, source_images): (&dyn InspectionStore, &Images),
    (target, target_images): (&dyn InspectionStore, &Images),
    copied: &HashSet<crate::store::RequestKey>,
    summary: &mut CopySummary,
) -> Result<(), CopyError> {
    let mut seen = HashSet::new();
    for_each_page(source, async |page| {
        for r in page {
            let differs = |message: String| CopyError::Verify { id: r.id, message };
            let there = target.by_key(&r.record.key).await?.ok_or_else(|| differs("not in the target".into()))?;
            if !copied.contains(&r.record.key) {
                same_content(&r, &there)?;
            } else if there.record != r.record {
                return Err(differs(format!("stored record differs: {:?} vs {:?}", r.record, there.record)));
            }
            let body = with_id(&r.response_json, there.id).map_err(&differs)?;
            if copied.contains(&r.record.key) && with_id(&there.response_json, there.id).map_err(&differs)? != body {
                return Err(differs("the body answered differs".into()));
            }
            summary.verified_inspections += 1;
            for sha in [&r.record.laser_sha256, &r.record.led_sha256] {
                if !seen.insert(sha.clone()) || source_images.get(sha).await?.is_none() {
                    continue;
                }
                let bytes = target_images.get(sha).await?.ok_or_else(|| differs(format!("image {sha} is missing")))?;
                if sha256_hex(&[&bytes]) != *sha {
                    return Err(differs(format!("image {sha} reads back with another sha256")));
                }
                summary.verified_images += 1;
            }
        }
        Ok(())
    })
    .await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_copied_body_keeps_its_content_with_the_new_id() {
        let body = r#"{"id":7,"verdict":"pass","measurement":{"diameter_mm":8.0}}"#;
        let copied = with_id(body, 1234).unwrap();
        let v: serde_json::Value = serde_json::from_str(&copied).unwrap();
        assert_eq!(v["id"], 1234);
        assert_eq!(v["measurement"]["diameter_mm"], 8.0);
        assert!(with_id("[1]", 1).is_err());
        assert!(with_id("{", 1).is_err());
    }
}
