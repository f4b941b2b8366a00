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

/// The control chart of one characteristic; the points of its rule violations are ringed.
pub(crate) fn control_chart(c: &CharacteristicSpc, violations: &[ViolationView], events: &[Event]) -> Markup {
    let values: Vec<f64> = c.points.iter().map(|p| p.value).collect();
    let lines = lines(c);
    let all = values.iter().chain(lines.iter().map(|(v, _, _)| v)).copied().filter(|v| v.is_finite());
    let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    let pad = ((hi - lo) * 0.08).max(1e-9);
    let y_range = (lo - pad, hi + pad);
    let n = c.points.len().max(2) as f64;
    let x = |i: usize| scale(i as f64, (0.0, n - 1.0), (MARGIN, WIDTH - 20.0));
    let y = |v: f64| scale(v, y_range, (HEIGHT - 25.0, 15.0));
    let flagged: Vec<usize> = violations
        .iter()
        .filter(|v| v.characteristic == c.characteristic)
        .flat_map(|v| v.points.iter().copied())
        .collect();
    let path: String = values
        .iter()
        .enumerate()
        .map(|(i, v)| format!("{}{:.1},{:.1}", if i == 0 { "M" } else { " L" }, x(i), y(*v)))
        .collect();
    html! {
        svg.chart data-characteristic=(c.characteristic.name()) viewBox={ "0 0 " (WIDTH) " " (HEIGHT) } width=(WIDTH) height=(HEIGHT) {
            style { ".center{stroke:#1f6feb}.control{stroke:#cf222e;stroke-dasharray:6 4}.spec{stroke:#bf8700}.event{stroke:#8250df;stroke-dasharray:2 3}" }
            @for (v, class, label) in &lines {
                line class=(class) x1=(MARGIN) x2=(WIDTH - 20.0) y1=(y(*v)) y2=(y(*v)) stroke-width="1" {}
                text x="4" y=(y(*v) + 4.0) font-size="11" { (label) " " (format!("{v:.4}")) }
            }
            @for e in events {
                line.event x1=(x(e.index)) x2=(x(e.index)) y1="10" y2=(HEIGHT - 20.0) stroke-width="1.5" {
                    title { (e.kind) " change: " (e.from) " → " (e.to) }
                }
            }
            path d=(path) fill="none" stroke="#57606a" stroke-width="1" {}
            @for (i, p) in c.points.iter().enumerate() {
                circle.point cx=(format!("{:.1}", x(i))) cy=(format!("{:.1}", y(p.value))) r="3" fill="#24292f" {
                    title { (p.part_serial.as_deref().unwrap_or("")) " " (format!("{:.4}", p.value)) }
                }
            }
            @for i in &flagged {
                @if let Some(p) = c.points.get(*i) {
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

fn used_colour(used: Option<f64>) -> &'static str {
    match used {
        Some(u) if u < 0.5 => "#1a7f37",
        Some(u) if u < 0.8 => "#bf8700",
        Some(_) => "#cf222e",
        None => "#8c959f",
    }
}

/// Pixels of the position tolerance's radius on the hole map: an arrow that reaches the dashed
/// circle uses the whole tolerance.
const ZONE_PX: f64 = 30.0;

/// The part's holes on the base frame's x-y plane: nominal positions, each hole's position
/// tolerance zone (dashed, [`ZONE_PX`]) and its measured centre's deviation as an arrow on the
/// zone's scale, coloured by the share of the tolerance used.
pub(crate) fn hole_map(holes: &[(&Feature, Option<&StoredInspection>)], used: &[Option<f64>]) -> Markup {
    let (w, h, m) = (640.0, 420.0, 60.0);
    let range =
        |v: &mut dyn Iterator<Item = f64>| v.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(x), b.max(x)));
    let x_range = range(&mut holes.iter().map(|(f, _)| f.center_mm[0]));
    let y_range = range(&mut holes.iter().map(|(f, _)| f.center_mm[1]));
    let arrow = |f: &Feature, r: &StoredInspection| {
        let (n, t) = (r.record.numbers?, f.tolerance.as_ref()?);
        let gain = ZONE_PX / (t.position_mm / 2.0);
        Some(((n.center_in_base_mm[0] - f.center_mm[0]) * gain, (n.center_in_base_mm[1] - f.center_mm[1]) * gain))
    };
    html! {
        svg #holemap viewBox={ "0 0 " (w) " " (h) } width=(w) height=(h) {
            text x="8" y="16" font-size="11" { "base x →, y ↑; an arrow reaching the dashed circle uses the whole position tolerance" }
            @for ((f, r), u) in holes.iter().zip(used) {
                @let (cx, cy) = (scale(f.center_mm[0], x_range, (m, w - m)), scale(f.center_mm[1], y_range, (h - m, m)));
                circle cx=(format!("{cx:.1}")) cy=(format!("{cy:.1}")) r=(ZONE_PX) fill="none" stroke="#afb8c1" stroke-dasharray="3 3" {}
                circle cx=(format!("{cx:.1}")) cy=(format!("{cy:.1}")) r="6" fill="none" stroke=(used_colour(*u)) stroke-width="2" {}
                text x=(cx + 8.0) y=(cy - 8.0) font-size="12" { (f.id) }
                @if let Some((dx, dy)) = r.and_then(|r| arrow(f, r)) {
                    line.deviation x1=(format!("{cx:.1}")) y1=(format!("{cy:.1}")) x2=(format!("{:.1}", cx + dx)) y2=(format!("{:.1}", cy - dy))
                        stroke=(used_colour(*u)) stroke-width="2.5" {}
                }
            }
        }
    }
}
