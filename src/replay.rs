//! Replay of recorded gauge datasets (`shared/spec/gauge-dataset.md`): every capture through
//! the same measurement code as the live service, in parallel, and the paper's tables
//! (max, min, range and sample standard deviation of X, Y, Z and the diameter; of the errors
//! where truth is given, with RMS and max of the 3D centre error), per feature and overall.
//!
//! With a tolerance (`--gauge-study --tolerance-mm T`), each feature's table also has a type-1
//! gauge study of X, Y, Z and the diameter (`spc::gauge::type1`): the measured values of the
//! captures measured with truth, against that truth as the reference. A quantity whose truth
//! differs between those captures (by more than [`TRUTH_AGREEMENT_MM`]), or that has fewer than
//! `spc::gauge::MIN_N` values or values that do not vary, has no study but a note saying why.
//!
//! Only a dataset that cannot be read as a whole is refused; whatever is wrong with one
//! capture is reported for that capture, and the others are still measured. Two replays of
//! the same data give identical `captures` and `summary`; timings go in `timing`.

use crate::calib::SensorCalibration;
use crate::dataset::CaptureOutcome;
use crate::dataset::{Capture, DatasetDir, DatasetError, Frame, Truth};
use crate::measure::record::{DEFAULT_MAX_PIXELS, frames_at, measure_capture};
use crate::measure::{ErrorKind, HoleUncertainty, MeasureError, MeasureOptions, Method, Stage, Timings};
use crate::robot::{Robot, RobotPose};
use crate::spc::gauge::{CAPABLE, MIN_N, RECOMMENDED_N, type1};
use crate::wire::{GaugeStudyJson, MeasurementRecord};
use rayon::prelude::*;
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Why a dataset cannot be replayed at all.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// `dataset.json` is unreadable or malformed.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The dataset's sensor calibration is refused.
    #[error(transparent)]
    Calibration(#[from] crate::calib::CalibError),
    /// The dataset's URDF is refused.
    #[error(transparent)]
    Robot(#[from] crate::robot::RobotError),
}

/// One capture of the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReportCapture {
    /// Capture id.
    pub id: String,
    /// Feature label.
    pub feature: String,
    /// The outcome in the spec's shape.
    #[serde(flatten)]
    pub outcome: CaptureOutcome,
    /// Measured minus truth, mm, in the truth's frame.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error_mm: Option<[f64; 3]>,
    /// Measured minus true diameter, mm.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub diameter_error_mm: Option<f64>,
    /// The errors over their standard uncertainties, when truth is given and it was measured.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error_over_uncertainty: Option<ErrorOverUncertainty>,
}

/// The report entry of a measured capture: its outcome in `frame`, and against the capture's
/// truth (when given) its errors and their ratios to the stated uncertainty — in the base
/// frame with the pose's share, where the robot states one.
fn against_truth(capture: &Capture, record: MeasurementRecord, frame: Frame) -> ReportCapture {
    let uncertainty = match frame {
        Frame::Base => record.uncertainty.in_base(),
        Frame::Sensor => None,
    }
    .unwrap_or(record.uncertainty.budget.total);
    let outcome = CaptureOutcome::from_result(Ok(record), frame);
    let (error_mm, diameter_error_mm) = match (&capture.truth, outcome.center_mm, outcome.diameter_mm) {
        (Some(t), Some(c), Some(d)) => {
            (Some([c[0] - t.center_mm[0], c[1] - t.center_mm[1], c[2] - t.center_mm[2]]), Some(d - t.diameter_mm))
        }
        _ => (None, None),
    };
    let error_over_uncertainty = match (error_mm, diameter_error_mm, outcome.normal) {
        (Some(e), Some(d), Some(n)) => Some(ErrorOverUncertainty::of(e, d, n, &uncertainty)),
        _ => None,
    };
    ReportCapture {
        id: capture.id.clone(),
        feature: capture.feature.clone(),
        outcome,
        error_mm,
        diameter_error_mm,
        error_over_uncertainty,
    }
}

/// A capture's errors over the standard uncertainties its measurement states (each near 1 in
/// RMS over many captures when the uncertainty is right); in the base frame with the pose's
/// share where the robot's calibration states one (`--robot-report`), so that without it a
/// robot's error shows here.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorOverUncertainty {
    /// The length of the in-plane centre error over `√2 · center_inplane_um`.
    pub center_inplane: f64,
    /// The centre error along the measured normal over `center_along_normal_um` (signed).
    pub center_along_normal: f64,
    /// The diameter error over `diameter_um` (signed).
    pub diameter: f64,
}

impl ErrorOverUncertainty {
    fn of(error_mm: [f64; 3], diameter_error_mm: f64, normal: [f64; 3], t: &HoleUncertainty) -> Self {
        let e = nalgebra::Vector3::from(error_mm) * 1000.0;
        let n = nalgebra::Vector3::from(normal).normalize();
        let along = e.dot(&n);
        let inplane = (e - n * along).norm();
        Self {
            center_inplane: inplane / (std::f64::consts::SQRT_2 * t.center_inplane_um),
            center_along_normal: along / t.center_along_normal_um,
            diameter: 1000.0 * diameter_error_mm / t.diameter_um,
        }
    }
}

impl ReportCapture {
    /// The 3D centre error (length of `error_mm`), µm, when truth is given and it was measured.
    pub fn center_error_um(&self) -> Option<f64> {
        self.error_mm.map(|e| 1000.0 * (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt())
    }
}

/// Max, min, range and sample standard deviation of one quantity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// Largest value.
    pub max: f64,
    /// Smallest value.
    pub min: f64,
    /// `max - min`.
    pub range: f64,
    /// Sample standard deviation (n - 1); null when n < 2.
    pub std: Option<f64>,
}

impl Spread {
    fn of(values: &[f64]) -> Option<Self> {
        if values.is_empty() {
            return None;
        }
        let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let min = values.iter().copied().fold(f64::INFINITY, f64::min);
        Some(Self { max, min, range: max - min, std: crate::numeric::sample_sd(values) })
    }
}

/// X, Y, Z and the diameter.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Axes {
    /// X, mm.
    pub x: Option<Spread>,
    /// Y, mm.
    pub y: Option<Spread>,
    /// Z, mm.
    pub z: Option<Spread>,
    /// Diameter, mm.
    pub diameter: Option<Spread>,
}

/// RMS and max of the 3D centre error, µm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Center3d {
    /// Root mean square, µm.
    pub rms: f64,
    /// Largest, µm.
    pub max: f64,
}

/// The errors' table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ErrorTable {
    /// X, Y, Z and diameter errors, mm.
    #[serde(flatten)]
    pub axes: Axes,
    /// 3D centre error.
    pub center_3d_um: Option<Center3d>,
}

/// The paper's table for a group of captures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Table {
    /// Captures.
    pub n: usize,
    /// Captures measured.
    pub n_ok: usize,
    /// Spread of the measured values (the repeatability of the paper's tables 2 and 3).
    pub measured: Axes,
    /// Spread of the errors, where truth is given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<ErrorTable>,
    /// The type-1 gauge studies of X, Y, Z and the diameter against the truth, mm: only with
    /// [`ReplayOptions::gauge_study`], only per feature, and only for the quantities that have
    /// one (possibly none: `{}`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gauge_study: Option<PerAxis<GaugeStudyJson>>,
    /// Why a quantity has no gauge study, by the same keys; absent when every quantity has one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gauge_study_notes: Option<PerAxis<String>>,
}

/// X, Y, Z and the diameter, each present only when it has an entry.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PerAxis<T> {
    /// X.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub x: Option<T>,
    /// Y.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub y: Option<T>,
    /// Z.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub z: Option<T>,
    /// The diameter.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub diameter: Option<T>,
}

impl<T> PerAxis<T> {
    fn none() -> Self {
        Self { x: None, y: None, z: None, diameter: None }
    }

    fn slot(&mut self, q: Quantity) -> &mut Option<T> {
        match q {
            Quantity::X => &mut self.x,
            Quantity::Y => &mut self.y,
            Quantity::Z => &mut self.z,
            Quantity::Diameter => &mut self.diameter,
        }
    }

    /// The entry of one quantity.
    fn get(&self, q: Quantity) -> Option<&T> {
        match q {
            Quantity::X => self.x.as_ref(),
            Quantity::Y => self.y.as_ref(),
            Quantity::Z => self.z.as_ref(),
            Quantity::Diameter => self.diameter.as_ref(),
        }
    }

    /// No quantity has an entry.
    pub fn is_empty(&self) -> bool {
        Quantity::ALL.iter().all(|q| self.get(*q).is_none())
    }
}

/// One of the quantities of a gauge study.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Quantity {
    X,
    Y,
    Z,
    Diameter,
}

impl Quantity {
    const ALL: [Quantity; 4] = [Quantity::X, Quantity::Y, Quantity::Z, Quantity::Diameter];

    fn label(self) -> &'static str {
        match self {
            Quantity::X => "X",
            Quantity::Y => "Y",
            Quantity::Z => "Z",
            Quantity::Diameter => "diameter",
        }
    }

    /// The measured (in the truth's frame) and the true value of a capture, mm.
    fn of(self, capture: &ReportCapture, truth: &Truth) -> Option<(f64, f64)> {
        let axis = |i: usize| capture.outcome.center_mm.map(|c| (c[i], truth.center_mm[i]));
        match self {
            Quantity::X => axis(0),
            Quantity::Y => axis(1),
            Quantity::Z => axis(2),
            Quantity::Diameter => capture.outcome.diameter_mm.map(|d| (d, truth.diameter_mm)),
        }
    }
}

/// Truths of one quantity that differ by no more than this are one reference, mm: 1 nm, far
/// below anything the sensor resolves, above the rounding of a truth another tool computed.
pub const TRUTH_AGREEMENT_MM: f64 = 1e-6;

/// The tolerance of a type-1 gauge study: the width of the tolerance zone `T`, mm, positive
/// and finite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GaugeTolerance(f64);

/// A gauge-study tolerance that is not a positive, finite number of mm.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("the gauge-study tolerance must be a positive number of mm, got {tolerance_mm}")]
pub struct BadTolerance {
    /// The tolerance refused, mm.
    pub tolerance_mm: f64,
}

impl GaugeTolerance {
    /// The tolerance `tolerance_mm` (width of the zone, mm).
    ///
    /// # Errors
    /// [`BadTolerance`] when it is not positive and finite.
    pub fn try_new(tolerance_mm: f64) -> Result<Self, BadTolerance> {
        if tolerance_mm > 0.0 && tolerance_mm.is_finite() {
            Ok(Self(tolerance_mm))
        } else {
            Err(BadTolerance { tolerance_mm })
        }
    }

    /// The width of the tolerance zone, mm.
    pub fn mm(self) -> f64 {
        self.0
    }
}

/// `--tolerance-mm` on the command line.
///
/// # Errors
/// Text that is not a number, or a number that is not positive and finite.
pub fn parse_tolerance_mm(s: &str) -> Result<GaugeTolerance, String> {
    let tolerance_mm: f64 = s.parse().map_err(|_| format!("{s:?}: expected a positive number of mm"))?;
    GaugeTolerance::try_new(tolerance_mm).map_err(|e| e.to_string())
}

/// The study of one quantity over a feature's captures measured with truth, or why there is
/// none.
fn study_of(
    q: Quantity,
    captures: &[(&ReportCapture, &Truth)],
    tolerance: GaugeTolerance,
) -> Result<GaugeStudyJson, String> {
    let pairs: Vec<(f64, f64)> = captures.iter().filter_map(|(c, t)| q.of(c, t)).collect();
    let Some(&(_, reference_mm)) = pairs.first() else {
        return Err("no capture was measured with truth".into());
    };
    let first_frame = captures.first().map(|(_, t)| t.frame);
    if q != Quantity::Diameter && captures.iter().any(|(_, t)| Some(t.frame) != first_frame) {
        return Err("the truth is given in different frames".into());
    }
    let (lo, hi) = pairs.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p.1), hi.max(p.1)));
    if hi - lo > TRUTH_AGREEMENT_MM {
        return Err(format!(
            "the true {} differs between the captures ({lo:.4} to {hi:.4} mm): a type-1 study needs one reference",
            q.label()
        ));
    }
    let values: Vec<f64> = pairs.iter().map(|p| p.0).collect();
    match type1(&values, reference_mm, tolerance.mm()) {
        Some(g) => Ok(g.into()),
        None if values.len() < MIN_N => {
            Err(format!("{} captures measured with truth, a study needs at least {MIN_N}", values.len()))
        }
        None => Err("the measured values do not vary (s = 0)".into()),
    }
}

/// The studies of a feature, and the notes of the quantities without one.
fn feature_gauge_study(
    captures: &[(&ReportCapture, &Truth)],
    tolerance: GaugeTolerance,
) -> (PerAxis<GaugeStudyJson>, PerAxis<String>) {
    let mut studies = PerAxis::none();
    let mut notes = PerAxis::none();
    for q in Quantity::ALL {
        match study_of(q, captures, tolerance) {
            Ok(g) => *studies.slot(q) = Some(g),
            Err(note) => *notes.slot(q) = Some(note),
        }
    }
    (studies, notes)
}

/// The summary: all captures and per feature.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// All captures.
    pub all: Table,
    /// Per feature.
    pub features: BTreeMap<String, Table>,
}

/// Timings, apart from the results.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct Timing {
    /// Wall time of the whole replay, s.
    pub total_s: f64,
    /// Wall time per capture (total over captures), ms.
    pub per_capture_ms: f64,
    /// Median measurement time (decode excluded) per capture, ms.
    pub median_measure_ms: f64,
    /// Median decode time per capture, ms.
    pub median_decode_ms: f64,
    /// Threads used.
    pub threads: usize,
    /// Per-capture stage timings.
    pub captures: BTreeMap<String, Timings>,
}

/// The replay report (`--report`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// Dataset name.
    pub dataset: String,
    /// The method used.
    pub method: Method,
    /// Per capture, in dataset order.
    pub captures: Vec<ReportCapture>,
    /// The tables.
    pub summary: Summary,
    /// Timings.
    pub timing: Timing,
}

/// What replay needs besides the dataset.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// Measurement options (method, gates).
    pub measure: MeasureOptions,
    /// With a tolerance, a type-1 gauge study per feature against its truth
    /// ([`Table::gauge_study`]); none without.
    pub gauge_study: Option<GaugeTolerance>,
}

/// The dataset, its calibration and robot, ready to measure captures.
pub struct Replayer {
    /// The dataset.
    pub dataset: DatasetDir,
    calib: SensorCalibration,
    robot: Option<Robot>,
}

impl Replayer {
    /// The pose uncertainty of the dataset's robot, as its calibration report states it
    /// ([`crate::dataset::read_pose_uncertainty`]); nothing without a robot.
    pub fn set_pose_uncertainty(&mut self, pose: crate::robot::PoseUncertainty) {
        if let Some(robot) = &mut self.robot {
            robot.pose_uncertainty = Some(pose);
        }
    }

    /// Opens a dataset as a whole: `dataset.json`, the sensor calibration, the URDF.
    ///
    /// # Errors
    /// A [`ReplayError`] naming the file and field.
    pub fn open(dir: &Path) -> Result<Self, ReplayError> {
        let dataset = DatasetDir::open(dir)?;
        let calib = SensorCalibration::load(&dataset.path(&dataset.dataset.sensor))?;
        let robot = match &dataset.dataset.robot {
            Some(r) => Some(Robot::load(
                &dataset.path(&r.urdf),
                &r.base_link,
                &r.sensor_link,
                crate::robot::LinkNames::FLANGE,
            )?),
            None => None,
        };
        Ok(Self { dataset, calib, robot })
    }

    /// The dataset's robot, when it has one.
    pub fn robot(&self) -> Option<&Robot> {
        self.robot.as_ref()
    }

    /// Warnings from reading the calibration.
    pub fn warnings(&self) -> &[String] {
        &self.calib.warnings
    }

    /// Measures one capture; returns the report entry and its timings.
    pub fn measure_one(&self, capture: &Capture, options: &MeasureOptions) -> (ReportCapture, Option<Timings>) {
        let truth_frame = capture.truth.as_ref().map(|t| t.frame);
        let frame = truth_frame.unwrap_or(if self.robot.is_some() { Frame::Base } else { Frame::Sensor });
        let fail = |e: MeasureError| {
            (
                ReportCapture {
                    id: capture.id.clone(),
                    feature: capture.feature.clone(),
                    outcome: CaptureOutcome::failure(&e),
                    error_mm: None,
                    diameter_error_mm: None,
                    error_over_uncertainty: None,
                },
                None,
            )
        };
        let read = |rel: &str, what: &str| {
            std::fs::read(self.dataset.path(rel))
                .map_err(|e| MeasureError::new(Stage::Decode, ErrorKind::ImageMissing, format!("{what} {rel}: {e}")))
        };
        let laser = match read(&capture.laser_image, "laser image") {
            Ok(b) => b,
            Err(e) => return fail(e),
        };
        let led = match read(&capture.led_image, "LED image") {
            Ok(b) => b,
            Err(e) => return fail(e),
        };
        let pose = match (&self.robot, &capture.joints, &capture.flange_pose) {
            (Some(_), Some(j), _) => Some(RobotPose::Joints(j.clone())),
            (Some(_), None, Some(f)) => Some(RobotPose::FlangePose(f.clone().into())),
            (Some(_), None, None) => {
                return fail(MeasureError::new(
                    Stage::Robot,
                    ErrorKind::BadPose,
                    "the capture has neither joints nor flange_pose",
                ));
            }
            (None, _, _) => None,
        };
        if frame == Frame::Base && self.robot.is_none() {
            return fail(MeasureError::new(
                Stage::Robot,
                ErrorKind::BadPose,
                "the truth is in the base frame but the dataset has no robot",
            ));
        }
        let measured = frames_at(self.robot.as_ref(), pose.as_ref()).and_then(|frames| {
            measure_capture(&self.calib, frames.as_ref(), &laser, &led, options, DEFAULT_MAX_PIXELS)
        });
        match measured {
            Err(e) => fail(e),
            Ok(captured) => {
                let mut record = MeasurementRecord::from(&captured);
                let timings = record.timings.take();
                (against_truth(capture, record, frame), timings)
            }
        }
    }

    /// Replays every capture in parallel; `progress` is called after each one.
    pub fn replay(&self, options: &ReplayOptions, progress: &(dyn Fn(&ReportCapture) + Sync)) -> Report {
        let started = std::time::Instant::now();
        let results: Vec<(ReportCapture, Option<Timings>)> = self
            .dataset
            .dataset
            .captures
            .par_iter()
            .map(|c| {
                let r = self.measure_one(c, &options.measure);
                progress(&r.0);
                r
            })
            .collect();
        let total_s = started.elapsed().as_secs_f64();
        let mut timing = Timing { total_s, threads: rayon::current_num_threads(), ..Timing::default() };
        let n = results.len().max(1);
        timing.per_capture_ms = 1000.0 * total_s / n as f64;
        let mut measure_ms: Vec<f64> = Vec::new();
        let mut decode_ms: Vec<f64> = Vec::new();
        let mut captures = Vec::with_capacity(results.len());
        for (c, t) in results {
            if let Some(t) = t {
                measure_ms.push(t.total_ms);
                decode_ms.push(t.decode_ms);
                timing.captures.insert(c.id.clone(), t);
            }
            captures.push(c);
        }
        timing.median_measure_ms = crate::numeric::median(&mut measure_ms);
        timing.median_decode_ms = crate::numeric::median(&mut decode_ms);
        let mut summary = summarise(&captures);
        if let Some(tolerance) = options.gauge_study {
            self.add_gauge_studies(&mut summary, &captures, tolerance);
        }
        Report { dataset: self.dataset.dataset.name.clone(), method: options.measure.method, captures, summary, timing }
    }

    /// Puts the type-1 gauge study into each feature's table: its captures measured with
    /// truth, each against the truth of its entry in `dataset.json`.
    fn add_gauge_studies(&self, summary: &mut Summary, captures: &[ReportCapture], tolerance: GaugeTolerance) {
        let truths: HashMap<&str, &Truth> =
            self.dataset.dataset.captures.iter().filter_map(|c| c.truth.as_ref().map(|t| (c.id.as_str(), t))).collect();
        for (feature, table) in &mut summary.features {
            let counted: Vec<(&ReportCapture, &Truth)> = captures
                .iter()
                .filter(|c| &c.feature == feature && c.outcome.ok)
                .filter_map(|c| truths.get(c.id.as_str()).map(|t| (c, *t)))
                .collect();
            let (studies, notes) = feature_gauge_study(&counted, tolerance);
            table.gauge_study = Some(studies);
            table.gauge_study_notes = (!notes.is_empty()).then_some(notes);
        }
    }
}

/// The tables of a list of captures (without gauge studies).
pub fn summarise(captures: &[ReportCapture]) -> Summary {
    let mut features: BTreeMap<String, Vec<&ReportCapture>> = BTreeMap::new();
    for c in captures {
        features.entry(c.feature.clone()).or_default().push(c);
    }
    Summary {
        all: table(&captures.iter().collect::<Vec<_>>()),
        features: features.into_iter().map(|(k, v)| (k, table(&v))).collect(),
    }
}

fn table(captures: &[&ReportCapture]) -> Table {
    let ok: Vec<&&ReportCapture> = captures.iter().filter(|c| c.outcome.ok).collect();
    let pick = |f: &dyn Fn(&ReportCapture) -> Option<f64>| -> Vec<f64> { ok.iter().filter_map(|c| f(c)).collect() };
    let axes = |f: &dyn Fn(&ReportCapture) -> Option<[f64; 3]>, d: &dyn Fn(&ReportCapture) -> Option<f64>| Axes {
        x: Spread::of(&pick(&|c| f(c).map(|v| v[0]))),
        y: Spread::of(&pick(&|c| f(c).map(|v| v[1]))),
        z: Spread::of(&pick(&|c| f(c).map(|v| v[2]))),
        diameter: Spread::of(&pick(d)),
    };
    let measured = axes(&|c| c.outcome.center_mm, &|c| c.outcome.diameter_mm);
    let with_truth = captures.iter().any(|c| c.error_mm.is_some());
    let error = with_truth.then(|| {
        let e3: Vec<f64> = pick(&|c| c.center_error_um());
        ErrorTable {
            axes: axes(&|c| c.error_mm, &|c| c.diameter_error_mm),
            center_3d_um: (!e3.is_empty()).then(|| Center3d {
                rms: (e3.iter().map(|e| e * e).sum::<f64>() / e3.len() as f64).sqrt(),
                max: e3.iter().copied().fold(0.0, f64::max),
            }),
        }
    });
    Table { n: captures.len(), n_ok: ok.len(), measured, error, gauge_study: None, gauge_study_notes: None }
}

/// The tables as text, as the paper prints them (µm for the errors).
pub fn format_tables(report: &Report) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let row = |out: &mut String, name: &str, s: &Option<Spread>, scale: f64, unit: &str| match s {
        Some(s) => {
            let std = s.std.map(|v| format!("{:10.4}", v * scale)).unwrap_or_else(|| format!("{:>10}", "-"));
            let _ = writeln!(
                out,
                "    {name:<9} {:12.4} {:12.4} {:10.4} {std}  {unit}",
                s.max * scale,
                s.min * scale,
                s.range * scale
            );
        }
        None => {
            let _ = writeln!(out, "    {name:<9} {:>12}", "-");
        }
    };
    let section = |out: &mut String, title: &str, t: &Table| {
        let _ = writeln!(out, "{title}: {} captures, {} measured", t.n, t.n_ok);
        let _ = writeln!(out, "  measured     {:>12} {:>12} {:>10} {:>10}", "max", "min", "range", "std");
        row(out, "X", &t.measured.x, 1.0, "mm");
        row(out, "Y", &t.measured.y, 1.0, "mm");
        row(out, "Z", &t.measured.z, 1.0, "mm");
        row(out, "diameter", &t.measured.diameter, 1.0, "mm");
        if let Some(e) = &t.error {
            let _ = writeln!(out, "  error        {:>12} {:>12} {:>10} {:>10}", "max", "min", "range", "std");
            row(out, "X", &e.axes.x, 1000.0, "um");
            row(out, "Y", &e.axes.y, 1000.0, "um");
            row(out, "Z", &e.axes.z, 1000.0, "um");
            row(out, "diameter", &e.axes.diameter, 1000.0, "um");
            if let Some(c) = e.center_3d_um {
                let _ = writeln!(out, "    3D centre error: RMS {:.2} um, max {:.2} um", c.rms, c.max);
            }
        }
        format_gauge_study(out, t);
    };
    for (name, t) in &report.summary.features {
        section(&mut out, &format!("feature {name}"), t);
    }
    section(&mut out, "all", &report.summary.all);
    format_error_over_uncertainty(&mut out, &report.captures);
    for c in report.captures.iter().filter(|c| !c.outcome.ok) {
        let _ = writeln!(out, "not measured: {}: {}", c.id, c.outcome.error.as_deref().unwrap_or(""));
    }
    out
}

/// One line: the RMS of the errors over their stated uncertainties, and how many lie within
/// 3σ (for the in-plane error, its length within 3 √2 σ); nothing without truth.
fn format_error_over_uncertainty(out: &mut String, captures: &[ReportCapture]) {
    use std::fmt::Write;
    let z: Vec<&ErrorOverUncertainty> = captures.iter().filter_map(|c| c.error_over_uncertainty.as_ref()).collect();
    if z.is_empty() {
        return;
    }
    let rms = |f: &dyn Fn(&ErrorOverUncertainty) -> f64| crate::numeric::rms(z.iter().map(|e| f(e)));
    let within =
        z.iter().filter(|e| e.center_inplane.max(e.center_along_normal.abs()).max(e.diameter.abs()) <= 3.0).count();
    let _ = writeln!(
        out,
        "error over uncertainty (k = 1): RMS in-plane {:.2}, along the normal {:.2}, diameter {:.2}; all three within 3 sigma: {within} of {}",
        rms(&|e| e.center_inplane),
        rms(&|e| e.center_along_normal),
        rms(&|e| e.diameter),
        z.len()
    );
}

/// The gauge-study rows of a table that has a study: per quantity the study (reference and mean
/// in mm, bias and s in µm) or why there is none, and a warning below
/// `spc::gauge::RECOMMENDED_N` measurements.
fn format_gauge_study(out: &mut String, t: &Table) {
    use std::fmt::Write;
    let Some(studies) = &t.gauge_study else { return };
    let studied: Vec<&GaugeStudyJson> = Quantity::ALL.iter().filter_map(|q| studies.get(*q)).collect();
    let tolerance = studied.first().map(|g| format!(", T = {:.4} mm", g.tolerance_mm)).unwrap_or_default();
    let _ = writeln!(out, "  gauge study, type 1{tolerance} (capable when Cg and Cgk are at least {CAPABLE})");
    let _ = writeln!(
        out,
        "    {:<9} {:>4} {:>12} {:>12} {:>9} {:>7} {:>8} {:>9} {:>9}  capable",
        "", "n", "reference mm", "mean mm", "bias um", "p", "s um", "Cg", "Cgk"
    );
    for q in Quantity::ALL {
        let label = q.label();
        if let Some(g) = studies.get(q) {
            let _ = writeln!(
                out,
                "    {label:<9} {:>4} {:>12.4} {:>12.4} {:>9.4} {:>7.4} {:>8.4} {:>9.2} {:>9.2}  {}",
                g.n,
                g.reference_mm,
                g.mean_mm,
                1000.0 * g.bias_mm,
                g.bias_p_value,
                1000.0 * g.s_mm,
                g.cg,
                g.cgk,
                if g.capable { "yes" } else { "no" }
            );
        } else if let Some(note) = t.gauge_study_notes.as_ref().and_then(|n| n.get(q)) {
            let _ = writeln!(out, "    {label:<9} no study: {note}");
        }
    }
    if let Some(n) = studied.iter().map(|g| g.n).min().filter(|n| *n < RECOMMENDED_N) {
        let _ = writeln!(
            out,
            "  warning: the gauge study has {n} measurements, fewer than the {RECOMMENDED_N} a type-1 study asks for"
        );
    }
}

/// A self-contained HTML page (no external resources) with the tables and two plots: the
/// 3D centre error per capture, and per feature the measured centres against the truth in
/// the surface plane (µm).
// Long: an HTML template, written top to bottom as the page reads.
pub fn render_html(report: &Report, truths: &BTreeMap<String, crate::dataset::Truth>) -> String {
    use std::fmt::Write;
    let esc = |s: &str| s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;");
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>holesight replay: {0}</title><style>\
body{{font-family:sans-serif;margin:2em;color:#222}}pre{{background:#f6f6f6;padding:1em}}\
table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:2px 8px;text-align:right}}\
.bad{{color:#b00}}</style></head><body><h1>Replay of {0}</h1><p>method {1}; {2} captures, {3} measured; {4:.1} ms per capture</p>",
        esc(&report.dataset),
        report.method.name(),
        report.summary.all.n,
        report.summary.all.n_ok,
        report.timing.per_capture_ms
    );
    let _ = write!(h, "<h2>Tables</h2><pre>{}</pre>", esc(&format_tables(report)));
    // Plot 1: 3D centre error per capture.
    let errors: Vec<(String, String, Option<f64>)> =
        report.captures.iter().map(|c| (c.id.clone(), c.feature.clone(), c.center_error_um())).collect();
    let features: Vec<&String> = report.summary.features.keys().collect();
    let colour = |f: &str| {
        const PALETTE: [&str; 8] =
            ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf"];
        PALETTE[features.iter().position(|x| x.as_str() == f).unwrap_or(0) % PALETTE.len()]
    };
    let max_e = errors.iter().filter_map(|e| e.2).fold(0.1, f64::max) * 1.1;
    let (w, ht, pad) = (900.0, 260.0, 40.0);
    let _ = write!(
        h,
        "<h2>3D centre error per capture (µm)</h2><svg width=\"{w}\" height=\"{ht}\" viewBox=\"0 0 {w} {ht}\">"
    );
    let _ = write!(h, "<line x1=\"{pad}\" y1=\"{0}\" x2=\"{1}\" y2=\"{0}\" stroke=\"#888\"/>", ht - pad, w - 10.0);
    let _ = write!(
        h,
        "<text x=\"2\" y=\"{}\" font-size=\"11\">{max_e:.2}</text><text x=\"2\" y=\"{}\" font-size=\"11\">0</text>",
        pad,
        ht - pad
    );
    let step = (w - pad - 20.0) / errors.len().max(1) as f64;
    for (i, (id, feature, e)) in errors.iter().enumerate() {
        let x = pad + step * (i as f64 + 0.5);
        match e {
            Some(e) => {
                let y = ht - pad - (ht - 2.0 * pad) * e / max_e;
                let _ = write!(
                    h,
                    "<circle cx=\"{x:.1}\" cy=\"{y:.1}\" r=\"4\" fill=\"{}\"><title>{}: {e:.2} µm</title></circle>",
                    colour(feature),
                    esc(id)
                );
            }
            None => {
                let _ = write!(
                    h,
                    "<text x=\"{x:.1}\" y=\"{}\" font-size=\"12\" fill=\"#b00\">×<title>{}: not measured</title></text>",
                    ht - pad - 4.0,
                    esc(id)
                );
            }
        }
    }
    h.push_str("</svg>");
    // Plot 2: per feature, measured centres against truth in the surface plane.
    h.push_str("<h2>Measured centres against truth, in the surface plane (µm)</h2>");
    for feature in &features {
        let Some(truth) = truths.get(feature.as_str()) else { continue };
        let n = nalgebra::Vector3::from(truth.normal).normalize();
        let helper = if n.x.abs() < 0.9 { nalgebra::Vector3::x() } else { nalgebra::Vector3::y() };
        let e1 = (helper - n * n.dot(&helper)).normalize();
        let e2 = n.cross(&e1);
        let points: Vec<(f64, f64, &str)> = report
            .captures
            .iter()
            .filter(|c| &&c.feature == feature)
            .filter_map(|c| {
                c.error_mm.map(|e| {
                    let v = nalgebra::Vector3::from(e) * 1000.0;
                    (v.dot(&e1), v.dot(&e2), c.id.as_str())
                })
            })
            .collect();
        let reach = points.iter().map(|p| p.0.abs().max(p.1.abs())).fold(0.05, f64::max) * 1.3;
        let s = 220.0;
        let map = |v: f64| s / 2.0 + v / reach * (s / 2.0 - 10.0);
        let _ = write!(
            h,
            "<figure style=\"display:inline-block\"><svg width=\"{s}\" height=\"{s}\"><rect width=\"{s}\" height=\"{s}\" fill=\"#fafafa\" stroke=\"#ccc\"/>"
        );
        let _ = write!(
            h,
            "<line x1=\"{0}\" y1=\"0\" x2=\"{0}\" y2=\"{s}\" stroke=\"#ddd\"/><line x1=\"0\" y1=\"{0}\" x2=\"{s}\" y2=\"{0}\" stroke=\"#ddd\"/>",
            s / 2.0
        );
        let _ = write!(
            h,
            "<circle cx=\"{0}\" cy=\"{0}\" r=\"5\" fill=\"none\" stroke=\"#000\"><title>truth</title></circle>",
            s / 2.0
        );
        for (x, y, id) in &points {
            let _ = write!(
                h,
                "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"3\" fill=\"{}\"><title>{}: ({x:.2}, {y:.2}) µm</title></circle>",
                map(*x),
                map(-*y),
                colour(feature),
                esc(id)
            );
        }
        let _ = write!(h, "</svg><figcaption>{} (±{reach:.2} µm)</figcaption></figure>", esc(feature));
    }
    h.push_str("<h2>Captures</h2><table><tr><th>id</th><th>feature</th><th>ok</th><th>centre mm</th><th>diameter mm</th><th>error µm</th><th>reason</th></tr>");
    for c in &report.captures {
        let centre = c.outcome.center_mm.map(|v| format!("{:.4}, {:.4}, {:.4}", v[0], v[1], v[2])).unwrap_or_default();
        let d = c.outcome.diameter_mm.map(|d| format!("{d:.4}")).unwrap_or_default();
        let e = c.center_error_um().map(|e| format!("{e:.2}")).unwrap_or_default();
        let class = if c.outcome.ok { "" } else { " class=\"bad\"" };
        let _ = write!(
            h,
            "<tr{class}><td>{}</td><td>{}</td><td>{}</td><td>{centre}</td><td>{d}</td><td>{e}</td><td>{}</td></tr>",
            esc(&c.id),
            esc(&c.feature),
            c.outcome.ok,
            esc(c.outcome.error.as_deref().unwrap_or(""))
        );
    }
    h.push_str("</table></body></html>\n");
    h
}
