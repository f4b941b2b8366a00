//! Server-side SVG: the control chart of a characteristic (points, centre line, control and
//! tolerance limits, rule violations, calibration and software changes) and the map of a
//! part's holes (nominal positions, deviation arrows scaled and coloured by the share of the
//! tolerance used).

use crate::app::process::{CharacteristicSpc, Event, ViolationView};
use crate::plan::Feature;
use crate::store::StoredInspection;
use maud::{Markup, html};

const WIDTH: f64 = 960.0;
const HEIGHT: f64 = 260.0;
const MARGIN: f64 = 50.0;

/// A linear map of `[lo, hi]` onto `[to_lo, to_hi]`.
fn scale(v: f64, (lo, hi): (f64, f64), (to_lo, to_hi): (f64, f64)) -> f64 {
    if hi > lo { to_lo + (v - lo) / (hi - lo) * (to_hi - to_lo) } else { (to_lo + to_hi) / 2.0 }
}

/// The lines of a chart: (value, class, label).
fn lines(c: &CharacteristicSpc) -> Vec<(f64, &'static str, &'static str)> {
    let mut out = Vec::new();
    if let Some(l) = &c.location {
        out.extend([(l.center, "center", "CL"), (l.ucl, "control", "UCL"), (l.lcl, "control", "LCL")]);
    }
    if let Some(s) = &c.spec {
        out.extend(s.upper.map(|u| (u, "spec", "USL")));
        out.extend(s.lower.map(|l| (l, "spec", "LSL")));
    }
    out
}

/// Most points a chart draws: the newest (a chart of thousands of points in 960 pixels is a
/// smear and a page of megabytes; the analysis still uses every point).
pub(crate) const CHART_POINTS: usize = 400;

/// The control chart of one characteristic (its newest [`CHART_POINTS`] points); the points of
/// its rule violations are ringed.
pub(crate) fn control_chart(c: &CharacteristicSpc, violations: &[ViolationView], events: &[Event]) -> Markup {
    let first = c.points.len().saturating_sub(CHART_POINTS);
    let points = &c.points[first..];
    let lines = lines(c);
    let all = points.iter().map(|p| p.value).chain(lines.iter().map(|(v, _, _)| *v)).filter(|v| v.is_finite());
    let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    let pad = ((hi - lo) * 0.08).max(1e-9);
    let y_range = (lo - pad, hi + pad);
    let n = points.len().max(2) as f64;
    let x = |i: usize| scale(i as f64, (0.0, n - 1.0), (MARGIN, WIDTH - 20.0));
    let y = |v: f64| scale(v, y_range, (HEIGHT - 25.0, 15.0));
    // Indices into the points drawn.
    let flagged: Vec<usize> = violations
        .iter()
        .filter(|v| v.characteristic == c.characteristic)
        .flat_map(|v| v.points.iter().filter_map(|&i| i.checked_sub(first)))
        .collect();
    let events: Vec<(usize, &Event)> = events.iter().filter_map(|e| Some((e.index.checked_sub(first)?, e))).collect();
    let path: String = points
        .iter()
        .enumerate()
        .map(|(i, p)| format!("{}{:.1},{:.1}", if i == 0 { "M" } else { " L" }, x(i), y(p.value)))
        .collect();
    html! {
        @if first > 0 { p.note { "The newest " (CHART_POINTS) " of " (c.points.len()) " points; the limits and rules use all of them." } }
        svg.chart data-characteristic=(c.characteristic.name()) viewBox={ "0 0 " (WIDTH) " " (HEIGHT) } width=(WIDTH) height=(HEIGHT) {
            style { ".center{stroke:#1f6feb}.control{stroke:#cf222e;stroke-dasharray:6 4}.spec{stroke:#bf8700}.event{stroke:#8250df;stroke-dasharray:2 3}" }
            @for (v, class, label) in &lines {
                line class=(class) x1=(MARGIN) x2=(WIDTH - 20.0) y1=(y(*v)) y2=(y(*v)) stroke-width="1" {}
                text x="4" y=(y(*v) + 4.0) font-size="11" { (label) " " (format!("{v:.4}")) }
            }
            @for (i, e) in &events {
                line.event x1=(x(*i)) x2=(x(*i)) y1="10" y2=(HEIGHT - 20.0) stroke-width="1.5" {
                    title { (e.kind) " change: " (e.from) " → " (e.to) }
                }
            }
            path d=(path) fill="none" stroke="#57606a" stroke-width="1" {}
            @for (i, p) in points.iter().enumerate() {
                circle.point cx=(format!("{:.1}", x(i))) cy=(format!("{:.1}", y(p.value))) r="3" fill="#24292f" {
                    title { (p.part_serial.as_deref().unwrap_or("")) " " (format!("{:.4}", p.value)) }
                }
            }
            @for i in &flagged {
                @if let Some(p) = points.get(*i) {
                    circle.violation cx=(format!("{:.1}", x(*i))) cy=(format!("{:.1}", y(p.value))) r="7" fill="none" stroke="#cf222e" stroke-width="2" {}
                }
            }
        }
    }
}

/// Capability with its intervals.
pub(crate) fn capability_table(c: &CharacteristicSpc) -> Markup {
    let Some(cap) = &c.capability else { return html! {} };
    let index = |name: &str, e: &Option<crate::app::process::Estimate>| {
        html! { tr { th { (name) } @match e {
            Some(e) => { td.num { (format!("{:.2}", e.value)) } td.num { (format!("{:.2} – {:.2}", e.lower, e.upper)) } }
            None => { td { "–" } td {} }
        } } }
    };
    html! {
        table.capability {
            tr { th { "n = " (cap.n) } th { "estimate" } th { (format!("{:.0} % interval", 100.0 * cap.confidence)) } }
            (index("Cp", &cap.cp)) (index("Cpk", &cap.cpk)) (index("Pp", &cap.pp)) (index("Ppk", &cap.ppk))
        }
    }
}

/// The share of the tolerance a measured part uses (none for a refusal), in three bands: under
/// half, under 80 %, beyond. The bands colour the table rows (a class) and the hole map (a
/// stroke) alike; the share renders as "42 %".
#[derive(Debug, Clone, Copy)]
pub(crate) struct Used(pub Option<f64>);

impl Used {
    /// 0, 1, 2 for the bands, `None` without a share.
    fn band(self) -> Option<usize> {
        self.0.map(|u| {
            if u < 0.5 {
                0
            } else if u < 0.8 {
                1
            } else {
                2
            }
        })
    }

    /// The table row's class.
    pub(crate) fn class(self) -> &'static str {
        self.band().map_or("", |b| ["used-low", "used-mid", "used-high"][b])
    }

    /// The hole map's stroke.
    fn colour(self) -> &'static str {
        self.band().map_or("#8c959f", |b| ["#1a7f37", "#bf8700", "#cf222e"][b])
    }
}

impl maud::Render for Used {
    fn render(&self) -> Markup {
        match self.0 {
            Some(u) => html! { (format!("{:.0} %", 100.0 * u)) },
            None => html! { "–" },
        }
    }
}

/// Pixels of the position tolerance's radius on the hole map: an arrow that reaches the dashed
/// circle uses the whole tolerance.
const ZONE_PX: f64 = 30.0;

/// The part's holes at their nominal positions on the base frame's x-y plane, each with its
/// position tolerance zone (dashed, [`ZONE_PX`]) and its in-plane deviation (`dev_x_mm`,
/// `dev_y_mm`, along the feature's own axes, so that a tilted hole's height does not show as
/// a position error) as an arrow on the zone's scale, coloured by the share of the tolerance
/// used.
pub(crate) fn hole_map(holes: &[(&Feature, Option<&StoredInspection>)], used: &[Option<f64>]) -> Markup {
    let (w, h, m) = (640.0, 440.0, 80.0);
    let range =
        |v: &mut dyn Iterator<Item = f64>| v.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(x), b.max(x)));
    let x_range = range(&mut holes.iter().map(|(f, _)| f.center_mm[0]));
    let y_range = range(&mut holes.iter().map(|(f, _)| f.center_mm[1]));
    let arrow = |f: &Feature, r: &StoredInspection| {
        let (n, t) = (r.record.numbers?, f.tolerance.as_ref()?);
        let gain = ZONE_PX / (t.position_mm / 2.0);
        Some((n.dev_x_mm * gain, n.dev_y_mm * gain))
    };
    html! {
        svg #holemap viewBox={ "0 0 " (w) " " (h) } width=(w) height=(h) {
            text x="8" y="14" font-size="11" { "holes at their nominal positions (base x →, y ↑); arrows: the in-plane" }
            text x="8" y="27" font-size="11" { "deviation along each hole's own axes (dev_x →, dev_y ↑); an arrow reaching" }
            text x="8" y="40" font-size="11" { "the dashed circle uses the whole position tolerance" }
            @for ((f, r), u) in holes.iter().zip(used) {
                @let (cx, cy) = (scale(f.center_mm[0], x_range, (m, w - m)), scale(f.center_mm[1], y_range, (h - m, m)));
                circle cx=(format!("{cx:.1}")) cy=(format!("{cy:.1}")) r=(ZONE_PX) fill="none" stroke="#afb8c1" stroke-dasharray="3 3" {}
                circle cx=(format!("{cx:.1}")) cy=(format!("{cy:.1}")) r="6" fill="none" stroke=(Used(*u).colour()) stroke-width="2" {}
                text x=(cx + 8.0) y=(cy - 8.0) font-size="12" { (f.id) }
                @if let Some((dx, dy)) = r.and_then(|r| arrow(f, r)) {
                    line.deviation x1=(format!("{cx:.1}")) y1=(format!("{cy:.1}")) x2=(format!("{:.1}", cx + dx)) y2=(format!("{:.1}", cy - dy))
                        stroke=(Used(*u).colour()) stroke-width="2.5" {}
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::app::process::{SpcQuery, analyse};
    use crate::app::statements::tests::{feature, points};
    use crate::store::{InspectionRecord, Numbers, RequestKey};

    fn count(markup: &Markup, needle: &str) -> usize {
        markup.0.matches(needle).count()
    }

    #[test]
    fn a_chart_draws_its_newest_points_and_keeps_their_marks() {
        // 450 parts; the last is 20σ out: a we-1 violation at the newest point.
        let mut values: Vec<f64> = (0..450).map(|i| 0.001 * ((i * 7 % 5) as f64 - 2.0)).collect();
        values[449] = 0.03;
        let spc = analyse(&feature(), &points(&values, Some(300)), None, &SpcQuery::default(), Vec::new());
        let dev_x = &spc.characteristics[0];
        let chart = control_chart(dev_x, &spc.violations, &spc.events);
        assert_eq!(count(&chart, "class=\"point\""), CHART_POINTS);
        assert!(chart.0.contains("The newest 400 of 450 points"), "{}", chart.0);
        assert_eq!(count(&chart, "class=\"violation\""), 1);
        // The calibration change at part 300 is drawn at its place among the points shown.
        let x_of_event = (300 - 50) as f64 / (CHART_POINTS - 1) as f64 * (WIDTH - 20.0 - MARGIN) + MARGIN;
        assert!(chart.0.contains(&format!("class=\"event\" x1=\"{x_of_event}\"")), "{}", chart.0);
        // Fewer points: all drawn, no note.
        let spc = analyse(&feature(), &points(&values[..30], None), None, &SpcQuery::default(), Vec::new());
        let chart = control_chart(&spc.characteristics[0], &spc.violations, &spc.events);
        assert_eq!((count(&chart, "class=\"point\""), chart.0.contains("newest")), (30, false));
    }

    #[test]
    fn an_arrow_is_the_in_plane_deviation_on_the_zone_scale() {
        let f = feature();
        let numbers = Numbers {
            dev_x_mm: 0.03,
            dev_y_mm: -0.04,
            dev_normal_mm: 0.5,
            true_position_mm: 0.1,
            ..Numbers::default()
        };
        let row = crate::store::StoredInspection {
            id: 1,
            response_json: "{}".into(),
            record: InspectionRecord {
                key: RequestKey { cell: "c".into(), request_id: "r".into() },
                content_hash: "h".into(),
                created_at: crate::time::UtcTime::from_millis(0).unwrap(),
                feature: f.id.clone(),
                part_serial: Some("P".into()),
                verdict: crate::inspect::Verdict::Pass,
                meta_json: "{}".into(),
                calibration_hash: "c".into(),
                tolerances: f.tolerance.clone(),
                method: crate::measure::Method::Robust,
                software_version: "v".into(),
                laser_sha256: "a".into(),
                led_sha256: "b".into(),
                // The centre far off in base z (the plate's height) must not move the arrow.
                numbers: Some(Numbers { center_in_base_mm: [0.03, -0.04, 0.5], ..numbers }),
            },
        };
        let map = hole_map(&[(&f, Some(&row))], &[Some(0.5)]);
        // A single hole sits in the middle of the 640 x 440 map; 0.05 mm of a 0.1 mm radius
        // zone is half of ZONE_PX: (+0.03, -0.04) mm is (+9, +12) px (y down).
        let expected = "x1=\"320.0\" y1=\"220.0\" x2=\"329.0\" y2=\"232.0\"";
        assert!(map.0.contains(expected), "{}", map.0);
        assert!(map.0.contains("stroke=\"#bf8700\""), "half the tolerance is the middle band");
        assert_eq!(Used(Some(0.79)).class(), "used-mid");
        assert_eq!((Used(Some(0.8)).class(), Used(None).class(), Used(None).colour()), ("used-high", "", "#8c959f"));
    }
}
