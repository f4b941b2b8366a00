//! What a characteristic is doing, in words a person reads, with the numbers behind them so
//! that a client can say it in any language: shifted (a two-sided CUSUM, one false statement
//! in about 70 000 parts; against the baseline's centre, or self-starting without one), drifting (a Theil-Sen slope over the last 250 parts, significant by
//! Mann-Kendall at 0.001, with the parts and time until a tolerance limit), oscillating
//! (Nelson 4) or stable. The symbolic description of a sequence with a forecast is the idea of
//! ARSOM; a step and a trend are told apart by the Bayesian information criterion of the two
//! models over the same window, with σ the chart's within σ.

use super::process::{Characteristic, Event, Point, time_text};
use crate::plan::Feature;
use crate::spc::change::{self, CUSUM_H, CUSUM_K, Trend};
use crate::spc::charts::Limits;
use crate::spc::rules::{self, Rule};
use crate::time::UtcTime;
use serde::Serialize;

/// Parts the drift is judged on: the most recent ones.
pub const TREND_WINDOW: usize = 250;
/// Mann-Kendall's level for "drifting".
pub const DRIFT_ALPHA: f64 = 1e-3;
/// Fewest parts anything is said about.
pub const MIN_POINTS: usize = 8;
/// A calibration or software change this many parts from a change point coincides with it.
pub const COINCIDE_PARTS: usize = 3;
/// Most shifts told about one characteristic.
const MAX_SHIFTS: usize = 20;

/// An estimate with its interval (`upper` null: unbounded).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Forecast {
    /// The estimate.
    pub estimate: f64,
    /// Lower end.
    pub lower: f64,
    /// Upper end (null: the interval reaches a slope of zero).
    pub upper: Option<f64>,
}

/// One statement.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Statement {
    /// `shift`, `drift`, `oscillation` or `stable`.
    pub kind: &'static str,
    /// The feature.
    pub feature: String,
    /// The characteristic.
    pub characteristic: Characteristic,
    /// The sentence.
    pub text: String,
    /// Time of the last point it rests on (alerts are ordered by it).
    #[serde(serialize_with = "time_text")]
    pub latest_at: UtcTime,
    /// The last inspection it rests on.
    pub latest_inspection_id: i64,
    /// Parts it rests on.
    pub parts: usize,
    /// Shift: the first inspection after the change.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub since_inspection_id: Option<i64>,
    /// Shift: its time.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub since: Option<String>,
    /// Shift: the inspection at which the CUSUM signalled.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub signalled_inspection_id: Option<i64>,
    /// Shift: the new level minus the old, in the characteristic's unit.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub size: Option<f64>,
    /// Shift: the size in within σ.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub size_sigma: Option<f64>,
    /// Shift: the calibration or software change it coincides with.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub coincides_with: Option<Event>,
    /// Drift: the rate, unit per part.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rate_per_part: Option<f64>,
    /// Drift: its standard uncertainty (from Sen's 95 % interval).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rate_sigma: Option<f64>,
    /// Drift: Sen's 95 % interval of the rate.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rate_interval: Option<[f64; 2]>,
    /// Drift and stable: Mann-Kendall's p.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub p_value: Option<f64>,
    /// Drift: the tolerance limit ahead.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub limit: Option<f64>,
    /// Drift: parts after the last until the limit.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub parts_to_limit: Option<Forecast>,
    /// Drift: seconds until the limit at the recent pace of parts.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seconds_to_limit: Option<Forecast>,
    /// Stable: the mean.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mean: Option<f64>,
    /// Stable and shift: the within σ it is judged by.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sigma_within: Option<f64>,
}

impl Statement {
    fn new(kind: &'static str, feature: &Feature, c: Characteristic, latest: &Point, parts: usize) -> Self {
        Self {
            kind,
            feature: feature.id.clone(),
            characteristic: c,
            text: String::new(),
            latest_at: latest.created_at,
            latest_inspection_id: latest.inspection_id,
            parts,
            since_inspection_id: None,
            since: None,
            signalled_inspection_id: None,
            size: None,
            size_sigma: None,
            coincides_with: None,
            rate_per_part: None,
            rate_sigma: None,
            rate_interval: None,
            p_value: None,
            limit: None,
            parts_to_limit: None,
            seconds_to_limit: None,
            mean: None,
            sigma_within: None,
        }
    }
}

/// A value with its sign and unit: µm for mm, degrees for deg.
pub fn signed(c: Characteristic, v: f64) -> String {
    if c.unit() == "mm" { format!("{:+.1} µm", v * 1000.0) } else { format!("{v:+.3}°") }
}

/// A time as a person reads it: `2026-12-14 08:02 UTC`.
pub fn minute(t: UtcTime) -> String {
    let s = t.to_stored();
    format!("{} {} UTC", &s[..10], &s[11..16])
}

/// A p-value as a person reads it (the normal approximation's tail is not resolved below
/// 10⁻¹²).
fn p_text(p: f64) -> String {
    if p < 1e-12 {
        "< 1e-12".into()
    } else if p < 0.01 {
        format!("{p:.1e}")
    } else {
        format!("{p:.2}")
    }
}

/// A duration in words.
fn duration(seconds: f64) -> String {
    match seconds {
        s if s < 120.0 => format!("{s:.0} s"),
        s if s < 7200.0 => format!("{:.0} min", s / 60.0),
        s if s < 172_800.0 => format!("{:.1} h", s / 3600.0),
        s => format!("{:.1} days", s / 86_400.0),
    }
}

/// A step found along the values.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Step {
    since: usize,
    signalled_at: usize,
    before: f64,
    after: f64,
}

/// The values standardised for the CUSUM from `start` on: `(x - target) / σ` against a known
/// target, otherwise the recursive residuals `(x_i - x̄) / (σ √(1 + 1/m))` against the mean x̄
/// of the m values since `start`, which are independent and standard normal while the level
/// holds, so that the CUSUM keeps its run lengths without a known target (a self-starting
/// CUSUM, Hawkins 1987, with the chart's σ). The value at `start` itself is 0 then.
fn standardised(values: &[f64], start: usize, target: Option<f64>, sigma: f64) -> Vec<f64> {
    if let Some(t) = target {
        return values[start..].iter().map(|x| (x - t) / sigma).collect();
    }
    let mut sum = 0.0;
    values[start..]
        .iter()
        .enumerate()
        .map(|(m, x)| {
            let z = if m == 0 { 0.0 } else { (x - sum / m as f64) / (sigma * (1.0 + 1.0 / m as f64).sqrt()) };
            sum += x;
            z
        })
        .collect()
}

/// Fewest parts a new level must hold to be a shift: a level of one or two parts is an
/// outlier (the run rules flag it, Western Electric 1), and its step out and its step back
/// are no shift.
const MIN_LEVEL_PARTS: usize = 3;

/// The steps of `values`: the CUSUM of the standardised values (against the baseline's
/// centre when one is set, self-starting otherwise), restarted after each signal from its
/// change point; each level is the mean of the values between its change points. Levels
/// shorter than [`MIN_LEVEL_PARTS`] are outliers: they are left out of the levels, and a step
/// that is then smaller than σ is no step.
fn steps(values: &[f64], frozen_center: Option<f64>, sigma: f64) -> Vec<Step> {
    let mut found: Vec<(usize, usize)> = Vec::new();
    let (mut start, mut search) = (0, 0);
    // Each signal moves the search on by at least one point: at most n rounds.
    while search < values.len() {
        let target = if found.is_empty() { frozen_center } else { None };
        let z = standardised(values, start, target, sigma);
        let Some(s) = change::first_shift(&z[search - start..], 0.0, 1.0) else { break };
        let (since, signalled_at) = (search + s.since, search + s.signalled_at);
        found.push((since, signalled_at));
        (start, search) = (since, signalled_at + 1);
    }
    let mut outliers: Vec<std::ops::Range<usize>> = Vec::new();
    let mut out = loop {
        let levelled = levels(values, frozen_center, &found, &outliers);
        let end = |k: usize| levelled.get(k + 1).map_or(values.len(), |n| n.since);
        if let Some(k) = (0..levelled.len()).find(|&k| end(k) - levelled[k].since < MIN_LEVEL_PARTS) {
            outliers.push(levelled[k].since..end(k));
            found.remove(k);
        } else if let Some(k) = levelled.iter().position(|s| (s.after - s.before).abs() < sigma) {
            found.remove(k);
        } else {
            break levelled;
        }
    };
    // The most recent ones are told.
    out.drain(..out.len().saturating_sub(MAX_SHIFTS));
    out
}

/// The levels around the change points `found` (since, signalled at): the means between them
/// without the `outliers`' points, the baseline's centre before the first when one is set.
fn levels(
    values: &[f64],
    frozen_center: Option<f64>,
    found: &[(usize, usize)],
    outliers: &[std::ops::Range<usize>],
) -> Vec<Step> {
    // Prefix sums and counts of the points kept: each mean in O(1).
    let mut kept = vec![true; values.len()];
    for o in outliers {
        kept[o.clone()].fill(false);
    }
    let (mut sum, mut count) = (vec![0.0; values.len() + 1], vec![0usize; values.len() + 1]);
    for (i, v) in values.iter().enumerate() {
        sum[i + 1] = sum[i] + if kept[i] { *v } else { 0.0 };
        count[i + 1] = count[i] + usize::from(kept[i]);
    }
    let mean = |r: std::ops::Range<usize>| match count[r.end] - count[r.start] {
        0 => values[r.clone()].iter().sum::<f64>() / r.len().max(1) as f64,
        n => (sum[r.end] - sum[r.start]) / n as f64,
    };
    let mut bounds: Vec<usize> = found.iter().map(|s| s.0).collect();
    bounds.push(values.len());
    let mut before = frozen_center.unwrap_or_else(|| mean(0..bounds[0].max(1)));
    let mut out = Vec::new();
    for (k, &(since, signalled_at)) in found.iter().enumerate() {
        let after = mean(since..bounds[k + 1].max(since + 1));
        out.push(Step { since, signalled_at, before, after });
        before = after;
    }
    out
}

/// Residual sum of squares of a piecewise-constant model with breaks at `breaks`.
fn rss_steps(values: &[f64], breaks: &[usize]) -> f64 {
    let mut bounds = vec![0];
    bounds.extend(breaks.iter().copied().filter(|&b| b > 0 && b < values.len()));
    bounds.push(values.len());
    bounds.windows(2).filter(|w| w[1] > w[0]).map(|w| rss_const(&values[w[0]..w[1]])).sum()
}

fn rss_const(values: &[f64]) -> f64 {
    let m = values.iter().sum::<f64>() / values.len() as f64;
    values.iter().map(|v| (v - m).powi(2)).sum()
}

fn rss_trend(values: &[f64], t: &Trend) -> f64 {
    values
        .iter()
        .enumerate()
        .map(|(i, v)| (v - t.level_at_center - t.slope * (i as f64 - t.center_index)).powi(2))
        .sum()
}

/// What `c` of `feature` is doing along `points`, judged with the within σ `sigma` and, when a
/// baseline is set, its centre line as the CUSUM's target.
pub fn statements(
    feature: &Feature,
    c: Characteristic,
    points: &[Point],
    sigma: Option<f64>,
    frozen_center: Option<f64>,
    events: &[Event],
) -> Vec<Statement> {
    let values: Vec<f64> = points.iter().map(|p| c.value(&p.numbers)).collect();
    let n = values.len();
    let Some(sigma) = sigma.filter(|s| *s > 0.0 && s.is_finite()) else { return Vec::new() };
    if n < MIN_POINTS {
        return Vec::new();
    }
    let found = steps(&values, frozen_center, sigma);
    let offset = n.saturating_sub(TREND_WINDOW);
    let window = &values[offset..];
    let trend = change::trend(window, super::process::CONFIDENCE);
    let drifting = trend.filter(|t| {
        let significant = t.p_value < DRIFT_ALPHA && t.slope != 0.0 && (t.slope_lower > 0.0 || t.slope_upper < 0.0);
        let breaks: Vec<usize> = found.iter().filter(|s| s.since >= offset).map(|s| s.since - offset).collect();
        let ln_n = (window.len() as f64).ln();
        let bic_trend = rss_trend(window, t) / (sigma * sigma) + 2.0 * ln_n;
        let bic_steps = rss_steps(window, &breaks) / (sigma * sigma) + (1 + 2 * breaks.len()) as f64 * ln_n;
        significant && (breaks.is_empty() || bic_trend <= bic_steps)
    });
    if let Some(t) = drifting {
        return vec![drift(feature, c, &points[offset..], &t)];
    }
    if !found.is_empty() {
        return found.iter().map(|s| shift(feature, c, points, s, sigma, events)).collect();
    }
    let last = &points[n - 1];
    let target = frozen_center.unwrap_or_else(|| values.iter().sum::<f64>() / n as f64);
    let flat = Limits { center: target, ucl: target + 3.0 * sigma, lcl: target - 3.0 * sigma, sigma };
    if let Some(v) = rules::violations(window, &flat, &[Rule::Nelson4]).pop() {
        let (a, b) =
            (points[offset + v.points[0]].inspection_id, points[offset + v.points[v.points.len() - 1]].inspection_id);
        let mut s = Statement::new("oscillation", feature, c, last, v.points.len());
        s.text = format!(
            "{} {} oscillates: {} parts in a row alternate up and down (Nelson 4), inspections {a} to {b}; look for two \
             alternating causes (two fixtures, two tools, two shifts)",
            feature.id,
            c.words(),
            v.points.len()
        );
        return vec![s];
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    let mut s = Statement::new("stable", feature, c, last, n);
    let p = trend.map(|t| t.p_value);
    s.text = format!(
        "{} {} is stable: mean {}, σ within {} over {n} parts; no shift (CUSUM k {CUSUM_K}σ, h {CUSUM_H}σ: one false \
         statement in about 70 000 parts) and no drift (Mann-Kendall p {} ≥ {DRIFT_ALPHA})",
        feature.id,
        c.words(),
        signed(c, mean),
        signed(c, sigma).trim_start_matches('+'),
        p.map_or("n/a".into(), p_text)
    );
    (s.mean, s.sigma_within, s.p_value) = (Some(mean), Some(sigma), p);
    vec![s]
}

/// The shift statement of a step.
fn shift(
    feature: &Feature,
    c: Characteristic,
    points: &[Point],
    step: &Step,
    sigma: f64,
    events: &[Event],
) -> Statement {
    let (since, signalled) = (&points[step.since], &points[step.signalled_at]);
    let size = step.after - step.before;
    let mut s = Statement::new("shift", feature, c, signalled, step.signalled_at - step.since + 1);
    let near = events
        .iter()
        .filter(|e| e.index.abs_diff(step.since) <= COINCIDE_PARTS)
        .min_by_key(|e| (e.index.abs_diff(step.since), e.kind != "calibration"));
    s.text = format!(
        "{} shifted by {} in {} since inspection {} ({}), {:.1}σ; signalled at inspection {}",
        feature.id,
        signed(c, size),
        c.words(),
        since.inspection_id,
        minute(since.created_at),
        size / sigma,
        signalled.inspection_id
    );
    if let Some(e) = near {
        let short = |h: &str| h.chars().take(12).collect::<String>();
        s.text += &format!(
            "; it coincides with a {} change at inspection {} ({} → {})",
            e.kind,
            e.inspection_id,
            short(&e.from),
            short(&e.to)
        );
    }
    s.since_inspection_id = Some(since.inspection_id);
    s.since = Some(since.created_at.to_stored());
    s.signalled_inspection_id = Some(signalled.inspection_id);
    (s.size, s.size_sigma, s.sigma_within) = (Some(size), Some(size / sigma), Some(sigma));
    s.coincides_with = near.cloned();
    s
}

/// Median seconds between consecutive parts.
fn pace_s(points: &[Point]) -> Option<f64> {
    let mut gaps: Vec<f64> = points
        .windows(2)
        .map(|w| (w[1].created_at.as_millis() - w[0].created_at.as_millis()) as f64 / 1000.0)
        .collect();
    (!gaps.is_empty()).then(|| crate::numeric::median(&mut gaps))
}

/// The drift statement of a trend over `points` (the window).
fn drift(feature: &Feature, c: Characteristic, points: &[Point], t: &Trend) -> Statement {
    let mut s = Statement::new("drift", feature, c, &points[points.len() - 1], points.len());
    let direction = match c {
        Characteristic::DevX | Characteristic::DevY => {
            format!("{}{}", if t.slope > 0.0 { "+" } else { "-" }, c.words())
        }
        _ => format!("in {} ({})", c.words(), if t.slope > 0.0 { "up" } else { "down" }),
    };
    s.text = format!(
        "{} is drifting {direction}, about {} per 100 parts (95 % {} to {}; Mann-Kendall p {}, last {} parts)",
        feature.id,
        signed(c, 100.0 * t.slope),
        signed(c, 100.0 * t.slope_lower),
        signed(c, 100.0 * t.slope_upper),
        p_text(t.p_value),
        points.len()
    );
    s.rate_per_part = Some(t.slope);
    s.rate_sigma = Some((t.slope_upper - t.slope_lower) / (2.0 * 1.959_964));
    s.rate_interval = Some([t.slope_lower, t.slope_upper]);
    s.p_value = Some(t.p_value);
    let spec = feature.tolerance.as_ref().map(|tol| c.spec(tol));
    let Some(limit) = spec.and_then(|l| if t.slope > 0.0 { l.upper } else { l.lower }) else { return s };
    s.limit = Some(limit);
    let level_now = t.level_at_center + t.slope * (t.last_index - t.center_index);
    if (level_now - limit) * t.slope >= 0.0 {
        s.text += &format!("; it is already beyond the {} limit of {}", signed(c, limit), c.words());
        return s;
    }
    match change::points_to_limit(t, limit) {
        Some((estimate, lower, upper)) if estimate >= 0.0 => {
            let upper = upper.is_finite().then_some(upper);
            s.parts_to_limit = Some(Forecast { estimate, lower, upper });
            let pace = pace_s(points);
            s.seconds_to_limit =
                pace.map(|p| Forecast { estimate: estimate * p, lower: lower * p, upper: upper.map(|u| u * p) });
            s.text += &format!(
                "; at this rate it reaches the {} limit of {} in about {estimate:.0} parts ({lower:.0} to {}{})",
                signed(c, limit),
                c.words(),
                upper.map_or("no bound".into(), |u| format!("{u:.0}")),
                pace.map_or(String::new(), |p| format!("; about {} at the recent pace", duration(estimate * p)))
            );
        }
        _ => {}
    }
    s
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::numeric::rng::SplitMix64;
    use crate::spc::charts::individuals;
    use crate::store::Numbers;

    /// Points of `dev_x_mm` values, one second apart; the calibration changes at `change`.
    pub(crate) fn points(values: &[f64], change: Option<usize>) -> Vec<Point> {
        values
            .iter()
            .enumerate()
            .map(|(i, v)| Point {
                inspection_id: 100 + i as i64,
                created_at: UtcTime::from_millis(1_800_000_000_000 + 1000 * i as i64).unwrap(),
                part_serial: Some(format!("S{i}")),
                calibration_hash: if change.is_some_and(|c| i >= c) { "new".into() } else { "old".into() },
                software_version: "v".into(),
                numbers: Numbers { dev_x_mm: *v, ..Numbers::default() },
            })
            .collect()
    }

    pub(crate) fn feature() -> Feature {
        let text = "format = \"feature-plan/1\"\nname = \"t\"\n[[feature]]\nid = \"PH001\"\ncenter_mm = [0.0, 0.0, 0.0]\n\
                    normal = [0.0, 0.0, 1.0]\ndiameter_mm = 5.0\nthickness_mm = 2.0\nx_axis = [1.0, 0.0, 0.0]\n\
                    tolerance = { position_mm = 0.2, diameter_mm = 0.05, normal_deg = 1.0 }\n";
        crate::plan::FeaturePlan::from_toml(text, "test").unwrap().features.remove(0)
    }

    fn noise(seed: u64, n: usize, sigma: f64) -> Vec<f64> {
        let mut rng = SplitMix64::new(seed);
        (0..n).map(|_| sigma * rng.normal()).collect()
    }

    fn said(values: &[f64], change: Option<usize>) -> Vec<Statement> {
        let p = points(values, change);
        let sigma = individuals(values).map(|c| c.sigma_within);
        statements(&feature(), Characteristic::DevX, &p, sigma, None, &super::super::process::events(&p))
    }

    #[test]
    fn a_two_sigma_step_at_a_calibration_change_is_one_shift_that_names_it() {
        let mut v = noise(5, 200, 0.002);
        for x in &mut v[120..] {
            *x += 0.004;
        }
        let s = said(&v, Some(120));
        assert_eq!(s.len(), 1, "{s:#?}");
        let s = &s[0];
        assert_eq!(s.kind, "shift");
        assert!(s.since_inspection_id.is_some_and(|i| (i - 220).abs() <= 3), "{s:#?}");
        assert!(s.size.is_some_and(|d| (d - 0.004).abs() < 0.0015), "{s:#?}");
        let e = s.coincides_with.as_ref().expect("the calibration change is named");
        assert_eq!((e.kind, e.inspection_id, e.from.as_str(), e.to.as_str()), ("calibration", 220, "old", "new"));
        assert!(s.text.starts_with("PH001 shifted by +"), "{}", s.text);
        assert!(s.text.contains("coincides with a calibration change at inspection 220 (old → new)"), "{}", s.text);
        // The same step without a change of calibration names nothing.
        assert!(said(&v, None)[0].coincides_with.is_none());
    }

    #[test]
    fn an_outlier_is_no_shift_but_a_level_that_holds_is() {
        // One part 40σ out among stable ones, mid-way and as the latest part.
        let mut v = noise(11, 40, 0.002);
        v[17] += 0.08;
        let s = said(&v, None);
        assert_eq!((s.len(), s[0].kind), (1, "stable"), "{s:#?}");
        let mut v = noise(12, 40, 0.002);
        v[39] += 0.08;
        assert_eq!(said(&v, None)[0].kind, "stable");
        // Two parts out is still an outlier; the same step held by three parts is a shift.
        let mut v = noise(13, 40, 0.002);
        v[20] += 0.08;
        v[21] += 0.08;
        assert_eq!(said(&v, None)[0].kind, "stable");
        for x in &mut v[20..23] {
            *x = 0.08;
        }
        let s = said(&v, None);
        assert!(s.iter().any(|s| s.kind == "shift" && s.since_inspection_id == Some(120)), "{s:#?}");
    }

    #[test]
    fn a_thousand_stable_points_are_stable_and_a_drift_is_one_drift() {
        // One false statement in about 70 000 points (CUSUM) and 0.1 % (Mann-Kendall).
        let s = said(&noise(8, 1000, 0.002), None);
        assert_eq!(s.iter().map(|s| s.kind).collect::<Vec<_>>(), ["stable"], "{s:#?}");
        assert!(s[0].text.contains("is stable") && s[0].p_value.is_some_and(|p| p >= DRIFT_ALPHA));
        // 0.05σ per part over 200: the CUSUM also signals steps along it, but the trend
        // explains the data better (BIC), and one drift is said.
        let v: Vec<f64> = noise(9, 200, 0.002).iter().enumerate().map(|(i, e)| e + 0.0001 * i as f64).collect();
        let s = said(&v, None);
        assert_eq!(s.iter().map(|s| s.kind).collect::<Vec<_>>(), ["drift"], "{s:#?}");
        let d = &s[0];
        let [lo, hi] = d.rate_interval.unwrap();
        assert!(lo <= 0.0001 && 0.0001 <= hi, "{d:#?}");
        assert!(d.text.starts_with("PH001 is drifting +x, about +10.0 µm per 100 parts") || d.text.contains("+x"));
        // The +0.1 mm limit of x (half the 0.2 mm position zone) lies ahead.
        assert_eq!(d.limit, Some(0.1));
        let f = d.parts_to_limit.unwrap();
        assert!(f.lower <= f.estimate && f.upper.is_none_or(|u| f.estimate <= u), "{f:?}");
        // 1 s between parts.
        assert!((d.seconds_to_limit.unwrap().estimate - f.estimate).abs() < 1e-9);
    }

    #[test]
    fn the_self_starting_cusum_keeps_its_promises_without_a_baseline() {
        // Without a known target the CUSUM runs on recursive residuals: 30 × 1000 stable
        // points at one false statement in about 70 000 expect 0.4 (at most 3: Poisson, 99.9 %),
        // and a 2σ step after 300 stable points is signalled within 15 parts, about 7 on average
        // (the known-target promise of spc::change, cusum_arl(0.5, 10, 2) ≈ 7.2).
        let mut false_shifts = 0;
        let mut delays = Vec::new();
        for seed in 0..30 {
            let v = noise(1000 + seed, 1000, 0.002);
            false_shifts += steps(&v, None, 0.002).len();
            let mut w = noise(2000 + seed, 400, 0.002);
            w[300..].iter_mut().for_each(|x| *x += 0.004);
            let s = steps(&w, None, 0.002);
            assert!(!s.is_empty() && s[0].signalled_at >= 300, "seed {seed}: {s:?}");
            delays.push((s[0].signalled_at - 300 + 1) as f64);
            assert!((s[0].since as i64 - 300).abs() <= 20 && (s[0].after - s[0].before - 0.004).abs() < 0.002, "{s:?}");
        }
        assert!(false_shifts <= 3, "{false_shifts} false shifts in 30 000 stable points");
        let mean_delay = delays.iter().sum::<f64>() / delays.len() as f64;
        assert!(delays.iter().all(|d| *d <= 15.0) && (mean_delay - 7.2).abs() < 2.0, "{delays:?}");
    }

    #[test]
    fn alternating_parts_oscillate_and_too_few_say_nothing() {
        let v: Vec<f64> =
            noise(3, 40, 0.0002).iter().enumerate().map(|(i, e)| e + if i % 2 == 0 { 0.002 } else { -0.002 }).collect();
        let s = said(&v, None);
        assert_eq!(s.iter().map(|s| s.kind).collect::<Vec<_>>(), ["oscillation"], "{s:#?}");
        assert!(s[0].text.contains("Nelson 4"));
        assert!(said(&noise(4, MIN_POINTS - 1, 0.002), None).is_empty());
        assert!(said(&[0.001; 30], None).is_empty(), "no variation, no σ to judge by");
    }

    #[test]
    fn a_drift_past_its_limit_is_already_beyond_it() {
        // 250 parts from +20 µm rising 0.4 µm per part: the line passes the +100 µm limit of
        // x at part 200, so the newest parts are beyond it and no forecast is made.
        let v: Vec<f64> = noise(12, 250, 0.002).iter().enumerate().map(|(i, e)| 0.02 + 0.0004 * i as f64 + e).collect();
        let s = said(&v, None);
        assert_eq!(s.len(), 1, "{s:#?}");
        assert!(s[0].kind == "drift" && s[0].parts_to_limit.is_none() && s[0].seconds_to_limit.is_none(), "{s:#?}");
        assert!(s[0].text.contains("already beyond the +100.0 µm limit of x"), "{}", s[0].text);
    }
}
