//! The rim of a round through hole seen at an angle, in the surface plane's own 2D
//! coordinates: the top rim is a circle in the plane; the bottom rim is the same circle moved
//! along the hole's axis (the plane's normal, into the plate) by the depth of the bore.
//!
//! A ray passes through a straight bore exactly when it crosses the top plane inside the top
//! circle and the bottom plane inside the bottom circle (the bore is convex). The outline of
//! the dark region the camera sees through the hole is therefore the boundary of the
//! intersection of the two discs' images: the top rim where the near wall is hidden, the
//! bottom rim where the far wall is in view. Its signed distance is the larger of the two
//! circles' signed distances, so an outline point's residual is `max(d_top, d_bottom)`; a
//! point where the lit surface meets a visible wall is on the top rim, residual `d_top`.
//!
//! Where a thick plate is seen steeply, the wall in view can be nearly as bright as the
//! surface and the top rim behind it all but invisible; the bottom rim, seen against the dark,
//! then fixes that side. The bottom rim is used only where the top rim is not seen (in 10°
//! sectors around the centre), so that a view that shows the top rim all round measures it
//! alone, and the model's one assumption, a straight wall along the normal, matters only
//! where nothing else is seen.

use super::Plane;
use super::circle::{Circle, CircleFitOptions};
use crate::numeric::{degrees_in_turn, median, median_at_least};
use nalgebra::{Matrix3, Matrix4, Point2, Point3, Vector2, Vector3, Vector4};

/// What a rim point is known to be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RimKind {
    /// The lit surface outside, a visible wall inside: the top rim.
    Top,
    /// The outline of the dark see-through region: top or bottom rim, as the bore decides.
    Outline,
}

/// Which rim a point was fitted to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RimBranch {
    /// The top rim, in the surface plane.
    Top,
    /// The bottom rim, the depth of the bore below it.
    Bottom,
}

/// A rim point's ray in the plane's coordinates: where it crosses the surface plane (mm), and
/// how that crossing moves per millimetre of depth below the plane (mm/mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RimRay {
    /// The ray's crossing of the surface plane, mm.
    pub on_top: Point2<f64>,
    /// The crossing's shift per mm of depth, in the plane's coordinates.
    pub per_depth: Vector2<f64>,
    /// What the point is known to be.
    pub kind: RimKind,
}

impl RimRay {
    /// The crossing at `depth_mm` below the surface plane, mm.
    pub fn at_depth(&self, depth_mm: f64) -> Point2<f64> {
        self.on_top + self.per_depth * depth_mm
    }
}

/// A bore: its top circle in the surface plane and the depth of its bottom rim (`None`: not
/// seen, the top rim alone was fitted).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bore {
    /// The top rim, mm in the plane's coordinates.
    pub circle: Circle,
    /// Depth of the bottom rim below the surface plane, mm.
    pub depth_mm: Option<f64>,
}

/// A robust bore fit.
#[derive(Debug, Clone, PartialEq)]
pub struct BoreFit {
    /// The bore.
    pub bore: Bore,
    /// Per point: used by the final fit.
    pub inliers: Vec<bool>,
    /// Per point: the rim it was fitted to.
    pub branches: Vec<RimBranch>,
    /// RMS of the inliers' residuals, mm.
    pub rms_mm: f64,
    /// The 10° sectors left out because their points lay off the bore as a whole.
    pub hidden_sectors: usize,
}

/// A 10° sector of traced rim points whose median residual about a bore is beyond this (and
/// beyond 8 times the edge's own noise) is not on that bore's rim, mm.
pub const SECTOR_OFF_MM: f64 = 0.03;

/// Per 10° sector of the points (each on the branch `bore` gives it) their median residual
/// about `bore`, mm (its top-rim points' where it has two; `None` for fewer than three points),
/// and the tolerance: a sector lies off the bore as a whole when its median residual is beyond
/// [`SECTOR_OFF_MM`] and 8 times the edge's own noise, the robust sigma of the differences
/// between neighbouring points' residuals (of one kind, in angle order) over √2, which a fit
/// pulled off the rim does not change. A rim hidden over an arc by something on the surface (a
/// dark film, dirt) is traced at that thing's edge there: its sectors lie off any one circle
/// through the rest.
fn sector_medians(rays: &[RimRay], bore: &Bore) -> ([Option<f64>; 36], f64) {
    let mut by_angle: Vec<(RimKind, f64, f64)> = rays
        .iter()
        .map(|r| {
            let d = r.on_top - bore.circle.center;
            (r.kind, d.y.atan2(d.x), branch_residual(r, bore).0)
        })
        .collect();
    // Neighbours of one kind: the outline and the top-rim edgel of one ray are two edges.
    by_angle.sort_by(|a, b| (a.0 == RimKind::Top).cmp(&(b.0 == RimKind::Top)).then(a.1.total_cmp(&b.1)));
    let mut steps: Vec<f64> =
        by_angle.windows(2).filter(|w| w[0].0 == w[1].0).map(|w| (w[1].2 - w[0].2).abs()).collect();
    let noise = if steps.is_empty() { 0.0 } else { 1.4826 * median(&mut steps) / std::f64::consts::SQRT_2 };
    let tolerance_mm = SECTOR_OFF_MM.max(8.0 * noise);
    // Per sector the residuals of the points that stand for it ([`standing_for_sector`]).
    let mut by_sector: [(Vec<f64>, Vec<f64>); 36] = std::array::from_fn(|_| (Vec::new(), Vec::new()));
    for (kind, angle, residual) in by_angle {
        let (all, top) = &mut by_sector[sector_at(angle)];
        all.push(residual);
        if kind == RimKind::Top {
            top.push(residual);
        }
    }
    let medians = by_sector.map(|(mut all, mut top)| standing_for_sector(&mut all, &mut top).map(median));
    (medians, tolerance_mm)
}

/// The points that stand for a 10° sector: its top-rim points where it has two (the outline
/// there is the bottom rim, which the fit leaves out), else all its points where it has three;
/// `None` for a sector with too few.
fn standing_for_sector<'a, T>(all: &'a mut [T], top: &'a mut [T]) -> Option<&'a mut [T]> {
    match top.len() {
        2.. => Some(top),
        _ => (all.len() >= 3).then_some(all),
    }
}

/// The largest median residual of a 10° sector of the points about `bore` ([`sector_medians`]),
/// mm, signed (outside positive): how far off the rim a hidden arc was traced.
pub fn worst_sector_offset_mm(rays: &[RimRay], bore: &Bore) -> f64 {
    sector_medians(rays, bore).0.iter().flatten().fold(0.0, |w, &m| if m.abs() > w.abs() { m } else { w })
}

/// The deepest bore considered, mm (a car-body sheet is a few millimetres thick).
const MAX_DEPTH_MM: f64 = 8.0;

/// A point's residual (mm) and the branch it has at `bore`.
fn branch_residual(ray: &RimRay, bore: &Bore) -> (f64, RimBranch) {
    let top = (ray.on_top - bore.circle.center).norm() - bore.circle.radius_mm;
    match (ray.kind, bore.depth_mm) {
        (RimKind::Outline, Some(depth)) => {
            let bottom = (ray.at_depth(depth) - bore.circle.center).norm() - bore.circle.radius_mm;
            if bottom > top { (bottom, RimBranch::Bottom) } else { (top, RimBranch::Top) }
        }
        _ => (top, RimBranch::Top),
    }
}

/// The residual of a point on `branch` (mm) and its gradient in (centre u, centre v, radius,
/// depth).
pub fn residual_gradient(ray: &RimRay, branch: RimBranch, bore: &Bore) -> (f64, Vector4<f64>) {
    let depth = bore.depth_mm.unwrap_or(0.0);
    let p = match branch {
        RimBranch::Top => ray.on_top,
        RimBranch::Bottom => ray.at_depth(depth),
    };
    let d = p - bore.circle.center;
    let dist = d.norm().max(1e-12);
    let u = d / dist;
    let along_depth = if branch == RimBranch::Bottom { u.dot(&ray.per_depth) } else { 0.0 };
    (dist - bore.circle.radius_mm, Vector4::new(-u.x, -u.y, -1.0, along_depth))
}

/// Gauss-Newton on the points `keep` selects with their `branches` held, from `start`; the
/// depth is fitted when a kept point is on the bottom rim, and held otherwise. `None` when the system is singular
/// or the radius is not positive; the depth is held within 0 ... 8 mm.
pub fn fit_bore_fixed(rays: &[RimRay], branches: &[RimBranch], keep: &[bool], start: Bore) -> Option<Bore> {
    let with_depth = rays.iter().zip(branches).zip(keep).any(|((_, b), k)| *k && *b == RimBranch::Bottom);
    // Without a kept bottom-rim point the depth is held (it still tells the branches apart).
    let mut bore = start;
    if with_depth && bore.depth_mm.is_none() {
        bore.depth_mm = Some(0.0);
    }
    for _ in 0..50 {
        let (jtj, jtr) = normal_equations(rays, branches, keep, &bore);
        let step = if with_depth {
            jtj.lu().solve(&(-jtr))?
        } else {
            let s = jtj.fixed_view::<3, 3>(0, 0).into_owned().lu().solve(&(-jtr.fixed_rows::<3>(0).into_owned()))?;
            Vector4::new(s.x, s.y, s.z, 0.0)
        };
        bore.circle.center += Vector2::new(step.x, step.y);
        bore.circle.radius_mm += step.z;
        bore.depth_mm = bore.depth_mm.map(|d| d + step.w);
        // A bore is no shallower than its top: the depth is held in 0 ... 8 mm.
        bore.depth_mm = bore.depth_mm.map(|d| d.clamp(0.0, MAX_DEPTH_MM));
        if !(bore.circle.radius_mm > 0.0) || !step.iter().all(|s| s.is_finite()) {
            return None;
        }
        if step.norm() < 1e-12 {
            break;
        }
    }
    Some(bore)
}

/// `JᵀJ` and `Jᵀr` over the kept points, in (centre u, centre v, radius, depth).
pub fn normal_equations(
    rays: &[RimRay],
    branches: &[RimBranch],
    keep: &[bool],
    bore: &Bore,
) -> (Matrix4<f64>, Vector4<f64>) {
    let mut jtj = Matrix4::zeros();
    let mut jtr = Vector4::zeros();
    for ((ray, branch), _) in rays.iter().zip(branches).zip(keep).filter(|(_, k)| **k) {
        let (r, j) = residual_gradient(ray, *branch, bore);
        jtj += j * j.transpose();
        jtr += j * r;
    }
    (jtj, jtr)
}

/// The start of a fit. The outline of a bore is a lens: the top disc and the bottom disc
/// seen through it, the latter shifted by the depth along the mean depth shift `q` of the
/// rays. For each depth (0 ... 8 mm, a scan at 0.5 mm refined at 0.1 mm) the lens's centroid
/// then gives the top centre, the outline points' larger distance to the two centres the radius, and a
/// few Gauss-Newton steps (each point on its branch) the circle; the depth whose circle fits
/// best by a truncated square cost wins. A depth of zero is the plain circle.
fn start_bore(rays: &[RimRay]) -> Option<Bore> {
    // The scan needs the shape, not every point: about 120 of each kind.
    let of_kind = |kind: RimKind| {
        let all: Vec<RimRay> = rays.iter().filter(|r| r.kind == kind).copied().collect();
        let stride = all.len().div_ceil(120).max(1);
        all.into_iter().step_by(stride).collect::<Vec<_>>()
    };
    let outline = of_kind(RimKind::Outline);
    if outline.len() < 4 {
        // No outline to scan: the top rim alone.
        let on_top: Vec<Point2<f64>> = rays.iter().map(|r| r.on_top).collect();
        let circle = super::circle::fit_circle_robust(&on_top, &CircleFitOptions::default())?.circle;
        return Some(Bore { circle, depth_mm: None });
    }
    let rays: Vec<RimRay> = outline.iter().copied().chain(of_kind(RimKind::Top)).collect();
    let rays = rays.as_slice();
    let n = outline.len() as f64;
    let centroid = outline.iter().fold(Vector2::zeros(), |a, r| a + r.on_top.coords) / n;
    let q = outline.iter().fold(Vector2::zeros(), |a, r| a + r.per_depth) / n;
    let cap_mm = 0.03;
    let at_depth = |depth: f64| -> Option<(f64, Bore)> {
        let center = Point2::from(centroid + q * (depth / 2.0));
        // On the outline, the larger of the distances to the two centres is the radius.
        let mut distances: Vec<f64> =
            outline.iter().map(|r| (r.on_top - center).norm().max((r.at_depth(depth) - center).norm())).collect();
        let radius_mm = crate::numeric::median(&mut distances);
        let mut bore = Bore { circle: Circle { center, radius_mm }, depth_mm: (depth > 0.0).then_some(depth) };
        for _ in 0..4 {
            let mut jtj = Matrix3::zeros();
            let mut jtr = Vector3::zeros();
            for r in rays {
                let (res, j) = residual_gradient(r, branch_residual(r, &bore).1, &bore);
                let j = j.fixed_rows::<3>(0).into_owned();
                jtj += j * j.transpose();
                jtr += j * res;
            }
            let step = jtj.lu().solve(&(-jtr))?;
            bore.circle.center += Vector2::new(step.x, step.y);
            bore.circle.radius_mm += step.z;
        }
        let cost = rays.iter().map(|r| branch_residual(r, &bore).0.powi(2).min(cap_mm * cap_mm)).sum::<f64>();
        (bore.circle.radius_mm > 0.0 && cost.is_finite()).then_some((cost, bore))
    };
    let best = |depths: &mut dyn Iterator<Item = f64>| {
        depths.filter_map(|d| at_depth(d.clamp(0.0, MAX_DEPTH_MM))).min_by(|a, b| a.0.total_cmp(&b.0))
    };
    let coarse = best(&mut (0..=16).map(|k| 0.5 * k as f64))?.1;
    let depth = coarse.depth_mm.unwrap_or(0.0);
    Some(best(&mut (-5..=5).map(|k| depth + 0.1 * k as f64))?.1)
}

/// Robust bore fit from `start` (or from [`start_bore`]): alternately Gauss-Newton with each
/// point on its branch, the bottom rim dropped where the top rim is seen, and trimming at
/// `options.reject_sigmas` robust sigmas, until the points used are stable.
///
/// Then whole sectors: where the points of 10° sectors lie off the bore as a whole
/// ([`sector_medians`]), something on the surface hid the rim there (a dark film, dirt: its edge
/// was traced) and pulled the fit. Those sectors are left out, the worst first (within half
/// the worst offset), and the bore fitted again, until every sector left lies on it or more
/// than half the rim is left out; [`BoreFit::hidden_sectors`] counts them.
pub fn fit_bore_robust(rays: &[RimRay], options: &CircleFitOptions, start: Option<Bore>) -> Option<BoreFit> {
    let mut fit = fit_bore_trimmed(rays, options, start, &vec![false; rays.len()])?;
    let mut hidden = [false; 36];
    let mut restarted = false;
    for _ in 0..12 {
        let (medians, tolerance) = sector_medians(rays, &fit.bore);
        // Sectors off the rim: the first fit may be pulled towards what was traced there (an arc
        // of a film's edge pulls the whole circle), so that good sectors look off too. Start
        // again, once, from a circle such an arc cannot pull, and leave out what lies off it.
        let off_rim = (0..36).any(|s| !hidden[s] && medians[s].is_some_and(|m| m.abs() > tolerance));
        if off_rim && !restarted {
            restarted = true;
            if let Some(circle) = sector_lmeds_circle(rays, fit.bore.circle.center) {
                let start = Bore { circle, depth_mm: fit.bore.depth_mm };
                let (at_start, _) = sector_medians(rays, &start);
                let unpulled: [bool; 36] = std::array::from_fn(|s| at_start[s].is_some_and(|m| m.abs() > tolerance));
                let banned: Vec<bool> = rays.iter().map(|r| unpulled[sector_of(&r.on_top, &start)]).collect();
                if unpulled.iter().filter(|h| **h).count() < hidden.len() / 2 {
                    if let Some(next) = fit_bore_trimmed(rays, options, Some(start), &banned) {
                        (fit, hidden) = (next, unpulled);
                        continue;
                    }
                }
            }
        }
        let open = |s: usize| if hidden[s] { None } else { medians[s] };
        let worst = (0..36).filter_map(open).fold(0f64, |w, m| w.max(m.abs()));
        // A sector left out while the fit was still pulled towards what hid the rim comes
        // back once it lies on the rim fitted without it.
        let back: Vec<usize> =
            (0..36).filter(|&s| hidden[s] && medians[s].is_some_and(|m| m.abs() <= tolerance)).collect();
        let too_many = hidden.iter().filter(|h| **h).count() > 18;
        if back.is_empty() && (worst <= tolerance || too_many) {
            break;
        }
        let off: Vec<usize> = if worst <= tolerance || too_many {
            Vec::new()
        } else {
            (0..36).filter(|&s| open(s).is_some_and(|m| m.abs() > tolerance.max(0.5 * worst))).collect()
        };
        off.into_iter().for_each(|s| hidden[s] = true);
        back.into_iter().for_each(|s| hidden[s] = false);
        let banned: Vec<bool> = rays.iter().map(|r| hidden[sector_of(&r.on_top, &fit.bore)]).collect();
        // Too few points left to fit: the rim is hidden, and the last fit says how much.
        match fit_bore_trimmed(rays, options, Some(fit.bore), &banned) {
            Some(next) => fit = next,
            None => break,
        }
    }
    fit.hidden_sectors = hidden.iter().filter(|h| **h).count();
    Some(fit)
}

/// The crossings of one sector, and its top-rim crossings.
type SectorPoints = (Vec<Point2<f64>>, Vec<Point2<f64>>);

/// A circle that an arc traced off the rim cannot pull: per 10° sector (about `center`) one
/// point, the median of the crossings that stand for it ([`standing_for_sector`]), and of the circles through three of them the one with the least
/// median distance of them all to it (least median of squares over every triple: nearly half
/// of the sectors may be anywhere).
fn sector_lmeds_circle(rays: &[RimRay], center: Point2<f64>) -> Option<Circle> {
    let mut by_sector: [SectorPoints; 36] = std::array::from_fn(|_| (Vec::new(), Vec::new()));
    for r in rays {
        let d = r.on_top - center;
        let (all, top) = &mut by_sector[sector_at(d.y.atan2(d.x))];
        all.push(r.on_top);
        if r.kind == RimKind::Top {
            top.push(r.on_top);
        }
    }
    let representative = |points: &[Point2<f64>]| {
        let (mut xs, mut ys): (Vec<f64>, Vec<f64>) = points.iter().map(|p| (p.x, p.y)).unzip();
        Point2::new(median(&mut xs), median(&mut ys))
    };
    let points: Vec<Point2<f64>> = by_sector
        .iter_mut()
        .filter_map(|(all, top)| standing_for_sector(all, top).map(|s| representative(s)))
        .collect();
    if points.len() < 6 {
        return None;
    }
    let mut best: Option<(f64, Circle)> = None;
    let mut distances = Vec::with_capacity(points.len());
    for i in 0..points.len() {
        for j in i + 1..points.len() {
            for k in j + 1..points.len() {
                let Some(circle) = circle_through(points[i], points[j], points[k]) else { continue };
                distances.clear();
                distances.extend(points.iter().map(|p| ((p - circle.center).norm() - circle.radius_mm).abs()));
                // Most triples lose, which a count settles without the selection.
                if best.is_some_and(|(b, _)| median_at_least(&distances, b)) {
                    continue;
                }
                let score = median(&mut distances);
                if best.is_none_or(|(b, _)| score < b) {
                    best = Some((score, circle));
                }
            }
        }
    }
    best.map(|(_, c)| c)
}

/// The circle through three points, if they are not (nearly) on a line.
fn circle_through(a: Point2<f64>, b: Point2<f64>, c: Point2<f64>) -> Option<Circle> {
    let (ab, ac) = (b - a, c - a);
    let cross = ab.x * ac.y - ab.y * ac.x;
    if cross.abs() < 1e-9 * ab.norm_squared().max(ac.norm_squared()) {
        return None;
    }
    let (bb, cc) = (ab.norm_squared(), ac.norm_squared());
    let offset = Vector2::new(ac.y * bb - ab.y * cc, ab.x * cc - ac.x * bb) / (2.0 * cross);
    Some(Circle { center: a + offset, radius_mm: offset.norm() })
}

/// The 10° sector (around the bore's centre) of a point's crossing of the surface plane.
fn sector_of(on_top: &Point2<f64>, bore: &Bore) -> usize {
    let d = on_top - bore.circle.center;
    sector_at(d.y.atan2(d.x))
}

/// The 10° sector of an angle about a bore's centre, rad.
fn sector_at(angle: f64) -> usize {
    ((degrees_in_turn(angle) / 10.0) as usize).min(35)
}

/// [`fit_bore_robust`] before the sectors' test, the `banned` points never used (nor counted
/// in the trimming threshold).
fn fit_bore_trimmed(
    rays: &[RimRay],
    options: &CircleFitOptions,
    start: Option<Bore>,
    banned: &[bool],
) -> Option<BoreFit> {
    let mut bore = match start {
        Some(b) => b,
        None => start_bore(rays)?,
    };
    let mut keep = vec![true; rays.len()];
    let mut branches = vec![RimBranch::Top; rays.len()];
    for round in 0..20 {
        let residuals: Vec<f64> = rays
            .iter()
            .zip(branches.iter_mut())
            .map(|(r, b)| {
                let (res, branch) = branch_residual(r, &bore);
                *b = branch;
                res
            })
            .collect();
        let threshold =
            options.threshold(residuals.iter().zip(banned).filter(|(_, b)| !**b).map(|(r, _)| r.abs()).collect());
        let mut next: Vec<bool> = residuals.iter().zip(banned).map(|(r, b)| !b && r.abs() <= threshold).collect();
        drop_bottom_where_top_is_seen(rays, &branches, &mut next, &bore);
        if next.iter().filter(|k| **k).count() < 4 {
            return None;
        }
        let stable = next == keep && round > 0;
        keep = next;
        bore = fit_bore_fixed(rays, &branches, &keep, bore)?;
        if stable {
            break;
        }
    }
    // The branches are those the last fit used. A depth at its bounds is not determined by
    // the bottom rim: the top rim alone then.
    let mut used_bottom = branches.iter().zip(&keep).any(|(b, k)| *k && *b == RimBranch::Bottom);
    let at_bound = bore.depth_mm.is_some_and(|d| !(0.01..=MAX_DEPTH_MM - 0.01).contains(&d));
    if used_bottom && at_bound {
        for (k, b) in keep.iter_mut().zip(&branches) {
            *k &= *b == RimBranch::Top;
        }
        bore = fit_bore_fixed(rays, &branches, &keep, bore)?;
        used_bottom = false;
    }
    if !used_bottom {
        bore.depth_mm = None;
        branches.iter_mut().for_each(|b| *b = RimBranch::Top);
    }
    let (sum, count) = rays
        .iter()
        .zip(&branches)
        .zip(&keep)
        .filter(|(_, k)| **k)
        .map(|((r, b), _)| residual_gradient(r, *b, &bore).0.powi(2))
        .fold((0.0, 0usize), |(s, n), r2| (s + r2, n + 1));
    Some(BoreFit { bore, inliers: keep, branches, rms_mm: (sum / count.max(1) as f64).sqrt(), hidden_sectors: 0 })
}

/// Unselects the bottom-rim points in the 10° sectors (around the centre) where the top rim
/// is seen: at least two top-rim points kept there.
fn drop_bottom_where_top_is_seen(rays: &[RimRay], branches: &[RimBranch], keep: &mut [bool], bore: &Bore) {
    if !branches.contains(&RimBranch::Bottom) {
        return;
    }
    let sector = |p: Point2<f64>| sector_of(&p, bore);
    let mut top = [0usize; 36];
    for ((ray, branch), k) in rays.iter().zip(branches).zip(keep.iter()) {
        if *k && *branch == RimBranch::Top {
            top[sector(ray.on_top)] += 1;
        }
    }
    for ((ray, branch), k) in rays.iter().zip(branches).zip(keep.iter_mut()) {
        if *branch == RimBranch::Bottom && top[sector(ray.on_top)] >= 2 {
            *k = false;
        }
    }
}

/// The ray of a rim point seen along `direction` (sensor frame, from the origin) through
/// `plane` (its normal towards the sensor), in the plane coordinates of `origin` (a point of
/// the plane) and axes `e1`, `e2`; `None` for a ray that misses the plane.
pub fn rim_ray(
    direction: &Vector3<f64>,
    kind: RimKind,
    plane: &Plane,
    frame: (&Point3<f64>, &Vector3<f64>, &Vector3<f64>),
) -> Option<RimRay> {
    let (origin, e1, e2) = frame;
    let p = plane.intersect_ray(direction)? - origin;
    // Deeper by t: n·X = offset - t, so X = direction (offset - t) / (n·direction).
    let per_depth = -direction / plane.normal.dot(direction);
    Some(RimRay {
        on_top: Point2::new(p.dot(e1), p.dot(e2)),
        per_depth: Vector2::new(per_depth.dot(e1), per_depth.dot(e2)),
        kind,
    })
}

/// The covariance of (centre u, centre v, radius) of a fitted bore, `s² (JᵀJ)⁻¹` with the
/// depth marginalised, for residual variance `variance` (mm²).
pub fn circle_covariance(
    rays: &[RimRay],
    branches: &[RimBranch],
    keep: &[bool],
    bore: &Bore,
    variance: f64,
) -> Option<Matrix3<f64>> {
    let (jtj, _) = normal_equations(rays, branches, keep, bore);
    let c = if bore.depth_mm.is_some() {
        jtj.try_inverse()?.fixed_view::<3, 3>(0, 0).into_owned()
    } else {
        jtj.fixed_view::<3, 3>(0, 0).into_owned().try_inverse()?
    };
    Some(c * variance)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::circle::fit_circle_robust;
    use nalgebra::Unit;

    #[test]
    fn a_circle_through_three_points_and_one_no_arc_can_pull() {
        let c = circle_through(Point2::new(3.0, 2.0), Point2::new(1.0, 4.0), Point2::new(-1.0, 2.0)).unwrap();
        assert!((c.center - Point2::new(1.0, 2.0)).norm() < 1e-12 && (c.radius_mm - 2.0).abs() < 1e-12, "{c:?}");
        assert!(circle_through(Point2::new(0.0, 0.0), Point2::new(1.0, 1.0), Point2::new(2.0, 2.0)).is_none());
        // A rim of radius 4 mm whose arc over 120° was traced 1 mm outside it (a film's edge):
        // the least-median circle is the rim's (to the sag of a sector's median point: a start).
        let rays: Vec<RimRay> = (0..360)
            .map(|k| {
                let a = (k as f64).to_radians();
                let r = if k < 120 { 5.0 } else { 4.0 };
                RimRay {
                    on_top: Point2::new(0.3 + r * a.cos(), -0.2 + r * a.sin()),
                    per_depth: Vector2::zeros(),
                    kind: RimKind::Outline,
                }
            })
            .collect();
        let c = sector_lmeds_circle(&rays, Point2::new(0.8, 0.3)).unwrap();
        assert!((c.center - Point2::new(0.3, -0.2)).norm() < 0.03 && (c.radius_mm - 4.0).abs() < 0.03, "{c:?}");
    }

    /// A bore of radius 4 mm, 3 mm deep, in a plate through (0, 0, 100) mm tilted `tilt_deg`
    /// about the y axis: the outline and top-rim points a camera at the origin sees, as rays
    /// in the plane's coordinates about the true centre.
    fn seen(tilt_deg: f64) -> Vec<RimRay> {
        let t = tilt_deg.to_radians();
        let normal = Unit::new_normalize(Vector3::new(t.sin(), 0.0, -t.cos()));
        let center = Point3::new(0.0, 0.0, 100.0);
        let plane = Plane::through(&center, normal);
        let (e1, e2) = plane.basis(&Vector3::x());
        let (r, depth) = (4.0, 3.0);
        let mut rays = Vec::new();
        for k in 0..720 {
            let a = std::f64::consts::TAU * k as f64 / 720.0;
            let top = center + (e1 * a.cos() + e2 * a.sin()) * r;
            let bottom = top - normal.into_inner() * depth;
            // A top point is on the outline when its ray crosses the bottom plane inside the
            // bottom circle; a bottom point when its ray crosses the top plane inside the top.
            let frame = (&center, &e1, &e2);
            let at_top = rim_ray(&top.coords, RimKind::Outline, &plane, frame).unwrap();
            let top_on_outline = (at_top.at_depth(depth) - Point2::origin()).norm() < r;
            let at_bottom = rim_ray(&bottom.coords, RimKind::Outline, &plane, frame).unwrap();
            let bottom_on_outline = (at_bottom.on_top - Point2::origin()).norm() < r;
            if top_on_outline {
                rays.push(at_top);
            } else {
                // Seen against a wall: the top rim's own edge is invisible on half of these.
                if k % 2 == 0 {
                    rays.push(RimRay { kind: RimKind::Top, ..at_top });
                }
                if bottom_on_outline {
                    rays.push(at_bottom);
                }
            }
        }
        rays
    }

    #[test]
    fn a_steep_bore_is_recovered_from_its_outline_and_the_top_rim_where_seen() {
        for tilt in [0.0, 20.0, 42.0, 45.0] {
            let rays = seen(tilt);
            let fit = fit_bore_robust(&rays, &CircleFitOptions::default(), None).unwrap();
            assert!(fit.bore.circle.center.coords.norm() < 1e-9, "{tilt}°: {}", fit.bore.circle.center);
            assert!((fit.bore.circle.radius_mm - 4.0).abs() < 1e-9, "{tilt}°: {}", fit.bore.circle.radius_mm);
            assert!(fit.rms_mm < 1e-9);
        }
    }

    #[test]
    fn without_any_top_rim_behind_the_wall_the_bottom_rim_fixes_that_side() {
        // Only the outline: at 42° its far side is the bottom rim alone.
        let rays = seen(42.0);
        let outline: Vec<RimRay> = rays.into_iter().filter(|r| r.kind == RimKind::Outline).collect();
        let fit = fit_bore_robust(&outline, &CircleFitOptions::default(), None).unwrap();
        assert!(fit.bore.circle.center.coords.norm() < 1e-9, "{}", fit.bore.circle.center);
        assert!((fit.bore.circle.radius_mm - 4.0).abs() < 1e-9);
        assert!((fit.bore.depth_mm.unwrap() - 3.0).abs() < 1e-9, "{:?}", fit.bore.depth_mm);
        let bottom = fit.branches.iter().filter(|b| **b == RimBranch::Bottom).count();
        assert!(bottom > 100, "{bottom} outline points on the bottom rim");
        // The plain circle through the same points is far off.
        let plain =
            fit_circle_robust(&outline.iter().map(|r| r.on_top).collect::<Vec<_>>(), &CircleFitOptions::default())
                .unwrap();
        assert!(plain.circle.center.coords.norm() > 0.05 || (plain.circle.radius_mm - 4.0).abs() > 0.05);
    }
}
