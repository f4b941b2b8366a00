//! Sub-pixel rim edgels of the hole in the LED image.
//!
//! Rays leave a point inside the hole. Walking outwards, the profile is dark (the hole,
//! or the background seen through it), may rise to an intermediate level (the inner wall
//! that a tilted, thick plate shows), and finally rises to the lit surface. Two edges are
//! taken from it: the first rise out of the dark, the outline of what is seen through the
//! hole ([`RimEdgeKind::Outline`]: the top rim where no wall is in view, the bottom rim where
//! it is), and the top rim, the first point outwards where the profile reaches most of the
//! surface level, refined to the peak of the derivative just inside it. Where the two are
//! one edge the edgel is the outline; where a wall lies between them the top rim is a
//! separate edgel ([`RimEdgeKind::Top`], or [`RimEdgeKind::FaintTop`] when the wall is nearly
//! as bright as the surface and its edge cannot be trusted). Which rim an outline edgel is on
//! is for the fit to decide, with the plane (`geometry::bore`).
//!
//! The sub-pixel position of an edge is the centroid of the derivative over that one edge
//! (bounded where the derivative stops falling away from its peak, so that a nearby edge does
//! not pull it): for a box-filtered step, the centroid of the derivative of the interpolated
//! profile is the step itself, whatever its phase.

use super::image::Gray;
use nalgebra::{Point2, Vector2};

/// Options of the rim search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RimOptions {
    /// Number of rays of the first pass.
    pub rays: usize,
    /// Number of points of the second pass, along the normals of the fitted rim.
    pub refine_points: usize,
    /// The rise that counts as leaving the dark (the outline of what is seen through the
    /// hole, a lit wall or the surface), as a fraction from the dark level to the surface level.
    pub outline_fraction: f32,
    /// The level of the surface plateau outside the rim, as the same fraction.
    pub plateau_fraction: f32,
    /// Sample step along the ray for the sub-pixel refinement, px.
    pub fine_step_px: f64,
    /// The smallest step from the wall to the surface that makes a top-rim edgel more than
    /// faint, as the same fraction.
    pub top_contrast_fraction: f32,
}

impl Default for RimOptions {
    fn default() -> Self {
        Self {
            rays: 360,
            refine_points: 720,
            outline_fraction: 0.15,
            plateau_fraction: 0.85,
            fine_step_px: 0.25,
            top_contrast_fraction: 0.15,
        }
    }
}

/// Where to search: a point inside the hole and the range of distances to the rim.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RimSearch {
    /// A point inside the hole, px.
    pub inside_px: Point2<f64>,
    /// Nearest distance from `inside_px` at which the rim may lie, px.
    pub min_radius_px: f64,
    /// Farthest distance, px.
    pub max_radius_px: f64,
    /// Grey level of the lit surface around the hole.
    pub surface_level: f32,
    /// Grey level inside the hole.
    pub dark_level: f32,
}

/// What an edgel is an edge of.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RimEdgeKind {
    /// The outline of the dark region seen through the hole.
    Outline,
    /// The top rim, with a wall inside it.
    Top,
    /// The top rim where the wall inside it is nearly as bright as the surface.
    FaintTop,
}

/// One rim edgel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RimEdgel {
    /// Sub-pixel position, px.
    pub pixel: Point2<f64>,
    /// Ray angle from the u axis, rad.
    pub angle_rad: f64,
    /// Grey level 3 px outside the edge (the lit surface).
    pub outer_level: f32,
    /// Grey level 3 px inside the edge.
    pub inner_level: f32,
    /// The surface just outside the edge is clipped.
    pub outer_clipped: bool,
    /// What it is an edge of.
    pub kind: RimEdgeKind,
}

/// The rim search over all rays.
#[derive(Debug, Clone, PartialEq)]
pub struct RimTrace {
    /// The edgels found: one outline edgel per ray that found one, and a top-rim edgel
    /// beside it where a wall lies between them.
    pub edgels: Vec<RimEdgel>,
    /// Rays that left the image before reaching the surface.
    pub rays_leaving_image: usize,
    /// Rays that found no rise out of the dark.
    pub rays_without_edge: usize,
}

/// Traces the rim along `options.rays` rays: each half of them on its own thread where a
/// core is free (the rays are independent; the edgels come in ray order either way).
pub fn trace_rim(img: &Gray, search: &RimSearch, options: &RimOptions) -> RimTrace {
    let half = options.rays / 2;
    let (mut trace, rest) = rayon::join(
        || trace_rays(img, search, options, 0..half),
        || trace_rays(img, search, options, half..options.rays),
    );
    trace.edgels.extend(rest.edgels);
    trace.rays_leaving_image += rest.rays_leaving_image;
    trace.rays_without_edge += rest.rays_without_edge;
    trace
}

/// [`trace_rim`] along the rays numbered `rays` (of `options.rays` round the circle).
fn trace_rays(img: &Gray, search: &RimSearch, options: &RimOptions, rays: std::ops::Range<usize>) -> RimTrace {
    let span = search.surface_level - search.dark_level;
    let clip = img.full_scale - 0.5;
    let mut trace = RimTrace { edgels: Vec::with_capacity(options.rays), rays_leaving_image: 0, rays_without_edge: 0 };
    let (mut radii, mut coarse, mut outer): (Vec<f64>, Vec<f32>, Vec<f32>) =
        (Vec::with_capacity(1024), Vec::with_capacity(1024), Vec::with_capacity(256));
    for k in rays {
        let angle = std::f64::consts::TAU * k as f64 / options.rays as f64;
        let dir = Vector2::new(angle.cos(), angle.sin());
        // Only radii checked below are read.
        let at = |r: f64| img.sample_inside(search.inside_px + dir * r);
        // The coarse profile at 1 px from the smallest to the largest radius, or to where the
        // ray leaves the image. Its samples are read only where the search below looks: the
        // outer quarter, and from the inside out to the rim.
        radii.clear();
        let mut r = search.min_radius_px;
        while r <= search.max_radius_px {
            radii.push(r);
            r += 1.0;
        }
        // The ray's points inside the image are a prefix of them (the image's rectangle is
        // convex, and each coordinate of `inside + dir * r` is monotone in r as rounded too):
        // cut where it leaves, found by bisection instead of a check at every radius.
        let inside = |r: f64| img.can_sample(search.inside_px + dir * r);
        let cut = if radii.first().is_some_and(|&r| inside(r)) { radii.partition_point(|&r| inside(r)) } else { 0 };
        let left = cut < radii.len();
        radii.truncate(cut);
        let ray_surface = ray_surface_level(&mut outer, &radii, &at, search, span);
        let rise_level = search.dark_level + options.outline_fraction * (ray_surface - search.dark_level);
        // The first place where three consecutive samples leave the dark is the outline; go
        // on to where five consecutive samples reach the surface plateau: the top rim is the
        // rise just before it.
        let plateau_level = search.dark_level + options.plateau_fraction * (ray_surface - search.dark_level);
        // Samples are read lazily (NaN: not read yet); a window of `len` samples at or
        // above a level cannot contain a sample below it, so the search jumps past one.
        coarse.clear();
        coarse.resize(radii.len(), f32::NAN);
        let mut first_run = |from: usize, len: usize, level: f32| -> Option<usize> {
            let mut i = from;
            'window: while i + len <= radii.len() {
                for j in (i..i + len).rev() {
                    if coarse[j].is_nan() {
                        coarse[j] = at(radii[j]);
                    }
                    if !(coarse[j] >= level) {
                        i = j + 1;
                        continue 'window;
                    }
                }
                return Some(i);
            }
            None
        };
        let k_rise = first_run(0, 3, rise_level);
        let r_lit = k_rise.and_then(|k| first_run(k, 5, plateau_level)).map(|k| search.min_radius_px + k as f64);
        let (Some(k_rise), Some(r_lit)) = (k_rise, r_lit) else {
            *(if left { &mut trace.rays_leaving_image } else { &mut trace.rays_without_edge }) += 1;
            continue;
        };
        let r_rise = search.min_radius_px + k_rise as f64;
        // The derivative's peak lies outwards of where the rise starts, by up to the blur.
        let r_dark =
            subpixel_rise(img, search.inside_px, dir, r_rise - 2.0, (r_rise + 3.0).min(r_lit), options.fine_step_px);
        let r_top = subpixel_rise(img, search.inside_px, dir, r_lit - 4.0, r_lit + 1.0, options.fine_step_px);
        let ray = Ray { origin: search.inside_px, dir, angle, clip };
        match (r_dark, r_top) {
            (None, None) => trace.rays_without_edge += 1,
            _ => ray.push_edgels(
                img,
                r_dark,
                r_top,
                options.top_contrast_fraction * (ray_surface - search.dark_level),
                &mut trace.edgels,
            ),
        }
    }
    trace
}

/// The surface level of a ray, taken from its outer quarter (LED shading varies across a
/// tilted plate), never below the global level's half; the global level when the ray is short.
fn ray_surface_level(
    outer: &mut Vec<f32>,
    radii: &[f64],
    at: &impl Fn(f64) -> f32,
    search: &RimSearch,
    span: f32,
) -> f32 {
    outer.clear();
    outer.extend(radii[radii.len() * 3 / 4..].iter().map(|&r| at(r)));
    if outer.len() >= 4 {
        let mid = outer.len() / 2;
        (*outer.select_nth_unstable_by(mid, f32::total_cmp).1).max(search.dark_level + 0.5 * span)
    } else {
        search.surface_level
    }
}

/// One ray of the trace.
struct Ray {
    origin: Point2<f64>,
    dir: Vector2<f64>,
    angle: f64,
    clip: f32,
}

impl Ray {
    /// The ray's edgels from its outline (`r_dark`) and top-rim (`r_top`) edges, px along it:
    /// one outline edgel where they are one edge or only one was found; where a wall lies
    /// between them, both, the top rim faint when its step from the wall's level halfway is
    /// under `min_top_step`.
    fn push_edgels(
        &self,
        img: &Gray,
        r_dark: Option<f64>,
        r_top: Option<f64>,
        min_top_step: f32,
        out: &mut Vec<RimEdgel>,
    ) {
        let edgel = |r: f64, kind| edgel_at(img, self.origin, self.dir, r, self.angle, self.clip, kind);
        match (r_dark, r_top) {
            (Some(dark), Some(top)) if top - dark > SAME_EDGE_PX => {
                out.push(edgel(dark, RimEdgeKind::Outline));
                let wall = img.sample(self.origin + self.dir * (0.5 * (dark + top))).unwrap_or(0.0);
                let mut top_edgel = edgel(top, RimEdgeKind::Top);
                if top_edgel.outer_level - wall < min_top_step {
                    top_edgel.kind = RimEdgeKind::FaintTop;
                }
                out.push(top_edgel);
            }
            (_, Some(top)) => out.push(edgel(top, RimEdgeKind::Outline)),
            (Some(dark), None) => out.push(edgel(dark, RimEdgeKind::Outline)),
            (None, None) => {}
        }
    }
}

/// Two edges nearer than this across the rim are one, px.
pub const SAME_EDGE_PX: f64 = 1.5;

/// The edgel at `r_edge` along `dir` from `origin`, with its levels.
pub fn edgel_at(
    img: &Gray,
    origin: Point2<f64>,
    dir: Vector2<f64>,
    r_edge: f64,
    angle: f64,
    clip: f32,
    kind: RimEdgeKind,
) -> RimEdgel {
    let at = |r: f64| img.sample(origin + dir * r);
    let outer = at(r_edge + 3.0).unwrap_or(0.0);
    RimEdgel {
        pixel: origin + dir * r_edge,
        angle_rad: angle,
        outer_level: outer,
        inner_level: at(r_edge - 3.0).unwrap_or(0.0),
        outer_clipped: outer >= clip || at(r_edge + 1.5).is_some_and(|v| v >= clip),
        kind,
    }
}

/// The sub-pixel position of the rising edge (dark to lit, along `dir`) whose derivative
/// peaks in `[peak_from, peak_to]` (distances along `dir` from `origin`, px): the centroid of
/// the derivative over that one edge. `None` when the profile leaves the image or does not
/// rise there.
pub fn subpixel_rise(
    img: &Gray,
    origin: Point2<f64>,
    dir: Vector2<f64>,
    peak_from: f64,
    peak_to: f64,
    step: f64,
) -> Option<f64> {
    // Fine profile from 2 px before to 2 px after the peak window, plus 1 px for the
    // central difference: the distances first (accumulated step by step), then, both ends
    // inside the image (and so every point between), the samples, without a check each.
    let (r_from, r_to) = (peak_from - 2.0, peak_to + 2.0);
    let (first, end) = (r_from - 1.0, r_to + 1.0 + 1e-9);
    let mut n = 0usize;
    let mut s = first;
    let mut last = first;
    while s <= end {
        last = s;
        n += 1;
        s += step;
    }
    if n == 0 || !img.can_sample(origin + dir * first) || !img.can_sample(origin + dir * last) {
        return None;
    }
    let mut stack = [0f32; FINE_ON_STACK];
    let mut heap = Vec::new();
    let fine: &mut [f32] = if n <= FINE_ON_STACK {
        &mut stack[..n]
    } else {
        heap.resize(n, 0.0);
        &mut heap
    };
    let mut s = first;
    for v in fine.iter_mut() {
        *v = img.sample_inside(origin + dir * s);
        s += step;
    }
    // Central difference over +-1 px; grad(j) is at r_from + j * step.
    let half = (1.0 / step).round() as usize;
    if fine.len() <= 2 * half {
        return None;
    }
    let len = fine.len() - 2 * half;
    let grad = |j: usize| fine[j + 2 * half] - fine[j];
    let radius_of = |j: usize| r_from + j as f64 * step;
    let j_lo = ((peak_from - r_from) / step).round().max(0.0) as usize;
    let j_hi = (((peak_to - r_from) / step).round() as usize).min(len - 1);
    let j_peak = (j_lo..=j_hi).max_by(|&a, &b| grad(a).total_cmp(&grad(b)))?;
    let peak = grad(j_peak);
    if !(peak > 0.0) {
        return None;
    }
    let floor = 0.1 * peak;
    let mut lo = j_peak;
    while lo > 0 && grad(lo - 1) > floor && grad(lo - 1) <= grad(lo) {
        lo -= 1;
    }
    let mut hi = j_peak;
    while hi + 1 < len && grad(hi + 1) > floor && grad(hi + 1) <= grad(hi) {
        hi += 1;
    }
    let (mut sw, mut swr) = (0f64, 0f64);
    for j in lo..=hi {
        let w = f64::from(grad(j) - floor);
        sw += w;
        swr += w * radius_of(j);
    }
    (sw > 0.0).then(|| swr / sw)
}

/// Fine samples of one edge kept on the stack (a window of up to 30 px at 0.25 px).
const FINE_ON_STACK: usize = 128;

#[cfg(test)]
mod tests {
    use super::*;

    /// A dark disc on a lit surface, each pixel the exact-ish area fraction (16 x 16 samples).
    fn disc(cu: f64, cv: f64, r: f64) -> Gray {
        let (w, h) = (200, 200);
        let mut img = Gray::new(w, h, 0.0, 255.0);
        for v in 0..h {
            for u in 0..w {
                let mut inside = 0;
                for sy in 0..16 {
                    for sx in 0..16 {
                        let x = u as f64 - 0.5 + (sx as f64 + 0.5) / 16.0;
                        let y = v as f64 - 0.5 + (sy as f64 + 0.5) / 16.0;
                        if (x - cu).powi(2) + (y - cv).powi(2) < r * r {
                            inside += 1;
                        }
                    }
                }
                img.data[v * w + u] = 160.0 - 150.0 * inside as f32 / 256.0;
            }
        }
        img
    }

    #[test]
    fn edgels_lie_on_the_true_circle() {
        let (cu, cv, r) = (101.3, 98.7, 55.25);
        let img = disc(cu, cv, r);
        let search = RimSearch {
            inside_px: Point2::new(100.0, 100.0),
            min_radius_px: 20.0,
            max_radius_px: 90.0,
            surface_level: 160.0,
            dark_level: 10.0,
        };
        let trace = trace_rim(&img, &search, &RimOptions::default());
        assert_eq!(trace.edgels.len(), 360);
        let mut worst = 0f64;
        let mut mean = 0.0;
        for e in &trace.edgels {
            let d = ((e.pixel.x - cu).powi(2) + (e.pixel.y - cv).powi(2)).sqrt() - r;
            worst = worst.max(d.abs());
            mean += d / trace.edgels.len() as f64;
        }
        assert!(worst < 0.12, "worst radial error {worst} px, mean {mean}");
        eprintln!("worst {worst} mean {mean}");
        assert!(mean.abs() < 0.01, "mean radial error {mean} px");
    }
}
