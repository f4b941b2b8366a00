//! An inspection request as every front end hands it over (two image files and the meta
//! JSON), and its validation into what the inspector needs. Nothing here is stored.

use super::InspectError;
use crate::dataset::FlangePoseJson;
use crate::plan::{Feature, FeaturePlan};
use crate::robot::{Robot, RobotFrames, RobotPose};
use crate::store::{RequestKey, sha256_hex};
use bytes::Bytes;
use serde::Deserialize;
use std::collections::BTreeMap;

/// One inspection request: the two image files (PNG or TIFF) and the meta part as JSON.
#[derive(Debug, Clone)]
pub struct InspectionRequest {
    /// The laser image file.
    pub laser: Bytes,
    /// The LED image file.
    pub led: Bytes,
    /// The meta JSON object: `request_id`, `cell`, `part_serial`, `feature`, and exactly one
    /// of `joints`, `joints_deg`, `flange_pose`.
    pub meta_json: Bytes,
}

/// The meta part of an inspection request (the wire format of `openapi.yaml`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Meta {
    /// The client's request id, unique per cell.
    pub request_id: String,
    /// The cell.
    #[serde(default = "default_cell")]
    pub cell: String,
    /// The part serial.
    #[serde(default)]
    pub part_serial: Option<String>,
    /// The feature id of the plan.
    pub feature: String,
    /// Joint positions, rad (mm for prismatic joints).
    #[serde(default)]
    pub joints: Option<BTreeMap<String, f64>>,
    /// Joint positions, revolute joints in degrees.
    #[serde(default)]
    pub joints_deg: Option<BTreeMap<String, f64>>,
    /// A flange pose from the controller.
    #[serde(default)]
    pub flange_pose: Option<FlangePoseJson>,
}

/// Longest `request_id`, `cell` or `part_serial`, in characters: they are keys and filters,
/// kept with every record and shown on pages.
pub const MAX_NAME_CHARS: usize = 200;

/// A name the client gives: not blank, at most [`MAX_NAME_CHARS`], no control characters.
fn check_name(field: &str, value: &str) -> Result<(), String> {
    if value.trim().is_empty() {
        return Err(format!("meta: {field} must not be empty"));
    }
    let chars = value.chars().count();
    if chars > MAX_NAME_CHARS {
        return Err(format!("meta: {field} has {chars} characters, at most {MAX_NAME_CHARS} are allowed"));
    }
    if let Some(c) = value.chars().find(|c| c.is_control()) {
        return Err(format!("meta: {field} contains the control character {c:?}"));
    }
    Ok(())
}

fn default_cell() -> String {
    "default".into()
}

impl Meta {
    /// Parses the meta JSON, which must be an object (serde would also build the struct from
    /// an array of its fields in order).
    ///
    /// # Errors
    /// [`InspectError::BadRequest`] of kind `bad_json`.
    pub fn parse(json: &[u8]) -> Result<Self, InspectError> {
        let bad = |detail: String| InspectError::bad(super::BadRequestKind::BadJson, detail);
        let value: serde_json::Value = serde_json::from_slice(json).map_err(|e| bad(format!("meta: {e}")))?;
        if !value.is_object() {
            return Err(bad("meta: expected a JSON object".into()));
        }
        let meta: Meta = serde_json::from_value(value).map_err(|e| bad(format!("meta: {e}")))?;
        check_name("request_id", &meta.request_id).map_err(bad)?;
        check_name("cell", &meta.cell).map_err(bad)?;
        if let Some(serial) = &meta.part_serial {
            check_name("part_serial", serial).map_err(bad)?;
        }
        Ok(meta)
    }

    /// The robot pose: exactly one of `joints`, `joints_deg`, `flange_pose`.
    ///
    /// # Errors
    /// [`InspectError::BadRequest`] of kind `bad_pose`.
    pub fn pose(&self) -> Result<RobotPose, InspectError> {
        match (&self.joints, &self.joints_deg, &self.flange_pose) {
            (Some(j), None, None) => Ok(RobotPose::Joints(j.clone())),
            (None, Some(j), None) => Ok(RobotPose::JointsDeg(j.clone())),
            (None, None, Some(f)) => Ok(RobotPose::FlangePose(f.clone().into())),
            _ => Err(InspectError::bad(
                super::BadRequestKind::BadPose,
                "meta: give exactly one of joints, joints_deg, flange_pose",
            )),
        }
    }
}

/// A request that passed validation: nothing about it is unknown any more.
#[derive(Debug, Clone)]
pub struct ValidRequest {
    /// The request key.
    pub key: RequestKey,
    /// The parsed meta.
    pub meta: Meta,
    /// The feature of the plan.
    pub feature: Feature,
    /// The robot's frames at the pose sent.
    pub frames: RobotFrames,
    /// sha256 of the laser image file.
    pub laser_sha256: String,
    /// sha256 of the LED image file.
    pub led_sha256: String,
    /// sha256 of both images' and the meta's hashes: a retry must carry the same.
    pub content_hash: String,
    /// The meta part as it came, kept with the record.
    pub meta_json: String,
}

impl ValidRequest {
    /// Validates a request against the plan and the robot; each image is hashed once.
    ///
    /// # Errors
    /// [`InspectError::BadRequest`] (`bad_json`, `unknown_feature`, `bad_pose`).
    pub fn new(request: &InspectionRequest, plan: &FeaturePlan, robot: &Robot) -> Result<Self, InspectError> {
        let meta_json = std::str::from_utf8(&request.meta_json)
            .map_err(|e| InspectError::bad(super::BadRequestKind::BadJson, format!("meta: {e}")))?;
        let meta = Meta::parse(meta_json.as_bytes())?;
        let feature = plan.feature(&meta.feature).cloned().ok_or_else(|| {
            InspectError::bad(
                super::BadRequestKind::UnknownFeature,
                format!("meta: unknown feature {:?}", meta.feature),
            )
        })?;
        let frames = robot
            .frames(&meta.pose()?)
            .map_err(|e| InspectError::bad(super::BadRequestKind::BadPose, format!("meta: {e}")))?;
        let laser_sha256 = sha256_hex(&[&request.laser]);
        let led_sha256 = sha256_hex(&[&request.led]);
        let meta_sha256 = sha256_hex(&[&request.meta_json]);
        let content_hash = sha256_hex(&[laser_sha256.as_bytes(), led_sha256.as_bytes(), meta_sha256.as_bytes()]);
        Ok(Self {
            key: RequestKey { cell: meta.cell.clone(), request_id: meta.request_id.clone() },
            meta,
            feature,
            frames,
            laser_sha256,
            led_sha256,
            content_hash,
            meta_json: meta_json.to_string(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn meta_must_be_an_object_with_a_request_id() {
        let kind = |json: &str| match Meta::parse(json.as_bytes()) {
            Err(InspectError::BadRequest { kind, .. }) => Some(kind),
            _ => None,
        };
        assert_eq!(
            kind(r#"["r1", "c1", "S1", "PH001", null, null, null]"#),
            Some(super::super::BadRequestKind::BadJson)
        );
        assert_eq!(kind(r#"{"request_id": " ", "feature": "PH001"}"#), Some(super::super::BadRequestKind::BadJson));
        assert_eq!(
            kind(r#"{"request_id": "r", "feature": "PH001", "extra": 1}"#),
            Some(super::super::BadRequestKind::BadJson)
        );
        let long = format!(r#"{{"request_id": "{}", "feature": "PH001"}}"#, "r".repeat(MAX_NAME_CHARS + 1));
        assert_eq!(kind(&long), Some(super::super::BadRequestKind::BadJson), "a request id too long");
        let longest = format!(r#"{{"request_id": "{}", "feature": "PH001"}}"#, "Ω".repeat(MAX_NAME_CHARS));
        assert_eq!(kind(&longest), None, "characters are counted, not bytes");
        let control = r#"{"request_id": "r\u0007", "feature": "PH001"}"#;
        assert_eq!(kind(control), Some(super::super::BadRequestKind::BadJson), "a control character");
        let serial = r#"{"request_id": "r", "part_serial": "", "feature": "PH001"}"#;
        assert_eq!(kind(serial), Some(super::super::BadRequestKind::BadJson), "an empty serial");
        let m = Meta::parse(br#"{"request_id": "r", "feature": "PH001", "joints": {}}"#).unwrap();
        assert_eq!(m.cell, "default");
        assert!(matches!(m.pose(), Ok(RobotPose::Joints(_))));
    }
}
