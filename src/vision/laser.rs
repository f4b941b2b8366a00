//! Laser stripe centres with sub-pixel precision.
//!
//! Each laser line is scanned across its run: a line that runs mostly along u is scanned
//! column by column (its cross-profile is along v), one that runs along v row by row. In
//! every scan line the bright runs above a detection threshold are candidates; runs far
//! wider than a stripe (where the scan runs along the other laser line, or blooming) are
//! dropped. The centre of the brightest run is the centroid of the profile above a level at
//! a quarter of its height, with that level subtracted, so that the weights fall to zero
//! at the run's ends and pixel quantisation does not pull the centre. Clipped (saturated)
//! pixels keep their place in the centroid: a glint shifts it little, and it is reported.
//! Isolated detections that do not continue the line are dropped.

use super::image::Gray;
use crate::numeric::median;
use nalgebra::Point2;

/// Along which image axis a laser line runs, so which way its cross-profile is scanned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LineRun {
    /// The line runs mostly along u: scan each column (profile along v).
    AlongU,
    /// The line runs mostly along v: scan each row (profile along u).
    AlongV,
}

/// Options of the stripe detector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StripeOptions {
    /// Detection threshold above the background, as a fraction of full scale.
    pub min_peak_fraction: f32,
    /// ... and at least this many noise sigmas.
    pub min_peak_sigmas: f32,
    /// Widest run accepted as a stripe, px.
    pub max_run_px: usize,
    /// Level of the centroid window, as a fraction of the peak above background.
    pub centroid_level: f32,
    /// A detection is kept when it lies within this distance of the running median of its
    /// neighbours along the line, px.
    pub continuity_px: f64,
}

impl Default for StripeOptions {
    fn default() -> Self {
        Self { min_peak_fraction: 0.06, min_peak_sigmas: 8.0, max_run_px: 24, centroid_level: 0.25, continuity_px: 2.5 }
    }
}

/// One sub-pixel stripe centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StripePoint {
    /// Centre, px (u, v).
    pub pixel: Point2<f64>,
    /// Peak grey level of the run.
    pub peak: f32,
    /// Number of clipped pixels in the run.
    pub clipped: u16,
}

/// Background and noise of a mostly dark image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BackgroundLevel {
    /// Median grey level.
    pub median: f32,
    /// Robust noise sigma (1.4826 MAD of neighbour differences / sqrt 2).
    pub sigma: f32,
    /// Highest grey level in the image.
    pub max: f32,
    /// Pixels at full scale.
    pub clipped_pixels: usize,
}

/// Median, noise and maximum of an image: median and noise from a regular sample of its
/// pixels (histogram medians at 1/256 of full scale), maximum and clipped count from all of
/// them.
pub fn background_level(img: &Gray) -> BackgroundLevel {
    const STEP: usize = 13;
    let clip = img.full_scale - 0.5;
    let bin = 255.0 / img.full_scale;
    let (mut levels, mut diffs) = ([0u32; 256], [0u32; 256]);
    let mut i = 0;
    while i + 1 < img.data.len() {
        let (a, b) = (img.data[i], img.data[i + 1]);
        levels[((a * bin) as usize).min(255)] += 1;
        diffs[(((b - a).abs() * bin * 2.0) as usize).min(255)] += 1;
        i += STEP;
    }
    let median_bin = |hist: &[u32; 256]| {
        let total: u32 = hist.iter().sum();
        let mut seen = 0;
        hist.iter()
            .position(|&c| {
                seen += c;
                seen * 2 >= total
            })
            .unwrap_or(0) as f32
    };
    let median = (median_bin(&levels) + 0.5) / bin;
    let sigma = 1.4826 * (median_bin(&diffs) + 0.5) / (2.0 * bin) / std::f32::consts::SQRT_2;
    // Eight lanes of maxima and counts, so that the pass over every pixel vectorises.
    let (mut lanes_max, mut lanes_clipped) = ([0f32; 8], [0u32; 8]);
    let chunks = img.data.chunks_exact(8);
    let tail = chunks.remainder();
    for c in chunks {
        for k in 0..8 {
            lanes_max[k] = if c[k] > lanes_max[k] { c[k] } else { lanes_max[k] };
            lanes_clipped[k] += u32::from(c[k] >= clip);
        }
    }
    let max = tail.iter().chain(&lanes_max).copied().fold(0.0f32, f32::max);
    let clipped_pixels =
        lanes_clipped.iter().map(|&c| c as usize).sum::<usize>() + tail.iter().filter(|&&v| v >= clip).count();
    BackgroundLevel { median, sigma: sigma.max(0.5), max, clipped_pixels }
}

/// The stripe centres of one laser line, one per scan line at most, in scan order:
/// [`scan_stripe`] then [`keep_continuous`].
pub fn detect_stripe(img: &Gray, run: LineRun, bg: &BackgroundLevel, options: &StripeOptions) -> Vec<StripePoint> {
    keep_continuous(scan_stripe(img, run, bg, options), run, options.continuity_px)
}

/// The brightest acceptable run of every scan line, before the continuity filter.
pub fn scan_stripe(img: &Gray, run: LineRun, bg: &BackgroundLevel, options: &StripeOptions) -> Vec<StripePoint> {
    let threshold = bg.median + (options.min_peak_fraction * img.full_scale).max(options.min_peak_sigmas * bg.sigma);
    let clip = img.full_scale - 0.5;
    let mut points = Vec::new();
    let mut emit = |scan: usize, profile: &[f32]| {
        if let Some((centre, peak, clipped)) = brightest_run_centre(profile, threshold, bg.median, clip, options) {
            let pixel = match run {
                LineRun::AlongU => Point2::new(scan as f64, centre),
                LineRun::AlongV => Point2::new(centre, scan as f64),
            };
            points.push(StripePoint { pixel, peak, clipped });
        }
    };
    match run {
        LineRun::AlongV => {
            for (v, row) in img.data.chunks_exact(img.width).enumerate() {
                emit(v, row);
            }
        }
        LineRun::AlongU => {
            // Columns are gathered a strip of 16 at a time, reading whole row segments, so
            // that the scan down each column reads contiguous memory.
            const STRIP: usize = 16;
            let (w, h) = (img.width, img.height);
            let mut strip = vec![0f32; STRIP * h];
            for u0 in (0..w).step_by(STRIP) {
                let n = STRIP.min(w - u0);
                for v in 0..h {
                    for (k, &value) in img.data[v * w + u0..v * w + u0 + n].iter().enumerate() {
                        strip[k * h + v] = value;
                    }
                }
                for k in 0..n {
                    emit(u0 + k, &strip[k * h..(k + 1) * h]);
                }
            }
        }
    }
    points
}

/// Sub-pixel centre, peak and clipped count of the brightest acceptable run of a profile.
fn brightest_run_centre(
    profile: &[f32],
    threshold: f32,
    background: f32,
    clip: f32,
    options: &StripeOptions,
) -> Option<(f64, f32, u16)> {
    let mut best: Option<(usize, usize, f32)> = None;
    let mut k = 0;
    while k < profile.len() {
        if profile[k] < threshold {
            k += 1;
            continue;
        }
        let start = k;
        let mut peak = 0f32;
        while k < profile.len() && profile[k] >= threshold {
            peak = peak.max(profile[k]);
            k += 1;
        }
        let touches_end = start == 0 || k == profile.len();
        if k - start <= options.max_run_px && !touches_end && best.is_none_or(|(_, _, p)| peak > p) {
            best = Some((start, k, peak));
        }
    }
    let (start, end, peak) = best?;
    let level = background + options.centroid_level * (peak - background);
    // Extend the window from the run to where the profile falls below the centroid level.
    let mut lo = start;
    while lo > 0 && profile[lo - 1] > level {
        lo -= 1;
    }
    let mut hi = end;
    while hi < profile.len() && profile[hi] > level {
        hi += 1;
    }
    let (mut sum_w, mut sum_wx, mut clipped) = (0f64, 0f64, 0u16);
    for (i, &p) in profile.iter().enumerate().take(hi).skip(lo) {
        let w = f64::from((p - level).max(0.0));
        sum_w += w;
        sum_wx += w * i as f64;
        if p >= clip {
            clipped += 1;
        }
    }
    if clipped > 0 {
        // A clipped top carries no position; its flanks do. The midpoint of the crossings of
        // the half level on both flanks (linear interpolation between pixel centres).
        let half = 0.5 * (background + clip);
        let left = (lo..hi).find(|&i| profile[i] >= half)?;
        let right = (lo..hi).rev().find(|&i| profile[i] >= half)?;
        if left == 0 || right + 1 >= profile.len() {
            return None;
        }
        let cross = |a: usize, b: usize| {
            let (pa, pb) = (f64::from(profile[a]), f64::from(profile[b]));
            a as f64 + (b as f64 - a as f64) * (f64::from(half) - pa) / (pb - pa)
        };
        return Some((0.5 * (cross(left - 1, left) + cross(right + 1, right)), peak, clipped));
    }
    (sum_w > 0.0).then(|| (sum_wx / sum_w, peak, clipped))
}

/// Drops detections that do not continue the line: the neighbours within ±12 scan lines,
/// seen from the point, must lie on a line through it (median slope) to within
/// `tolerance_px` (median absolute residual). One-sided neighbourhoods at the end of a
/// segment work as well as symmetric ones. Chains steeper than 50° from the run axis are
/// dropped: they are the other laser line, seen along its length.
pub fn keep_continuous(points: Vec<StripePoint>, run: LineRun, tolerance_px: f64) -> Vec<StripePoint> {
    let split = |p: &StripePoint| match run {
        LineRun::AlongU => (p.pixel.x, p.pixel.y),
        LineRun::AlongV => (p.pixel.y, p.pixel.x),
    };
    const REACH: f64 = 12.0;
    let mut kept = Vec::with_capacity(points.len());
    let mut deltas: Vec<(f64, f64)> = Vec::with_capacity(32);
    let mut slopes: Vec<f64> = Vec::with_capacity(32);
    let mut lo = 0;
    for p in &points {
        let (along, across) = split(p);
        while split(&points[lo]).0 < along - REACH {
            lo += 1;
        }
        deltas.clear();
        for q in points[lo..].iter().take_while(|q| split(q).0 <= along + REACH) {
            let (a, c) = split(q);
            if a != along {
                deltas.push((a - along, c - across));
            }
        }
        if deltas.len() < 4 {
            continue;
        }
        slopes.clear();
        slopes.extend(deltas.iter().map(|(da, dc)| dc / da));
        let slope = median(&mut slopes);
        // A line running more than 50° away from the scan's run axis belongs to the other
        // scan (it is the other laser line crossing these scan lines).
        if slope.abs() > 1.2 {
            continue;
        }
        slopes.clear();
        slopes.extend(deltas.iter().map(|(da, dc)| (dc - slope * da).abs()));
        if median(&mut slopes) <= tolerance_px {
            kept.push(*p);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A horizontal Gaussian stripe at sub-pixel row `v0`, integrated over each pixel.
    fn stripe_image(v0: f64, sigma: f64, peak: f32) -> Gray {
        let (w, h) = (64, 48);
        let mut img = Gray::new(w, h, 5.0, 255.0);
        for v in 0..h {
            // Integrate the Gaussian over the pixel [v - 0.5, v + 0.5] with 20 sub-samples.
            let value: f64 = (0..20)
                .map(|s| {
                    let y = v as f64 - 0.5 + (s as f64 + 0.5) / 20.0;
                    (-(y - v0).powi(2) / (2.0 * sigma * sigma)).exp()
                })
                .sum::<f64>()
                / 20.0;
            for u in 0..w {
                img.data[v * w + u] = (5.0 + f64::from(peak) * value).min(255.0) as f32;
            }
        }
        img
    }

    #[test]
    fn stripe_centre_is_sub_pixel_for_any_phase() {
        for phase in [0.0, 0.13, 0.25, 0.5, 0.77] {
            let img = stripe_image(20.0 + phase, 1.8, 200.0);
            let bg = background_level(&img);
            let points = detect_stripe(&img, LineRun::AlongU, &bg, &StripeOptions::default());
            assert!(points.len() > 50);
            for p in &points {
                assert!((p.pixel.y - (20.0 + phase)).abs() < 0.02, "phase {phase}: {}", p.pixel.y);
            }
        }
    }

    #[test]
    fn a_clipped_glint_still_centres() {
        let img = stripe_image(30.3, 2.0, 600.0);
        let bg = background_level(&img);
        let points = detect_stripe(&img, LineRun::AlongU, &bg, &StripeOptions::default());
        for p in &points {
            assert!(p.clipped > 0 && (p.pixel.y - 30.3).abs() < 0.05, "{p:?}");
        }
    }

    #[test]
    fn a_black_image_has_no_stripe() {
        let img = Gray::new(64, 48, 3.0, 255.0);
        let bg = background_level(&img);
        assert!(detect_stripe(&img, LineRun::AlongU, &bg, &StripeOptions::default()).is_empty());
    }
}
