//! Locating the hole in the LED image (Gao et al. 2018, "FCCSP"): median filter, Otsu
//! threshold, 8-connected blob analysis with size and aspect filters, then the FCCSP
//! centre of the chosen blob as the first sub-pixel estimate.
//!
//! The blob search runs on an 8 x 8 reduced copy of the image (8-pixel means, which with the
//! median also remove most of the noise), so that it costs well under a millisecond on a 1300 x 1030 image; FCCSP
//! then runs at full resolution inside the blob's window.

use super::image::Gray;
use nalgebra::{Matrix3, Point2, Vector3};

/// Factor of the reduced image used for the blob search.
const REDUCE: usize = 8;

/// A dark blob of the LED image, in full-resolution pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Blob {
    /// Area centroid, px.
    pub centroid_px: [f64; 2],
    /// Area, px².
    pub area_px2: f64,
    /// Semi-axes of the moment ellipse (major, minor), px.
    pub semi_axes_px: [f64; 2],
    /// Angle of the major axis from the u axis, rad.
    pub angle_rad: f64,
    /// Bounding box `[u_min, v_min, u_max, v_max]`, px.
    pub bbox_px: [f64; 4],
    /// The blob touches the image border.
    pub touches_border: bool,
}

impl Blob {
    /// The centroid as a point.
    pub fn centroid(&self) -> Point2<f64> {
        Point2::new(self.centroid_px[0], self.centroid_px[1])
    }

    /// Minor over major semi-axis.
    pub fn aspect(&self) -> f64 {
        self.semi_axes_px[1] / self.semi_axes_px[0].max(1e-9)
    }
}

/// The blob analysis of an LED image.
#[derive(Debug, Clone, PartialEq)]
pub struct BlobAnalysis {
    /// Otsu threshold on the filtered image (grey level).
    pub threshold: f32,
    /// Median level of the pixels above the threshold (the lit surface).
    pub lit_level: f32,
    /// Median level of the pixels below the threshold (the hole).
    pub dark_level: f32,
    /// All dark blobs larger than the smallest area considered, largest first.
    pub blobs: Vec<Blob>,
    /// Fraction of the pixels at full scale, in the rows the reduced copy was made from
    /// (every eighth).
    pub clipped_fraction: f64,
}

/// Reduces by [`REDUCE`] and median-filters 3 x 3; with the fraction of the pixels read that
/// are at full scale.
fn reduced_median(img: &Gray) -> (Vec<f32>, usize, usize, f64) {
    // One cell of the reduced grid is the mean of the 8 adjacent pixels of one of its 8 rows:
    // an eighth of the memory traffic of a full mean, which matters more than the arithmetic
    // here; the median that follows removes what noise is left.
    let (w, h) = (img.width / REDUCE, img.height / REDUCE);
    let mut small = vec![0f32; w * h];
    let scale = 1.0 / REDUCE as f32;
    let clip = img.full_scale - 0.5;
    let mut clipped = 0usize;
    for (y, out) in small.chunks_exact_mut(w).enumerate() {
        let start = (y * REDUCE + REDUCE / 2) * img.width;
        let row = &img.data[start..start + w * REDUCE];
        for (o, c) in out.iter_mut().zip(row.chunks_exact(REDUCE)) {
            *o = c.iter().sum::<f32>() * scale;
            clipped += c.iter().filter(|&&v| v >= clip).count();
        }
    }
    let clipped_fraction = clipped as f64 / (w * h * REDUCE).max(1) as f64;
    let mut filtered = small.clone();
    for y in 1..h.saturating_sub(1) {
        let (up, mid, down) =
            (&small[(y - 1) * w..y * w], &small[y * w..(y + 1) * w], &small[(y + 1) * w..(y + 2) * w]);
        let out = &mut filtered[y * w..(y + 1) * w];
        for x in 1..w.saturating_sub(1) {
            out[x] = median9([
                up[x - 1],
                up[x],
                up[x + 1],
                mid[x - 1],
                mid[x],
                mid[x + 1],
                down[x - 1],
                down[x],
                down[x + 1],
            ]);
        }
    }
    (filtered, w, h, clipped_fraction)
}

/// Median of nine values by the 19-exchange sorting network (Paeth, Graphics Gems), unrolled
/// and branch-free, so that it stays in registers.
#[inline(always)]
fn median9(mut p: [f32; 9]) -> f32 {
    macro_rules! exchange {
        ($($a:literal $b:literal),*) => {$(
            let (lo, hi) = if p[$a] < p[$b] { (p[$a], p[$b]) } else { (p[$b], p[$a]) };
            p[$a] = lo;
            p[$b] = hi;
        )*};
    }
    exchange!(1 2, 4 5, 7 8, 0 1, 3 4, 6 7, 1 2, 4 5, 7 8, 0 3, 5 8, 4 7, 3 6, 1 4, 2 5, 4 7, 4 2, 6 4, 4 2);
    p[4]
}

/// A 256-bin histogram of grey levels spanning `0..=full_scale`.
fn histogram(values: &[f32], full_scale: f32) -> [u64; 256] {
    let mut hist = [0u64; 256];
    let scale = 255.0 / full_scale;
    for &v in values {
        hist[((v * scale) as usize).min(255)] += 1;
    }
    hist
}

/// Median grey level of the bins `from..to` of a histogram (bin centres), 0 when empty.
fn histogram_median(hist: &[u64; 256], from: usize, to: usize, full_scale: f32) -> f32 {
    let total: u64 = hist[from..to].iter().sum();
    let mut seen = 0;
    for (i, &c) in hist.iter().enumerate().take(to).skip(from) {
        seen += c;
        if seen * 2 >= total && total > 0 {
            return (i as f32 + 0.5) * full_scale / 255.0;
        }
    }
    0.0
}

/// Otsu's threshold over the bins `0..to` of a histogram, as a grey level.
fn otsu_bins(hist: &[u64; 256], to: usize, full_scale: f32) -> f32 {
    let hist = &hist[..to];
    let total: u64 = hist.iter().sum();
    let sum_all: f64 = hist.iter().enumerate().map(|(i, &c)| i as f64 * c as f64).sum();
    let (mut w0, mut sum0, mut best, mut best_t) = (0u64, 0f64, -1f64, 0usize);
    for (t, &c) in hist.iter().enumerate() {
        w0 += c;
        if w0 == 0 {
            continue;
        }
        let w1 = total - w0;
        if w1 == 0 {
            break;
        }
        sum0 += t as f64 * c as f64;
        let m0 = sum0 / w0 as f64;
        let m1 = (sum_all - sum0) / w1 as f64;
        let between = w0 as f64 * w1 as f64 * (m0 - m1).powi(2);
        if between > best {
            best = between;
            best_t = t;
        }
    }
    (best_t as f32 + 1.0) * full_scale / 255.0
}

/// Otsu's threshold over a 256-bin histogram spanning `0..=full_scale`.
pub fn otsu_threshold(values: &[f32], full_scale: f32) -> f32 {
    otsu_bins(&histogram(values, full_scale), 256, full_scale)
}

/// Finds the dark blobs of an LED image: median filter, Otsu, 8-connected components.
/// Blobs smaller than `min_area_px2` (full-resolution px²) are dropped.
pub fn find_dark_blobs(img: &Gray, min_area_px2: f64) -> BlobAnalysis {
    let (small, w, h, clipped_fraction) = reduced_median(img);
    let (threshold, lit_level, dark_level) = dark_class(&small, img.full_scale);
    if !(dark_level < 0.5 * lit_level) {
        return BlobAnalysis { threshold, lit_level, dark_level, blobs: Vec::new(), clipped_fraction };
    }
    let mut labels = vec![u32::MAX; w * h];
    let mut blobs = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if labels[start] != u32::MAX || small[start] >= threshold {
            continue;
        }
        let label = blobs.len() as u32;
        labels[start] = label;
        stack.push(start);
        let mut m = Moments::default();
        while let Some(i) = stack.pop() {
            let (x, y) = (i % w, i / w);
            m.add(x, y);
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if labels[j] == u32::MAX && small[j] < threshold {
                        labels[j] = label;
                        stack.push(j);
                    }
                }
            }
        }
        blobs.push(m.blob(w, h));
    }
    let mut blobs: Vec<Blob> = blobs.into_iter().filter(|b| b.area_px2 >= min_area_px2).collect();
    blobs.sort_by(|a, b| b.area_px2.total_cmp(&a.area_px2));
    BlobAnalysis { threshold, lit_level, dark_level, blobs, clipped_fraction }
}

/// The threshold of the dark class and the lit and dark levels. A hole is dark against the
/// lit surface. Where Otsu splits two lit surfaces (the plate and a surface behind its edge,
/// or the shading of one), the dark class is not dark: split the darker class again, at most
/// twice; with no dark class, there is no hole (the caller sees `dark >= lit / 2`).
fn dark_class(small: &[f32], full_scale: f32) -> (f32, f32, f32) {
    let hist = histogram(small, full_scale);
    let bin_of = |t: f32| ((t * 255.0 / full_scale).round() as usize).min(256);
    let levels = |t: f32| {
        let b = bin_of(t);
        (histogram_median(&hist, b, 256, full_scale), histogram_median(&hist, 0, b, full_scale))
    };
    let mut threshold = otsu_bins(&hist, 256, full_scale);
    let (mut lit_level, mut dark_level) = levels(threshold);
    for _ in 0..2 {
        if dark_level < 0.5 * lit_level || bin_of(threshold) < 2 {
            break;
        }
        threshold = otsu_bins(&hist, bin_of(threshold), full_scale);
        (lit_level, dark_level) = levels(threshold);
    }
    (threshold, lit_level, dark_level)
}

/// Sums of one component's cells in the reduced grid, for its moments and bounding box.
struct Moments {
    n: f64,
    su: f64,
    sv: f64,
    suu: f64,
    svv: f64,
    suv: f64,
    cells_min: (usize, usize),
    cells_max: (usize, usize),
}

impl Default for Moments {
    fn default() -> Self {
        Self {
            n: 0.0,
            su: 0.0,
            sv: 0.0,
            suu: 0.0,
            svv: 0.0,
            suv: 0.0,
            cells_min: (usize::MAX, usize::MAX),
            cells_max: (0, 0),
        }
    }
}

impl Moments {
    /// Adds the reduced cell `(x, y)`, at the full-resolution centre of the cell.
    fn add(&mut self, x: usize, y: usize) {
        let (u, v) = ((x * REDUCE) as f64 + (REDUCE - 1) as f64 / 2.0, (y * REDUCE + REDUCE / 2) as f64);
        self.n += 1.0;
        self.su += u;
        self.sv += v;
        self.suu += u * u;
        self.svv += v * v;
        self.suv += u * v;
        self.cells_min = (self.cells_min.0.min(x), self.cells_min.1.min(y));
        self.cells_max = (self.cells_max.0.max(x), self.cells_max.1.max(y));
    }

    /// The blob of these moments in a reduced grid of `w` x `h` cells.
    fn blob(&self, w: usize, h: usize) -> Blob {
        let n = self.n;
        let area = n * (REDUCE * REDUCE) as f64;
        let (mu, mv) = (self.su / n, self.sv / n);
        // Cell variance (REDUCE^2 / 12) added back for the quantisation of the reduced grid.
        let q = (REDUCE * REDUCE) as f64 / 12.0;
        let (cuu, cvv, cuv) = (self.suu / n - mu * mu + q, self.svv / n - mv * mv + q, self.suv / n - mu * mv);
        let tr = cuu + cvv;
        let disc = ((cuu - cvv).powi(2) / 4.0 + cuv * cuv).sqrt();
        let (l0, l1) = (tr / 2.0 + disc, (tr / 2.0 - disc).max(0.0));
        let angle = 0.5 * (2.0 * cuv).atan2(cuu - cvv);
        let ((umin, vmin), (umax, vmax)) = (self.cells_min, self.cells_max);
        Blob {
            centroid_px: [mu, mv],
            area_px2: area,
            semi_axes_px: [2.0 * l0.sqrt(), 2.0 * l1.sqrt()],
            angle_rad: angle,
            bbox_px: [
                (umin * REDUCE) as f64 - 0.5,
                (vmin * REDUCE) as f64 - 0.5,
                ((umax + 1) * REDUCE) as f64 - 0.5,
                ((vmax + 1) * REDUCE) as f64 - 0.5,
            ],
            touches_border: umin == 0 || vmin == 0 || umax + 1 >= w || vmax + 1 >= h,
        }
    }
}

/// FCCSP centre of a dark region: in the window, the count `m_j` of pixels darker than
/// `threshold` in each row satisfies `m_j^2 = 4 r^2 - 4 (s_j - o_y)^2`, a quadratic in the
/// row coordinate; the least-squares quadratic gives `o_y = -c1 / (2 c2)`, and columns give
/// `o_x` likewise. `None` when either fit is degenerate.
pub fn fccsp_center(img: &Gray, bbox_px: [f64; 4], threshold: f32) -> Option<Point2<f64>> {
    let clamp = |x: f64, n: usize| (x.round().max(0.0) as usize).min(n - 1);
    let (u0, v0) = (clamp(bbox_px[0], img.width), clamp(bbox_px[1], img.height));
    let (u1, v1) = (clamp(bbox_px[2], img.width), clamp(bbox_px[3], img.height));
    // Every second row and column of the window: the counts double, the fit does not change
    // in expectation, and the first estimate costs a quarter.
    let mut rows = vec![0f64; v1 - v0 + 1];
    let mut cols = vec![0f64; u1 - u0 + 1];
    for v in (v0..=v1).step_by(2) {
        let row = &img.data[v * img.width..(v + 1) * img.width];
        for u in (u0..=u1).step_by(2) {
            if row[u] < threshold {
                rows[v - v0] += 2.0;
                cols[u - u0] += 2.0;
            }
        }
    }
    let rows: Vec<(usize, f64)> = rows.into_iter().enumerate().step_by(2).collect();
    let cols: Vec<(usize, f64)> = cols.into_iter().enumerate().step_by(2).collect();
    let centre = |counts: &[(usize, f64)], offset: usize| -> Option<f64> {
        let mut ata = Matrix3::zeros();
        let mut atb = Vector3::zeros();
        // Rows that only graze the blob are dominated by noise: use the inner part.
        let max = counts.iter().map(|c| c.1).fold(0.0, f64::max);
        for &(k, m) in counts.iter().filter(|(_, m)| *m > 0.25 * max) {
            let s = (k + offset) as f64;
            let row = Vector3::new(1.0, s, s * s);
            ata += row * row.transpose();
            atb += row * (m * m);
        }
        let c = ata.lu().solve(&atb)?;
        (c.z < 0.0).then(|| -c.y / (2.0 * c.z))
    };
    Some(Point2::new(centre(&cols, u0)?, centre(&rows, v0)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disc_image(cu: f64, cv: f64, r: f64) -> Gray {
        let (w, h) = (320, 240);
        let mut img = Gray::new(w, h, 150.0, 255.0);
        for v in 0..h {
            for u in 0..w {
                if ((u as f64 - cu).powi(2) + (v as f64 - cv).powi(2)).sqrt() < r {
                    img.data[v * w + u] = 5.0;
                }
            }
        }
        img
    }

    #[test]
    fn finds_the_disc_and_its_fccsp_centre() {
        let img = disc_image(170.3, 110.6, 40.0);
        let analysis = find_dark_blobs(&img, 100.0);
        assert_eq!(analysis.blobs.len(), 1);
        let blob = &analysis.blobs[0];
        assert!((blob.centroid() - Point2::new(170.3, 110.6)).norm() < 1.5);
        assert!((blob.semi_axes_px[0] - 40.0).abs() < 2.0 && blob.aspect() > 0.9);
        assert!(!blob.touches_border);
        let c = fccsp_center(&img, blob.bbox_px, analysis.threshold).unwrap();
        assert!((c - Point2::new(170.3, 110.6)).norm() < 0.3, "{c}");
    }

    #[test]
    fn the_median_network_is_the_median() {
        let mut rng = crate::numeric::rng::SplitMix64::new(3);
        for _ in 0..2000 {
            let p: [f32; 9] = std::array::from_fn(|_| (rng.below(20)) as f32);
            let mut sorted = p;
            sorted.sort_by(f32::total_cmp);
            assert_eq!(median9(p), sorted[4], "{p:?}");
        }
    }

    #[test]
    fn otsu_splits_two_levels() {
        let values: Vec<f32> = (0..1000).map(|i| if i % 3 == 0 { 10.0 } else { 200.0 }).collect();
        let t = otsu_threshold(&values, 255.0);
        assert!(t > 10.0 && t <= 200.0);
    }
}
