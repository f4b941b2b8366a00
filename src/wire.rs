//! The wire forms of what `measure` produces: the measurement object of
//! `../shared/spec/gauge-dataset.md` (also the `measurement` of the service's `Inspection`), and
//! the JSON names of the method, the stages and the kinds of refusal.
//!
//! The measurement core knows no serde (`tests/architecture.rs` holds it to that); its types
//! are written out here, field by field, so that a change of the core that would change a file
//! or an answer shows up in this one place.

use crate::measure::record::Captured;
use crate::measure::{
    Diagnostics, ErrorKind, HoleUncertainty, LineDiagnostics, Method, ReAim, Stage, Timings, UncertaintyBudget,
};
use crate::robot::PoseUncertainty;
use crate::robot::pose::to_matrix_rows;
use serde::Serialize;
use serde::ser::{SerializeStruct, Serializer};

/// The measurement object.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MeasurementRecord {
    /// `robust` or `paper`.
    pub method: Method,
    /// Centre of the top rim, sensor frame, mm.
    pub center_in_sensor_mm: [f64; 3],
    /// Unit normal towards the sensor, sensor frame.
    pub normal_in_sensor: [f64; 3],
    /// Diameter of the top rim, mm.
    pub diameter_mm: f64,
    /// Centre in the robot base frame, mm (with a robot pose).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub center_in_base_mm: Option<[f64; 3]>,
    /// Normal in the robot base frame (with a robot pose).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub normal_in_base: Option<[f64; 3]>,
    /// `base_from_sensor`, 4 x 4 row-major, translation in mm (with a robot pose).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub base_from_sensor: Option<[[f64; 4]; 4]>,
    /// Standard uncertainties (k = 1) of the hole, with their sources.
    pub uncertainty: UncertaintyJson,
    /// Where the sensor would see the hole best.
    pub reaim: ReAimJson,
    /// What the measurement saw.
    pub diagnostics: Diagnostics,
    /// Time per stage, ms (left out where results must compare equal, as in replay reports).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub timings: Option<Timings>,
}

impl From<&Captured> for MeasurementRecord {
    fn from(c: &Captured) -> Self {
        let m = &c.measurement;
        let (center, normal) = (m.hole.center_in_sensor, m.hole.normal_in_sensor);
        Self {
            method: m.method,
            center_in_sensor_mm: center.coords.into(),
            normal_in_sensor: normal.into_inner().into(),
            diameter_mm: m.hole.diameter_mm,
            center_in_base_mm: c.in_base.as_ref().map(|b| b.center_in_base.coords.into()),
            normal_in_base: c.in_base.as_ref().map(|b| b.normal_in_base.into_inner().into()),
            base_from_sensor: c.in_base.as_ref().map(|b| to_matrix_rows(&b.base_from_sensor)),
            reaim: ReAimJson::of(&m.reaim, c.in_base.as_ref()),
            uncertainty: UncertaintyJson {
                budget: m.uncertainty,
                pose_in_base: c.in_base.as_ref().and_then(|b| b.pose_uncertainty),
            },
            diagnostics: m.diagnostics.clone(),
            timings: Some(m.timings.clone()),
        }
    }
}

/// A flange pose as JSON (`frame_from_flange`, `gauge-dataset.md` and `openapi.yaml`): the
/// wire form of [`crate::robot::FlangePose`], which knows no serde.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlangePoseJson {
    /// The URDF link the pose is expressed in; the configured base link when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame_link: Option<String>,
    /// The URDF link of the flange; the configured flange link when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub flange_link: Option<String>,
    /// Position of the flange in the frame, mm.
    pub position_mm: [f64; 3],
    /// ABB: unit quaternion `[w, x, y, z]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quaternion_wxyz: Option<[f64; 4]>,
    /// KUKA: `[A, B, C]` deg.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kuka_abc_deg: Option<[f64; 3]>,
    /// FANUC: `[W, P, R]` deg.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fanuc_wpr_deg: Option<[f64; 3]>,
    /// Universal Robots: rotation vector, rad.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotation_vector: Option<[f64; 3]>,
}

impl From<FlangePoseJson> for crate::robot::FlangePose {
    fn from(j: FlangePoseJson) -> Self {
        Self {
            frame_link: j.frame_link,
            flange_link: j.flange_link,
            position_mm: j.position_mm,
            quaternion_wxyz: j.quaternion_wxyz,
            kuka_abc_deg: j.kuka_abc_deg,
            fanuc_wpr_deg: j.fanuc_wpr_deg,
            rotation_vector: j.rotation_vector,
        }
    }
}

impl From<crate::robot::FlangePose> for FlangePoseJson {
    fn from(f: crate::robot::FlangePose) -> Self {
        Self {
            frame_link: f.frame_link,
            flange_link: f.flange_link,
            position_mm: f.position_mm,
            quaternion_wxyz: f.quaternion_wxyz,
            kuka_abc_deg: f.kuka_abc_deg,
            fanuc_wpr_deg: f.fanuc_wpr_deg,
            rotation_vector: f.rotation_vector,
        }
    }
}

/// The re-aim hint's wire form (`reaim` of the measurement object and of a refusal).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReAimJson {
    /// The suggested sensor pose in the current sensor frame, 4 x 4 row-major, mm.
    pub sensor_from_target: [[f64; 4]; 4],
    /// The calibrated stand-off the hole would be seen at, mm.
    pub standoff_mm: f64,
    /// How far from the principal point the hole is seen now, px.
    pub offset_px: f64,
    /// The view angle now, deg.
    pub view_angle_deg: f64,
    /// The flange pose in the base frame that puts the sensor there, in the request's rotation
    /// convention (quaternion for joints), its links the configured ones (with a robot).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub flange_pose_in_base: Option<FlangePoseJson>,
}

impl ReAimJson {
    /// The hint, with the flange pose when the hole was carried into the base frame.
    pub fn of(r: &ReAim, in_base: Option<&crate::measure::record::HoleInBase>) -> Self {
        Self {
            sensor_from_target: to_matrix_rows(&r.sensor_from_target),
            standoff_mm: r.standoff_mm,
            offset_px: r.offset_px,
            view_angle_deg: r.view_angle_deg,
            flange_pose_in_base: in_base.and_then(|b| {
                let pose = b.flange_pose_for(&r.sensor_from_target)?;
                Some(crate::robot::FlangePose::of(&pose, b.convention).into())
            }),
        }
    }
}

/// Serialises a unit-like enum as its JSON name.
macro_rules! by_name {
    ($($t:ty),*) => {$(
        impl Serialize for $t {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_str(self.name())
            }
        }
    )*};
}
by_name!(Method, Stage, ErrorKind);

/// Serialises a struct of the core field by field, each under its own name.
macro_rules! fields {
    ($t:ty, $name:literal, [$($f:ident),* $(,)?]) => {
        impl Serialize for $t {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                let mut out = s.serialize_struct($name, [$(stringify!($f)),*].len())?;
                $(out.serialize_field(stringify!($f), &self.$f)?;)*
                out.end()
            }
        }
    };
}

fields!(LineDiagnostics, "LineDiagnostics", [points_detected, points_used, peak_level_dn, clipped_px, gap_mismatch_px]);
fields!(Timings, "Timings", [decode_ms, laser_ms, hole_ms, rim_ms, plane_ms, fit_ms, uncertainty_ms, total_ms]);
fields!(HoleUncertainty, "HoleUncertainty", [center_inplane_um, center_along_normal_um, diameter_um, normal_deg]);

/// The measurement's uncertainty: the sensor's budget and, with a robot whose calibration
/// states it, the pose's share in the base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UncertaintyJson {
    /// The sensor-frame budget.
    pub budget: UncertaintyBudget,
    /// The pose's share in the base frame (`None` without a robot, for a nominal robot and for a
    /// flange pose).
    pub pose_in_base: Option<PoseUncertainty>,
}

impl UncertaintyJson {
    /// The totals in the base frame: the sensor's with the pose's share (per coordinate, so it
    /// adds to the in-plane and the along-normal parts alike); `None` without a pose share.
    pub fn in_base(&self) -> Option<HoleUncertainty> {
        let p = self.pose_in_base?;
        let t = &self.budget.total;
        Some(HoleUncertainty {
            center_inplane_um: t.center_inplane_um.hypot(p.center_um),
            center_along_normal_um: t.center_along_normal_um.hypot(p.center_um),
            diameter_um: t.diameter_um,
            normal_deg: t.normal_deg.hypot(p.normal_deg),
        })
    }
}

/// The stated standard uncertainties of a measurement object read back from its JSON, in
/// the base frame of its other numbers: `uncertainty.in_base` (with the pose's share) where
/// the robot states one, the sensor's totals otherwise (`Null` for an answer stored before
/// uncertainties were stated).
pub fn stated_uncertainty(measurement: &serde_json::Value) -> &serde_json::Value {
    let stated = &measurement["uncertainty"];
    if stated["in_base"].is_object() { &stated["in_base"] } else { stated }
}

/// The sensor budget's fields, then, with a pose share, `pose_in_base` (`center_um` per
/// coordinate, `normal_deg` per axis) and `in_base` (the totals with it).
impl Serialize for UncertaintyJson {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        #[derive(Serialize)]
        struct Pose {
            center_um: f64,
            normal_deg: f64,
        }
        #[derive(Serialize)]
        struct WithPose<'a> {
            #[serde(flatten)]
            budget: &'a UncertaintyBudget,
            #[serde(skip_serializing_if = "Option::is_none")]
            pose_in_base: Option<Pose>,
            #[serde(skip_serializing_if = "Option::is_none")]
            in_base: Option<HoleUncertainty>,
        }
        WithPose {
            budget: &self.budget,
            pose_in_base: self.pose_in_base.map(|p| Pose { center_um: p.center_um, normal_deg: p.normal_deg }),
            in_base: self.in_base(),
        }
        .serialize(s)
    }
}

/// The total's four fields, then `sources`: the laser plane, the rim, the calibration (`null`
/// when the calibration states no covariance) and the method, each with the same four fields.
impl Serialize for UncertaintyBudget {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        #[derive(Serialize)]
        struct Sources<'a> {
            laser_plane: &'a HoleUncertainty,
            rim: &'a HoleUncertainty,
            calibration: &'a Option<HoleUncertainty>,
            method: &'a HoleUncertainty,
        }
        let t = &self.total;
        let mut out = s.serialize_struct("Uncertainty", 5)?;
        out.serialize_field("center_inplane_um", &t.center_inplane_um)?;
        out.serialize_field("center_along_normal_um", &t.center_along_normal_um)?;
        out.serialize_field("diameter_um", &t.diameter_um)?;
        out.serialize_field("normal_deg", &t.normal_deg)?;
        out.serialize_field(
            "sources",
            &Sources {
                laser_plane: &self.laser_plane,
                rim: &self.rim,
                calibration: &self.calibration,
                method: &self.method,
            },
        )?;
        out.end()
    }
}
fields!(
    Diagnostics,
    "Diagnostics",
    [
        laser_x,
        laser_y,
        laser_clipped_px,
        plane_rms_um,
        rim_rays,
        rim_points,
        rim_points_used,
        rim_coverage,
        rim_hidden_fraction,
        rim_hidden_offset_um,
        fit_rms_um,
        rim_contrast_dn,
        rim_clipped_fraction,
        full_scale_dn,
        hole_center_px,
        other_holes_px,
        view_angle_deg,
        warnings,
    ]
);

/// The wire form of a type-1 gauge study of one quantity (`spc::gauge::type1`), in the
/// replay report and the service's process control.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GaugeStudyJson {
    /// Measurements.
    pub n: usize,
    /// The reference (the truth, or a master's certified value), mm.
    pub reference_mm: f64,
    /// Mean of the measured values, mm.
    pub mean_mm: f64,
    /// `mean_mm - reference_mm`, mm.
    pub bias_mm: f64,
    /// Two-sided p-value of the bias against zero (Student's t, n - 1 degrees of freedom).
    pub bias_p_value: f64,
    /// Sample standard deviation (n - 1) of the measured values, mm.
    pub s_mm: f64,
    /// The tolerance `T` (width of the zone), mm.
    pub tolerance_mm: f64,
    /// `0.2 T / 6s`.
    pub cg: f64,
    /// `(0.1 T - |bias|) / 3s`.
    pub cgk: f64,
    /// `cg` and `cgk` both at least `spc::gauge::CAPABLE` (1.33).
    pub capable: bool,
}

impl From<crate::spc::gauge::GaugeStudy> for GaugeStudyJson {
    fn from(g: crate::spc::gauge::GaugeStudy) -> Self {
        Self {
            n: g.n,
            reference_mm: g.reference,
            mean_mm: g.mean,
            bias_mm: g.bias,
            bias_p_value: g.bias_p_value,
            s_mm: g.s,
            tolerance_mm: g.tolerance,
            cg: g.cg,
            cgk: g.cgk,
            capable: g.capable,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every field of the core's diagnostics reaches the wire: a field added to the struct
    /// but not to the list above fails here (the destructuring names them all).
    #[test]
    fn the_diagnostics_wire_shape_names_every_field() {
        let Diagnostics {
            laser_x,
            laser_y: _,
            laser_clipped_px: _,
            plane_rms_um: _,
            rim_rays: _,
            rim_points: _,
            rim_points_used: _,
            rim_coverage: _,
            rim_hidden_fraction: _,
            rim_hidden_offset_um: _,
            fit_rms_um: _,
            rim_contrast_dn: _,
            rim_clipped_fraction: _,
            full_scale_dn: _,
            hole_center_px: _,
            other_holes_px: _,
            view_angle_deg: _,
            warnings: _,
        } = Diagnostics::default();
        let LineDiagnostics { points_detected: _, points_used: _, peak_level_dn: _, clipped_px: _, gap_mismatch_px: _ } =
            laser_x;
        let Timings {
            decode_ms: _,
            laser_ms: _,
            hole_ms: _,
            rim_ms: _,
            plane_ms: _,
            fit_ms: _,
            uncertainty_ms: _,
            total_ms: _,
        } = Timings::default();
        let d = Diagnostics { rim_points: 7, warnings: vec!["w".into()], ..Diagnostics::default() };
        let json = serde_json::to_value(&d).unwrap();
        assert_eq!(json.as_object().unwrap().len(), 18);
        assert_eq!((json["rim_points"].as_u64(), json["warnings"][0].as_str()), (Some(7), Some("w")));
        assert_eq!(json["laser_y"].as_object().unwrap().len(), 5);
        assert!(json["laser_x"]["gap_mismatch_px"].is_null());
        assert_eq!(serde_json::to_value(Timings::default()).unwrap().as_object().unwrap().len(), 8);
    }

    #[test]
    fn the_uncertainty_wire_shape_names_every_field() {
        let u =
            HoleUncertainty { center_inplane_um: 1.0, center_along_normal_um: 2.0, diameter_um: 3.0, normal_deg: 4.0 };
        let HoleUncertainty { center_inplane_um: _, center_along_normal_um: _, diameter_um: _, normal_deg: _ } = u;
        let UncertaintyBudget { total: _, laser_plane: _, rim: _, calibration: _, method: _ } =
            UncertaintyBudget::default();
        let budget = UncertaintyBudget { total: u, rim: u, ..UncertaintyBudget::default() };
        let json = serde_json::to_value(budget).unwrap();
        assert_eq!(json.as_object().unwrap().len(), 5);
        assert_eq!((json["center_inplane_um"].as_f64(), json["normal_deg"].as_f64()), (Some(1.0), Some(4.0)));
        let sources = json["sources"].as_object().unwrap();
        assert_eq!(sources.keys().collect::<Vec<_>>(), ["calibration", "laser_plane", "method", "rim"]);
        assert!(sources["calibration"].is_null());
        assert_eq!(sources["rim"]["diameter_um"].as_f64(), Some(3.0));
        assert_eq!(sources["rim"].as_object().unwrap().len(), 4);
    }

    #[test]
    fn enums_go_out_by_their_names() {
        assert_eq!(serde_json::to_value(Method::Paper).unwrap(), "paper");
        assert_eq!(serde_json::to_value(Stage::LaserLines).unwrap(), "laser_lines");
        assert_eq!(serde_json::to_value(ErrorKind::RimCoverageLow).unwrap(), "rim_coverage_low");
    }
}
