//! The application layer: what a front end (the HTTP API, the command line, a later PLC
//! protocol or the web pages) asks of holesight, in domain terms. [`Inspector::submit`] is
//! the one inspection path: validation, idempotency on (cell, request_id), the bounded
//! measurement pool, decoding and measuring, the image files, judging, and the stored record
//! with its body. Front ends keep to parsing their protocol and mapping [`InspectError`].

pub mod alignment;
pub mod body;
pub mod copy;
pub mod export;
mod inflight;
pub mod process;
pub mod request;
pub mod spc_text;
pub mod statements;

pub use body::InspectionBody;
pub use process::{FeatureSpc, SpcQuery};
pub use request::{InspectionRequest, Meta, ValidRequest};

use crate::calib::SensorCalibration;
use crate::inspect::{Check, Deviations, Verdict, deviations, judge_feature};
use crate::measure::record::{Captured, HoleInBase, decode_capture, measure_decoded};
use crate::measure::{ErrorKind, MeasureError, MeasureOptions, Method, QualityGates, Stage};
use crate::plan::{Feature, FeaturePlan};
use crate::robot::{Robot, RobotFrames};
use crate::store::{
    self, BaselineRange, Filter, IdRange, Images, InspectionRecord, InspectionStore, Measured, Numbers, StoreError,
    StoredBaseline, StoredInspection, TimeWindow, VerdictCounts,
};
use crate::time::UtcTime;
use bytes::Bytes;
use std::collections::{BTreeMap, BTreeSet};
use std::num::NonZeroUsize;
use std::sync::Arc;
use std::time::Duration;

/// The software version written into every record.
pub const SOFTWARE_VERSION: &str = concat!("holesight ", env!("CARGO_PKG_VERSION"));

/// Why a request was refused before anything was stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BadRequestKind {
    /// The transport's envelope (e.g. multipart) is malformed.
    Multipart,
    /// A part is missing.
    MissingPart,
    /// A part the request does not have.
    UnknownPart,
    /// A part is given twice.
    DuplicatePart,
    /// The meta JSON is malformed or invalid.
    BadJson,
    /// An image is not a decodable PNG or TIFF, or its size is not the sensor's.
    ImageDecode,
    /// An image declares more pixels than allowed.
    ImageTooLarge,
    /// The feature is not in the plan.
    UnknownFeature,
    /// The robot pose is not usable.
    BadPose,
    /// A query parameter is invalid.
    BadQuery,
}

impl BadRequestKind {
    /// The stable name (`kind` in problem documents).
    pub fn name(self) -> &'static str {
        match self {
            BadRequestKind::Multipart => "multipart",
            BadRequestKind::MissingPart => "missing_part",
            BadRequestKind::UnknownPart => "unknown_part",
            BadRequestKind::DuplicatePart => "duplicate_part",
            BadRequestKind::BadJson => "bad_json",
            BadRequestKind::ImageDecode => "image_decode",
            BadRequestKind::ImageTooLarge => "image_too_large",
            BadRequestKind::UnknownFeature => "unknown_feature",
            BadRequestKind::BadPose => "bad_pose",
            BadRequestKind::BadQuery => "bad_query",
        }
    }
}

/// What can go wrong with a request to the application.
#[derive(Debug, thiserror::Error)]
pub enum InspectError {
    /// The request is invalid; nothing was stored.
    #[error("{detail}")]
    BadRequest {
        /// What kind of problem.
        kind: BadRequestKind,
        /// What was wrong, naming the part and value.
        detail: String,
    },
    /// No such inspection, feature or image.
    #[error("{0}")]
    NotFound(String),
    /// The request key was used for other content.
    #[error("{0}")]
    Conflict(String),
    /// Every measurement worker is busy.
    #[error("all {workers} measurement workers are busy; retry shortly")]
    Busy {
        /// How many there are.
        workers: usize,
    },
    /// The request took longer than allowed; no row was stored (image files already written
    /// are removed by the start-up sweep or the retention).
    #[error("the request took longer than {} s", .after.as_secs_f64())]
    Timeout {
        /// The limit.
        after: Duration,
    },
    /// The storage cannot take the request now (a full disk, a folder not writable, the
    /// database locked by another process); nothing of the request was stored, and a retry
    /// after the fault has passed succeeds.
    #[error("storage unavailable, nothing was stored; retry later: {0}")]
    Unavailable(String),
    /// The history or the image files failed otherwise; details for the log.
    #[error("storage: {0}")]
    Storage(StoreError),
    /// Anything else; details for the log.
    #[error("{0}")]
    Internal(String),
}

impl From<StoreError> for InspectError {
    fn from(e: StoreError) -> Self {
        if e.is_resource_fault() { Self::Unavailable(e.to_string()) } else { Self::Storage(e) }
    }
}

impl InspectError {
    /// A bad request.
    pub fn bad(kind: BadRequestKind, detail: impl Into<String>) -> Self {
        Self::BadRequest { kind, detail: detail.into() }
    }
}

/// The outcome of a submitted inspection.
#[derive(Debug, Clone, PartialEq)]
pub struct Inspection {
    /// Its id.
    pub id: i64,
    /// Pass, fail, or error (stored, but not measured).
    pub verdict: Verdict,
    /// The body as stored (JSON of [`InspectionBody`]); a retry gets the same bytes.
    pub body_json: String,
    /// True when this is the answer to an earlier request with the same key and content.
    pub replayed: bool,
}

/// A capture ready to measure, as handed to a [`CaptureMeasurer`].
pub struct MeasureJob<'a> {
    /// The calibration.
    pub calib: &'a SensorCalibration,
    /// The robot's frames at the capture.
    pub frames: &'a RobotFrames,
    /// The laser image file.
    pub laser: &'a [u8],
    /// The LED image file.
    pub led: &'a [u8],
    /// The measurement options.
    pub options: &'a MeasureOptions,
    /// Largest image, pixels (checked before decoding).
    pub max_pixels: u64,
    /// To be called once both images decoded: the request's images are then stored while
    /// the measurement runs. A measurer that does not call it gets them stored after it.
    pub on_decoded: &'a (dyn Fn() + Sync),
}

/// Decodes and measures a capture on a blocking thread. The seam between the application
/// and the measurement, so that tests can hold a measurement in flight.
pub trait CaptureMeasurer: Send + Sync {
    /// Decodes both images and measures.
    ///
    /// # Errors
    /// A [`MeasureError`]; `Stage::Decode` errors are the request's fault.
    fn measure(&self, job: &MeasureJob<'_>) -> Result<Captured, MeasureError>;
}

/// The measurement pipeline of [`crate::measure`].
pub struct Pipeline;

impl CaptureMeasurer for Pipeline {
    fn measure(&self, job: &MeasureJob<'_>) -> Result<Captured, MeasureError> {
        let decoded = decode_capture(job.laser, job.led, job.max_pixels)?;
        // Only a capture that can be measured has its images stored early: sizes first.
        decoded.check_size(&job.calib.camera)?;
        (job.on_decoded)();
        measure_decoded(job.calib, Some(job.frames), decoded, job.options)
    }
}

/// Limits of the inspector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Measurements at once; more are refused as [`InspectError::Busy`].
    pub workers: NonZeroUsize,
    /// Time limit of one request.
    pub request_timeout: Duration,
    /// Largest image, pixels (checked before decoding).
    pub max_image_pixels: u64,
}

/// What an inspector is made of.
pub struct InspectorParts {
    /// The sensor calibration.
    pub calib: SensorCalibration,
    /// The robot.
    pub robot: Robot,
    /// The feature plan.
    pub plan: FeaturePlan,
    /// Hash of the calibration files (sensor and URDF), stored with every inspection.
    pub calibration_hash: String,
    /// The history.
    pub store: Arc<dyn InspectionStore>,
    /// Where the images are (a folder, or the PostgreSQL database).
    pub images: Images,
    /// Limits.
    pub limits: Limits,
    /// Quality gates of the measurement.
    pub gates: QualityGates,
}

/// The application: inspections, their history and their images.
pub struct Inspector {
    parts: InspectorParts,
    measurer: Arc<dyn CaptureMeasurer>,
    pool: Arc<tokio::sync::Semaphore>,
    /// Decodes and measurements computing at once: one per core (at most `workers`), taken in
    /// the order asked (see [`Inspector::measure`]).
    cores: Arc<tokio::sync::Semaphore>,
    /// Requests admitted at once (see [`Inspector::admit`]).
    admission: Arc<tokio::sync::Semaphore>,
    inflight: inflight::Inflight,
    /// The last resource fault of the storage, until an inspection is stored again.
    storage_fault: std::sync::Mutex<Option<(std::time::Instant, String)>>,
}

/// Inspection requests admitted per measurement worker: the bodies being received, measured
/// or stored at once. Two, so that the next captures upload while the workers measure; a
/// request beyond is refused before its body is buffered, which bounds the memory of bodies
/// under any overload to `2 × workers × max_body`.
pub const ADMITTED_PER_WORKER: usize = 2;

/// How long after a resource fault of the storage the service says it is not ready (unless
/// an inspection is stored meanwhile): as long as the `Retry-After` of the 503 it answered.
pub const STORAGE_FAULT_HOLD: Duration = Duration::from_secs(5);

/// Which image of an inspection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageKind {
    /// The laser image as received.
    Laser,
    /// The LED image as received.
    Led,
    /// What was measured drawn over both (PNG).
    Overlay,
}

/// Runs blocking work (files, decoding, measuring) off the async runtime.
async fn blocking<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> Result<T, InspectError> {
    tokio::task::spawn_blocking(f).await.map_err(|e| InspectError::Internal(format!("blocking task: {e}")))
}

impl Inspector {
    /// An inspector measuring with the pipeline.
    pub fn new(parts: InspectorParts) -> Self {
        Self::with_measurer(parts, Arc::new(Pipeline))
    }

    /// An inspector measuring with another measurer (tests).
    pub fn with_measurer(parts: InspectorParts, measurer: Arc<dyn CaptureMeasurer>) -> Self {
        let pool = Arc::new(tokio::sync::Semaphore::new(parts.limits.workers.get()));
        let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
        let cores = Arc::new(tokio::sync::Semaphore::new(cores.min(parts.limits.workers.get())));
        let admission = Arc::new(tokio::sync::Semaphore::new(ADMITTED_PER_WORKER * parts.limits.workers.get()));
        let (inflight, storage_fault) = (inflight::Inflight::default(), Default::default());
        Self { parts, measurer, pool, cores, admission, inflight, storage_fault }
    }

    /// Admits one inspection request, before its body is read: held until its answer is made.
    ///
    /// # Errors
    /// [`InspectError::Busy`] when [`ADMITTED_PER_WORKER`] × workers requests are admitted.
    pub fn admit(&self) -> Result<tokio::sync::OwnedSemaphorePermit, InspectError> {
        Arc::clone(&self.admission)
            .try_acquire_owned()
            .map_err(|_| InspectError::Busy { workers: self.parts.limits.workers.get() })
    }

    /// Inspection requests admitted now (see [`Inspector::admit`]).
    pub fn admitted(&self) -> usize {
        ADMITTED_PER_WORKER * self.parts.limits.workers.get() - self.admission.available_permits()
    }

    /// The time limit of one request (the front end's body reading has it too).
    pub fn request_timeout(&self) -> Duration {
        self.parts.limits.request_timeout
    }

    /// The feature plan.
    pub fn plan(&self) -> &FeaturePlan {
        &self.parts.plan
    }

    /// Requests in flight (keys held for idempotency); 0 when idle.
    pub fn in_flight(&self) -> usize {
        self.inflight.len()
    }

    /// `Ok` when the history answers, the image folder takes a probe file, and no inspection
    /// failed to be stored for a resource fault in the last [`STORAGE_FAULT_HOLD`].
    ///
    /// # Errors
    /// [`InspectError::Unavailable`] naming what is not ready.
    pub async fn ready(&self) -> Result<(), InspectError> {
        let unavailable = |what: String| InspectError::Unavailable(what);
        self.parts.store.ready().await.map_err(|e| unavailable(e.to_string()))?;
        let images = &self.parts.images;
        images.probe().await.map_err(|e| unavailable(format!("{}: {e}", images.describe())))?;
        let fault = self.storage_fault.lock().map_err(|_| InspectError::Internal("fault state poisoned".into()))?;
        match fault.as_ref() {
            Some((at, what)) if at.elapsed() < STORAGE_FAULT_HOLD => Err(unavailable(format!(
                "{:.1} s ago an inspection could not be stored: {what}",
                at.elapsed().as_secs_f64()
            ))),
            _ => Ok(()),
        }
    }

    /// Keeps the last resource fault of the storage for [`Inspector::ready`]; a stored
    /// inspection clears it.
    fn note_storage(&self, outcome: &Result<Inspection, InspectError>) {
        let Ok(mut fault) = self.storage_fault.lock() else { return };
        match outcome {
            // A replayed answer wrote nothing: it says nothing of the storage.
            Ok(i) if !i.replayed => *fault = None,
            Ok(_) => {}
            Err(InspectError::Unavailable(what)) => *fault = Some((std::time::Instant::now(), what.clone())),
            Err(_) => {}
        }
    }

    /// Measures, judges and stores one inspection, within the request time limit. A retry
    /// with the same key and content answers the stored original; a duplicate arriving while
    /// the first is in flight waits for it.
    ///
    /// # Errors
    /// [`InspectError::BadRequest`] (nothing stored), `Conflict`, `Busy`, `Timeout`, `Storage`.
    pub async fn submit(&self, request: InspectionRequest) -> Result<Inspection, InspectError> {
        let after = self.parts.limits.request_timeout;
        let outcome =
            tokio::time::timeout(after, self.submit_now(request)).await.unwrap_or(Err(InspectError::Timeout { after }));
        let (outcome, part) = match outcome {
            Ok((inspection, part)) => (Ok(inspection), part),
            Err(e) => (Err(e), None),
        };
        self.note_storage(&outcome);
        match (outcome, part) {
            // After the inspection is stored and outside its time limit: a failure to align
            // never turns a stored inspection into an error.
            (Ok(inspection), Some((part, serial))) => Ok(self.with_part(&part, &serial, inspection).await),
            (outcome, _) => outcome,
        }
    }

    /// The part and part serial of a request for a hole of a part.
    fn part_of(&self, valid: &ValidRequest) -> Option<(String, String)> {
        let part = self.parts.plan.part_of(&valid.feature)?;
        Some((part.id.clone(), valid.meta.part_serial.clone()?))
    }

    async fn submit_now(
        &self,
        request: InspectionRequest,
    ) -> Result<(Inspection, Option<(String, String)>), InspectError> {
        let valid = ValidRequest::new(&request, &self.parts.plan, &self.parts.robot)?;
        // Dropped on every way out, a timeout included: the key is then free again.
        let _key = self.inflight.enter(valid.key.clone()).await;
        if let Some(existing) = self.parts.store.by_key(&valid.key).await? {
            return Ok((answer_again(existing, &valid)?, self.part_of(&valid)));
        }
        let permit = Arc::clone(&self.pool)
            .try_acquire_owned()
            .map_err(|_| InspectError::Busy { workers: self.parts.limits.workers.get() })?;
        let options = self.options_for(&valid.feature, &valid.frames);
        // The images are stored (each file fsynced) while the measurement runs, once both
        // decoded: an undecodable request stores nothing.
        let (decoded_tx, decoded_rx) = tokio::sync::oneshot::channel();
        let (measured, stored_early) = tokio::join!(
            self.measure(permit, (&request.laser, &request.led), &valid.frames, options, decoded_tx),
            async {
                match decoded_rx.await {
                    Ok(()) => Some(self.put_images(&request, &valid).await),
                    Err(_) => None,
                }
            }
        );
        let measured = measured?;
        match stored_early {
            Some(stored) => stored?,
            None => self.put_images(&request, &valid).await?,
        }
        let judged = Judged::new(&valid.feature, &valid.frames, &measured);
        let record = self.record(&valid, &judged);
        let body = InspectionBody::new(&record, &measured, &judged);
        let render = |id: i64| body.to_json(id);
        match self.parts.store.insert(&record, &render).await {
            Ok(stored) => {
                tracing::info!(
                    cell = %valid.key.cell, request_id = %valid.key.request_id, feature = %valid.feature.id,
                    verdict = record.verdict.name(), id = stored.id, "inspection stored"
                );
                let inspection = Inspection {
                    id: stored.id,
                    verdict: record.verdict,
                    body_json: stored.response_json,
                    replayed: false,
                };
                Ok((inspection, self.part_of(&valid)))
            }
            // Another instance on the same database stored this key meanwhile.
            Err(StoreError::Conflict) => match self.parts.store.by_key(&valid.key).await? {
                Some(existing) => Ok((answer_again(existing, &valid)?, self.part_of(&valid))),
                None => Err(InspectError::Internal("conflict on a request key that is not stored".into())),
            },
            Err(e) => Err(e.into()),
        }
    }

    /// A stored inspection of a part's hole with its part serial's alignment: the alignment
    /// is brought up to date (a datum just measured aligns the part, and every aligned hole's
    /// inspection of it is judged in the aligned frame) and the answer carries it. A storage
    /// failure here is logged and the inspection answered as stored (the next inspection of
    /// the part serial aligns it).
    async fn with_part(&self, part: &str, serial: &str, mut inspection: Inspection) -> Inspection {
        let (plan, store) = (&self.parts.plan, self.parts.store.as_ref());
        let Some(part) = plan.part(part) else { return inspection };
        let aligned = async {
            let view = alignment::align_part(store, plan, part, serial, true).await?;
            Ok::<_, StoreError>((view, store.aligned_of(&[inspection.id], true).await?.pop()))
        };
        match aligned.await {
            Ok((view, aligned)) => {
                inspection.body_json = alignment::served_body(&inspection.body_json, Some(&view), aligned.as_ref());
            }
            Err(e) => tracing::warn!(part = %part.id, serial, error = %e, "the part serial could not be aligned"),
        }
        inspection
    }

    /// The bodies of stored inspections as served: with their part's alignment and aligned
    /// judgement where they have one (see [`alignment::served_bodies`]).
    ///
    /// # Errors
    /// Storage errors.
    pub async fn served(&self, rows: &[StoredInspection]) -> Result<Vec<String>, InspectError> {
        Ok(alignment::served_bodies(self.parts.store.as_ref(), &self.parts.plan, rows).await?)
    }

    /// Per inspection of `rows`, its newest judgement in its part's aligned frame.
    ///
    /// # Errors
    /// Storage errors.
    pub async fn aligned(
        &self,
        rows: &[StoredInspection],
    ) -> Result<BTreeMap<i64, store::StoredAligned>, InspectError> {
        let ids: Vec<i64> = rows.iter().map(|r| r.id).collect();
        Ok(store::by_inspection(self.parts.store.aligned_of(&ids, false).await?))
    }

    /// The alignment of a part serial for each part of the plan (or the one named), computed
    /// from the stored datum inspections (nothing is stored).
    ///
    /// # Errors
    /// [`InspectError::NotFound`] for a part not in the plan; storage errors.
    pub async fn alignments(
        &self,
        part_serial: &str,
        part: Option<&str>,
    ) -> Result<Vec<alignment::AlignmentView>, InspectError> {
        let plan = &self.parts.plan;
        let parts: Vec<&crate::plan::Part> = match part {
            Some(p) => vec![plan.part(p).ok_or_else(|| InspectError::NotFound(format!("no part {p:?} in the plan")))?],
            None => plan.parts.iter().collect(),
        };
        let mut out = Vec::new();
        for p in parts {
            out.push(alignment::align_part(self.parts.store.as_ref(), plan, p, part_serial, false).await?);
        }
        Ok(out)
    }

    /// The measurement options for a feature seen from a pose: where the hole is expected in
    /// the image, its nominal diameter, the gates.
    fn options_for(&self, feature: &Feature, frames: &RobotFrames) -> MeasureOptions {
        let center_in_sensor = frames.base_from_sensor.inverse() * feature.center_in_base();
        MeasureOptions {
            expected_px: self.parts.calib.camera.project(&center_in_sensor),
            nominal_diameter_mm: Some(feature.diameter_mm),
            gates: self.parts.gates,
            ..MeasureOptions::default()
        }
    }

    /// Decodes and measures on a blocking thread, holding the pool permit until done (also
    /// when the request timed out meanwhile), and says on `decoded` when both images decoded.
    /// A decode failure is the request's fault.
    ///
    /// The workers' measurements compute one per core at once, the others waiting their turn
    /// in order (a fair semaphore): more measurements than cores at once would each take as
    /// much longer, and their answers would come in a random order, which lengthens the slowest
    /// answers (the p99) without answering more.
    async fn measure(
        &self,
        permit: tokio::sync::OwnedSemaphorePermit,
        (laser, led): (&Bytes, &Bytes),
        frames: &RobotFrames,
        options: MeasureOptions,
        decoded: tokio::sync::oneshot::Sender<()>,
    ) -> Result<Result<Captured, MeasureError>, InspectError> {
        let (measurer, calib, frames) = (Arc::clone(&self.measurer), self.parts.calib.clone(), *frames);
        let (laser, led, max_pixels) = (laser.clone(), led.clone(), self.parts.limits.max_image_pixels);
        let core = Arc::clone(&self.cores)
            .acquire_owned()
            .await
            .map_err(|_| InspectError::Internal("the measurement cores' semaphore is closed".into()))?;
        let result = blocking(move || {
            let (_permit, _core) = (permit, core);
            let decoded = std::sync::Mutex::new(Some(decoded));
            let on_decoded = || {
                if let Some(tx) = decoded.lock().ok().and_then(|mut d| d.take()) {
                    let _ = tx.send(());
                }
            };
            let job = MeasureJob {
                calib: &calib,
                frames: &frames,
                laser: &laser,
                led: &led,
                options: &options,
                max_pixels,
                on_decoded: &on_decoded,
            };
            measurer.measure(&job)
        })
        .await?;
        match result {
            Err(e) if e.stage == Stage::Decode => {
                let kind = if e.kind == ErrorKind::ImageTooLarge {
                    BadRequestKind::ImageTooLarge
                } else {
                    BadRequestKind::ImageDecode
                };
                Err(InspectError::bad(kind, e.message))
            }
            other => Ok(other),
        }
    }

    /// Both images, durably, before their row.
    async fn put_images(&self, request: &InspectionRequest, valid: &ValidRequest) -> Result<(), InspectError> {
        let files =
            vec![(valid.laser_sha256.clone(), request.laser.clone()), (valid.led_sha256.clone(), request.led.clone())];
        Ok(self.parts.images.put_all(files).await?)
    }

    fn record(&self, valid: &ValidRequest, judged: &Judged) -> InspectionRecord {
        InspectionRecord {
            key: valid.key.clone(),
            content_hash: valid.content_hash.clone(),
            created_at: UtcTime::now(),
            feature: valid.feature.id.clone(),
            part_serial: valid.meta.part_serial.clone(),
            verdict: judged.verdict,
            meta_json: valid.meta_json.clone(),
            calibration_hash: self.parts.calibration_hash.clone(),
            tolerances: valid.feature.tolerance.clone(),
            method: Method::default(),
            software_version: SOFTWARE_VERSION.into(),
            laser_sha256: valid.laser_sha256.clone(),
            led_sha256: valid.led_sha256.clone(),
            numbers: judged.numbers,
        }
    }

    /// One stored inspection.
    ///
    /// # Errors
    /// [`InspectError::NotFound`], storage errors.
    pub async fn inspection(&self, id: i64) -> Result<StoredInspection, InspectError> {
        self.parts.store.get(id).await?.ok_or_else(|| InspectError::NotFound(format!("no inspection {id}")))
    }

    /// The history, newest first, at most `limit` rows.
    ///
    /// # Errors
    /// Storage errors.
    pub async fn history(&self, filter: &Filter, limit: i64) -> Result<Vec<StoredInspection>, InspectError> {
        Ok(self.parts.store.list(filter, limit).await?)
    }

    /// The rows for the statistics of a feature (the last measured inspection per part
    /// serial, in time order) and the verdict counts.
    ///
    /// # Errors
    /// [`InspectError::NotFound`] for a feature not in the plan; storage errors.
    pub async fn feature_rows(
        &self,
        feature: &str,
        window: &TimeWindow,
    ) -> Result<(Feature, Vec<Measured>, VerdictCounts), InspectError> {
        let f = self.plan_feature(feature)?.clone();
        let rows = process::stats_rows(self.parts.store.as_ref(), &f, window, IdRange::default()).await?;
        let counts = self.parts.store.counts(feature, window, IdRange::default()).await?;
        Ok((f, rows, counts))
    }

    /// A feature of the plan.
    ///
    /// # Errors
    /// [`InspectError::NotFound`].
    fn plan_feature(&self, feature: &str) -> Result<&Feature, InspectError> {
        self.parts.plan.feature(feature).ok_or_else(|| InspectError::NotFound(format!("no feature {feature:?}")))
    }

    /// The process control of a feature over a window: its charts, run rules, capability,
    /// statements and the gauge studies of its masters, against the baseline in force.
    ///
    /// # Errors
    /// [`InspectError::NotFound`] for a feature not in the plan; storage errors.
    pub async fn spc(&self, feature: &str, window: &TimeWindow, query: &SpcQuery) -> Result<FeatureSpc, InspectError> {
        let f = self.plan_feature(feature)?;
        Ok(process::feature_spc(self.parts.store.as_ref(), f, window, query).await?)
    }

    /// The open alerts across the plan's features (see [`process::open_alerts`]), newest
    /// first.
    ///
    /// # Errors
    /// Storage errors.
    pub async fn alerts(
        &self,
        window: &TimeWindow,
        recent: usize,
    ) -> Result<(Vec<process::ViolationView>, Vec<statements::Statement>), InspectError> {
        let mut analyses = Vec::new();
        for f in &self.parts.plan.features {
            analyses.push(self.spc(&f.id, window, &SpcQuery::default()).await?);
        }
        Ok(process::alerts_of(&analyses, recent))
    }

    /// The counts of every verdict of a feature in a window.
    ///
    /// # Errors
    /// [`InspectError::NotFound`] for a feature not in the plan; storage errors.
    pub async fn counts(&self, feature: &str, window: &TimeWindow) -> Result<VerdictCounts, InspectError> {
        self.plan_feature(feature)?;
        Ok(self.parts.store.counts(feature, window, IdRange::default()).await?)
    }

    /// Per cell its newest inspection, by cell name.
    ///
    /// # Errors
    /// Storage errors.
    pub async fn last_per_cell(&self) -> Result<Vec<StoredInspection>, InspectError> {
        Ok(self.parts.store.last_per_cell().await?)
    }

    /// Per inspection of `rows`, its run-rule and shift flags (the default analysis of each
    /// feature over its whole history).
    ///
    /// # Errors
    /// Storage errors.
    pub async fn spc_flags(&self, rows: &[StoredInspection]) -> Result<BTreeMap<i64, String>, InspectError> {
        let features: BTreeSet<&str> = rows.iter().map(|r| r.record.feature.as_str()).collect();
        let mut out = BTreeMap::new();
        for f in features.into_iter().filter(|f| self.parts.plan.feature(f).is_some()) {
            out.extend(process::flags(&self.spc(f, &TimeWindow::default(), &SpcQuery::default()).await?));
        }
        Ok(out)
    }

    /// The baseline in force for a feature.
    ///
    /// # Errors
    /// [`InspectError::NotFound`] for a feature not in the plan; storage errors.
    pub async fn baseline(&self, feature: &str) -> Result<Option<StoredBaseline>, InspectError> {
        self.plan_feature(feature)?;
        Ok(self.parts.store.baseline(feature).await?)
    }

    /// Freezes the limits of a feature from the inspections in `range` (Phase I to II).
    ///
    /// # Errors
    /// [`InspectError::NotFound`] for a feature not in the plan; a bad request when the range
    /// holds too few parts; storage errors.
    pub async fn set_baseline(
        &self,
        feature: &str,
        range: BaselineRange,
        set_by: &str,
    ) -> Result<StoredBaseline, InspectError> {
        let f = self.plan_feature(feature)?;
        let rows = process::stats_rows(self.parts.store.as_ref(), f, &range.window, range.ids()).await?;
        let points = process::production_points(f, &rows);
        let baseline = process::baseline_of(f, &points, range, set_by, UtcTime::now())
            .map_err(|e| InspectError::bad(BadRequestKind::BadQuery, format!("baseline: {e}")))?;
        Ok(self.parts.store.set_baseline(&baseline).await?)
    }

    /// Clears the baseline in force; `false` when there was none.
    ///
    /// # Errors
    /// [`InspectError::NotFound`] for a feature not in the plan; storage errors.
    pub async fn clear_baseline(&self, feature: &str) -> Result<bool, InspectError> {
        self.plan_feature(feature)?;
        Ok(self.parts.store.clear_baseline(feature, UtcTime::now()).await?)
    }

    /// An image of an inspection: the files as received, or the overlay of what was measured
    /// (re-measured through the pool with the options of the original; for a refused
    /// capture, what was seen up to the failing stage).
    ///
    /// # Errors
    /// [`InspectError::NotFound`] when the inspection or its images are gone; `Busy`.
    pub async fn image(&self, id: i64, which: ImageKind) -> Result<Vec<u8>, InspectError> {
        let row = self.inspection(id).await?;
        let laser = self.image_file(id, &row.record.laser_sha256).await?;
        if which == ImageKind::Laser {
            return Ok(laser);
        }
        let led = self.image_file(id, &row.record.led_sha256).await?;
        if which == ImageKind::Led {
            return Ok(led);
        }
        let meta = Meta::parse(row.record.meta_json.as_bytes())
            .map_err(|e| InspectError::Internal(format!("inspection {id}: stored meta: {e}")))?;
        let feature = self.parts.plan.feature(&row.record.feature).cloned().ok_or_else(|| {
            InspectError::NotFound(format!("no overlay: feature {:?} is no longer in the plan", row.record.feature))
        })?;
        let frames = self
            .parts
            .robot
            .frames(&meta.pose()?)
            .map_err(|e| InspectError::NotFound(format!("no overlay: the stored pose no longer resolves: {e}")))?;
        let permit = Arc::clone(&self.pool)
            .try_acquire_owned()
            .map_err(|_| InspectError::Busy { workers: self.parts.limits.workers.get() })?;
        let options = self.options_for(&feature, &frames);
        let (laser, led) = (Bytes::from(laser), Bytes::from(led));
        // Nothing to store: the overlay re-measures stored images.
        let (decoded, _) = tokio::sync::oneshot::channel();
        let measured = self.measure(permit, (&laser, &led), &frames, options, decoded).await.map_err(|e| match e {
            InspectError::BadRequest { detail, .. } => InspectError::NotFound(format!("no overlay: {detail}")),
            other => other,
        })?;
        blocking(move || overlay_png(&laser, &led, measured)).await?
    }

    async fn image_file(&self, id: i64, sha: &str) -> Result<Vec<u8>, InspectError> {
        self.parts
            .images
            .get(sha)
            .await?
            .ok_or_else(|| InspectError::NotFound(format!("the images of inspection {id} are no longer kept")))
    }

    /// Where the history is: the database engine (`sqlite`, `postgresql`) and where the images
    /// are.
    pub fn storage(&self) -> (&'static str, String) {
        (self.parts.store.backend(), self.parts.images.describe())
    }

    /// The history's upkeep, run at start-up and then every prune interval: makes the
    /// database's partitions ahead (PostgreSQL), deletes images older than `image_keep` and,
    /// when a retention of the history is set, inspections older than it. Returns how many
    /// images and inspections went.
    ///
    /// # Errors
    /// Storage errors.
    pub async fn upkeep(
        &self,
        image_keep: Duration,
        inspection_keep: Option<Duration>,
    ) -> Result<(usize, usize), InspectError> {
        // Each part runs whatever the others do: a month that cannot be made (its rows already
        // in the default partition) does not stop the retention.
        let partitions = self.parts.store.make_partitions(crate::time::UtcTime::now()).await;
        let images = self.parts.images.prune(image_keep).await;
        let inspections = match inspection_keep {
            Some(keep) => self.parts.store.drop_expired(keep).await,
            None => Ok(0),
        };
        partitions?;
        Ok((images?, inspections?))
    }

    /// Deletes what a crash left in the image folder (see [`ImageStore::sweep_orphans`]):
    /// files no stored inspection refers to, older than the request time limit. Run at
    /// start-up; returns how many.
    ///
    /// # Errors
    /// Storage errors.
    pub async fn sweep_orphans(&self) -> Result<usize, InspectError> {
        if !self.parts.images.sweeps() {
            return Ok(0);
        }
        let as_of = std::time::SystemTime::now();
        let referenced = self.parts.store.referenced_images().await?;
        Ok(self.parts.images.sweep_orphans(referenced, as_of, self.parts.limits.request_timeout).await?)
    }

    /// Closes the history (a clean shutdown).
    pub async fn close(&self) {
        self.parts.store.close().await;
    }
}

/// A capture judged against its feature.
#[derive(Debug, Clone, PartialEq)]
pub struct Judged {
    /// The overall verdict (error when not measured).
    pub verdict: Verdict,
    /// Deviations from nominal (when measured).
    pub deviations: Option<Deviations>,
    /// The verdict per tolerance.
    pub checks: Vec<Check>,
    /// The numbers kept in the history's columns (when measured).
    pub numbers: Option<Numbers>,
}

impl Judged {
    /// Judges a measured hole in the base frame (the sensor-frame hole carried by `frames`
    /// when the measurement did not carry it).
    pub fn new(feature: &Feature, frames: &RobotFrames, measured: &Result<Captured, MeasureError>) -> Self {
        let Ok(c) = measured else {
            return Self { verdict: Verdict::Error, deviations: None, checks: Vec::new(), numbers: None };
        };
        let in_base = c.in_base.clone().unwrap_or_else(|| HoleInBase::of(&c.measurement, frames));
        let (center_in_base, diameter_mm) = (in_base.center_in_base, c.measurement.hole.diameter_mm);
        let dev = deviations(feature, &center_in_base, &in_base.normal_in_base, diameter_mm);
        let (checks, verdict) = judge_feature(feature, &dev);
        let numbers = Numbers::judged(center_in_base.coords.into(), diameter_mm, &dev);
        Self { verdict, deviations: Some(dev), checks, numbers: Some(numbers) }
    }
}

/// The overlay of a measurement, or of what a refused measurement saw.
fn overlay_png(laser: &[u8], led: &[u8], measured: Result<Captured, MeasureError>) -> Result<Vec<u8>, InspectError> {
    use crate::measure::overlay::{draw_measurement, draw_refusal};
    use crate::vision::{Gray, ImageRole};
    match measured {
        Ok(c) => Ok(draw_measurement(&c.laser, &c.led, &c.measurement).to_png()),
        Err(e) => {
            // The images decoded once already (a decode failure is no refusal), without a limit
            // beyond the one they passed.
            let decode = |bytes: &[u8], role| {
                Gray::decode(bytes, role, u64::MAX).map_err(|e| InspectError::Internal(e.to_string()))
            };
            let (laser, led) = (decode(laser, ImageRole::Laser)?, decode(led, ImageRole::Led)?);
            let rgb =
                draw_refusal(&laser, &led, &e).ok_or_else(|| InspectError::NotFound(format!("no overlay: {e}")))?;
            Ok(rgb.to_png())
        }
    }
}

/// The answer to a request whose key is stored: the original, when the content is the same.
fn answer_again(existing: StoredInspection, valid: &ValidRequest) -> Result<Inspection, InspectError> {
    if existing.record.content_hash == valid.content_hash {
        Ok(Inspection {
            id: existing.id,
            verdict: existing.record.verdict,
            body_json: existing.response_json,
            replayed: true,
        })
    } else {
        Err(InspectError::Conflict(format!(
            "request_id {:?} of cell {:?} was used for other content (inspection {})",
            valid.key.request_id, valid.key.cell, existing.id
        )))
    }
}
