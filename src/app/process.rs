//! Process control of a feature, in domain terms: the stored inspections become the points of
//! each characteristic (the last valid inspection per part serial, in time order, masters
//! apart), and go through `spc`'s charts, run rules, capability, shift and drift tests; the
//! result ([`FeatureSpc`]) is what the API answers, the pages draw and `holesight spc` prints,
//! so that every front end shows the same numbers. Pure: the caller fetches the rows.

use super::statements::{Statement, statements};
use crate::plan::{Feature, Tolerances};
use crate::spc::capability::{self, SpecLimits};
use crate::spc::charts::{self, Chart, Limits};
use crate::spc::gauge;
use crate::spc::rules::{self, Rule};
use crate::store::{
    BaselineRange, Filter, FrozenLimits, IdRange, InspectionStore, Measured, NewBaseline, Numbers, StoreError,
    StoredBaseline, StoredInspection, TimeWindow,
};
use crate::time::UtcTime;
use crate::wire::GaugeStudyJson;
use nalgebra::Vector3;
use serde::{Serialize, Serializer};

/// Fewest points (parts, or subgroups) a baseline is computed from (Montgomery §6.2: 20-25
/// subgroups for trial limits).
pub const MIN_BASELINE_POINTS: usize = 20;
/// Most parts analysed: the newest of the window (a narrower window shows older ones).
pub const MAX_POINTS: usize = 5000;
/// Most inspections of one master a gauge study reads.
const MAX_MASTER_ROWS: i64 = 10_000;
/// The confidence level of every interval.
pub const CONFIDENCE: f64 = 0.95;
/// The run rules applied when a request names none (the Western Electric rules).
pub const DEFAULT_RULES: [Rule; 4] = [Rule::We1, Rule::We2, Rule::We3, Rule::We4];

/// A characteristic of a hole, named as its CSV column.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Characteristic {
    /// Deviation along the feature's in-plane x axis, mm.
    DevX,
    /// Along its in-plane y axis, mm.
    DevY,
    /// Along the nominal normal, mm.
    DevNormal,
    /// True position, mm.
    TruePosition,
    /// Measured minus nominal diameter, mm.
    DiameterDev,
    /// Angle between the measured and the nominal normal, deg.
    NormalDev,
}

impl Characteristic {
    /// Every characteristic, in the order of the CSV columns.
    pub const ALL: [Characteristic; 6] = [
        Characteristic::DevX,
        Characteristic::DevY,
        Characteristic::DevNormal,
        Characteristic::TruePosition,
        Characteristic::DiameterDev,
        Characteristic::NormalDev,
    ];

    /// The CSV column name (`dev_x_mm`).
    pub fn name(self) -> &'static str {
        match self {
            Characteristic::DevX => "dev_x_mm",
            Characteristic::DevY => "dev_y_mm",
            Characteristic::DevNormal => "dev_normal_mm",
            Characteristic::TruePosition => "true_position_mm",
            Characteristic::DiameterDev => "diameter_dev_mm",
            Characteristic::NormalDev => "normal_dev_deg",
        }
    }

    /// The characteristic of a name, with or without its unit (`true_position` too).
    pub fn parse(text: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.name() == text || c.name().rsplit_once('_').is_some_and(|(n, _)| n == text))
    }

    /// Its unit: `mm` or `deg`.
    pub fn unit(self) -> &'static str {
        if self == Characteristic::NormalDev { "deg" } else { "mm" }
    }

    /// What a sentence calls it.
    pub fn words(self) -> &'static str {
        match self {
            Characteristic::DevX => "x",
            Characteristic::DevY => "y",
            Characteristic::DevNormal => "the height along the normal",
            Characteristic::TruePosition => "true position",
            Characteristic::DiameterDev => "diameter",
            Characteristic::NormalDev => "the normal's angle",
        }
    }

    /// Its value in a measurement.
    pub fn value(self, n: &Numbers) -> f64 {
        match self {
            Characteristic::DevX => n.dev_x_mm,
            Characteristic::DevY => n.dev_y_mm,
            Characteristic::DevNormal => n.dev_normal_mm,
            Characteristic::TruePosition => n.true_position_mm,
            Characteristic::DiameterDev => n.diameter_dev_mm,
            Characteristic::NormalDev => n.normal_dev_deg,
        }
    }

    /// Its specification limits: the in-plane axes ± half the position zone, true position
    /// and the normal's angle one-sided (upper only), the diameter ± its tolerance, the height
    /// ± the surface offset when the plan gives one.
    pub fn spec(self, t: &Tolerances) -> SpecLimits {
        let both = |w: f64| SpecLimits { lower: Some(-w), upper: Some(w) };
        match self {
            Characteristic::DevX | Characteristic::DevY => both(t.position_mm / 2.0),
            Characteristic::DevNormal => t.surface_offset_mm.map_or(SpecLimits { lower: None, upper: None }, both),
            Characteristic::TruePosition => SpecLimits { lower: None, upper: Some(t.position_mm) },
            Characteristic::DiameterDev => both(t.diameter_mm),
            Characteristic::NormalDev => SpecLimits { lower: None, upper: Some(t.normal_deg) },
        }
    }
}

impl Serialize for Characteristic {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

/// Serialises a rule as its id.
fn rule_id<S: Serializer>(rule: &Rule, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(rule.id())
}

/// Serialises a time as RFC 3339 UTC.
pub(crate) fn time_text<S: Serializer>(t: &UtcTime, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(&t.to_stored())
}

/// One measured part as the charts see it.
pub use crate::store::Measured as Point;

/// The production points of a feature: measured rows that are not of a master, in the order
/// given (the store's time order).
pub fn production_points(feature: &Feature, rows: &[Measured]) -> Vec<Point> {
    rows.iter().filter(|r| feature.master(r.part_serial.as_deref()).is_none()).cloned().collect()
}

/// What to analyse.
#[derive(Debug, Clone, PartialEq)]
pub struct SpcQuery {
    /// The characteristics (all when empty).
    pub characteristics: Vec<Characteristic>,
    /// The run rules.
    pub rules: Vec<Rule>,
}

impl SpcQuery {
    /// From the text of a query: `characteristic=dev_x_mm,true_position` (with or without the
    /// unit; all when absent) and `rules=we-1,nelson-2` or the families `we`, `nelson`, `all`
    /// (default: Western Electric 1-4).
    ///
    /// # Errors
    /// A sentence naming the unknown characteristic or rule and the known ones.
    pub fn parse(characteristics: Option<&str>, rules: Option<&str>) -> Result<Self, String> {
        let mut query = Self::default();
        if let Some(text) = characteristics {
            query.characteristics = text
                .split(',')
                .map(|c| {
                    Characteristic::parse(c.trim()).ok_or_else(|| {
                        let names: Vec<&str> = Characteristic::ALL.iter().map(|c| c.name()).collect();
                        format!("characteristic {c:?} is not one of {}", names.join(", "))
                    })
                })
                .collect::<Result<Vec<_>, _>>()?;
            let mut seen = std::collections::BTreeSet::new();
            query.characteristics.retain(|c| seen.insert(*c));
        }
        if let Some(text) = rules {
            query.rules.clear();
            for id in text.split(',').map(str::trim) {
                let family = |prefix: &'static str| Rule::ALL.into_iter().filter(move |r| r.id().starts_with(prefix));
                match id {
                    "all" => query.rules.extend(Rule::ALL),
                    "we" => query.rules.extend(family("we-")),
                    "nelson" => query.rules.extend(family("nelson-")),
                    _ => query.rules.push(Rule::from_id(id).ok_or_else(|| {
                        format!("rule {id:?} is not one of we-1..we-4, nelson-1..nelson-8, we, nelson, all")
                    })?),
                }
            }
            query.rules.sort();
            query.rules.dedup();
        }
        Ok(query)
    }
}

impl Default for SpcQuery {
    fn default() -> Self {
        Self { characteristics: Characteristic::ALL.to_vec(), rules: DEFAULT_RULES.to_vec() }
    }
}

/// A change of calibration or software between two consecutive points.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Event {
    /// `calibration` or `software`.
    pub kind: &'static str,
    /// The first inspection measured with the new one.
    pub inspection_id: i64,
    /// Its time.
    #[serde(serialize_with = "time_text")]
    pub created_at: UtcTime,
    /// Index of that point.
    #[serde(skip)]
    pub index: usize,
    /// The old hash or version.
    pub from: String,
    /// The new one.
    pub to: String,
}

/// The calibration and software changes along the points.
pub fn events(points: &[Point]) -> Vec<Event> {
    let mut out = Vec::new();
    for (i, w) in points.windows(2).enumerate() {
        let changes = [
            ("calibration", &w[0].calibration_hash, &w[1].calibration_hash),
            ("software", &w[0].software_version, &w[1].software_version),
        ];
        for (kind, from, to) in changes {
            if from != to {
                let (inspection_id, created_at) = (w[1].inspection_id, w[1].created_at);
                out.push(Event { kind, inspection_id, created_at, index: i + 1, from: from.clone(), to: to.clone() });
            }
        }
    }
    out
}

/// A plotted point: one part, or one subgroup of consecutive parts.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChartPoint {
    /// The inspections in it.
    pub inspection_ids: Vec<i64>,
    /// Time of its last inspection.
    #[serde(serialize_with = "time_text")]
    pub created_at: UtcTime,
    /// The part serial (individuals only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub part_serial: Option<String>,
    /// The value (individual or subgroup mean).
    pub value: f64,
    /// Its spread (moving range from the second point on, range or standard deviation).
    pub spread: Option<f64>,
}

/// A centre line and 3σ limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LineLimits {
    /// Centre line.
    pub center: f64,
    /// Lower control limit.
    pub lcl: f64,
    /// Upper control limit.
    pub ucl: f64,
    /// σ of a plotted point.
    pub sigma: f64,
}

impl From<Limits> for LineLimits {
    fn from(l: Limits) -> Self {
        Self { center: l.center, lcl: l.lcl, ucl: l.ucl, sigma: l.sigma }
    }
}

impl From<LineLimits> for Limits {
    fn from(l: LineLimits) -> Self {
        Self { center: l.center, lcl: l.lcl, ucl: l.ucl, sigma: l.sigma }
    }
}

/// The zones of the location chart: `center ± 1σ` and `± 2σ` (beyond is zone A's outside).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Zones {
    /// `[center - σ, center + σ]`.
    pub one_sigma: [f64; 2],
    /// `[center - 2σ, center + 2σ]`.
    pub two_sigma: [f64; 2],
}

/// An interval estimate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    /// The value.
    pub value: f64,
    /// Lower end of its interval.
    pub lower: f64,
    /// Upper end.
    pub upper: f64,
}

/// Capability of one characteristic.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CapabilityView {
    /// Values.
    pub n: usize,
    /// Their mean.
    pub mean: Option<f64>,
    /// Overall σ (n - 1).
    pub sigma_overall: Option<f64>,
    /// Within σ (from the chart's spread).
    pub sigma_within: Option<f64>,
    /// Level of the intervals.
    pub confidence: f64,
    /// Cp (two-sided only; chi-square interval).
    pub cp: Option<Estimate>,
    /// Cpk (Bissell's interval; the one-sided form for a one-sided tolerance).
    pub cpk: Option<Estimate>,
    /// Pp.
    pub pp: Option<Estimate>,
    /// Ppk.
    pub ppk: Option<Estimate>,
    /// Why an index is null, or why it is uncertain.
    pub note: Option<String>,
}

/// The specification limits shown.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spec {
    /// Lower limit (null: none).
    pub lower: Option<f64>,
    /// Upper limit (null: none).
    pub upper: Option<f64>,
}

/// The spread chart.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SpreadChart {
    /// `moving_range`, `range` or `std`.
    pub kind: &'static str,
    /// Its centre line and limits.
    #[serde(flatten)]
    pub limits: LineLimits,
}

/// The charts and capability of one characteristic.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CharacteristicSpc {
    /// Which.
    pub characteristic: Characteristic,
    /// `mm` or `deg`.
    pub unit: &'static str,
    /// The plotted points.
    pub points: Vec<ChartPoint>,
    /// The location chart's limits (null below two points).
    pub location: Option<LineLimits>,
    /// Its zones.
    pub zones: Option<Zones>,
    /// The spread chart.
    pub spread: Option<SpreadChart>,
    /// σ of one value within subgroups.
    pub sigma_within: Option<f64>,
    /// Specification limits (null without tolerances).
    pub spec: Option<Spec>,
    /// Capability (null without tolerances).
    pub capability: Option<CapabilityView>,
}

/// A fired run rule.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ViolationView {
    /// The rule (`we-2`, `nelson-4`).
    #[serde(serialize_with = "rule_id")]
    pub rule: Rule,
    /// What it looks for.
    pub description: &'static str,
    /// The feature.
    pub feature: String,
    /// Where.
    pub characteristic: Characteristic,
    /// The inspections of the points involved.
    pub inspection_ids: Vec<i64>,
    /// Indices of the points involved, into the characteristic's `points`.
    pub points: Vec<usize>,
    /// Time of the first point involved.
    #[serde(serialize_with = "time_text")]
    pub first_at: UtcTime,
    /// Time of the last.
    #[serde(serialize_with = "time_text")]
    pub last_at: UtcTime,
}

/// The baseline in force, as shown.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BaselineView {
    /// Its id.
    pub id: i64,
    /// First inspection id (inclusive).
    pub from_id: Option<i64>,
    /// Last inspection id (inclusive).
    pub to_id: Option<i64>,
    /// Start (inclusive).
    pub since: Option<String>,
    /// End (exclusive).
    pub until: Option<String>,
    /// The subgroup size the limits are for.
    pub subgroup_size: i64,
    /// Points (parts or subgroups) behind the limits.
    pub points: i64,
    /// When it was set.
    pub set_at: String,
    /// Who set it.
    pub set_by: String,
}

impl From<&StoredBaseline> for BaselineView {
    fn from(b: &StoredBaseline) -> Self {
        let r = &b.baseline.range;
        Self {
            id: b.id,
            from_id: r.from_id,
            to_id: r.to_id,
            since: r.window.since.map(|t| t.to_stored()),
            until: r.window.until.map(|t| t.to_stored()),
            subgroup_size: b.baseline.subgroup_size,
            points: b.baseline.limits.iter().map(|l| l.points).max().unwrap_or(0),
            set_at: b.baseline.set_at.to_stored(),
            set_by: b.baseline.set_by.clone(),
        }
    }
}

/// The gauge study of a master part in the feature's own frame: the centre's in-plane
/// deviations x and y (T the position zone), its deviation along the normal (T twice the
/// surface offset; no study without one) and the diameter (T twice its tolerance), each
/// against the master's certified value (the nominal where the plan gives none).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MasterStudy {
    /// The master's part serial.
    pub part_serial: String,
    /// Its measured inspections.
    pub n: usize,
    /// The centre's deviation along the feature's in-plane x axis.
    pub x: Option<GaugeStudyJson>,
    /// Along its y axis.
    pub y: Option<GaugeStudyJson>,
    /// Along the nominal normal.
    pub normal: Option<GaugeStudyJson>,
    /// The diameter.
    pub diameter: Option<GaugeStudyJson>,
    /// Why a study is missing, or that n is below the recommended 25.
    pub note: Option<String>,
}

/// The process control of one feature.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FeatureSpc {
    /// Feature id.
    pub feature: String,
    /// Parts per subgroup.
    pub subgroup_size: usize,
    /// `i-mr`, `xbar-r` or `xbar-s`.
    pub chart: &'static str,
    /// `baseline` (frozen, Phase II) or `data` (from the points shown, Phase I).
    pub limits_from: &'static str,
    /// Where the limits come from, in words.
    pub limits_note: String,
    /// The baseline in force.
    pub baseline: Option<BaselineView>,
    /// The rules applied.
    pub rules: Vec<&'static str>,
    /// Parts charted.
    pub n: usize,
    /// Per characteristic.
    pub characteristics: Vec<CharacteristicSpc>,
    /// Every fired rule.
    pub violations: Vec<ViolationView>,
    /// What is happening, in words with their numbers.
    pub statements: Vec<Statement>,
    /// Calibration and software changes among the points.
    pub events: Vec<Event>,
    /// Gauge studies of the feature's masters.
    pub gauge_studies: Vec<MasterStudy>,
}

/// The chart kind of a subgroup size: individuals, X̄-R up to 9, X̄-S from 10.
pub fn chart_kind(subgroup_size: usize) -> &'static str {
    match subgroup_size {
        0 | 1 => "i-mr",
        2..=9 => "xbar-r",
        _ => "xbar-s",
    }
}

/// The chart of values in subgroups of `size` (a last incomplete subgroup is left out).
fn chart_of(values: &[f64], size: usize) -> Option<Chart> {
    if size <= 1 {
        return charts::individuals(values);
    }
    let groups: Vec<Vec<f64>> = values.chunks_exact(size).map(<[f64]>::to_vec).collect();
    if groups.is_empty() {
        return None;
    }
    if size <= 9 { charts::xbar_r(&groups) } else { charts::xbar_s(&groups) }
}

/// The frozen limits of one characteristic from its chart.
fn frozen(c: Characteristic, chart: &Chart) -> FrozenLimits {
    let (l, s) = (chart.location_limits, chart.spread_limits);
    FrozenLimits {
        characteristic: c.name().to_string(),
        points: chart.location.len() as i64,
        center: l.center,
        location_sigma: l.sigma,
        location_lcl: l.lcl,
        location_ucl: l.ucl,
        spread_center: s.center,
        spread_lcl: s.lcl,
        spread_ucl: s.ucl,
        sigma_within: chart.sigma_within,
    }
}

/// A baseline of the points in `range`: Phase I limits of every characteristic, to freeze.
///
/// # Errors
/// A sentence saying why, when the range holds fewer than [`MIN_BASELINE_POINTS`] points.
pub fn baseline_of(
    feature: &Feature,
    points: &[Point],
    range: BaselineRange,
    set_by: &str,
    set_at: UtcTime,
) -> Result<NewBaseline, String> {
    let inside: Vec<&Point> = points.iter().filter(|p| range.holds(p.inspection_id, p.created_at)).collect();
    let size = feature.subgroup_size.max(1);
    let groups = inside.len() / size;
    if groups < MIN_BASELINE_POINTS {
        return Err(format!(
            "the range holds {} parts ({groups} subgroups of {size}) of {}: a baseline needs at least \
             {MIN_BASELINE_POINTS} subgroups",
            inside.len(),
            feature.id
        ));
    }
    let mut limits = Vec::new();
    for c in Characteristic::ALL {
        let values: Vec<f64> = inside.iter().map(|p| c.value(&p.numbers)).collect();
        let chart =
            chart_of(&values, size).ok_or_else(|| format!("{}: no chart of {} values", c.name(), values.len()))?;
        limits.push(frozen(c, &chart));
    }
    Ok(NewBaseline {
        feature: feature.id.clone(),
        range,
        subgroup_size: size as i64,
        set_at,
        set_by: set_by.to_string(),
        limits,
    })
}

/// The plotted points of a characteristic.
fn chart_points(points: &[Point], chart: &Chart, size: usize) -> Vec<ChartPoint> {
    let size = size.max(1);
    let spread_at =
        |i: usize| if size == 1 { i.checked_sub(1).map(|j| chart.spread[j]) } else { chart.spread.get(i).copied() };
    points
        .chunks_exact(size)
        .zip(&chart.location)
        .enumerate()
        .map(|(i, (group, value))| ChartPoint {
            inspection_ids: group.iter().map(|p| p.inspection_id).collect(),
            created_at: group[group.len() - 1].created_at,
            part_serial: if size == 1 { group[0].part_serial.clone() } else { None },
            value: *value,
            spread: spread_at(i),
        })
        .collect()
}

fn capability_view(values: &[f64], sigma_within: Option<f64>, spec: SpecLimits) -> CapabilityView {
    let c = capability::capability(values, sigma_within, spec, CONFIDENCE);
    let est = |i: Option<capability::Index>| i.map(|i| Estimate { value: i.value, lower: i.lower, upper: i.upper });
    let finite = |v: f64| v.is_finite().then_some(v);
    CapabilityView {
        n: c.n,
        mean: finite(c.mean),
        sigma_overall: if c.n >= 2 { finite(c.sigma_overall) } else { None },
        sigma_within: c.sigma_within.and_then(finite),
        confidence: c.confidence,
        cp: est(c.cp),
        cpk: est(c.cpk),
        pp: est(c.pp),
        ppk: est(c.ppk),
        note: c.note,
    }
}

/// The baseline's frozen limits of a characteristic.
fn frozen_of(baseline: Option<&StoredBaseline>, c: Characteristic) -> Option<&FrozenLimits> {
    baseline.and_then(|b| b.baseline.limits.iter().find(|l| l.characteristic == c.name()))
}

/// The limits in force for a characteristic: the baseline's, or the chart's own.
fn limits_in_force(c: Characteristic, chart: &Chart, baseline: Option<&StoredBaseline>) -> (Limits, Limits, f64) {
    let frozen = frozen_of(baseline, c);
    match frozen {
        Some(f) => (
            Limits { center: f.center, ucl: f.location_ucl, lcl: f.location_lcl, sigma: f.location_sigma },
            Limits { center: f.spread_center, ucl: f.spread_ucl, lcl: f.spread_lcl, sigma: 0.0 },
            f.sigma_within,
        ),
        None => (chart.location_limits, chart.spread_limits, chart.sigma_within),
    }
}

/// Analyses one characteristic: its chart, violations and capability.
fn characteristic_spc(
    c: Characteristic,
    feature: &Feature,
    points: &[Point],
    baseline: Option<&StoredBaseline>,
    rules: &[Rule],
) -> (CharacteristicSpc, Vec<ViolationView>) {
    let size = feature.subgroup_size.max(1);
    let values: Vec<f64> = points.iter().map(|p| c.value(&p.numbers)).collect();
    let spec = feature.tolerance.as_ref().map(|t| c.spec(t)).filter(|s| s.lower.is_some() || s.upper.is_some());
    let mut out = CharacteristicSpc {
        characteristic: c,
        unit: c.unit(),
        points: Vec::new(),
        location: None,
        zones: None,
        spread: None,
        sigma_within: None,
        spec: spec.map(|s| Spec { lower: s.lower, upper: s.upper }),
        capability: None,
    };
    let Some(chart) = chart_of(&values, size) else {
        out.capability = spec.map(|s| capability_view(&values, None, s));
        return (out, Vec::new());
    };
    let (location, spread, sigma_within) = limits_in_force(c, &chart, baseline);
    out.points = chart_points(points, &chart, size);
    let s = location.sigma;
    out.zones = Some(Zones {
        one_sigma: [location.center - s, location.center + s],
        two_sigma: [location.center - 2.0 * s, location.center + 2.0 * s],
    });
    out.location = Some(location.into());
    let kind = match chart_kind(size) {
        "i-mr" => "moving_range",
        "xbar-r" => "range",
        _ => "std",
    };
    out.spread = Some(SpreadChart { kind, limits: spread.into() });
    out.sigma_within = Some(sigma_within);
    // Capability is of the parts shown: their own within σ, whatever limits are in force.
    out.capability = spec.map(|s| capability_view(&values, Some(chart.sigma_within), s));
    let violations = if s > 0.0 { rules::violations(&chart.location, &location, rules) } else { Vec::new() };
    let views = violations
        .into_iter()
        .map(|v| {
            let involved: Vec<&ChartPoint> = v.points.iter().map(|&i| &out.points[i]).collect();
            ViolationView {
                rule: v.rule,
                description: v.rule.description(),
                feature: feature.id.clone(),
                characteristic: c,
                inspection_ids: involved.iter().flat_map(|p| p.inspection_ids.iter().copied()).collect(),
                first_at: involved[0].created_at,
                last_at: involved[involved.len() - 1].created_at,
                points: v.points,
            }
        })
        .collect();
    (out, views)
}

/// The gauge studies of a feature's masters from their measured inspections (every one, not
/// only the last per part).
pub fn master_studies(feature: &Feature, master_rows: &[StoredInspection]) -> Vec<MasterStudy> {
    let mut out = Vec::new();
    for m in &feature.masters {
        let measured: Vec<&Numbers> = master_rows
            .iter()
            .filter(|r| r.record.part_serial.as_deref() == Some(m.part_serial.as_str()))
            .filter_map(|r| r.record.numbers.as_ref())
            .collect();
        // The certified centre as deviations from the nominal in the feature's frame.
        let offset = Vector3::from(m.center_mm.unwrap_or(feature.center_mm)) - Vector3::from(feature.center_mm);
        let (ax, ay) = feature.in_plane_axes();
        let reference = [offset.dot(&ax), offset.dot(&ay), offset.dot(&feature.normal_in_base())];
        let diameter = m.diameter_mm.unwrap_or(feature.diameter_mm);
        let mut study = MasterStudy {
            part_serial: m.part_serial.clone(),
            n: measured.len(),
            x: None,
            y: None,
            normal: None,
            diameter: None,
            note: None,
        };
        let Some(t) = &feature.tolerance else {
            study.note = Some("the feature has no tolerances: a gauge study needs one".into());
            out.push(study);
            continue;
        };
        let axis = |f: &dyn Fn(&Numbers) -> f64, reference: f64, tolerance: f64| {
            let values: Vec<f64> = measured.iter().map(|n| f(n)).collect();
            gauge::type1(&values, reference, tolerance).map(GaugeStudyJson::from)
        };
        study.x = axis(&|n| n.dev_x_mm, reference[0], t.position_mm);
        study.y = axis(&|n| n.dev_y_mm, reference[1], t.position_mm);
        study.normal = t.surface_offset_mm.and_then(|o| axis(&|n| n.dev_normal_mm, reference[2], 2.0 * o));
        study.diameter = axis(&|n| n.diameter_mm, diameter, 2.0 * t.diameter_mm);
        study.note = if measured.len() < gauge::MIN_N {
            Some(format!("{} measurements of the master: a study needs at least {}", measured.len(), gauge::MIN_N))
        } else if measured.len() < gauge::RECOMMENDED_N {
            Some(format!("only {} measurements (fewer than the {} recommended)", measured.len(), gauge::RECOMMENDED_N))
        } else {
            None
        };
        out.push(study);
    }
    out
}

/// The process control of a feature over its production points (see [`production_points`])
/// with the baseline in force, if any.
pub fn analyse(
    feature: &Feature,
    points: &[Point],
    baseline: Option<&StoredBaseline>,
    query: &SpcQuery,
    gauge_studies: Vec<MasterStudy>,
) -> FeatureSpc {
    let size = feature.subgroup_size.max(1);
    let shown = points.len();
    let points = &points[shown.saturating_sub(MAX_POINTS)..];
    // Limits frozen for another subgroup size do not apply.
    let baseline = baseline.filter(|b| b.baseline.subgroup_size == size as i64);
    let events = events(points);
    let mut characteristics = Vec::new();
    let mut violations = Vec::new();
    let mut said = Vec::new();
    let chosen =
        if query.characteristics.is_empty() { Characteristic::ALL.to_vec() } else { query.characteristics.clone() };
    for c in chosen {
        let (spc, v) = characteristic_spc(c, feature, points, baseline, &query.rules);
        let frozen_center = frozen_of(baseline, c).map(|l| l.center);
        said.extend(statements(feature, c, points, spc.sigma_within, frozen_center, &events));
        characteristics.push(spc);
        violations.extend(v);
    }
    let limits_note = match baseline {
        Some(b) => format!(
            "limits frozen from baseline {} set {} by {} (Phase II)",
            b.id,
            b.baseline.set_at.to_stored(),
            b.baseline.set_by
        ),
        None => format!("limits from the {} parts shown: no baseline is set (Phase I)", points.len()),
    };
    let limits_note = if shown > points.len() {
        format!("{limits_note}; the last {MAX_POINTS} of the {shown} parts in the window are analysed")
    } else {
        limits_note
    };
    FeatureSpc {
        feature: feature.id.clone(),
        subgroup_size: size,
        chart: chart_kind(size),
        limits_from: if baseline.is_some() { "baseline" } else { "data" },
        limits_note,
        baseline: baseline.map(BaselineView::from),
        rules: query.rules.iter().map(|r| r.id()).collect(),
        n: points.len(),
        characteristics,
        violations,
        statements: said,
        events,
        gauge_studies,
    }
}

/// The open alerts of one feature: the violations that involve one of its last `recent`
/// points, and its drift and latest shift statements.
pub fn open_alerts(spc: &FeatureSpc, recent: usize) -> (Vec<ViolationView>, Vec<Statement>) {
    let mut violations = Vec::new();
    for v in &spc.violations {
        let Some(c) = spc.characteristics.iter().find(|c| c.characteristic == v.characteristic) else { continue };
        let first_recent = c.points.len().saturating_sub(recent);
        if v.points.last().is_some_and(|&p| p >= first_recent) {
            violations.push(v.clone());
        }
    }
    let mut statements: Vec<Statement> = Vec::new();
    for s in spc.statements.iter().filter(|s| s.kind == "drift" || s.kind == "shift") {
        // Of several shifts of one characteristic, the latest is the one in force.
        statements.retain(|t| !(t.kind == "shift" && s.kind == "shift" && t.characteristic == s.characteristic));
        statements.push(s.clone());
    }
    (violations, statements)
}

/// The open alerts of several features' analyses ([`open_alerts`]), newest first.
pub fn alerts_of(analyses: &[FeatureSpc], recent: usize) -> (Vec<ViolationView>, Vec<Statement>) {
    let (mut violations, mut said) = (Vec::new(), Vec::new());
    for spc in analyses {
        let (v, s) = open_alerts(spc, recent);
        violations.extend(v);
        said.extend(s);
    }
    violations.sort_by_key(|v| std::cmp::Reverse(v.last_at));
    said.sort_by_key(|s| std::cmp::Reverse(s.latest_at));
    (violations, said)
}

/// Per inspection, the rules it is involved in and the shifts that start at it, in words for
/// a CSV column (`we-4 dev_x_mm; shift dev_y_mm`).
pub fn flags(spc: &FeatureSpc) -> std::collections::BTreeMap<i64, String> {
    let mut out: std::collections::BTreeMap<i64, Vec<String>> = Default::default();
    for v in &spc.violations {
        for id in &v.inspection_ids {
            out.entry(*id).or_default().push(format!("{} {}", v.rule.id(), v.characteristic.name()));
        }
    }
    for s in &spc.statements.iter().filter(|s| s.kind != "stable").collect::<Vec<_>>() {
        // A shift at its first inspection, a drift or an oscillation at its latest.
        let id = s.since_inspection_id.unwrap_or(s.latest_inspection_id);
        out.entry(id).or_default().push(format!("{} {}", s.kind, s.characteristic.name()));
    }
    out.into_iter()
        .map(|(id, mut v)| {
            v.dedup();
            (id, v.join("; "))
        })
        .collect()
}

/// The rows the statistics of a feature read (the last measured inspection per part serial,
/// [`InspectionStore::for_stats`]); for a feature reported in its part's aligned frame, with
/// the deviations judged there, and without the parts that are not aligned (their placement
/// in the fixture would be charted as if it were the process).
///
/// # Errors
/// Storage errors.
pub async fn stats_rows(
    store: &dyn InspectionStore,
    feature: &Feature,
    window: &TimeWindow,
    ids: IdRange,
) -> Result<Vec<Measured>, StoreError> {
    let rows = store.for_stats(&feature.id, window, ids).await?;
    if !feature.in_part.as_ref().is_some_and(|p| p.aligned) {
        return Ok(rows);
    }
    let ids: Vec<i64> = rows.iter().map(|r| r.inspection_id).collect();
    let aligned = crate::store::by_inspection(store.aligned_of(&ids, false).await?);
    Ok(rows
        .into_iter()
        .filter_map(|mut r| {
            r.numbers = aligned.get(&r.inspection_id)?.row.numbers;
            Some(r)
        })
        .collect())
}

/// The process control of a feature over a window, read from a store: the production points,
/// the baseline in force and the masters' inspections, through [`analyse`].
///
/// # Errors
/// Storage errors.
pub async fn feature_spc(
    store: &dyn InspectionStore,
    feature: &Feature,
    window: &TimeWindow,
    query: &SpcQuery,
) -> Result<FeatureSpc, StoreError> {
    let rows = stats_rows(store, feature, window, IdRange::default()).await?;
    let baseline = store.baseline(&feature.id).await?;
    let mut master_rows = Vec::new();
    for m in &feature.masters {
        let filter = Filter {
            feature: Some(feature.id.clone()),
            part_serial: Some(m.part_serial.clone()),
            window: *window,
            ..Filter::default()
        };
        master_rows.extend(store.list(&filter, MAX_MASTER_ROWS).await?);
    }
    let studies = master_studies(feature, &master_rows);
    Ok(analyse(feature, &production_points(feature, &rows), baseline.as_ref(), query, studies))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::app::statements::tests::{feature, points};
    use crate::spc::charts::tests::PISTON_RINGS;

    #[test]
    fn characteristics_are_named_as_the_csv_columns_with_their_limits() {
        assert_eq!(Characteristic::parse("true_position"), Some(Characteristic::TruePosition));
        assert_eq!(Characteristic::parse("normal_dev_deg"), Some(Characteristic::NormalDev));
        assert_eq!(Characteristic::parse("width"), None);
        let t = feature().tolerance.unwrap();
        assert_eq!(Characteristic::DevX.spec(&t), SpecLimits { lower: Some(-0.1), upper: Some(0.1) });
        assert_eq!(Characteristic::TruePosition.spec(&t), SpecLimits { lower: None, upper: Some(0.2) });
        assert_eq!(Characteristic::DevNormal.spec(&t), SpecLimits { lower: None, upper: None });
        let q = SpcQuery::parse(Some("dev_x,true_position_mm"), Some("we,nelson-2")).unwrap();
        assert_eq!(q.characteristics, [Characteristic::DevX, Characteristic::TruePosition]);
        assert_eq!(q.rules, [Rule::We1, Rule::We2, Rule::We3, Rule::We4, Rule::Nelson2]);
        assert!(SpcQuery::parse(None, Some("we-5")).unwrap_err().contains("we-5"));
    }

    #[test]
    fn subgroups_of_the_plan_give_montgomerys_piston_ring_chart() {
        // Montgomery, Introduction to Statistical Quality Control, §6.2.1, Table 6.3 (25
        // subgroups of 5): x̿ = 74.001, UCL 74.014, LCL 73.988, R̄ = 0.023 (UCL 0.049).
        let mut f = feature();
        f.subgroup_size = 5;
        let values: Vec<f64> = PISTON_RINGS.iter().flatten().map(|d| d - 74.0).collect();
        let spc = analyse(&f, &points(&values, None), None, &SpcQuery::default(), Vec::new());
        assert_eq!((spc.chart, spc.limits_from, spc.n), ("xbar-r", "data", 125));
        let c = &spc.characteristics[0];
        let l = c.location.unwrap();
        assert!(
            (l.center - 0.00118).abs() < 1e-5 && (l.ucl - 0.01458).abs() < 1e-4 && (l.lcl + 0.01222).abs() < 1e-4,
            "{l:?}"
        );
        let s = c.spread.unwrap();
        assert_eq!(s.kind, "range");
        assert!((s.limits.center - 0.02324).abs() < 1e-5 && (s.limits.ucl - 0.04914).abs() < 1e-4, "{s:?}");
        assert_eq!(c.points.len(), 25);
        assert_eq!(c.points[1].inspection_ids, [105, 106, 107, 108, 109]);
    }

    #[test]
    fn a_frozen_baseline_judges_later_parts_and_needs_twenty() {
        let f = feature();
        let mut values: Vec<f64> = (0..40).map(|i| 0.001 * ((i * 7 % 5) as f64 - 2.0)).collect();
        values.extend([0.02; 5]);
        let p = points(&values, None);
        let range = BaselineRange { from_id: Some(100), to_id: Some(139), ..BaselineRange::default() };
        let at = UtcTime::from_millis(0).unwrap();
        let refused = baseline_of(&f, &p, BaselineRange { to_id: Some(110), ..range }, "me", at).unwrap_err();
        assert!(refused.contains("11 parts") && refused.contains("at least 20"), "{refused}");
        let b = StoredBaseline { id: 7, baseline: baseline_of(&f, &p, range, "me", at).unwrap() };
        let dev_x = &b.baseline.limits[0];
        assert_eq!((dev_x.characteristic.as_str(), dev_x.points), ("dev_x_mm", 40));
        let spc = analyse(&f, &p, Some(&b), &SpcQuery::default(), Vec::new());
        assert_eq!(spc.limits_from, "baseline");
        let l = spc.characteristics[0].location.unwrap();
        assert!((l.center - dev_x.center).abs() < 1e-15 && (l.ucl - dev_x.location_ucl).abs() < 1e-15);
        // The five parts at +20 µm are beyond the frozen UCL: one we-1 violation of each.
        let we1: Vec<&ViolationView> =
            spc.violations.iter().filter(|v| v.rule == Rule::We1 && v.characteristic == Characteristic::DevX).collect();
        assert_eq!(we1.len(), 5, "{we1:#?}");
        assert!(flags(&spc)[&144].contains("we-1 dev_x_mm"));
        let (open, _) = open_alerts(&spc, 3);
        assert!(open.iter().all(|v| v.points.iter().any(|&i| i >= 42)) && !open.is_empty());
        // Limits frozen for another subgroup size do not apply.
        let mut g = f.clone();
        g.subgroup_size = 2;
        assert_eq!(analyse(&g, &p, Some(&b), &SpcQuery::default(), Vec::new()).limits_from, "data");
    }

    fn row(id: i64, serial: &str, numbers: Numbers) -> StoredInspection {
        use crate::store::{InspectionRecord, RequestKey};
        StoredInspection {
            id,
            response_json: "{}".into(),
            record: InspectionRecord {
                key: RequestKey { cell: "c".into(), request_id: format!("r{id}") },
                content_hash: "h".into(),
                created_at: UtcTime::from_millis(1_800_000_000_000 + id * 1000).unwrap(),
                feature: "PH001".into(),
                part_serial: Some(serial.into()),
                verdict: crate::inspect::Verdict::Pass,
                meta_json: "{}".into(),
                calibration_hash: "cal".into(),
                tolerances: None,
                method: crate::measure::Method::Robust,
                software_version: "v".into(),
                laser_sha256: "a".into(),
                led_sha256: "b".into(),
                numbers: Some(numbers),
            },
        }
    }

    #[test]
    fn a_master_is_studied_in_the_feature_frame_and_kept_out_of_the_charts() {
        let mut f = feature();
        // Turned 90° in the plane: the feature's x is the base y, its y the base -x.
        f.x_axis = [0.0, 1.0, 0.0];
        f.masters = vec![crate::plan::Master {
            part_serial: "M1".into(),
            center_mm: Some([-0.004, 0.010, 0.0]),
            diameter_mm: Some(5.002),
        }];
        // Certified: 10 µm along the feature's x, 4 µm along its y.
        let readings = [0.0101, 0.0099, 0.0102, 0.0100, 0.0098, 0.0101, 0.0100, 0.0099];
        let mut rows: Vec<StoredInspection> = readings
            .iter()
            .enumerate()
            .map(|(i, x)| {
                let n = Numbers {
                    dev_x_mm: *x,
                    dev_y_mm: 0.004,
                    diameter_mm: 5.002 + (i as f64 - 3.5) * 1e-4,
                    ..Numbers::default()
                };
                row(i as i64 + 1, "M1", n)
            })
            .collect();
        rows.push(row(50, "P1", Numbers { dev_x_mm: 0.05, ..Numbers::default() }));
        let studies = master_studies(&f, &rows);
        let g = &studies[0];
        assert_eq!((g.part_serial.as_str(), g.n), ("M1", 8));
        let x = g.x.unwrap();
        let expected = gauge::type1(&readings, 0.010, 0.2).unwrap();
        assert!((x.reference_mm - 0.010).abs() < 1e-12 && x.tolerance_mm == 0.2, "{x:?}");
        assert!((x.bias_mm - expected.bias).abs() < 1e-15 && (x.cg - expected.cg).abs() < 1e-12);
        assert!(g.y.is_none(), "the y readings do not vary: no study");
        assert!(g.normal.is_none(), "no surface offset in the plan: no study along the normal");
        let d = g.diameter.unwrap();
        assert!((d.reference_mm - 5.002).abs() < 1e-12 && (d.tolerance_mm - 0.1).abs() < 1e-12, "{d:?}");
        assert!(g.note.as_deref().is_some_and(|n| n.contains("fewer than the 25")), "{:?}", g.note);
        // The master's inspections are not production points.
        let measured: Vec<Measured> = rows.iter().filter_map(StoredInspection::measured).collect();
        let p = production_points(&f, &measured);
        assert_eq!(p.iter().map(|p| p.inspection_id).collect::<Vec<_>>(), [50]);
    }
}
