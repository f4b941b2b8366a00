//! The body of an inspection as every front end answers it and the history stores it
//! (`Inspection` in `openapi.yaml`).

use super::Judged;
use crate::inspect::{Check, Deviations, Verdict};
use crate::measure::record::Captured;
use crate::measure::{Diagnostics, ErrorKind, MeasureError, Method, Stage};
use crate::store::InspectionRecord;
use crate::wire::MeasurementRecord;
use serde::Serialize;

/// The stated uncertainties of a stored body's measurement (for the front ends, which read
/// stored bodies but not the wire module).
pub use crate::wire::stated_uncertainty;

/// Why a capture was not measured, with what was seen up to the failing stage.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Refusal {
    /// The stage that failed.
    pub stage: Stage,
    /// What happened, for programs.
    pub kind: ErrorKind,
    /// A sentence with the numbers.
    pub message: String,
    /// What the measurement saw before it stopped (absent when it stopped at decoding).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub diagnostics: Option<Diagnostics>,
    /// Where the sensor would see the hole best, when the hole was located (sensor frame only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reaim: Option<crate::wire::ReAimJson>,
}

impl From<&MeasureError> for Refusal {
    fn from(e: &MeasureError) -> Self {
        Self {
            stage: e.stage,
            kind: e.kind,
            message: e.message.clone(),
            diagnostics: e.seen.as_ref().map(|s| s.diagnostics.clone()),
            reaim: e.seen.as_ref().and_then(|s| s.reaim.as_ref()).map(|r| crate::wire::ReAimJson::of(r, None)),
        }
    }
}

/// A stored inspection as the API shows it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InspectionBody {
    /// Id.
    pub id: i64,
    /// When it was received, RFC 3339 UTC.
    pub created_at: String,
    /// The client's request id.
    pub request_id: String,
    /// Cell.
    pub cell: String,
    /// Part serial.
    pub part_serial: Option<String>,
    /// Feature id.
    pub feature: String,
    /// Overall verdict.
    pub verdict: Verdict,
    /// The measurement object (null when nothing was measured).
    pub measurement: Option<MeasurementRecord>,
    /// Deviations from nominal (null when nothing was measured).
    pub deviations: Option<Deviations>,
    /// The verdict per tolerance.
    pub checks: Vec<Check>,
    /// Why nothing was measured.
    pub error: Option<Refusal>,
    /// Hash of the calibration it was measured with.
    pub calibration_hash: String,
    /// The measurement method.
    pub method: Method,
    /// Software version.
    pub software_version: String,
}

impl InspectionBody {
    /// The body of a new inspection (its id is set by [`InspectionBody::to_json`]).
    pub fn new(record: &InspectionRecord, measured: &Result<Captured, MeasureError>, judged: &Judged) -> Self {
        let (measurement, error) = match measured {
            Ok(c) => (Some(MeasurementRecord::from(c)), None),
            Err(e) => (None, Some(Refusal::from(e))),
        };
        Self {
            id: 0,
            created_at: record.created_at.to_stored(),
            request_id: record.key.request_id.clone(),
            cell: record.key.cell.clone(),
            part_serial: record.part_serial.clone(),
            feature: record.feature.clone(),
            verdict: record.verdict,
            measurement,
            deviations: judged.deviations.clone(),
            checks: judged.checks.clone(),
            error,
            calibration_hash: record.calibration_hash.clone(),
            method: record.method,
            software_version: record.software_version.clone(),
        }
    }

    /// The JSON text with the id set.
    ///
    /// # Errors
    /// A serialisation error (a non-finite number, which JSON cannot carry).
    pub fn to_json(&self, id: i64) -> Result<String, String> {
        let mut body = serde_json::to_value(self).map_err(|e| e.to_string())?;
        body["id"] = id.into();
        serde_json::to_string(&body).map_err(|e| e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::measure::{Diagnostics, Observations};

    #[test]
    fn a_refusal_goes_out_with_its_names_and_what_was_seen() {
        let plain = MeasureError::new(Stage::Rim, ErrorKind::RimCoverageLow, "top rim found on only 3 of 360 rays");
        let expected = serde_json::json!({"stage": "rim", "kind": "rim_coverage_low", "message": "top rim found on only 3 of 360 rays"});
        assert_eq!(serde_json::to_value(Refusal::from(&plain)).unwrap(), expected);
        let seen = plain.with_seen(Diagnostics { rim_points: 3, ..Diagnostics::default() }, Observations::default());
        let json = serde_json::to_value(Refusal::from(&seen)).unwrap();
        assert_eq!(
            (json["kind"].as_str(), json["diagnostics"]["rim_points"].as_u64()),
            (Some("rim_coverage_low"), Some(3))
        );
    }
}
