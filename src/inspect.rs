//! Judging a measured hole against its nominal: deviations in the feature's own frame (the
//! in-plane axes x, y of the plan and the normal) and in the base frame, and a verdict per
//! tolerance and overall.
//!
//! True position is `2 sqrt(dx^2 + dy^2)`: the diameter of the smallest zone around the
//! nominal centre, in the nominal surface plane, that holds the measured centre.

use crate::plan::{Feature, Tolerances};
use nalgebra::{Isometry3, Point3, Unit, Vector3};
use serde::{Deserialize, Serialize};

/// Pass, fail, or nothing measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// Within every tolerance.
    Pass,
    /// Outside at least one tolerance.
    Fail,
    /// The capture could not be measured.
    Error,
}

impl Verdict {
    /// Every verdict.
    pub const ALL: [Verdict; 3] = [Verdict::Pass, Verdict::Fail, Verdict::Error];

    /// The name used in JSON and the database.
    pub fn name(self) -> &'static str {
        match self {
            Verdict::Pass => "pass",
            Verdict::Fail => "fail",
            Verdict::Error => "error",
        }
    }
}

impl std::str::FromStr for Verdict {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Verdict::ALL.into_iter().find(|v| v.name() == s).ok_or_else(|| format!("{s:?} is not pass, fail or error"))
    }
}

/// What a check is of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ToleranceKind {
    /// True position (a zone diameter).
    Position,
    /// Diameter, ±.
    Diameter,
    /// Angle of the normal.
    Normal,
    /// Offset of the surface along the normal, ±.
    SurfaceOffset,
}

/// The unit of a check's value and limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CheckUnit {
    /// Millimetres.
    Mm,
    /// Degrees.
    Deg,
}

/// Deviations of the measured hole from nominal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Deviations {
    /// Measured minus nominal centre, base frame, mm.
    pub center_in_base_mm: [f64; 3],
    /// Along the feature's in-plane x axis, mm.
    pub dx_mm: f64,
    /// Along the feature's in-plane y axis, mm.
    pub dy_mm: f64,
    /// Along the nominal normal (the surface offset), mm.
    pub dn_mm: f64,
    /// True position, `2 sqrt(dx^2 + dy^2)`, mm.
    pub true_position_mm: f64,
    /// Measured minus nominal diameter, mm.
    pub diameter_mm: f64,
    /// Angle between the measured and the nominal normal, deg.
    pub normal_deg: f64,
}

/// The verdict of one tolerance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Check {
    /// What was checked.
    pub tolerance: ToleranceKind,
    /// The deviation, in `unit`.
    pub value: f64,
    /// The limit, in `unit` (a zone diameter for position, ± for the others).
    pub limit: f64,
    /// The unit of `value` and `limit`.
    pub unit: CheckUnit,
    /// Pass or fail.
    pub verdict: Verdict,
}

/// Deviations of a measured hole (base frame) from a feature's nominal.
pub fn deviations(
    feature: &Feature,
    center_in_base: &Point3<f64>,
    normal_in_base: &Unit<Vector3<f64>>,
    diameter_mm: f64,
) -> Deviations {
    let d = center_in_base - feature.center_in_base();
    let (x, y) = feature.in_plane_axes();
    let n = feature.normal_in_base().into_inner();
    let (dx, dy) = (d.dot(&x), d.dot(&y));
    let cos = normal_in_base.dot(&n).clamp(-1.0, 1.0);
    Deviations {
        center_in_base_mm: d.into(),
        dx_mm: dx,
        dy_mm: dy,
        dn_mm: d.dot(&n),
        true_position_mm: 2.0 * dx.hypot(dy),
        diameter_mm: diameter_mm - feature.diameter_mm,
        normal_deg: cos.acos().to_degrees(),
    }
}

/// Deviations of a measured hole (base frame) from its nominal in its part's aligned frame:
/// the hole is carried from where the part is (`actual_base_from_part`, found by the
/// alignment) to where the fixture holds it nominally, and judged there, so that the part's
/// placement drops out. Also returns the centre in the part frame, mm.
pub fn aligned_deviations(
    feature: &Feature,
    nominal_base_from_part: &Isometry3<f64>,
    actual_base_from_part: &Isometry3<f64>,
    center_in_base: &Point3<f64>,
    normal_in_base: &Unit<Vector3<f64>>,
    diameter_mm: f64,
) -> (Deviations, Point3<f64>) {
    let center_in_part = actual_base_from_part.inverse_transform_point(center_in_base);
    let normal_in_part = actual_base_from_part.inverse_transform_unit_vector(normal_in_base);
    let center = nominal_base_from_part * center_in_part;
    let normal = Unit::new_unchecked(nominal_base_from_part.rotation * normal_in_part.into_inner());
    (deviations(feature, &center, &normal, diameter_mm), center_in_part)
}

/// The checks of a feature's tolerances and the overall verdict (pass without tolerances).
pub fn judge_feature(feature: &Feature, dev: &Deviations) -> (Vec<Check>, Verdict) {
    match &feature.tolerance {
        Some(t) => judge(dev, t),
        None => (Vec::new(), Verdict::Pass),
    }
}

/// The checks of the tolerances and the overall verdict.
pub fn judge(dev: &Deviations, tol: &Tolerances) -> (Vec<Check>, Verdict) {
    let check = |tolerance: ToleranceKind, value: f64, limit: f64, unit: CheckUnit, ok: bool| Check {
        tolerance,
        value,
        limit,
        unit,
        verdict: if ok { Verdict::Pass } else { Verdict::Fail },
    };
    let mut checks = vec![
        check(
            ToleranceKind::Position,
            dev.true_position_mm,
            tol.position_mm,
            CheckUnit::Mm,
            dev.true_position_mm <= tol.position_mm,
        ),
        check(
            ToleranceKind::Diameter,
            dev.diameter_mm,
            tol.diameter_mm,
            CheckUnit::Mm,
            dev.diameter_mm.abs() <= tol.diameter_mm,
        ),
        check(ToleranceKind::Normal, dev.normal_deg, tol.normal_deg, CheckUnit::Deg, dev.normal_deg <= tol.normal_deg),
    ];
    if let Some(s) = tol.surface_offset_mm {
        checks.push(check(ToleranceKind::SurfaceOffset, dev.dn_mm, s, CheckUnit::Mm, dev.dn_mm.abs() <= s));
    }
    let overall = if checks.iter().all(|c| c.verdict == Verdict::Pass) { Verdict::Pass } else { Verdict::Fail };
    (checks, overall)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn feature() -> Feature {
        Feature {
            id: "PH001".into(),
            center_mm: [700.0, 0.0, 200.0],
            normal: [0.0, 0.0, 1.0],
            diameter_mm: 8.0,
            thickness_mm: 2.0,
            x_axis: [0.0, 1.0, 0.0],
            tolerance: Some(Tolerances {
                position_mm: 0.2,
                diameter_mm: 0.05,
                normal_deg: 1.0,
                surface_offset_mm: Some(0.3),
            }),
            subgroup_size: 1,
            masters: Vec::new(),
            part: None,
            in_part: None,
        }
    }

    #[test]
    fn hand_worked_deviations_and_verdicts() {
        // 0.054 mm along base y = the feature's x axis, 0.072 mm along base -x = the feature's
        // y axis (n x x = z x y = -x): true position 2 * 0.09 = 0.18 mm, inside 0.2.
        let f = feature();
        let up = Unit::new_normalize(Vector3::z());
        let dev = deviations(&f, &Point3::new(699.928, 0.054, 200.1), &up, 8.03);
        assert!((dev.dx_mm - 0.054).abs() < 1e-9 && (dev.dy_mm - 0.072).abs() < 1e-9);
        assert!((dev.true_position_mm - 0.18).abs() < 1e-9);
        assert!((dev.dn_mm - 0.1).abs() < 1e-9 && (dev.diameter_mm - 0.03).abs() < 1e-9);
        let (checks, verdict) = judge(&dev, f.tolerance.as_ref().unwrap());
        assert_eq!(verdict, Verdict::Pass, "{checks:?}");
        let tilted = Unit::new_normalize(Vector3::new(0.0, 0.0174524064, 0.9998476952));
        let dev = deviations(&f, &Point3::new(700.0, 0.0, 200.0), &tilted, 7.94);
        let (checks, verdict) = judge(&dev, f.tolerance.as_ref().unwrap());
        assert_eq!(verdict, Verdict::Fail);
        assert_eq!(
            checks.iter().filter(|c| c.verdict == Verdict::Fail).map(|c| c.tolerance).collect::<Vec<_>>(),
            [ToleranceKind::Diameter]
        );
        assert!((dev.normal_deg - 1.0).abs() < 1e-6);
    }
}
