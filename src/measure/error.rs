//! Why a capture could not be measured: the stage, a stable machine-readable kind, and a
//! message with the numbers; beside them, what was seen up to the failing stage.

use super::{Diagnostics, Observations};

/// The pipeline stage at which a measurement failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Reading and decoding the images.
    Decode,
    /// Finding the laser stripes.
    LaserLines,
    /// Fitting the surface plane.
    SurfacePlane,
    /// Locating the hole in the LED image.
    HoleLocation,
    /// Tracing the top rim.
    Rim,
    /// Fitting the circle (or conic) to the back-projected rim.
    Fit,
    /// A quality gate refused the result.
    QualityGate,
    /// The two images disagree.
    Consistency,
    /// Moving the result to the robot base frame.
    Robot,
}

impl Stage {
    /// The snake_case name used in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Decode => "decode",
            Stage::LaserLines => "laser_lines",
            Stage::SurfacePlane => "surface_plane",
            Stage::HoleLocation => "hole_location",
            Stage::Rim => "rim",
            Stage::Fit => "fit",
            Stage::QualityGate => "quality_gate",
            Stage::Consistency => "consistency",
            Stage::Robot => "robot",
        }
    }
}

/// What went wrong, stable for programs (`kind` in JSON).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    /// An image is not a decodable PNG or TIFF (or is truncated).
    ImageDecode,
    /// An image declares more pixels than allowed.
    ImageTooLarge,
    /// An image size differs from the calibration.
    SizeMismatch,
    /// An image file is missing.
    ImageMissing,
    /// The laser image has nothing bright in it.
    LaserImageBlack,
    /// One laser line was not found.
    LaserLineMissing,
    /// The surface plane is not determined (only one laser line on the surface).
    PlaneUndetermined,
    /// No hole of the expected size in the LED image.
    NoHole,
    /// The hole is cut by the image border.
    HoleCutByBorder,
    /// The LED image is saturated: its rim has no usable contrast.
    LedSaturated,
    /// The LED image has too little contrast at the rim.
    RimContrastLow,
    /// Too little of the rim was found.
    RimCoverageLow,
    /// A fit did not converge or was degenerate.
    FitFailed,
    /// The laser points scatter too much about the plane.
    PlaneResidualHigh,
    /// The rim points scatter too much about the circle.
    CircleResidualHigh,
    /// Too much of the rim is clipped in the LED image.
    RimClipped,
    /// The laser gap and the LED rim disagree: the robot moved between the shots.
    RobotMoved,
    /// The robot pose is not usable.
    BadPose,
}

impl ErrorKind {
    /// The snake_case name used in JSON.
    pub fn name(self) -> &'static str {
        match self {
            ErrorKind::ImageDecode => "image_decode",
            ErrorKind::ImageTooLarge => "image_too_large",
            ErrorKind::SizeMismatch => "size_mismatch",
            ErrorKind::ImageMissing => "image_missing",
            ErrorKind::LaserImageBlack => "laser_image_black",
            ErrorKind::LaserLineMissing => "laser_line_missing",
            ErrorKind::PlaneUndetermined => "plane_undetermined",
            ErrorKind::NoHole => "no_hole",
            ErrorKind::HoleCutByBorder => "hole_cut_by_border",
            ErrorKind::LedSaturated => "led_saturated",
            ErrorKind::RimContrastLow => "rim_contrast_low",
            ErrorKind::RimCoverageLow => "rim_coverage_low",
            ErrorKind::FitFailed => "fit_failed",
            ErrorKind::PlaneResidualHigh => "plane_residual_high",
            ErrorKind::CircleResidualHigh => "circle_residual_high",
            ErrorKind::RimClipped => "rim_clipped",
            ErrorKind::RobotMoved => "robot_moved",
            ErrorKind::BadPose => "bad_pose",
        }
    }
}

/// A measurement failure.
///
/// Compared by its stage, kind and message alone (what was seen is beside the point); its
/// wire form is `app::body::Refusal`.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{stage_name}: {message}", stage_name = stage.name())]
pub struct MeasureError {
    /// Where it failed.
    pub stage: Stage,
    /// What happened.
    pub kind: ErrorKind,
    /// A sentence with the numbers.
    pub message: String,
    /// What the measurement saw up to the failing stage, for overlays and diagnosis; `None`
    /// when nothing was seen (the images were not decoded) or the error came from elsewhere
    /// (the robot pose).
    pub seen: Option<Box<Seen>>,
}

/// What a measurement saw up to the stage that refused it: the diagnostics filled in so far
/// and the observations in pixels (laser stripe centres, rim edgels, the fitted rim if any).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Seen {
    /// The diagnostics of the stages that ran.
    pub diagnostics: Diagnostics,
    /// The observations of the stages that ran, px.
    pub observations: Observations,
    /// The re-aim hint, once the hole was located (from the first plane until the fit, then
    /// from the fitted hole).
    pub reaim: Option<super::ReAim>,
}

impl PartialEq for MeasureError {
    /// Equal stage, kind and message; what was seen is not compared.
    fn eq(&self, other: &Self) -> bool {
        self.stage == other.stage && self.kind == other.kind && self.message == other.message
    }
}

impl MeasureError {
    /// A new error, with nothing seen.
    pub fn new(stage: Stage, kind: ErrorKind, message: impl Into<String>) -> Self {
        Self { stage, kind, message: message.into(), seen: None }
    }

    /// The same error, carrying what was seen up to it.
    #[must_use]
    pub fn with_seen(mut self, diagnostics: Diagnostics, observations: Observations) -> Self {
        self.seen = Some(Box::new(Seen { diagnostics, observations, reaim: None }));
        self
    }
}

impl From<crate::vision::ImageError> for MeasureError {
    fn from(e: crate::vision::ImageError) -> Self {
        use crate::vision::ImageError as E;
        let kind = match e {
            E::Decode { .. } => ErrorKind::ImageDecode,
            E::TooLarge { .. } => ErrorKind::ImageTooLarge,
            E::SizeMismatch { .. } => ErrorKind::SizeMismatch,
        };
        Self::new(Stage::Decode, kind, e.to_string())
    }
}
