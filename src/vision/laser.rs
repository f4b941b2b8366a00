//! Laser stripe centres with sub-pixel precision.
//!
//! Each laser line is scanned across its run: a line that runs mostly along u is scanned
//! column by column (its cross-profile is along v), one that runs along v row by row. In
//! every scan line the bright runs above a detection threshold are candidates; runs
//! separated by a gap of up to three pixels are one run (laser speckle breaks a stripe, and the
//! other line seen along its length, into pieces); runs far wider than a stripe (where the
//! scan runs along the other laser line, or blooming) are dropped. The centre of the
//! brightest run is the centroid of the whole profile down to 3 % of its height
//! (and three noise sigmas), with that level subtracted, so that the weights fall to zero at
//! the window's ends and pixel quantisation does not pull the centre. The window is wide
//! because speckle is: every grain across the stripe averages into the centre, which comes
//! out as well as the lens's speckle allows (a window at a quarter of the height, as in
//! clean images, leaves half the grains out and doubles the scatter). Clipped (saturated)
//! pixels count at the clipping level: the profile stays symmetric about its centre, and a
//! clipped speckled core keeps all its grains. Isolated detections that do not continue the
//! line are dropped.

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
    /// Level of the centroid window, as a fraction of the peak above background (at least
    /// three noise sigmas above it).
    pub centroid_level: f32,
    /// Runs of one scan line separated by at most this many pixels below the threshold are
    /// one run.
    pub bridge_px: usize,
    /// A detection is kept when it lies within this distance of the running median of its
    /// neighbours along the line, px.
    pub continuity_px: f64,
}

impl Default for StripeOptions {
    fn default() -> Self {
        Self {
            min_peak_fraction: 0.06,
            min_peak_sigmas: 8.0,
            max_run_px: 24,
            centroid_level: 0.03,
            bridge_px: 3,
            continuity_px: 2.5,
        }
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
}

/// Median and noise of an image from a regular sample of its pixels (every 13th pixel of
/// every 4th row, with its right neighbour; histogram medians at 1/256 of full scale).
pub fn background_level(img: &Gray) -> BackgroundLevel {
    const STEP: usize = 13;
    const ROW_STEP: usize = 4;
    let bin = 255.0 / img.full_scale;
    let (mut levels, mut diffs) = ([0u32; 256], [0u32; 256]);
    for row in img.data.chunks_exact(img.width).skip(ROW_STEP / 2).step_by(ROW_STEP) {
        for pair in row.chunks_exact(STEP) {
            let (a, b) = (pair[0], pair[1]);
            levels[((a * bin) as usize).min(255)] += 1;
            diffs[(((b - a).abs() * bin * 2.0) as usize).min(255)] += 1;
        }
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
    BackgroundLevel { median, sigma: sigma.max(0.5) }
}

impl BackgroundLevel {
    /// The level a stripe peak must reach: above the background by a fraction of full scale
    /// and by a number of noise sigmas, whichever is more.
    pub fn detect_level(&self, options: &StripeOptions, full_scale: f32) -> f32 {
        self.median + (options.min_peak_fraction * full_scale).max(options.min_peak_sigmas * self.sigma)
    }
}

/// The stripe candidates of both scan directions, from one pass over the image.
#[derive(Debug, Clone, PartialEq)]
pub struct StripeScan {
    /// The brightest acceptable run of every column (lines running along u), in column order.
    pub along_u: Vec<StripePoint>,
    /// The brightest acceptable run of every row (lines running along v), in row order.
    pub along_v: Vec<StripePoint>,
    /// Highest grey level in the image.
    pub max: f32,
    /// Pixels at full scale.
    pub clipped_pixels: usize,
}

impl StripeScan {
    /// The candidates of one scan direction.
    pub fn take(self, run: LineRun) -> Vec<StripePoint> {
        match run {
            LineRun::AlongU => self.along_u,
            LineRun::AlongV => self.along_v,
        }
    }

    /// The candidates of one scan direction, borrowed.
    pub fn of(&self, run: LineRun) -> &[StripePoint] {
        match run {
            LineRun::AlongU => &self.along_u,
            LineRun::AlongV => &self.along_v,
        }
    }
}

/// The stripe centres of one laser line, one per scan line at most, in scan order:
/// [`scan_stripe`] then [`keep_continuous`].
pub fn detect_stripe(img: &Gray, run: LineRun, bg: &BackgroundLevel, options: &StripeOptions) -> Vec<StripePoint> {
    keep_continuous(scan_stripe(img, run, bg, options), run, options.continuity_px)
}

/// The brightest acceptable run of every scan line of one direction, before the continuity
/// filter ([`scan_stripes`] for one direction).
pub fn scan_stripe(img: &Gray, run: LineRun, bg: &BackgroundLevel, options: &StripeOptions) -> Vec<StripePoint> {
    scan_stripes(img, bg, options).take(run)
}

/// A run of pixels at or above the threshold along one scan line: `start..end`, its peak.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Run {
    start: usize,
    end: usize,
    peak: f32,
}

/// The runs of one scan line as its pixels above the threshold arrive in order, and the
/// brightest acceptable one: at most `max_len` long and touching neither end of the line
/// (`len` pixels). A lit pixel at most `bridge` pixels after the open run's end extends it.
#[derive(Debug, Clone, Copy)]
struct RunTracker {
    open: Option<Run>,
    best: Option<Run>,
}

impl RunTracker {
    const EMPTY: Self = Self { open: None, best: None };

    /// Pixel `k` of the line is at or above the threshold, with `value`.
    #[inline]
    fn lit(&mut self, k: usize, value: f32, len: usize, max_len: usize, bridge: usize) {
        match &mut self.open {
            Some(run) if k <= run.end + bridge => {
                run.end = k + 1;
                run.peak = run.peak.max(value);
            }
            _ => {
                self.close(len, max_len);
                self.open = Some(Run { start: k, end: k + 1, peak: value });
            }
        }
    }

    /// The open run ended (a pixel below the threshold, or the end of the line).
    #[inline]
    fn close(&mut self, len: usize, max_len: usize) {
        if let Some(run) = self.open.take() {
            let touches_end = run.start == 0 || run.end == len;
            if run.end - run.start <= max_len && !touches_end && self.best.is_none_or(|b| run.peak > b.peak) {
                self.best = Some(run);
            }
        }
    }
}

/// The brightest acceptable run of every column and of every row, in one pass over the
/// image in memory order.
///
/// Blocks of 64 pixels are tested for a pixel at or above the threshold first (their maximum,
/// a loop the compiler vectorises); only the few pixels of a stripe are looked at one by one.
/// Each column keeps its own run state, so the column scan reads the image row by row. A
/// run is the same as when each scan line is walked on its own: a maximal stretch of pixels at
/// or above the threshold, gaps of up to `bridge_px` below it included; the brightest acceptable one of a scan line (the first of equal
/// peaks) gives its centre, see [`run_centre`].
pub fn scan_stripes(img: &Gray, bg: &BackgroundLevel, options: &StripeOptions) -> StripeScan {
    const BLOCK: usize = 64;
    let threshold = bg.detect_level(options, img.full_scale);
    let clip = img.full_scale - 0.5;
    let (w, h) = (img.width, img.height);
    let (max_len, bridge) = (options.max_run_px, options.bridge_px);
    let mut columns = vec![RunTracker::EMPTY; w];
    let mut along_v = Vec::new();
    let (mut max, mut clipped_pixels) = (0f32, 0usize);
    for (v, row) in img.data.chunks_exact(w).enumerate() {
        let mut this_row = RunTracker::EMPTY;
        let blocks = row.chunks_exact(BLOCK);
        let tail = blocks.remainder();
        let mut visit = |u0: usize, block: &[f32], block_max: f32| {
            max = max.max(block_max);
            if block_max >= clip {
                clipped_pixels += block.iter().filter(|&&x| x >= clip).count();
            }
            if block_max < threshold {
                return;
            }
            for (i, &x) in block.iter().enumerate() {
                if x >= threshold {
                    let u = u0 + i;
                    this_row.lit(u, x, w, max_len, bridge);
                    columns[u].lit(v, x, h, max_len, bridge);
                }
            }
        };
        for (b, block) in blocks.enumerate() {
            let block: &[f32; BLOCK] = block.try_into().expect("chunks_exact gives whole blocks");
            visit(b * BLOCK, block, max_of(block));
        }
        visit(row.len() - tail.len(), tail, max_of(tail));
        this_row.close(w, max_len);
        if let Some(run) = this_row.best
            && let Some((centre, peak, clipped)) = run_centre(|k| row[k], w, run, bg, clip, options)
        {
            along_v.push(StripePoint { pixel: Point2::new(centre, v as f64), peak, clipped });
        }
    }
    let mut along_u = Vec::new();
    for (u, column) in columns.iter_mut().enumerate() {
        column.close(h, max_len);
        if let Some(run) = column.best
            && let Some((centre, peak, clipped)) = run_centre(|k| img.data[k * w + u], h, run, bg, clip, options)
        {
            along_u.push(StripePoint { pixel: Point2::new(u as f64, centre), peak, clipped });
        }
    }
    StripeScan { along_u, along_v, max, clipped_pixels }
}

/// The largest of some grey levels (0 for none or for all negative). Eight lanes of maxima,
/// so that the compiler vectorises it (a single running maximum is a chain it may not
/// reorder). Not inlined: inlined for a block of known length, the loop was unrolled and
/// vectorised across its chunks instead of along them (a gather of single lanes, some 140
/// instructions a block of 64 pixels instead of some 30).
#[inline(never)]
fn max_of(levels: &[f32]) -> f32 {
    let mut lanes = [0f32; 8];
    let chunks = levels.chunks_exact(8);
    let tail = chunks.remainder();
    for c in chunks {
        for k in 0..8 {
            lanes[k] = if c[k] > lanes[k] { c[k] } else { lanes[k] };
        }
    }
    tail.iter().chain(&lanes).fold(0f32, |m, &x| if x > m { x } else { m })
}

/// Sub-pixel centre, peak and clipped count of a run of a profile (`len` samples, read by
/// `profile`): the centroid of the profile above a level at `centroid_level` of its height
/// (and at least three noise sigmas above the background), clipped pixels at the clipping
/// level. `None` when the window reaches an end of the profile.
fn run_centre(
    profile: impl Fn(usize) -> f32,
    len: usize,
    run: Run,
    bg: &BackgroundLevel,
    clip: f32,
    options: &StripeOptions,
) -> Option<(f64, f32, u16)> {
    let Run { start, end, peak } = run;
    let level = bg.median + (options.centroid_level * (peak - bg.median)).max(3.0 * bg.sigma);
    // Extend the window from the run to where the profile falls below the centroid level.
    let mut lo = start;
    while lo > 0 && profile(lo - 1) > level {
        lo -= 1;
    }
    let mut hi = end;
    while hi < len && profile(hi) > level {
        hi += 1;
    }
    if lo == 0 || hi == len {
        return None;
    }
    let (mut sum_w, mut sum_wx, mut clipped) = (0f64, 0f64, 0u16);
    for i in lo..hi {
        let p = profile(i);
        let w = f64::from((p.min(clip) - level).max(0.0));
        sum_w += w;
        sum_wx += w * i as f64;
        if p >= clip {
            clipped += 1;
        }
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
        // The median absolute residual is within the tolerance when more than half of the
        // residuals are (the element of rank n / 2 is the median).
        let within = deltas.iter().filter(|(da, dc)| (dc - slope * da).abs() <= tolerance_px).count();
        if within > deltas.len() / 2 {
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
