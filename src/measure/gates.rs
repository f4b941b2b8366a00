//! Stage 6b: the quality gates, which turn a doubtful measurement into a refusal with its
//! reason. They judge the diagnostics, in a fixed order: plane residual, rim clipping, rim
//! contrast, rim coverage, circle residual.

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
