//! Stage 6a: the quality gates, which turn a doubtful measurement into a refusal with its
//! reason. They judge the diagnostics, in a fixed order: plane residual, rim clipping, rim
//! contrast, the rim hidden, rim coverage, circle residual.

use super::{Diagnostics, ErrorKind, MeasureError, QualityGates, Stage};

/// Refuses a measurement whose diagnostics fail a gate (the first in the module's order).
///
/// # Errors
/// At [`Stage::QualityGate`]: [`ErrorKind::PlaneResidualHigh`], [`ErrorKind::RimClipped`],
/// [`ErrorKind::RimContrastLow`], [`ErrorKind::RimCoverageLow`] or
/// [`ErrorKind::CircleResidualHigh`].
pub fn check_quality_gates(diag: &Diagnostics, gates: &QualityGates) -> Result<(), MeasureError> {
    let gate = |kind, message: String| Err(MeasureError::new(Stage::QualityGate, kind, message));
    if diag.plane_rms_um > gates.max_plane_rms_um {
        return gate(
            ErrorKind::PlaneResidualHigh,
            format!(
                "laser points scatter {:.1} µm RMS about the surface plane (at most {:.1} µm)",
                diag.plane_rms_um, gates.max_plane_rms_um
            ),
        );
    }
    if diag.rim_clipped_fraction > gates.max_rim_clipped_fraction {
        return gate(
            ErrorKind::RimClipped,
            format!(
                "LED image: {:.0} % of the rim is clipped on its lit side (at most {:.0} %)",
                100.0 * diag.rim_clipped_fraction,
                100.0 * gates.max_rim_clipped_fraction
            ),
        );
    }
    let min_contrast_dn = gates.min_rim_contrast_fraction * diag.full_scale_dn;
    if diag.rim_contrast_dn < min_contrast_dn {
        return gate(
            ErrorKind::RimContrastLow,
            format!("LED image: rim contrast {:.1} DN is below {:.1} DN", diag.rim_contrast_dn, min_contrast_dn),
        );
    }
    if diag.rim_hidden_fraction > 0.0 && diag.rim_hidden_fraction > 1.0 - gates.min_rim_coverage {
        return gate(
            ErrorKind::RimCoverageLow,
            format!(
                "LED image: over {:.0} % of the rim the edge traced lies off the rim fitted to it (by up to {:.0} µm), so it is not the rim there: something on the surface (a dark film, dirt) hides it (at most {:.0} % may be hidden)",
                100.0 * diag.rim_hidden_fraction,
                diag.rim_hidden_offset_um,
                100.0 * (1.0 - gates.min_rim_coverage)
            ),
        );
    }
    if diag.rim_coverage < gates.min_rim_coverage {
        return gate(
            ErrorKind::RimCoverageLow,
            format!(
                "the rim points used cover {:.0} % of the rim (at least {:.0} %)",
                100.0 * diag.rim_coverage,
                100.0 * gates.min_rim_coverage
            ),
        );
    }
    if diag.fit_rms_um > gates.max_circle_rms_um {
        return gate(
            ErrorKind::CircleResidualHigh,
            format!(
                "rim points scatter {:.1} µm RMS about the fitted circle (at most {:.1} µm)",
                diag.fit_rms_um, gates.max_circle_rms_um
            ),
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Diagnostics of a good 8-bit capture.
    fn good() -> Diagnostics {
        Diagnostics {
            full_scale_dn: 255.0,
            plane_rms_um: 1.2,
            rim_clipped_fraction: 0.0,
            rim_contrast_dn: 120.0,
            rim_coverage: 1.0,
            fit_rms_um: 0.8,
            ..Diagnostics::default()
        }
    }

    #[test]
    fn a_good_capture_passes_and_each_gate_refuses_with_its_kind() {
        let gates = QualityGates::default();
        check_quality_gates(&good(), &gates).unwrap();
        let cases: [(Diagnostics, ErrorKind, &str); 5] = [
            (
                Diagnostics { plane_rms_um: 25.5, ..good() },
                ErrorKind::PlaneResidualHigh,
                "laser points scatter 25.5 µm RMS about the surface plane (at most 25.0 µm)",
            ),
            (
                Diagnostics { rim_clipped_fraction: 0.3, ..good() },
                ErrorKind::RimClipped,
                "LED image: 30 % of the rim is clipped on its lit side (at most 25 %)",
            ),
            (
                Diagnostics { rim_contrast_dn: 15.0, ..good() },
                ErrorKind::RimContrastLow,
                "LED image: rim contrast 15.0 DN is below 15.3 DN",
            ),
            (
                Diagnostics { rim_coverage: 0.5, ..good() },
                ErrorKind::RimCoverageLow,
                "the rim points used cover 50 % of the rim (at least 60 %)",
            ),
            (
                Diagnostics { fit_rms_um: 30.0, ..good() },
                ErrorKind::CircleResidualHigh,
                "rim points scatter 30.0 µm RMS about the fitted circle (at most 25.0 µm)",
            ),
        ];
        for (diag, kind, message) in cases {
            let err = check_quality_gates(&diag, &gates).unwrap_err();
            assert_eq!((err.stage, err.kind, err.message.as_str()), (Stage::QualityGate, kind, message));
        }
    }

    #[test]
    fn a_rim_hidden_over_more_than_the_coverage_allows_is_refused_as_such() {
        let gates = QualityGates::default();
        // 14 of 36 sectors (39 %) hidden: within the 40 % the coverage allows.
        let partly = Diagnostics { rim_hidden_fraction: 14.0 / 36.0, rim_hidden_offset_um: 900.0, ..good() };
        assert!(check_quality_gates(&partly, &gates).is_ok());
        let err = check_quality_gates(&Diagnostics { rim_hidden_fraction: 0.5, ..partly }, &gates).unwrap_err();
        assert_eq!((err.stage, err.kind), (Stage::QualityGate, ErrorKind::RimCoverageLow));
        assert_eq!(
            err.message,
            "LED image: over 50 % of the rim the edge traced lies off the rim fitted to it (by up to 900 µm), so it is not the rim there: something on the surface (a dark film, dirt) hides it (at most 40 % may be hidden)"
        );
    }

    #[test]
    fn the_first_failing_gate_in_order_is_reported() {
        let diag = Diagnostics { rim_coverage: 0.1, fit_rms_um: 99.0, rim_clipped_fraction: 0.9, ..good() };
        let err = check_quality_gates(&diag, &QualityGates::default()).unwrap_err();
        assert_eq!(err.kind, ErrorKind::RimClipped);
    }
}
