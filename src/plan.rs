//! The feature plan (`calib/features.toml`, format `feature-plan/1`): the nominal geometry of
//! each hole in the robot base frame, and its tolerances.

use crate::spc::charts::MAX_SUBGROUP;
use nalgebra::{Point3, Unit, Vector3};
use serde::{Deserialize, Serialize};

/// The plan format this code reads.
pub const PLAN_FORMAT: &str = "feature-plan/1";

/// Why a plan was refused.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// Unreadable.
    #[error("feature plan {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Not valid TOML of the format.
    #[error("feature plan {path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// What the parser said.
        message: String,
    },
    /// A feature's values are not usable.
    #[error("feature plan {path}: feature {id:?}: {message}")]
    Feature {
        /// The file.
        path: String,
        /// The feature id.
        id: String,
        /// What is wrong.
        message: String,
    },
}

/// Tolerances of one hole.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tolerances {
    /// True-position tolerance: the diameter of the allowed zone, `2 sqrt(dx^2 + dy^2)`, mm.
    pub position_mm: f64,
    /// Diameter tolerance, ± mm.
    pub diameter_mm: f64,
    /// Largest angle between the measured and the nominal normal, deg.
    pub normal_deg: f64,
    /// Largest offset of the surface along the normal, ± mm (optional).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub surface_offset_mm: Option<f64>,
}

/// One hole of the plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Feature {
    /// Feature id (e.g. `PH001`).
    pub id: String,
    /// Nominal centre of the top rim, base frame, mm.
    pub center_mm: [f64; 3],
    /// Nominal unit normal, base frame, out of the material.
    pub normal: [f64; 3],
    /// Nominal diameter, mm.
    pub diameter_mm: f64,
    /// Plate thickness, mm.
    pub thickness_mm: f64,
    /// Reference in-plane x axis, base frame (projected into the plane).
    pub x_axis: [f64; 3],
    /// Tolerances.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tolerance: Option<Tolerances>,
    /// Consecutive parts charted as one subgroup (X̄-R up to 9, X̄-S from 10); 1 (the
    /// default) charts individuals and moving ranges.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub subgroup_size: usize,
    /// Reference parts (masters) of certified geometry: their inspections are gauge studies,
    /// kept out of the control charts.
    #[serde(default, rename = "master", skip_serializing_if = "Vec::is_empty")]
    pub masters: Vec<Master>,
}

fn one() -> usize {
    1
}

fn is_one(n: &usize) -> bool {
    *n == 1
}

/// A reference part of a feature, measured repeatedly to prove the gauge (a type-1 study).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Master {
    /// The part serial its inspections carry.
    pub part_serial: String,
    /// Its certified centre, base frame, mm (default: the nominal).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub center_mm: Option<[f64; 3]>,
    /// Its certified diameter, mm (default: the nominal).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diameter_mm: Option<f64>,
}

impl Feature {
    /// Centre as a point, base frame.
    pub fn center_in_base(&self) -> Point3<f64> {
        Point3::from(self.center_mm)
    }

    /// Unit normal, base frame.
    pub fn normal_in_base(&self) -> Unit<Vector3<f64>> {
        Unit::new_normalize(Vector3::from(self.normal))
    }

    /// The feature's in-plane axes `(x, y)` in the base frame (`x` is `x_axis` projected
    /// into the plane, `y = normal x x`).
    pub fn in_plane_axes(&self) -> (Vector3<f64>, Vector3<f64>) {
        let n = self.normal_in_base().into_inner();
        let x = Vector3::from(self.x_axis);
        let x = (x - n * n.dot(&x)).normalize();
        (x, n.cross(&x))
    }

    /// The master of a part serial, if it is one.
    pub fn master(&self, part_serial: Option<&str>) -> Option<&Master> {
        part_serial.and_then(|s| self.masters.iter().find(|m| m.part_serial == s))
    }
}

/// The plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeaturePlan {
    /// `feature-plan/1`.
    pub format: String,
    /// Plan name (the part or gauge).
    pub name: String,
    /// The holes.
    #[serde(rename = "feature")]
    pub features: Vec<Feature>,
}

/// The farthest a hole of a plan may lie from the base, and the longest length in it, mm: 50 m,
/// the robot's reach limit (`robot::MAX_REACH_MM`), so that only nonsense is refused. A plan
/// must not carry numbers that make every deviation of its feature infinite.
pub const MAX_PLAN_MM: f64 = 50_000.0;

/// What is wrong with one feature's values, if anything.
fn check_feature(f: &Feature) -> Result<(), String> {
    let n = Vector3::from(f.normal);
    if !((n.norm() - 1.0).abs() < 1e-3) {
        return Err(format!("normal {:?} is not a unit vector", f.normal));
    }
    let center = Vector3::from(f.center_mm);
    if !(center.norm() <= MAX_PLAN_MM) {
        return Err(format!("center_mm {:?} must be finite and within {MAX_PLAN_MM} mm of the base", f.center_mm));
    }
    let x = Vector3::from(f.x_axis);
    if !x.norm().is_finite() {
        return Err(format!("x_axis {:?} must be a finite vector", f.x_axis));
    }
    if (x - n * n.dot(&x)).norm() < 1e-3 {
        return Err("x_axis is parallel to the normal".into());
    }
    if !(f.diameter_mm > 0.0 && f.thickness_mm > 0.0) {
        return Err("diameter_mm and thickness_mm must be positive".into());
    }
    if !(f.diameter_mm <= MAX_PLAN_MM && f.thickness_mm <= MAX_PLAN_MM) {
        return Err(format!("diameter_mm and thickness_mm must be at most {MAX_PLAN_MM} mm"));
    }
    if !(1..=MAX_SUBGROUP).contains(&f.subgroup_size) {
        return Err(format!("subgroup_size {} is not within 1..={MAX_SUBGROUP}", f.subgroup_size));
    }
    if let Some(m) = f.masters.iter().find(|m| m.diameter_mm.is_some_and(|d| !(d > 0.0))) {
        return Err(format!("master {:?}: diameter_mm must be positive", m.part_serial));
    }
    let master_ok = |m: &Master| {
        m.diameter_mm.is_none_or(|d| d <= MAX_PLAN_MM)
            && m.center_mm.is_none_or(|c| Vector3::from(c).norm() <= MAX_PLAN_MM)
    };
    if let Some(m) = f.masters.iter().find(|m| !master_ok(m)) {
        return Err(format!(
            "master {:?}: center_mm and diameter_mm must be finite and within {MAX_PLAN_MM} mm",
            m.part_serial
        ));
    }
    if let Some(t) = &f.tolerance {
        let offset = t.surface_offset_mm.unwrap_or(1.0);
        if !(t.position_mm > 0.0 && t.diameter_mm > 0.0 && t.normal_deg > 0.0 && offset > 0.0) {
            return Err("tolerances must be positive".into());
        }
        if ![t.position_mm, t.diameter_mm, t.normal_deg, offset].iter().all(|v| v.is_finite()) {
            return Err("tolerances must be finite".into());
        }
    }
    Ok(())
}

impl FeaturePlan {
    /// Reads and checks a plan.
    ///
    /// # Errors
    /// I/O, parse and validation errors naming the file and feature.
    pub fn load(path: &std::path::Path) -> Result<Self, PlanError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| PlanError::Io { path: p.clone(), source })?;
        Self::from_toml(&text, &p)
    }

    /// Parses and checks plan text.
    ///
    /// # Errors
    /// Parse and validation errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, PlanError> {
        let plan: FeaturePlan = toml::from_str(text)
            .map_err(|e| PlanError::Parse { path: origin.into(), message: e.message().to_string() })?;
        if plan.format != PLAN_FORMAT {
            return Err(PlanError::Parse {
                path: origin.into(),
                message: format!("unknown format {:?} (this build reads {PLAN_FORMAT:?})", plan.format),
            });
        }
        let mut seen = std::collections::BTreeSet::new();
        for f in &plan.features {
            let bad = |message: String| PlanError::Feature { path: origin.into(), id: f.id.clone(), message };
            if !seen.insert(f.id.as_str()) {
                return Err(bad("given twice".into()));
            }
            check_feature(f).map_err(bad)?;
        }
        Ok(plan)
    }

    /// A feature by id.
    pub fn feature(&self, id: &str) -> Option<&Feature> {
        self.features.iter().find(|f| f.id == id)
    }
}
