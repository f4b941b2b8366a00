//! Part alignment (a reference point system, `feature-plan/2`): when every datum feature of
//! a part serial has been measured, the part's actual `base_from_part` is found from the
//! datums' measured centres (`geometry::rigid`), stored, and every inspection of that part's
//! aligned features is judged again in the aligned part frame, beside the fixture frame. A
//! datum that was refused leaves the part unaligned, and says so; one not measured yet leaves
//! it pending.
//!
//! Which inspection of a datum counts: the newest one that was measured (a refused retry does
//! not undo a measured datum); a datum with refusals only is refused. The alignment is a pure
//! function of those inspections ([`compute`]); storing it and the aligned judgements is
//! idempotent on the datum inspections it was computed from.

use crate::geometry::rigid::{place, placement_covariance, point_covariance};
use crate::inspect::{Check, Deviations, Verdict, aligned_deviations, judge_feature};
use crate::plan::{AlignmentMethod, Feature, FeaturePlan, Fix, Part, PlanPose};
use crate::store::{
    AlignedRow, Filter, InspectionStore, NewAlignment, Numbers, StoreError, StoredAligned, StoredInspection,
    by_inspection, sha256_hex,
};
use crate::time::UtcTime;
use nalgebra::{Isometry3, Point3, Unit, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The inspections of one feature and part serial looked at, newest first.
const MAX_ROWS: i64 = 100;

/// Where a part serial's alignment stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AlignmentStatus {
    /// Every datum measured: the part's placement is known.
    Aligned,
    /// A datum is not measured yet.
    Pending,
    /// A datum was refused (and none of its inspections measured): the part cannot be aligned.
    Unaligned,
}

/// What a datum feature contributed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatumState {
    /// The feature.
    pub feature: String,
    /// The directions it fixes, part frame.
    pub fixes: Vec<Fix>,
    /// `measured`, `refused` or `missing`.
    pub state: String,
    /// The inspection that counts (the newest measured, or the newest refused).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub inspection_id: Option<i64>,
    /// Why it was refused (the refusal's kind and message).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub refusal: Option<String>,
    /// Per direction fixed, the measured centre's deviation left after the alignment, mm
    /// (zero for a reference point system; the misfit of a best fit).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub residuals_mm: Vec<f64>,
}

/// A part serial's alignment, as the API shows it (`Alignment` in `openapi.yaml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlignmentView {
    /// The stored alignment's id (absent while pending).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub id: Option<i64>,
    /// The plan's part.
    pub part: String,
    /// The part serial.
    pub part_serial: String,
    /// Where it stands.
    pub status: AlignmentStatus,
    /// In words, with the datums that are missing or refused.
    pub message: String,
    /// `rps` or `best_fit`.
    pub method: AlignmentMethod,
    /// Where the fixture holds the part, nominally.
    pub nominal_base_from_part: PlanPose,
    /// Where the part is, from its datums (when aligned).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub base_from_part: Option<PlanPose>,
    /// How far the part's origin lies from its nominal, base frame, mm (when aligned).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shift_mm: Option<[f64; 3]>,
    /// The angle the part is turned by from its nominal, degrees (when aligned).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub turn_deg: Option<f64>,
    /// RMS of the datums' residuals, mm (when aligned).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub residual_rms_mm: Option<f64>,
    /// The datums.
    pub datums: Vec<DatumState>,
}

/// An inspection judged in its part's aligned frame (`aligned` of an inspection).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlignedView {
    /// The centre in the part frame, mm.
    pub center_in_part_mm: [f64; 3],
    /// Deviations from nominal in the aligned frame (`center_in_base_mm`: measured minus
    /// nominal with the part carried to its nominal place).
    pub deviations: Deviations,
    /// The verdict per tolerance, aligned.
    pub checks: Vec<Check>,
    /// The overall verdict, aligned.
    pub verdict: Verdict,
    /// Standard uncertainties (k = 1) of the aligned centre, when the datums state theirs.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub uncertainty: Option<AlignedUncertainty>,
}

/// The aligned centre's standard uncertainties (k = 1), µm: the hole's own and the
/// placement's (the datums' stated uncertainties carried through the alignment), and their
/// root sum of squares.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AlignedUncertainty {
    /// In-plane, per coordinate (the root of the mean of the two variances), in total.
    pub center_inplane_um: f64,
    /// Along the nominal normal, in total.
    pub center_along_normal_um: f64,
    /// The placement's share in-plane, per coordinate.
    pub placement_inplane_um: f64,
    /// The placement's share along the normal.
    pub placement_along_normal_um: f64,
}

/// A measured hole as a stored inspection holds it, base frame.
struct StoredHole {
    center: Point3<f64>,
    normal: Unit<Vector3<f64>>,
    diameter_mm: f64,
    /// Its stated standard uncertainty, in-plane (per coordinate) and along the normal, mm:
    /// in the base frame with the pose's share where the robot states one.
    stated_mm: Option<(f64, f64)>,
}

fn hole_of(row: &StoredInspection) -> Option<StoredHole> {
    let n = row.record.numbers?;
    let body: serde_json::Value = serde_json::from_str(&row.response_json).ok()?;
    let m = &body["measurement"];
    let normal: [f64; 3] = serde_json::from_value(m["normal_in_base"].clone()).ok()?;
    let u = crate::wire::stated_uncertainty(m);
    let stated_mm = match (u["center_inplane_um"].as_f64(), u["center_along_normal_um"].as_f64()) {
        (Some(a), Some(b)) => Some((a / 1000.0, b / 1000.0)),
        _ => None,
    };
    Some(StoredHole {
        center: Point3::from(n.center_in_base_mm),
        normal: Unit::new_normalize(Vector3::from(normal)),
        diameter_mm: n.diameter_mm,
        stated_mm,
    })
}

/// The refusal of a stored inspection in a few words.
fn refusal_of(row: &StoredInspection) -> String {
    let body: serde_json::Value = serde_json::from_str(&row.response_json).unwrap_or_default();
    let e = &body["error"];
    format!("{}: {}", e["kind"].as_str().unwrap_or("refused"), e["message"].as_str().unwrap_or(""))
}

/// A datum's state and, when measured, its hole.
type DatumOf = (DatumState, Option<StoredHole>);

/// What the datums of a part serial are: per datum its state and, when measured, its hole.
async fn datum_states(store: &dyn InspectionStore, part: &Part, serial: &str) -> Result<Vec<DatumOf>, StoreError> {
    let mut out = Vec::new();
    for d in &part.datums {
        let filter = Filter { feature: Some(d.feature.clone()), part_serial: Some(serial.into()), ..Filter::default() };
        let rows = store.list(&filter, MAX_ROWS).await?;
        let measured = rows.iter().find_map(|r| hole_of(r).map(|h| (r.id, h)));
        let mut state = DatumState {
            feature: d.feature.clone(),
            fixes: d.directions().to_vec(),
            state: "missing".into(),
            inspection_id: None,
            refusal: None,
            residuals_mm: Vec::new(),
        };
        match (&measured, rows.first()) {
            (Some((id, _)), _) => (state.state, state.inspection_id) = ("measured".into(), Some(*id)),
            (None, Some(r)) => {
                (state.state, state.inspection_id, state.refusal) = ("refused".into(), Some(r.id), Some(refusal_of(r)))
            }
            (None, None) => {}
        }
        out.push((state, measured.map(|m| m.1)));
    }
    Ok(out)
}

/// A part's placement and its covariance (of `T ← T exp(ξ)`, part frame), when the datums
/// state their uncertainties.
struct Placed {
    base_from_part: Isometry3<f64>,
    covariance: Option<nalgebra::Matrix6<f64>>,
}

/// The alignment of a part serial from its datums' states and holes (pure).
fn compute(plan: &FeaturePlan, part: &Part, serial: &str, datums: Vec<DatumOf>) -> (AlignmentView, Option<Placed>) {
    let nominal = part.nominal_base_from_part();
    let named = |state: &str| {
        datums.iter().filter(|(d, _)| d.state == state).map(|(d, _)| d.feature.as_str()).collect::<Vec<_>>()
    };
    let (refused, missing) = (named("refused"), named("missing"));
    let mut view = AlignmentView {
        id: None,
        part: part.id.clone(),
        part_serial: serial.into(),
        status: AlignmentStatus::Pending,
        message: String::new(),
        method: part.alignment,
        nominal_base_from_part: part.base_from_part,
        base_from_part: None,
        shift_mm: None,
        turn_deg: None,
        residual_rms_mm: None,
        datums: datums.iter().map(|(d, _)| d.clone()).collect(),
    };
    if !refused.is_empty() {
        view.status = AlignmentStatus::Unaligned;
        view.message = format!(
            "part {serial} is not aligned: datum {} was refused{}; its aligned features are judged in the fixture frame only",
            refused.join(", "),
            if missing.is_empty() { String::new() } else { format!(" and {} is not measured yet", missing.join(", ")) }
        );
        return (view, None);
    }
    if !missing.is_empty() {
        view.message = format!("part {serial} is not aligned yet: datum {} is not measured", missing.join(", "));
        return (view, None);
    }
    let holes: BTreeMap<&str, &StoredHole> =
        datums.iter().filter_map(|(d, h)| h.as_ref().map(|h| (d.feature.as_str(), h))).collect();
    let constraints = part.constraints(plan);
    let measured: Vec<Point3<f64>> = constraints.iter().map(|(f, _, _)| holes[f].center).collect();
    let cs: Vec<_> = constraints.iter().map(|(_, _, c)| *c).collect();
    match place(&nominal, &cs, &measured) {
        Ok(placed) => {
            let t = placed.base_from_part;
            // Each datum's stated uncertainty along the direction it fixes.
            let sigmas: Option<Vec<f64>> = constraints
                .iter()
                .map(|(f, _, c)| {
                    let (inplane, along) = holes[f].stated_mm?;
                    let cos = (t.rotation * c.direction_in_part.into_inner()).dot(&holes[f].normal);
                    Some((inplane * inplane * (1.0 - cos * cos) + along * along * cos * cos).sqrt())
                })
                .collect();
            let covariance = sigmas.and_then(|s| placement_covariance(&placed, &cs, &s));
            let mut residuals = placed.residuals_mm.iter();
            for d in &mut view.datums {
                d.residuals_mm = d.fixes.iter().filter_map(|_| residuals.next().copied()).collect();
            }
            let n = placed.residuals_mm.len() as f64;
            view.residual_rms_mm = Some((placed.residuals_mm.iter().map(|r| r * r).sum::<f64>() / n).sqrt());
            view.status = AlignmentStatus::Aligned;
            view.base_from_part = Some(PlanPose::of(&t));
            view.shift_mm = Some((t.translation.vector - nominal.translation.vector).into());
            view.turn_deg = Some((t.rotation * nominal.rotation.inverse()).angle().to_degrees());
            view.message = format!(
                "part {serial} aligned on {} datums: shifted {:.4} mm and turned {:.4} deg from the fixture's nominal",
                view.datums.len(),
                (t.translation.vector - nominal.translation.vector).norm(),
                view.turn_deg.unwrap_or(0.0)
            );
            (view, Some(Placed { base_from_part: t, covariance }))
        }
        Err(why) => {
            view.status = AlignmentStatus::Unaligned;
            view.message = format!("part {serial} is not aligned: {why}");
            (view, None)
        }
    }
}

/// An inspection of an aligned feature judged in the aligned frame.
fn judged_aligned(
    feature: &Feature,
    nominal: &Isometry3<f64>,
    placed: &Placed,
    row: &StoredInspection,
) -> Option<AlignedRow> {
    let hole = hole_of(row)?;
    let (center, diameter) = (hole.center, hole.diameter_mm);
    let actual = &placed.base_from_part;
    let (dev, center_in_part) = aligned_deviations(feature, nominal, actual, &center, &hole.normal, diameter);
    let uncertainty = match (placed.covariance, hole.stated_mm) {
        (Some(cov), Some((own_inplane, own_along))) => {
            let c = point_covariance(&cov, &center_in_part);
            // The hole's nominal axes in the part frame.
            let (x, y) = feature.in_plane_axes();
            let n = feature.normal_in_base().into_inner();
            let [x, y, n] = [x, y, n].map(|a| nominal.rotation.inverse() * a);
            let var = |a: &Vector3<f64>| (a.transpose() * c * a)[0].max(0.0);
            let (inplane, along) = (((var(&x) + var(&y)) / 2.0).sqrt(), var(&n).sqrt());
            Some(AlignedUncertainty {
                center_inplane_um: own_inplane.hypot(inplane) * 1000.0,
                center_along_normal_um: own_along.hypot(along) * 1000.0,
                placement_inplane_um: inplane * 1000.0,
                placement_along_normal_um: along * 1000.0,
            })
        }
        _ => None,
    };
    let (checks, verdict) = judge_feature(feature, &dev);
    let numbers = Numbers::judged(center.coords.into(), diameter, &dev);
    let view =
        AlignedView { center_in_part_mm: center_in_part.coords.into(), deviations: dev, checks, verdict, uncertainty };
    Some(AlignedRow {
        inspection_id: row.id,
        feature: feature.id.clone(),
        part_serial: row.record.part_serial.clone()?,
        verdict,
        numbers,
        body_json: serde_json::to_string(&view).ok()?,
    })
}

/// What an alignment was computed from: the part's definition (its placement, datums and
/// holes, hashed: a plan edited makes a new alignment) and its datum inspections, a refused
/// one marked `x`.
fn datum_key(plan: &FeaturePlan, part: &Part, view: &AlignmentView) -> String {
    let holes: Vec<_> =
        plan.features_of(part).map(|f| (&f.id, f.in_part.as_ref().map(|p| (p.center_mm, p.normal)))).collect();
    let definition = format!("{part:?}{holes:?}");
    let key = |d: &DatumState| match (d.state.as_str(), d.inspection_id) {
        ("measured", Some(id)) => id.to_string(),
        (_, Some(id)) => format!("x{id}"),
        _ => "-".into(),
    };
    let ids = view.datums.iter().map(key).collect::<Vec<_>>().join(",");
    format!("{}:{ids}", &sha256_hex(&[definition.as_bytes()])[..16])
}

/// Stores a new alignment with its judgements; when a request alongside stored the same one
/// first, adds the judgements to that one. Returns its id.
async fn put_new(store: &dyn InspectionStore, new: &NewAlignment, rows: &[AlignedRow]) -> Result<i64, StoreError> {
    match store.put_alignment(new, rows).await {
        Err(StoreError::Conflict) => {
            let stored = store.alignment(&new.part, &new.part_serial).await?;
            let Some(s) = stored.filter(|s| s.alignment.datum_ids == new.datum_ids) else {
                return Err(StoreError::Conflict);
            };
            store.put_aligned(s.id, rows).await?;
            Ok(s.id)
        }
        other => other,
    }
}

/// Aligns a part serial: computes its alignment from the stored datum inspections and, with
/// `write`, stores it (once per set of datum inspections) and judges its aligned features'
/// inspections in it (each once). Without `write` nothing is stored (the history's pages).
///
/// # Errors
/// Storage errors.
pub async fn align_part(
    store: &dyn InspectionStore,
    plan: &FeaturePlan,
    part: &Part,
    serial: &str,
    write: bool,
) -> Result<AlignmentView, StoreError> {
    let datums = datum_states(store, part, serial).await?;
    let (mut view, actual) = compute(plan, part, serial, datums);
    if view.status == AlignmentStatus::Pending {
        return Ok(view);
    }
    let key = datum_key(plan, part, &view);
    let stored = store.alignment(&part.id, serial).await?.filter(|s| s.alignment.datum_ids == key);
    let Some(placed) = actual else {
        view.id = match (stored, write) {
            (Some(s), _) => Some(s.id),
            (None, true) => Some(put_new(store, &new_alignment(&view, &key, false)?, &[]).await?),
            (None, false) => None,
        };
        return Ok(view);
    };
    if !write {
        view.id = stored.map(|s| s.id);
        return Ok(view);
    }
    let nominal = part.nominal_base_from_part();
    let mut inspections = Vec::new();
    for f in plan.features_of(part).filter(|f| f.in_part.as_ref().is_some_and(|p| p.aligned)) {
        let filter = Filter { feature: Some(f.id.clone()), part_serial: Some(serial.into()), ..Filter::default() };
        inspections.extend(store.list(&filter, MAX_ROWS).await?.into_iter().map(|r| (f, r)));
    }
    // Under an alignment already stored, only the inspections not yet judged in it.
    if let Some(s) = &stored {
        let ids: Vec<i64> = inspections.iter().map(|(_, r)| r.id).collect();
        let done: std::collections::BTreeSet<i64> = store
            .aligned_of(&ids, false)
            .await?
            .iter()
            .filter(|a| a.alignment_id == s.id)
            .map(|a| a.row.inspection_id)
            .collect();
        inspections.retain(|(_, r)| !done.contains(&r.id));
    }
    let rows: Vec<AlignedRow> =
        inspections.iter().filter_map(|(f, r)| judged_aligned(f, &nominal, &placed, r)).collect();
    view.id = Some(match stored {
        Some(s) => {
            store.put_aligned(s.id, &rows).await?;
            s.id
        }
        None => put_new(store, &new_alignment(&view, &key, true)?, &rows).await?,
    });
    Ok(view)
}

fn new_alignment(view: &AlignmentView, key: &str, aligned: bool) -> Result<NewAlignment, StoreError> {
    Ok(NewAlignment {
        part: view.part.clone(),
        part_serial: view.part_serial.clone(),
        created_at: UtcTime::now(),
        aligned,
        datum_ids: key.into(),
        body_json: serde_json::to_string(view).map_err(|e| StoreError::Body(format!("alignment: {e}")))?,
    })
}

/// The body of an inspection as served: the stored body with its part's alignment and, for
/// an aligned feature, its newest aligned judgement (`alignment_id` set).
pub fn served_body(body_json: &str, alignment: Option<&AlignmentView>, aligned: Option<&StoredAligned>) -> String {
    let Ok(mut body) = serde_json::from_str::<serde_json::Value>(body_json) else { return body_json.into() };
    if let Some(a) = alignment {
        body["alignment"] = serde_json::to_value(a).unwrap_or_default();
    }
    if let Some(a) = aligned {
        let mut v: serde_json::Value = serde_json::from_str(&a.row.body_json).unwrap_or_default();
        v["alignment_id"] = a.alignment_id.into();
        body["aligned"] = v;
    }
    serde_json::to_string(&body).unwrap_or_else(|_| body_json.into())
}

/// The bodies of stored inspections as served ([`served_body`]): the rows of parts' features
/// with their alignment (computed, not stored) and aligned judgements; the others as stored.
///
/// # Errors
/// Storage errors.
pub async fn served_bodies(
    store: &dyn InspectionStore,
    plan: &FeaturePlan,
    rows: &[StoredInspection],
) -> Result<Vec<String>, StoreError> {
    fn of_part<'a>(plan: &'a FeaturePlan, r: &'a StoredInspection) -> Option<(&'a Part, &'a str)> {
        let f = plan.feature(&r.record.feature)?;
        Some((plan.part_of(f)?, r.record.part_serial.as_deref()?))
    }
    let ids: Vec<i64> = rows.iter().filter(|r| of_part(plan, r).is_some()).map(|r| r.id).collect();
    let aligned = by_inspection(store.aligned_of(&ids, true).await?);
    let mut views: BTreeMap<(String, String), AlignmentView> = BTreeMap::new();
    let mut out = Vec::with_capacity(rows.len());
    for r in rows {
        let Some((part, serial)) = of_part(plan, r) else {
            out.push(r.response_json.clone());
            continue;
        };
        let key = (part.id.clone(), serial.to_string());
        if !views.contains_key(&key) {
            views.insert(key.clone(), align_part(store, plan, part, serial, false).await?);
        }
        out.push(served_body(&r.response_json, views.get(&key), aligned.get(&r.id)));
    }
    Ok(out)
}

/// Aligns again, in `store`, every part serial of the plan's parts that it holds inspections of
/// (after a copy of a history: alignments are not copied, they are computed from the
/// inspections). Returns how many part serials it looked at, and how many are aligned.
///
/// # Errors
/// Storage errors.
pub async fn realign_all(store: &dyn InspectionStore, plan: &FeaturePlan) -> Result<(usize, usize), StoreError> {
    let mut serials = std::collections::BTreeSet::new();
    let mut last = 0;
    loop {
        let page = store.after(last, 1000).await?;
        let Some(end) = page.last().map(|r| r.id) else { break };
        for r in &page {
            let part = plan.feature(&r.record.feature).and_then(|f| plan.part_of(f));
            if let (Some(part), Some(serial)) = (part, &r.record.part_serial) {
                serials.insert((part.id.clone(), serial.clone()));
            }
        }
        last = end;
    }
    let mut aligned = 0;
    for (part, serial) in &serials {
        let Some(part) = plan.part(part) else { continue };
        if align_part(store, plan, part, serial, true).await?.status == AlignmentStatus::Aligned {
            aligned += 1;
        }
    }
    Ok((serials.len(), aligned))
}
