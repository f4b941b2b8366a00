//! The feature plan (`calib/features.toml`): the nominal geometry of each hole and its
//! tolerances. `feature-plan/1` gives every hole in the robot base frame; `feature-plan/2` adds
//! parts: a part's holes are given in the part's own frame, the fixture holds the part at a
//! nominal `base_from_part`, and its datum features (a reference point system, 3-2-1, or a
//! best-fit set) say how the part's actual placement is found from measured holes
//! (`crate::geometry::rigid`). Once loaded, every feature's `center_mm`, `normal` and `x_axis` are in
//! the base frame (a part's through its nominal placement), and [`Feature::in_part`] keeps
//! the part-frame nominal.

use crate::geometry::rigid::{Constraint, free_motion};
use crate::spc::charts::MAX_SUBGROUP;
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// The plan format of holes in the base frame only.
pub const PLAN_FORMAT_1: &str = "feature-plan/1";

/// The plan format with parts, their fixtures and datums.
pub const PLAN_FORMAT: &str = "feature-plan/2";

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
    /// The part it is a hole of (`feature-plan/2`): `center_mm`, `normal` and `x_axis` are then
    /// given in that part's frame in the file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub part: Option<String>,
    /// The nominal in its part's frame, and how the part is aligned (set when the plan is
    /// loaded; `None` for a hole of no part).
    #[serde(skip)]
    pub in_part: Option<InPart>,
}

/// A hole's nominal in its part's frame, and its role in the part's alignment.
#[derive(Debug, Clone, PartialEq)]
pub struct InPart {
    /// The part.
    pub part: String,
    /// Nominal centre, part frame, mm.
    pub center_mm: [f64; 3],
    /// Nominal unit normal, part frame.
    pub normal: [f64; 3],
    /// Whether its deviations are reported (and judged) in the aligned part frame too.
    pub aligned: bool,
}

/// A direction a datum feature fixes, in the part frame: one of the part's axes, or the
/// hole's own nominal normal (a surface point).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Fix {
    /// The part's x axis.
    X,
    /// The part's y axis.
    Y,
    /// The part's z axis.
    Z,
    /// The hole's nominal normal.
    Normal,
}

impl Fix {
    /// Its name in the plan and the API.
    pub fn name(self) -> &'static str {
        match self {
            Fix::X => "x",
            Fix::Y => "y",
            Fix::Z => "z",
            Fix::Normal => "normal",
        }
    }
}

/// How a part's placement is found from its datum features.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlignmentMethod {
    /// A reference point system (3-2-1): exactly six fixed directions, each met exactly.
    #[default]
    Rps,
    /// Least squares over the fixed directions (each datum's x, y, z unless it says which),
    /// at least six and determining the part.
    BestFit,
}

/// A datum feature of a part and the directions it fixes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Datum {
    /// The feature id (a hole of the part).
    pub feature: String,
    /// The directions its centre fixes (for a best fit, empty is x, y and z).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub fixes: Vec<Fix>,
}

impl Datum {
    /// The directions it fixes.
    pub fn directions(&self) -> &[Fix] {
        if self.fixes.is_empty() { &[Fix::X, Fix::Y, Fix::Z] } else { &self.fixes }
    }
}

/// A pose in the plan: a translation and a rotation as roll, pitch, yaw about the fixed x, y,
/// z axes (URDF's `rpy`), degrees.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanPose {
    /// Translation, mm.
    pub translation_mm: [f64; 3],
    /// Roll, pitch, yaw, degrees (`R = Rz(yaw) Ry(pitch) Rx(roll)`).
    pub rpy_deg: [f64; 3],
}

impl PlanPose {
    /// As an isometry.
    pub fn isometry(&self) -> Isometry3<f64> {
        let [r, p, y] = self.rpy_deg.map(f64::to_radians);
        Isometry3::from_parts(
            Translation3::from(Vector3::from(self.translation_mm)),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_euler_angles(r, p, y)),
        )
    }

    /// An isometry in this form.
    pub fn of(pose: &Isometry3<f64>) -> Self {
        let (r, p, y) = pose.rotation.euler_angles();
        Self { translation_mm: pose.translation.vector.into(), rpy_deg: [r, p, y].map(f64::to_degrees) }
    }
}

/// A part of the plan (`feature-plan/2`): its frame, where the fixture holds it, its datums.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Part {
    /// Part id (e.g. the drawing number).
    pub id: String,
    /// Where the fixture holds the part's frame, nominally, in the base frame.
    pub base_from_part: PlanPose,
    /// How its placement is found.
    #[serde(default)]
    pub alignment: AlignmentMethod,
    /// Its datum features.
    #[serde(rename = "datum")]
    pub datums: Vec<Datum>,
    /// The features reported in the aligned frame (default: every hole of the part but its
    /// datums).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub aligned: Option<Vec<String>>,
}

impl Part {
    /// Its nominal placement.
    pub fn nominal_base_from_part(&self) -> Isometry3<f64> {
        self.base_from_part.isometry()
    }

    /// Whether a feature is one of its datums.
    pub fn is_datum(&self, feature: &str) -> bool {
        self.datums.iter().any(|d| d.feature == feature)
    }

    /// Its datums' constraints on the placement, in the order of the datums and their
    /// directions: the datum feature, the direction, and the nominal point and direction in
    /// the part frame (a datum not in `plan` has none).
    pub fn constraints<'a>(&'a self, plan: &FeaturePlan) -> Vec<(&'a str, Fix, Constraint)> {
        let mut out = Vec::new();
        for d in &self.datums {
            let Some(p) = plan.feature(&d.feature).and_then(|f| f.in_part.as_ref()) else { continue };
            for &fix in d.directions() {
                let direction = match fix {
                    Fix::X => Vector3::x(),
                    Fix::Y => Vector3::y(),
                    Fix::Z => Vector3::z(),
                    Fix::Normal => Vector3::from(p.normal),
                };
                let c = Constraint {
                    point_in_part: Point3::from(p.center_mm),
                    direction_in_part: Unit::new_normalize(direction),
                };
                out.push((d.feature.as_str(), fix, c));
            }
        }
        out
    }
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
    /// The parts (`feature-plan/2`).
    #[serde(default, rename = "part", skip_serializing_if = "Vec::is_empty")]
    pub parts: Vec<Part>,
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

/// What is wrong with a part's own values (whether its datums fix it is checked by
/// `place_parts`), if anything.
fn check_part(part: &Part, plan: &FeaturePlan) -> Result<(), String> {
    let p = &part.base_from_part;
    if !(Vector3::from(p.translation_mm).norm() <= MAX_PLAN_MM && p.rpy_deg.iter().all(|a| a.abs() <= 360.0)) {
        return Err(format!(
            "part {:?}: base_from_part must be finite, within {MAX_PLAN_MM} mm and 360 degrees",
            part.id
        ));
    }
    let member = |id: &str, what: &str| match plan.feature(id) {
        Some(f) if f.part.as_deref() == Some(part.id.as_str()) => Ok(()),
        Some(_) => Err(format!("part {:?}: {what} {id:?} is not a hole of this part", part.id)),
        None => Err(format!("part {:?}: {what} {id:?} is not a feature of the plan", part.id)),
    };
    let mut seen = std::collections::BTreeSet::new();
    for d in &part.datums {
        member(&d.feature, "datum")?;
        if !seen.insert(d.feature.as_str()) {
            return Err(format!("part {:?}: datum {:?} given twice", part.id, d.feature));
        }
        if part.alignment == AlignmentMethod::Rps && d.fixes.is_empty() {
            return Err(format!("part {:?}: datum {:?} must say which directions it fixes", part.id, d.feature));
        }
        let names: std::collections::BTreeSet<&str> = d.fixes.iter().map(|f| f.name()).collect();
        if names.len() != d.fixes.len() {
            return Err(format!("part {:?}: datum {:?} fixes a direction twice", part.id, d.feature));
        }
    }
    for id in part.aligned.iter().flatten() {
        member(id, "aligned feature")?;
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
        let parse = |message: String| PlanError::Parse { path: origin.into(), message };
        let mut plan: FeaturePlan = toml::from_str(text).map_err(|e| parse(e.message().to_string()))?;
        if plan.format != PLAN_FORMAT && plan.format != PLAN_FORMAT_1 {
            return Err(parse(format!(
                "unknown format {:?} (this build reads {PLAN_FORMAT_1:?} and {PLAN_FORMAT:?})",
                plan.format
            )));
        }
        if plan.format == PLAN_FORMAT_1 && (!plan.parts.is_empty() || plan.features.iter().any(|f| f.part.is_some())) {
            return Err(parse(format!("parts need format {PLAN_FORMAT:?} ({PLAN_FORMAT_1:?} has none)")));
        }
        let mut seen = std::collections::BTreeSet::new();
        for f in &plan.features {
            let bad = |message: String| PlanError::Feature { path: origin.into(), id: f.id.clone(), message };
            if !seen.insert(f.id.as_str()) {
                return Err(bad("given twice".into()));
            }
            check_feature(f).map_err(bad)?;
        }
        plan.place_parts().map_err(parse)?;
        Ok(plan)
    }

    /// Checks the parts and carries each part's holes into the base frame through the
    /// fixture's nominal placement, keeping their part-frame nominal in `in_part`.
    fn place_parts(&mut self) -> Result<(), String> {
        let mut ids = std::collections::BTreeSet::new();
        for part in &self.parts {
            if !ids.insert(part.id.as_str()) {
                return Err(format!("part {:?} given twice", part.id));
            }
            check_part(part, self)?;
        }
        for f in &mut self.features {
            let Some(id) = &f.part else { continue };
            let part = self
                .parts
                .iter()
                .find(|p| &p.id == id)
                .ok_or_else(|| format!("feature {:?}: part {id:?} is not a [[part]] of the plan", f.id))?;
            let base_from_part = part.nominal_base_from_part();
            let aligned = match &part.aligned {
                Some(listed) => listed.contains(&f.id),
                // A datum's fixed directions are met by construction: by default it is
                // reported in the fixture frame only (where its placement shows).
                None => !part.is_datum(&f.id),
            };
            f.in_part = Some(InPart { part: id.clone(), center_mm: f.center_mm, normal: f.normal, aligned });
            f.center_mm = (base_from_part * Point3::from(f.center_mm)).coords.into();
            f.normal = (base_from_part.rotation * Vector3::from(f.normal)).into();
            f.x_axis = (base_from_part.rotation * Vector3::from(f.x_axis)).into();
        }
        for part in &self.parts {
            let constraints: Vec<Constraint> = part.constraints(self).into_iter().map(|(_, _, c)| c).collect();
            if part.alignment == AlignmentMethod::Rps && constraints.len() != 6 {
                return Err(format!(
                    "part {:?}: a reference point system (alignment = \"rps\") fixes exactly six directions, its datums fix {}",
                    part.id,
                    constraints.len()
                ));
            }
            if let Some(free) = free_motion(&constraints) {
                return Err(format!("part {:?}: its datums do not fix the part: {free}", part.id));
            }
        }
        Ok(())
    }

    /// A feature by id.
    pub fn feature(&self, id: &str) -> Option<&Feature> {
        self.features.iter().find(|f| f.id == id)
    }

    /// A part by id.
    pub fn part(&self, id: &str) -> Option<&Part> {
        self.parts.iter().find(|p| p.id == id)
    }

    /// The part a feature is a hole of.
    pub fn part_of(&self, feature: &Feature) -> Option<&Part> {
        feature.part.as_deref().and_then(|p| self.part(p))
    }

    /// The holes of a part.
    pub fn features_of<'a>(&'a self, part: &'a Part) -> impl Iterator<Item = &'a Feature> + 'a {
        self.features.iter().filter(move |f| f.part.as_deref() == Some(part.id.as_str()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn calib_file(name: &str) -> String {
        std::fs::read_to_string(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("calib").join(name)).unwrap()
    }

    #[test]
    fn a_part_plan_puts_its_holes_where_the_base_frame_plan_has_them() {
        let base = FeaturePlan::from_toml(&calib_file("features.toml"), "features.toml").unwrap();
        let part = FeaturePlan::from_toml(&calib_file("gauge-block-part.toml"), "gauge-block-part.toml").unwrap();
        assert_eq!(base.features.len(), part.features.len());
        for (b, p) in base.features.iter().zip(&part.features) {
            let close = |u: [f64; 3], v: [f64; 3]| (Vector3::from(u) - Vector3::from(v)).norm() < 1e-6;
            assert!(close(b.center_mm, p.center_mm) && close(b.normal, p.normal), "{}: {:?} {:?}", b.id, b, p);
            let ((bx, by), (px, py)) = (b.in_plane_axes(), p.in_plane_axes());
            // The part's x axis is the base's y (yaw 90 deg): its in-plane axes are turned.
            assert!((bx.cross(&by) - px.cross(&py)).norm() < 1e-6, "{}", b.id);
            let in_part = p.in_part.as_ref().unwrap();
            let datum = ["PH001", "PH005", "PH006", "PH007"].contains(&b.id.as_str());
            assert!(in_part.aligned != datum && in_part.part == "GB8", "{}", b.id);
        }
        assert_eq!(part.part("GB8").unwrap().constraints(&part).len(), 6);
        assert!(base.parts.is_empty() && base.features.iter().all(|f| f.in_part.is_none()));
    }

    #[test]
    fn parts_whose_datums_do_not_fix_them_are_refused_with_the_reason() {
        let text = calib_file("gauge-block-part.toml");
        let refused = |from: &str, to: &str| {
            assert!(text.contains(from), "{from}");
            FeaturePlan::from_toml(&text.replacen(from, to, 1), "p").unwrap_err().to_string()
        };
        let e = refused(r#"{ feature = "PH007", fixes = ["x"] },"#, "");
        assert!(e.contains("fixes exactly six directions, its datums fix 5"), "{e}");
        let datums = r#"datum = [
  { feature = "PH001", fixes = ["x", "y", "z"] },
  { feature = "PH007", fixes = ["x"] },
  { feature = "PH005", fixes = ["normal"] },
  { feature = "PH006", fixes = ["normal"] },
]"#;
        let flat = r#"datum = [{ feature = "PH001", fixes = ["x", "y", "z"] }, { feature = "PH007", fixes = ["z"] },
  { feature = "PH005", fixes = ["z"] }, { feature = "PH006", fixes = ["z"] }]"#;
        let e = refused(datums, flat);
        assert!(e.contains("do not fix the part") && e.contains("turn about the part's axis (0.000, 0.000,"), "{e}");
        let e = refused(r#"{ feature = "PH007", fixes = ["x"] },"#, r#"{ feature = "PH009", fixes = ["x"] },"#);
        assert!(e.contains(r#"datum "PH009" is not a feature of the plan"#), "{e}");
        let e = refused(r#"fixes = ["x"] }"#, r#"fixes = ["x", "x"] }"#);
        assert!(e.contains("fixes a direction twice"), "{e}");
        let e = refused(r#"format = "feature-plan/2""#, r#"format = "feature-plan/1""#);
        assert!(e.contains("parts need format"), "{e}");
        let e = refused(r#"part = "GB8""#, r#"part = "GB9""#);
        assert!(
            e.contains(r#"part "GB9" is not a [[part]] of the plan"#) || e.contains("is not a hole of this part"),
            "{e}"
        );
        // A best fit over three holes' centres (x, y, z each) fixes the part; over two, the turn
        // about the line through them is free.
        let best = text.replacen(r#"alignment = "rps""#, r#"alignment = "best_fit""#, 1);
        let three = r#"datum = [{ feature = "PH001" }, { feature = "PH005" }, { feature = "PH007" }]"#;
        let plan = FeaturePlan::from_toml(&best.replacen(datums, three, 1), "p").unwrap();
        assert_eq!(plan.parts[0].constraints(&plan).len(), 9);
        let two = r#"datum = [{ feature = "PH001" }, { feature = "PH005" }]"#;
        let e = FeaturePlan::from_toml(&best.replacen(datums, two, 1), "p").unwrap_err().to_string();
        assert!(e.contains("turn about the part's axis"), "{e}");
    }
}
