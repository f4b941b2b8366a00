//! Inner corners of a checkerboard target (calib-dataset.md): found whole, in the target's
//! corner order, to a few hundredths of a pixel.
//!
//! 1. **Candidates.** A 2 x 2 reduced copy of the image is smoothed with a Gaussian
//!    (σ = 1.5 reduced px) and the saddle response `Ixy² − Ixx·Iyy` (minus the
//!    determinant of the Hessian, positive at a saddle) is computed; its local maxima are the
//!    candidates. A candidate is kept when a ring of samples around it shows exactly four
//!    alternating dark and bright sectors whose boundaries come in opposite pairs (the two
//!    grid lines through the corner). The corners where the board's outer squares meet the
//!    white plate show only two sectors on that ring, so they are never candidates.
//! 2. **Grid.** From a seed candidate and its nearest neighbours along its two grid lines,
//!    the grid grows cell by cell: each empty cell next to the grid is predicted from the
//!    cells already accepted (linear extrapolation along a row or column, or the fourth
//!    corner of a parallelogram), and takes the nearest unused candidate within about a third
//!    of the local spacing whose grid lines run along the links to its neighbours. This
//!    tolerates perspective, since the spacing changes slowly from one cell to the next. The
//!    grid must come out as a full `cols x rows` rectangle.
//! 3. **Order.** The grid's axes are assigned to the target's x (a row of `cols` corners) and
//!    y (a column of `rows` corners) so that, in the image (u right, v down), the cross
//!    product of x (corner 0 → 1) and y (corner 0 → `cols`) is positive: the target's z
//!    (x × y) points away from the camera. Of the orders left, those whose corner 0 has a
//!    dark square on its +x+y side are preferred (square (1, 1) of the target is black, which
//!    decides the order of a board with an even count); a board with both counts odd is
//!    symmetric under a half turn, and then corner 0 is the one nearer the image's top-left
//!    (smaller u + v).
//! 4. **Sub-pixel.** Each corner is refined at full resolution by gradient orthogonality
//!    (Förstner 1987; OpenCV's `cornerSubPix`): every gradient `g` at a pixel `p` near the
//!    corner `q` is orthogonal to `p − q` on the edges, so `q = (Σ w g gᵀ)⁻¹ Σ w g gᵀ p`,
//!    iterated with the window re-centred on `q`. The image around a corner is point
//!    symmetric with inverted grey levels (`I(q + d) = c − I(q − d)`) under any affine view,
//!    any symmetric blur and the light smoothing used here, so `g(q + d) = g(q − d)` and the
//!    true corner is a fixed point of that iteration: tilt and defocus do not bias it. The
//!    window's weight `(1 − r²/h²)²` falls smoothly to zero at its radius `h`, a fraction of
//!    the local spacing, so that the estimate moves continuously with `q`.
//! 5. **Consistency.** Each corner must lie on the line through its two neighbours along a
//!    row and along a column (straight lines stay straight under perspective).
//!
//! Pixel (0, 0) is the centre of the top-left pixel; u is the column, v the row.

use super::image::Gray;
use nalgebra::{Point2, Vector2};
use std::collections::{BTreeMap, BTreeSet};
use std::f64::consts::{PI, TAU};

/// Gaussian σ of the smoothing before the saddle response, px of the 2 x 2 reduced image.
const SADDLE_SIGMA: f64 = 1.5;
/// Half-size of the non-maximum suppression of the saddle response, reduced px.
const NMS_RADIUS: usize = 3;
/// Saddle responses below this fraction of the strongest are not candidates.
const RESPONSE_FRACTION: f32 = 0.02;
/// Radius of the ring of the sector test, reduced px (8 px at full resolution: inside the
/// smallest square the detector is meant for, 40 px, even foreshortened by a 35° tilt).
const RING_RADIUS: f64 = 4.0;
/// Samples on the ring.
const RING_SAMPLES: usize = 48;
/// Smallest dark-to-bright difference on the ring, fraction of the full scale.
const MIN_CONTRAST: f32 = 0.04;
/// Smallest angle of one sector of the ring, rad.
const MIN_SECTOR_RAD: f64 = 0.3;
/// Largest departure from a straight line of two opposite sector boundaries, rad.
const MAX_OPPOSITE_RAD: f64 = 0.3;
/// Cosine of the largest angle between a link to a neighbour and a grid line, for the seed.
const LINK_COS: f64 = 0.96;
/// The same for a cell added to the grid (looser: the prediction has already placed it).
const GROW_LINK_COS: f64 = 0.9;
/// Largest ratio of the distances to the seed's two neighbours along one grid line.
const SEED_SIDE_RATIO: f64 = 1.6;
/// Largest ratio of the seed's spacings along its two grid lines.
const SEED_SPACING_RATIO: f64 = 2.5;
/// A predicted cell takes the nearest candidate within this fraction of the local spacing.
const PREDICTION_FRACTION: f64 = 0.35;
/// Seeds tried before giving up (each seed not already inside a grown grid).
const MAX_SEEDS: usize = 12;
/// Radius of the sub-pixel window, fraction of the distance to the nearest grid neighbour.
const REFINE_WINDOW_FRACTION: f64 = 0.4;
/// Smallest and largest radius of the sub-pixel window, px.
const REFINE_WINDOW_PX: [f64; 2] = [4.0, 60.0];
/// Largest move of a corner in the sub-pixel refinement, fraction of the spacing, and the
/// bounds of that move, px (the coarse corners are within about a pixel).
const REFINE_MAX_SHIFT_FRACTION: f64 = 0.05;
/// See [`REFINE_MAX_SHIFT_FRACTION`].
const REFINE_MAX_SHIFT_PX: [f64; 2] = [2.0, 6.0];
/// Most iterations of the sub-pixel refinement.
const REFINE_ITERATIONS: usize = 50;
/// Step of the sub-pixel refinement below which it has converged, px.
const REFINE_TOLERANCE_PX: f64 = 1e-4;
/// Largest distance of a corner from the line through its two neighbours: this many px plus
/// [`LINE_TOLERANCE_FRACTION`] of the spacing.
const LINE_TOLERANCE_PX: f64 = 0.5;
/// See [`LINE_TOLERANCE_PX`].
const LINE_TOLERANCE_FRACTION: f64 = 0.01;

/// Inner corners of a checkerboard found in an image, in the target's corner order.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardCorners {
    /// Corner k = 0 .. cols·rows − 1 at target (k mod cols, k div cols) squares, px (pixel
    /// (0, 0) at the centre of the top-left pixel).
    pub corners_px: Vec<Point2<f64>>,
    /// Median distance between neighbouring corners, px.
    pub square_px: f64,
    /// Median dark-to-bright difference around the corners, grey levels of the image.
    pub contrast: f64,
    /// RMS distance of the corners from the lines through their neighbours along a row and a
    /// column, px: a measure of the noise of the corners (and of lens distortion); NaN for a
    /// board of 2 x 2 corners, which has no such lines.
    pub line_rms_px: f64,
    /// Saddle points with four alternating sectors seen in the image (the board's and any
    /// others).
    pub candidates: usize,
}

/// Why no checkerboard could be returned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CheckerboardError {
    /// The pattern size asked for is not a checkerboard.
    #[error("a checkerboard needs at least 2 x 2 inner corners, not {cols} x {rows}")]
    BadPattern {
        /// Corners asked for along a row.
        cols: usize,
        /// Corners asked for along a column.
        rows: usize,
    },
    /// The image is too small to search (or its data do not match its size).
    #[error("image of {width} x {height} px is too small to hold a checkerboard")]
    ImageTooSmall {
        /// Width, px.
        width: usize,
        /// Height, px.
        height: usize,
    },
    /// No grid of corners could be started: no candidate has neighbours along both its lines.
    #[error(
        "no checkerboard: {candidates} saddle points with four sectors seen, none starts a grid \
         (expected {expected} corners)"
    )]
    NotFound {
        /// Saddle points with four alternating sectors in the image.
        candidates: usize,
        /// Corners expected, cols·rows.
        expected: usize,
    },
    /// The largest grid found is smaller than the board, or has holes: part of the board is
    /// outside the image, hidden or too blurred.
    #[error(
        "checkerboard incomplete: {found} corners found in a grid of {found_cols} x {found_rows}, \
         expected {cols} x {rows} = {expected}"
    )]
    Incomplete {
        /// Corners in the grid found.
        found: usize,
        /// Extent of the grid found along the axis matched to `cols` (its longer extent when
        /// `cols >= rows`), corners.
        found_cols: usize,
        /// Extent of the grid found along the other axis, corners.
        found_rows: usize,
        /// Corners expected, cols·rows.
        expected: usize,
        /// Corners expected along a row.
        cols: usize,
        /// Corners expected along a column.
        rows: usize,
    },
    /// The grid found is larger than the board asked for (another target, or the pattern
    /// size is wrong).
    #[error("checkerboard too large: a grid of {found_cols} x {found_rows} corners, expected {cols} x {rows}")]
    TooLarge {
        /// Extent of the grid found along the axis matched to `cols` (its longer extent when
        /// `cols >= rows`), corners.
        found_cols: usize,
        /// Extent of the grid found along the other axis, corners.
        found_rows: usize,
        /// Corners expected along a row.
        cols: usize,
        /// Corners expected along a column.
        rows: usize,
    },
    /// The grid's rows and columns run parallel in the image, so it has no order.
    #[error("the grid's rows and columns are parallel in the image (cross product {cross_px2:.1} px²)")]
    Degenerate {
        /// Cross product of the directions corner 0 → 1 and corner 0 → cols, px².
        cross_px2: f64,
    },
    /// A corner could not be refined: too near the image border, a window without two edge
    /// directions, or a refinement that ran away from the coarse position.
    #[error("corner {corner} at ({u_px:.1}, {v_px:.1}) px could not be refined to sub-pixel: {reason}")]
    Refinement {
        /// Index of the corner in the target's order.
        corner: usize,
        /// Coarse column, px.
        u_px: f64,
        /// Coarse row, px.
        v_px: f64,
        /// What went wrong.
        reason: &'static str,
    },
    /// A corner is off the line through its neighbours: the grid is not a checkerboard's.
    #[error(
        "corner {corner} at ({u_px:.1}, {v_px:.1}) px is {offset_px:.2} px off the line through its \
         neighbours (limit {limit_px:.2} px)"
    )]
    Inconsistent {
        /// Index of the corner in the target's order.
        corner: usize,
        /// Column, px.
        u_px: f64,
        /// Row, px.
        v_px: f64,
        /// Distance from the line, px.
        offset_px: f64,
        /// The limit, px.
        limit_px: f64,
    },
}

/// A saddle point of the reduced image that passed the sector test.
#[derive(Debug, Clone)]
struct Candidate {
    /// Position, full-resolution px.
    p: Point2<f64>,
    /// Directions of the two grid lines through it (unit, each up to sign).
    axes: [Vector2<f64>; 2],
    /// Dark-to-bright difference on the ring, fraction of the full scale.
    contrast: f32,
}

impl Candidate {
    /// Whether one of the candidate's grid lines runs along the unit direction `dir`.
    fn has_axis(&self, dir: Vector2<f64>) -> bool {
        self.axes.iter().any(|a| a.dot(&dir).abs() > LINK_COS)
    }
}

/// A cell of the grid being grown: (along the seed's first axis, along its second).
type Cell = (i32, i32);

/// Finds the `cols x rows` inner corners of a checkerboard, whole, in the target's order.
///
/// `cols` is the number of corners along a row of the target (its x), `rows` along a column
/// (its y), as in calib-dataset.md's `inner_corners = [cols, rows]`. Corner k is at target
/// (k mod cols, k div cols) squares; the order makes the cross product of the image
/// directions corner 0 → 1 and corner 0 → `cols` positive (u right, v down). Positions in px,
/// pixel (0, 0) at the centre of the top-left pixel. The module documentation gives the
/// method.
///
/// # Errors
/// [`CheckerboardError::NotFound`] when nothing like a board is seen,
/// [`CheckerboardError::Incomplete`] when fewer corners than `cols·rows` form the grid (a
/// board cut by the border), [`CheckerboardError::TooLarge`] when the grid is larger, and
/// the other variants for a bad pattern size, a tiny image, or corners that do not refine or
/// do not lie on straight lines.
pub fn find_checkerboard(img: &Gray, cols: usize, rows: usize) -> Result<BoardCorners, CheckerboardError> {
    if cols < 2 || rows < 2 {
        return Err(CheckerboardError::BadPattern { cols, rows });
    }
    if img.width < 32 || img.height < 32 || img.data.len() != img.width * img.height {
        return Err(CheckerboardError::ImageTooSmall { width: img.width, height: img.height });
    }
    let smooth = gaussian_blur(&half_resolution(img), SADDLE_SIGMA);
    let candidates = candidates(&smooth);
    let grid = best_grid(&candidates, cols, rows)?;
    let coarse = order_corners(&grid, &candidates, &smooth, cols, rows)?;
    let spacing = neighbour_spacing(&coarse, cols, rows);
    let mut corners_px = Vec::with_capacity(coarse.len());
    for (k, (&p, &s)) in coarse.iter().zip(&spacing).enumerate() {
        let fail = |reason| CheckerboardError::Refinement { corner: k, u_px: p.x, v_px: p.y, reason };
        corners_px.push(refine_corner(img, p, Window::for_spacing(s)).map_err(fail)?);
    }
    let line_rms_px = check_lines(&corners_px, cols, rows, &spacing)?;
    let mut contrasts: Vec<f64> = grid.values().map(|&i| f64::from(candidates[i].contrast)).collect();
    Ok(BoardCorners {
        square_px: crate::numeric::median(&mut spacing.clone()),
        contrast: crate::numeric::median(&mut contrasts) * f64::from(img.full_scale),
        line_rms_px,
        candidates: candidates.len(),
        corners_px,
    })
}

/// The image reduced 2 x 2 by means, in fractions of its full scale. Reduced pixel (x, y)
/// has its centre at full-resolution (2x + 0.5, 2y + 0.5).
fn half_resolution(img: &Gray) -> Gray {
    let (w, h) = (img.width / 2, img.height / 2);
    let scale = 0.25 / img.full_scale;
    let mut data = Vec::with_capacity(w * h);
    for y in 0..h {
        let top = &img.data[2 * y * img.width..][..2 * w];
        let bottom = &img.data[(2 * y + 1) * img.width..][..2 * w];
        data.extend(top.chunks_exact(2).zip(bottom.chunks_exact(2)).map(|(t, b)| (t[0] + t[1] + b[0] + b[1]) * scale));
    }
    Gray { width: w, height: h, data, full_scale: 1.0 }
}

/// Separable Gaussian smoothing of standard deviation `sigma` px, the border replicated.
fn gaussian_blur(img: &Gray, sigma: f64) -> Gray {
    let r = (3.0 * sigma).ceil() as usize;
    let mut kernel: Vec<f32> =
        (0..=2 * r).map(|i| (-((i as f64 - r as f64).powi(2)) / (2.0 * sigma * sigma)).exp() as f32).collect();
    let total: f32 = kernel.iter().sum();
    kernel.iter_mut().for_each(|k| *k /= total);
    let (w, h) = (img.width, img.height);
    let mut across = vec![0f32; w * h];
    let mut padded = vec![0f32; w + 2 * r];
    for (row, out) in img.data.chunks_exact(w).zip(across.chunks_exact_mut(w)) {
        padded[..r].fill(row[0]);
        padded[r..r + w].copy_from_slice(row);
        padded[r + w..].fill(row[w - 1]);
        // Tap by tap along the whole row, so that the inner loop vectorises.
        for (i, &k) in kernel.iter().enumerate() {
            for (o, v) in out.iter_mut().zip(&padded[i..i + w]) {
                *o += k * v;
            }
        }
    }
    let mut data = vec![0f32; w * h];
    for (y, out) in data.chunks_exact_mut(w).enumerate() {
        for (i, &k) in kernel.iter().enumerate() {
            let src = (y + i).saturating_sub(r).min(h - 1);
            for (o, v) in out.iter_mut().zip(&across[src * w..(src + 1) * w]) {
                *o += k * v;
            }
        }
    }
    Gray { width: w, height: h, data, full_scale: img.full_scale }
}

/// Saddle response `Ixy² − Ixx·Iyy` of a smoothed image by central differences, 0 within
/// two pixels of the border.
fn saddle_response(s: &Gray) -> Vec<f32> {
    let (w, h) = (s.width, s.height);
    let mut out = vec![0f32; w * h];
    for y in 2..h - 2 {
        let (up, mid, down) = (&s.data[(y - 1) * w..][..w], &s.data[y * w..][..w], &s.data[(y + 1) * w..][..w]);
        let row = &mut out[y * w..][..w];
        for x in 2..w - 2 {
            let ixx = mid[x - 1] - 2.0 * mid[x] + mid[x + 1];
            let iyy = up[x] - 2.0 * mid[x] + down[x];
            let ixy = 0.25 * (down[x + 1] - down[x - 1] - up[x + 1] + up[x - 1]);
            row[x] = ixy * ixy - ixx * iyy;
        }
    }
    out
}

/// The saddle points of the smoothed reduced image that pass the sector test.
fn candidates(s: &Gray) -> Vec<Candidate> {
    let response = saddle_response(s);
    let (w, h) = (s.width, s.height);
    let strongest = response.iter().copied().fold(0f32, f32::max);
    // A corner of contrast c smoothed to σ has |Ixy| ≈ c / (π σ²) at its centre; a tenth of
    // that for the weakest contrast accepted is the floor (it only saves work on flat images).
    let floor = (MIN_CONTRAST / (10.0 * PI as f32 * (SADDLE_SIGMA * SADDLE_SIGMA) as f32)).powi(2);
    let threshold = (RESPONSE_FRACTION * strongest).max(floor);
    let r = NMS_RADIUS;
    let mut out = Vec::new();
    for y in r.max(2)..h.saturating_sub(r.max(2)) {
        for x in r.max(2)..w.saturating_sub(r.max(2)) {
            let i = y * w + x;
            let c = response[i];
            if c < threshold || !is_local_max(&response, w, x, y, r) {
                continue;
            }
            // Sub-pixel peak by a parabola through the neighbours along each axis.
            let peak = |a: f32, b: f32| {
                let curv = a - 2.0 * c + b;
                if curv < 0.0 { f64::from(0.5 * (a - b) / curv).clamp(-0.5, 0.5) } else { 0.0 }
            };
            let (dx, dy) = (peak(response[i - 1], response[i + 1]), peak(response[i - w], response[i + w]));
            let at = Point2::new(x as f64 + dx, y as f64 + dy);
            if let Some((axes, contrast)) = ring_sectors(s, at) {
                out.push(Candidate { p: Point2::new(2.0 * at.x + 0.5, 2.0 * at.y + 0.5), axes, contrast });
            }
        }
    }
    out
}

/// Whether `values[y·w + x]` is the largest in its `(2r + 1)²` neighbourhood (ties go to the
/// first in raster order).
fn is_local_max(values: &[f32], w: usize, x: usize, y: usize, r: usize) -> bool {
    let c = values[y * w + x];
    for yy in y - r..=y + r {
        for xx in x - r..=x + r {
            let v = values[yy * w + xx];
            let earlier = (yy, xx) < (y, x);
            if v > c || (earlier && v == c) {
                return false;
            }
        }
    }
    true
}

/// The sector test: a ring around `at` (reduced px) must show four alternating dark and
/// bright sectors whose boundaries come in opposite pairs. Returns the two grid-line
/// directions and the contrast (fraction of full scale).
fn ring_sectors(s: &Gray, at: Point2<f64>) -> Option<([Vector2<f64>; 2], f32)> {
    let mut ring = [0f32; RING_SAMPLES];
    for (k, v) in ring.iter_mut().enumerate() {
        let a = TAU * k as f64 / RING_SAMPLES as f64;
        *v = s.sample(at + RING_RADIUS * Vector2::new(a.cos(), a.sin()))?;
    }
    let lo = ring.iter().copied().fold(f32::INFINITY, f32::min);
    let hi = ring.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    if hi - lo < MIN_CONTRAST {
        return None;
    }
    let mid = 0.5 * (lo + hi);
    let mut crossings = [0f64; 4];
    let mut n = 0;
    for k in 0..RING_SAMPLES {
        let (a, b) = (ring[k] - mid, ring[(k + 1) % RING_SAMPLES] - mid);
        if (a < 0.0) != (b < 0.0) {
            if n == 4 {
                return None;
            }
            crossings[n] = TAU * (k as f64 + f64::from(a / (a - b))) / RING_SAMPLES as f64;
            n += 1;
        }
    }
    if n != 4 {
        return None;
    }
    for i in 0..4 {
        if (crossings[(i + 1) % 4] - crossings[i]).rem_euclid(TAU) < MIN_SECTOR_RAD {
            return None;
        }
    }
    let mut axes = [Vector2::zeros(); 2];
    for (i, axis) in axes.iter_mut().enumerate() {
        let off = wrap_angle(crossings[i + 2] - crossings[i] - PI);
        if off.abs() > MAX_OPPOSITE_RAD {
            return None;
        }
        let a = crossings[i] + 0.5 * off;
        *axis = Vector2::new(a.cos(), a.sin());
    }
    Some((axes, hi - lo))
}

/// An angle wrapped to (−π, π].
fn wrap_angle(a: f64) -> f64 {
    let w = a.rem_euclid(TAU);
    if w > PI { w - TAU } else { w }
}

/// Grows grids from up to [`MAX_SEEDS`] seeds (the candidates nearest the middle of all of
/// them first) and returns the first that is a full `cols x rows` rectangle.
///
/// # Errors
/// The largest grid's shortcoming when none is.
fn best_grid(cands: &[Candidate], cols: usize, rows: usize) -> Result<BTreeMap<Cell, usize>, CheckerboardError> {
    let expected = cols * rows;
    let not_found = CheckerboardError::NotFound { candidates: cands.len(), expected };
    if cands.is_empty() {
        return Err(not_found);
    }
    let middle = Point2::new(
        crate::numeric::median_of(cands.iter().map(|c| c.p.x).collect()),
        crate::numeric::median_of(cands.iter().map(|c| c.p.y).collect()),
    );
    let mut order: Vec<usize> = (0..cands.len()).collect();
    order.sort_by(|&a, &b| (cands[a].p - middle).norm().total_cmp(&(cands[b].p - middle).norm()));
    let mut seen = vec![false; cands.len()];
    let mut best: Option<(usize, CheckerboardError)> = None;
    let mut tried = 0;
    for s in order {
        if tried == MAX_SEEDS {
            break;
        }
        if seen[s] {
            continue;
        }
        let Some(mut grid) = seed_grid(cands, s) else { continue };
        tried += 1;
        grow(cands, &mut grid, cols.max(rows) as i32 + 2);
        grid.values().for_each(|&i| seen[i] = true);
        let (ni, nj) = extent(&grid);
        let complete = grid.len() == ni * nj;
        if complete && ((ni, nj) == (cols, rows) || (nj, ni) == (cols, rows)) {
            return Ok(grid);
        }
        // The grid's longer extent is reported against the longer of cols and rows.
        let (found_cols, found_rows) = if (ni >= nj) == (cols >= rows) { (ni, nj) } else { (nj, ni) };
        let error = if complete && found_cols >= cols && found_rows >= rows {
            CheckerboardError::TooLarge { found_cols, found_rows, cols, rows }
        } else {
            CheckerboardError::Incomplete { found: grid.len(), found_cols, found_rows, expected, cols, rows }
        };
        if best.as_ref().is_none_or(|(n, _)| grid.len() > *n) {
            best = Some((grid.len(), error));
        }
    }
    Err(best.map_or(not_found, |(_, e)| e))
}

/// The nearest candidate from `from` along the unit direction `dir` that shares that grid line.
fn neighbour_along(cands: &[Candidate], from: usize, dir: Vector2<f64>) -> Option<usize> {
    let p = cands[from].p;
    let mut best: Option<(f64, usize)> = None;
    for (k, c) in cands.iter().enumerate() {
        let d = c.p - p;
        let dist = d.norm();
        if k == from || dist < 4.0 || d.dot(&dir) < LINK_COS * dist || !c.has_axis(d / dist) {
            continue;
        }
        if best.is_none_or(|(b, _)| dist < b) {
            best = Some((dist, k));
        }
    }
    best.map(|(_, k)| k)
}

/// A seed grid: the candidate and its nearest neighbours along its two grid lines (on both
/// sides where there are two, at similar distances), at least one along each line and at
/// distances within a factor [`SEED_SPACING_RATIO`] of each other along the two lines (a
/// tilt foreshortens one); `None` when it has no such neighbours.
fn seed_grid(cands: &[Candidate], s: usize) -> Option<BTreeMap<Cell, usize>> {
    let d = |k: usize| (cands[k].p - cands[s].p).norm();
    let similar = |x: f64, y: f64, ratio: f64| x < ratio * y && y < ratio * x;
    let mut grid = BTreeMap::from([((0, 0), s)]);
    let mut spacing = [0.0; 2];
    for (axis, dir) in cands[s].axes.iter().enumerate() {
        let (plus, minus) = (neighbour_along(cands, s, *dir), neighbour_along(cands, s, -dir));
        spacing[axis] = match (plus, minus) {
            (Some(p), Some(m)) if similar(d(p), d(m), SEED_SIDE_RATIO) => 0.5 * (d(p) + d(m)),
            (Some(_), Some(_)) | (None, None) => return None,
            (Some(k), None) | (None, Some(k)) => d(k),
        };
        let cell = |sign: i32| if axis == 0 { (sign, 0) } else { (0, sign) };
        plus.map(|k| grid.insert(cell(1), k));
        minus.map(|k| grid.insert(cell(-1), k));
    }
    similar(spacing[0], spacing[1], SEED_SPACING_RATIO).then_some(grid)
}

/// Whether candidate `k` in `cell` lies along a grid line of each of its filled neighbours in
/// the grid, and of its own.
fn links_fit(cands: &[Candidate], grid: &BTreeMap<Cell, usize>, (i, j): Cell, k: usize) -> bool {
    [(i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)].iter().filter_map(|c| grid.get(c)).all(|&n| {
        let link = (cands[k].p - cands[n].p).normalize();
        let fits = |c: &Candidate| c.axes.iter().any(|a| a.dot(&link).abs() > GROW_LINK_COS);
        fits(&cands[k]) && fits(&cands[n])
    })
}

/// Grows a grid by prediction until no empty cell next to it finds a candidate, or it spans
/// more than `limit` cells along an axis.
fn grow(cands: &[Candidate], grid: &mut BTreeMap<Cell, usize>, limit: i32) {
    let mut used = vec![false; cands.len()];
    grid.values().for_each(|&i| used[i] = true);
    loop {
        let frontier: BTreeSet<Cell> = grid
            .keys()
            .flat_map(|&(i, j)| [(i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)])
            .filter(|c| !grid.contains_key(c))
            .collect();
        let mut added = false;
        for cell in frontier {
            let Some((predicted, spacing)) = predict(cands, grid, cell) else { continue };
            let reach = PREDICTION_FRACTION * spacing;
            let nearest = cands
                .iter()
                .enumerate()
                .filter(|(k, _)| !used[*k])
                .map(|(k, c)| ((c.p - predicted).norm(), k))
                .filter(|&(d, k)| d < reach && links_fit(cands, grid, cell, k))
                .min_by(|x, y| x.0.total_cmp(&y.0));
            if let Some((_, k)) = nearest {
                grid.insert(cell, k);
                used[k] = true;
                added = true;
            }
        }
        let (ni, nj) = extent(grid);
        if !added || ni.max(nj) as i32 > limit {
            return;
        }
    }
}

/// The predicted position of an empty cell (full-resolution px) and the local spacing (px),
/// from the grid's cells around it; `None` when too few are known.
fn predict(cands: &[Candidate], grid: &BTreeMap<Cell, usize>, (i, j): Cell) -> Option<(Point2<f64>, f64)> {
    let at = |i: i32, j: i32| grid.get(&(i, j)).map(|&k| cands[k].p.coords);
    let (mut sum, mut n, mut spacing) = (Vector2::zeros(), 0, f64::INFINITY);
    for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
        if let (Some(a), Some(b)) = (at(i - di, j - dj), at(i - 2 * di, j - 2 * dj)) {
            sum += 2.0 * a - b;
            n += 1;
            spacing = spacing.min((a - b).norm());
        }
    }
    for (di, dj) in [(1, 1), (1, -1), (-1, 1), (-1, -1)] {
        if let (Some(a), Some(b), Some(c)) = (at(i - di, j), at(i, j - dj), at(i - di, j - dj)) {
            sum += a + b - c;
            n += 1;
            spacing = spacing.min((a - c).norm()).min((b - c).norm());
        }
    }
    (n > 0).then(|| (Point2::from(sum / n as f64), spacing))
}

/// The extent of a grid along its two axes, cells.
fn extent(grid: &BTreeMap<Cell, usize>) -> (usize, usize) {
    let span = |f: fn(&Cell) -> i32| {
        let (lo, hi) = grid.keys().map(f).fold((i32::MAX, i32::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
        (hi - lo + 1).max(0) as usize
    };
    (span(|c| c.0), span(|c| c.1))
}

/// The coarse corners of a full grid in the target's order (module documentation, step 3).
///
/// # Errors
/// [`CheckerboardError::Degenerate`] when the grid's rows and columns are parallel.
fn order_corners(
    grid: &BTreeMap<Cell, usize>,
    cands: &[Candidate],
    smooth: &Gray,
    cols: usize,
    rows: usize,
) -> Result<Vec<Point2<f64>>, CheckerboardError> {
    let i0 = grid.keys().map(|c| c.0).min().unwrap_or(0);
    let j0 = grid.keys().map(|c| c.1).min().unwrap_or(0);
    let (ni, nj) = extent(grid);
    let at = |i: usize, j: usize| grid.get(&(i0 + i as i32, j0 + j as i32)).map_or(Point2::origin(), |&k| cands[k].p);
    // Every assignment of the grid's axes to the target's x and y, with either sense.
    let mut orders: Vec<Vec<Point2<f64>>> = Vec::new();
    for transpose in [false, true] {
        if (if transpose { (nj, ni) } else { (ni, nj) }) != (cols, rows) {
            continue;
        }
        for (flip_x, flip_y) in [(false, false), (true, false), (false, true), (true, true)] {
            let order = (0..cols * rows)
                .map(|k| {
                    let (mut x, mut y) = (k % cols, k / cols);
                    if flip_x {
                        x = cols - 1 - x;
                    }
                    if flip_y {
                        y = rows - 1 - y;
                    }
                    if transpose { at(y, x) } else { at(x, y) }
                })
                .collect();
            orders.push(order);
        }
    }
    let cross = |o: &[Point2<f64>]| {
        let (x, y) = (o[1] - o[0], o[cols] - o[0]);
        x.x * y.y - x.y * y.x
    };
    // Square (1, 1) of the target, on the +x+y side of corner 0, is black; its neighbour
    // (0, 1), on the −x+y side, is white.
    let level = |p: Point2<f64>| smooth.sample(Point2::new((p.x - 0.5) / 2.0, (p.y - 0.5) / 2.0));
    let dark_first = |o: &[Point2<f64>]| {
        let (x, y) = (o[1] - o[0], o[cols] - o[0]);
        match (level(o[0] + 0.5 * (x + y)), level(o[0] + 0.5 * (y - x))) {
            (Some(black), Some(white)) => black < white,
            _ => false,
        }
    };
    let degenerate = CheckerboardError::Degenerate { cross_px2: orders.first().map_or(0.0, |o| cross(o)) };
    orders.retain(|o| cross(o) > 0.0);
    if orders.iter().any(|o| dark_first(o)) {
        orders.retain(|o| dark_first(o));
    }
    orders.into_iter().min_by(|a, b| (a[0].x + a[0].y).total_cmp(&(b[0].x + b[0].y))).ok_or(degenerate)
}

/// For each corner, the distance to its nearest neighbour along a row or column, px.
fn neighbour_spacing(corners: &[Point2<f64>], cols: usize, rows: usize) -> Vec<f64> {
    (0..corners.len())
        .map(|k| {
            let (x, y) = (k % cols, k / cols);
            let mut d = f64::INFINITY;
            let mut near = |other: usize| d = d.min((corners[other] - corners[k]).norm());
            if x > 0 {
                near(k - 1);
            }
            if x + 1 < cols {
                near(k + 1);
            }
            if y > 0 {
                near(k - cols);
            }
            if y + 1 < rows {
                near(k + cols);
            }
            d
        })
        .collect()
}

/// The window of the sub-pixel refinement of one corner.
#[derive(Debug, Clone, Copy)]
struct Window {
    /// Radius of the weights, px.
    radius_px: f64,
    /// Largest move from the coarse position, px.
    max_shift_px: f64,
}

impl Window {
    /// The window for a corner whose nearest grid neighbour is `spacing_px` away.
    fn for_spacing(spacing_px: f64) -> Self {
        Self {
            radius_px: (REFINE_WINDOW_FRACTION * spacing_px).clamp(REFINE_WINDOW_PX[0], REFINE_WINDOW_PX[1]),
            max_shift_px: (REFINE_MAX_SHIFT_FRACTION * spacing_px)
                .clamp(REFINE_MAX_SHIFT_PX[0], REFINE_MAX_SHIFT_PX[1]),
        }
    }
}

/// Refines a corner to sub-pixel by gradient orthogonality (module documentation, step 4),
/// from `start` (px).
///
/// # Errors
/// A reason when the corner is too near the image border for the smallest window, the
/// gradients span one direction only, the corner moves more than the window allows, or the
/// iteration does not settle within [`REFINE_ITERATIONS`].
fn refine_corner(img: &Gray, start: Point2<f64>, window: Window) -> Result<Point2<f64>, &'static str> {
    let Window { radius_px: radius, max_shift_px: max_shift } = window;
    let (cu, cv) = (start.x.round() as isize, start.y.round() as isize);
    // A corner near the border (the board's outer squares cut) gets a smaller window.
    let room = cu.min(cv).min(img.width as isize - 1 - cu).min(img.height as isize - 1 - cv);
    let radius = radius.min(room as f64 - max_shift - 4.0);
    if radius < REFINE_WINDOW_PX[0] {
        return Err("it is too near the image border");
    }
    let half = (radius + max_shift + 4.0).ceil() as isize;
    if cu - half < 0 || cv - half < 0 || cu + half >= img.width as isize || cv + half >= img.height as isize {
        return Err("it is too near the image border");
    }
    let n = (2 * half + 1) as usize;
    let (u0, v0) = ((cu - half) as usize, (cv - half) as usize);
    let products = gradient_products(img, u0, v0, n);
    let origin = Vector2::new(u0 as f64, v0 as f64);
    let first = start - origin;
    let mut q = first;
    for _ in 0..REFINE_ITERATIONS {
        let next = orthogonality_step(&products, n, q, radius).ok_or("its gradients span only one direction")?;
        let step = (next - q).norm();
        q = next;
        if !((q - first).norm() <= max_shift) {
            return Err("it moved too far from the coarse position");
        }
        if step < REFINE_TOLERANCE_PX {
            return Ok(q + origin);
        }
    }
    Err("the iteration did not converge")
}

/// Gradient products `[gx², gx·gy, gy²]` of the `n x n` patch of `img` whose top-left pixel
/// is `(u0, v0)`. The gradients are central differences of the image smoothed by the binomial
/// `[1 2 1]/4` in both directions (σ ≈ 0.7 px: the window averages the noise anyway, and a
/// symmetric kernel keeps the corner unbiased), scaled by a constant that the refinement
/// does not see; zero within two pixels of the patch border.
fn gradient_products(img: &Gray, u0: usize, v0: usize, n: usize) -> Vec<[f32; 3]> {
    let mut across = vec![0f32; n * n];
    for (y, out) in across.chunks_exact_mut(n).enumerate() {
        let row = &img.data[(v0 + y) * img.width + u0..][..n];
        for ((o, l), (c, r)) in out[1..n - 1].iter_mut().zip(&row[..n - 2]).zip(row[1..n - 1].iter().zip(&row[2..])) {
            *o = l + 2.0 * c + r;
        }
    }
    let mut smooth = vec![0f32; n * n];
    for y in 1..n - 1 {
        let (up, mid, down) = (&across[(y - 1) * n..][..n], &across[y * n..][..n], &across[(y + 1) * n..][..n]);
        for (o, ((u, m), d)) in smooth[y * n..][..n].iter_mut().zip(up.iter().zip(mid).zip(down)) {
            *o = u + 2.0 * m + d;
        }
    }
    let mut products = vec![[0f32; 3]; n * n];
    for y in 2..n - 2 {
        let (up, mid, down) = (&smooth[(y - 1) * n..][..n], &smooth[y * n..][..n], &smooth[(y + 1) * n..][..n]);
        let out = &mut products[y * n..][..n];
        for x in 2..n - 2 {
            let (gx, gy) = (mid[x + 1] - mid[x - 1], down[x] - up[x]);
            out[x] = [gx * gx, gx * gy, gy * gy];
        }
    }
    products
}

/// One step of the gradient-orthogonality iteration: `(Σ w g gᵀ)⁻¹ Σ w g gᵀ p` over the
/// pixels `p` of a patch within `radius` of `q` (patch px), `w = (1 − r²/radius²)²`, from the
/// patch's [`gradient_products`].
fn orthogonality_step(products: &[[f32; 3]], n: usize, q: Point2<f64>, radius: f64) -> Option<Point2<f64>> {
    let (r2, inv_r2) = (radius * radius, 1.0 / (radius * radius));
    let (mut a11, mut a12, mut a22, mut b1, mut b2) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let (y_lo, y_hi) = ((q.y - radius).ceil().max(2.0) as usize, ((q.y + radius).floor() as usize).min(n - 3));
    for y in y_lo..=y_hi {
        let dy = y as f64 - q.y;
        // The row's chord of the circle, inside the patch's gradients.
        let half = (r2 - dy * dy).max(0.0).sqrt();
        let (x_lo, x_hi) = ((q.x - half).ceil().max(2.0) as usize, ((q.x + half).floor() as usize).min(n - 3));
        if x_lo > x_hi {
            continue;
        }
        // Along a row dy is constant: sum w·g gᵀ and w·g gᵀ·dx in f32 lanes (which vectorise),
        // then add the row to the f64 sums.
        let (qx, base) = (q.x as f32, (1.0 - dy * dy * inv_r2) as f32);
        let inv = inv_r2 as f32;
        let mut lanes = [[0f32; 8]; 5];
        for (c, chunk) in products[y * n + x_lo..=y * n + x_hi].chunks(8).enumerate() {
            for (l, g) in chunk.iter().enumerate() {
                let dx = (x_lo + 8 * c + l) as f32 - qx;
                let w = (base - dx * dx * inv).max(0.0);
                let w = w * w;
                let (gxx, gxy, gyy) = (w * g[0], w * g[1], w * g[2]);
                lanes[0][l] += gxx;
                lanes[1][l] += gxy;
                lanes[2][l] += gyy;
                lanes[3][l] += gxx * dx;
                lanes[4][l] += gxy * dx;
            }
        }
        let [sxx, sxy, syy, txx, txy] = lanes.map(|lane| f64::from(lane.iter().sum::<f32>()));
        a11 += sxx;
        a12 += sxy;
        a22 += syy;
        // Relative to q, for precision: the solution is q + A⁻¹ Σ w g gᵀ (p − q).
        b1 += txx + dy * sxy;
        b2 += txy + dy * syy;
    }
    let det = a11 * a22 - a12 * a12;
    if !(det > 1e-12 * (a11 + a22).powi(2)) {
        return None;
    }
    Some(q + Vector2::new(a22 * b1 - a12 * b2, a11 * b2 - a12 * b1) / det)
}

/// Checks that every corner lies on the lines through its neighbours along a row and a
/// column; returns the RMS distance from those lines, px.
///
/// # Errors
/// [`CheckerboardError::Inconsistent`] for the first corner beyond the limit.
fn check_lines(corners: &[Point2<f64>], cols: usize, rows: usize, spacing: &[f64]) -> Result<f64, CheckerboardError> {
    let mut offsets = Vec::new();
    for (k, &p) in corners.iter().enumerate() {
        let (x, y) = (k % cols, k / cols);
        let mut pairs = Vec::with_capacity(2);
        if x > 0 && x + 1 < cols {
            pairs.push((k - 1, k + 1));
        }
        if y > 0 && y + 1 < rows {
            pairs.push((k - cols, k + cols));
        }
        for (a, b) in pairs {
            let line = corners[b] - corners[a];
            let offset_px = (line.x * (p - corners[a]).y - line.y * (p - corners[a]).x).abs() / line.norm();
            let limit_px = LINE_TOLERANCE_PX + LINE_TOLERANCE_FRACTION * spacing[k];
            if !(offset_px <= limit_px) {
                return Err(CheckerboardError::Inconsistent { corner: k, u_px: p.x, v_px: p.y, offset_px, limit_px });
            }
            offsets.push(offset_px);
        }
    }
    Ok(crate::numeric::rms(offsets))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::image::ImageRole;
    use std::path::PathBuf;

    /// Sub-pixel tolerances on the rendered views, px.
    const RMS_TOL_PX: f64 = 0.05;
    const MAX_TOL_PX: f64 = 0.15;
    const COLS: usize = 9;
    const ROWS: usize = 7;
    const VIEWS: [&str; 12] = [
        "target-01",
        "target-02",
        "target-03",
        "target-04",
        "target-05",
        "target-06",
        "target-07",
        "target-08",
        "plane-01",
        "plane-02",
        "plane-03",
        "plane-04",
    ];

    fn calib_dir() -> PathBuf {
        PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/datasets/sample-mitsuba/calib"))
    }

    fn load(name: &str) -> Gray {
        let bytes = std::fs::read(calib_dir().join("images").join(format!("{name}.png"))).unwrap();
        Gray::decode(&bytes, ImageRole::Led, 40_000_000).unwrap()
    }

    fn truth() -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(calib_dir().join("truth.json")).unwrap()).unwrap()
    }

    fn truth_corners(truth: &serde_json::Value, view: &str) -> Vec<Point2<f64>> {
        let list = truth["images"][view]["corners_px"].as_array().unwrap();
        list.iter().map(|c| Point2::new(c[0].as_f64().unwrap(), c[1].as_f64().unwrap())).collect()
    }

    /// RMS and max distance (px) between found corners and the truth, in order or reversed
    /// (the half turn of a board with odd counts), and whether the reversal was used.
    fn compare(found: &[Point2<f64>], truth: &[Point2<f64>]) -> (f64, f64, bool) {
        let errors = |reverse: bool| -> Vec<f64> {
            (0..truth.len()).map(|k| (found[if reverse { truth.len() - 1 - k } else { k }] - truth[k]).norm()).collect()
        };
        let (direct, reversed) = (errors(false), errors(true));
        let reverse = crate::numeric::rms(reversed.iter().copied()) < crate::numeric::rms(direct.iter().copied());
        let e = if reverse { reversed } else { direct };
        (crate::numeric::rms(e.iter().copied()), e.iter().copied().fold(0.0, f64::max), reverse)
    }

    /// The chirality rule of the spec: corner 0 → 1 crossed with corner 0 → cols is positive.
    fn cross(c: &[Point2<f64>], cols: usize) -> f64 {
        let (x, y) = (c[1] - c[0], c[cols] - c[0]);
        x.x * y.y - x.y * y.x
    }

    #[test]
    fn finds_every_rendered_view_whole_in_order_and_sub_pixel() {
        let truth = truth();
        let mut report = Vec::new();
        let mut all = Vec::new();
        for view in VIEWS {
            let img = load(&format!("{view}-led"));
            let t0 = std::time::Instant::now();
            let board = find_checkerboard(&img, COLS, ROWS).unwrap_or_else(|e| panic!("{view}: {e}"));
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            assert_eq!(board.corners_px.len(), COLS * ROWS);
            let expected = truth_corners(&truth, view);
            let (rms, max, reversed) = compare(&board.corners_px, &expected);
            let mean: Vector2<f64> = (0..expected.len())
                .map(|k| board.corners_px[if reversed { expected.len() - 1 - k } else { k }] - expected[k])
                .sum::<Vector2<f64>>()
                / expected.len() as f64;
            report.push(format!(
                "{view}: rms {rms:.4} px, max {max:.4} px, mean ({:+.4}, {:+.4}) px, reversed {reversed}, \
                 square {:.1} px, line rms {:.4} px, {} candidates, {ms:.1} ms",
                mean.x, mean.y, board.square_px, board.line_rms_px, board.candidates
            ));
            all.push((view, rms, max));
        }
        eprintln!("{}", report.join("\n"));
        for (view, rms, max) in all {
            assert!(rms <= RMS_TOL_PX && max <= MAX_TOL_PX, "{view}: rms {rms:.4} px, max {max:.4} px");
        }
    }

    #[test]
    fn every_view_has_the_target_z_away_from_the_camera_and_corner_0_top_left() {
        for view in VIEWS {
            let board = find_checkerboard(&load(&format!("{view}-led")), COLS, ROWS).unwrap();
            let c = &board.corners_px;
            assert!(cross(c, COLS) > 0.0, "{view}: cross {}", cross(c, COLS));
            let last = c[c.len() - 1];
            assert!(c[0].x + c[0].y <= last.x + last.y, "{view}: corner 0 at {} is not the top-left one", c[0]);
        }
    }

    #[test]
    fn refuses_an_image_without_a_board() {
        let flat = Gray::new(1300, 1030, 128.0, 255.0);
        let e = find_checkerboard(&flat, COLS, ROWS).unwrap_err();
        assert_eq!(e, CheckerboardError::NotFound { candidates: 0, expected: 63 });
        for view in ["plane-01-laser", "plane-03-laser"] {
            let e = find_checkerboard(&load(view), COLS, ROWS).unwrap_err();
            assert!(matches!(e, CheckerboardError::NotFound { expected: 63, .. }), "{view}: {e}");
        }
    }

    #[test]
    fn refuses_a_board_cut_by_the_border_and_says_how_much_was_seen() {
        // The right of target-08 cropped away: its last four columns of corners are outside.
        let img = load("target-08-led");
        let width = 800;
        let data = img.data.chunks_exact(img.width).flat_map(|row| row[..width].iter().copied()).collect();
        let cropped = Gray { width, height: img.height, data, full_scale: img.full_scale };
        let e = find_checkerboard(&cropped, COLS, ROWS).unwrap_err();
        let CheckerboardError::Incomplete { found, found_cols, found_rows, expected: 63, .. } = e else {
            panic!("{e}")
        };
        // The column at the crop is seen only in part: its corners too near the border fail
        // the sector test.
        assert!(found < 63 && found <= found_cols * found_rows && found_cols < COLS, "{e}");
        assert!(e.to_string().contains(&format!("{found} corners found")), "{e}");
        // The bottom of target-05 hidden behind a plain surface at the plate's level.
        let mut img = load("target-05-led");
        let w = img.width;
        img.data[700 * w..].fill(180.0);
        let e = find_checkerboard(&img, COLS, ROWS).unwrap_err();
        assert!(matches!(e, CheckerboardError::Incomplete { found, .. } if found < 63), "{e}");
    }

    #[test]
    fn a_board_whose_outer_squares_are_cut_by_the_border_is_still_whole() {
        // target-08 cropped to 33 px beyond its outermost inner corners: the outer squares and
        // the plate around them are mostly gone; the corners nearest the border get smaller
        // windows.
        let img = load("target-08-led");
        let (u0, v0, width, height) = (175, 228, 855, 657);
        let data =
            img.data.chunks_exact(img.width).skip(v0).take(height).flat_map(|row| row[u0..u0 + width].iter().copied());
        let cropped = Gray { width, height, data: data.collect(), full_scale: img.full_scale };
        let board = find_checkerboard(&cropped, COLS, ROWS).unwrap();
        let shift = Vector2::new(u0 as f64, v0 as f64);
        let truth: Vec<Point2<f64>> = truth_corners(&truth(), "target-08").iter().map(|p| p - shift).collect();
        let (rms, max, _) = compare(&board.corners_px, &truth);
        assert!(rms <= RMS_TOL_PX && max <= MAX_TOL_PX, "rms {rms:.4} px, max {max:.4} px");
    }

    #[test]
    fn refuses_a_pattern_smaller_than_the_board_and_a_bad_pattern() {
        let img = load("target-02-led");
        let e = find_checkerboard(&img, 7, 5).unwrap_err();
        assert_eq!(e, CheckerboardError::TooLarge { found_cols: 9, found_rows: 7, cols: 7, rows: 5 }, "{e}");
        assert_eq!(find_checkerboard(&img, 1, 7).unwrap_err(), CheckerboardError::BadPattern { cols: 1, rows: 7 });
    }

    /// A synthetic view of a board: a pinhole camera looking at its centre.
    #[derive(Clone, Copy)]
    struct Scene {
        cols: usize,
        rows: usize,
        width: usize,
        height: usize,
        /// Size of a square in the image at the board centre before the tilt, px.
        square_px: f64,
        /// Rotation about the optical axis, deg.
        roll_deg: f64,
        /// Tilt of the board and the azimuth of its axis, deg.
        tilt_deg: f64,
        azimuth_deg: f64,
        /// Gaussian blur σ, noise σ (grey levels), and the fall-off of the light at the image
        /// corners (fraction).
        blur_px: f64,
        noise: f64,
        vignetting: f64,
    }

    impl Scene {
        fn front(cols: usize, rows: usize, width: usize, height: usize, square_px: f64, roll_deg: f64) -> Self {
            let (tilt_deg, azimuth_deg, blur_px, noise, vignetting) = (0.0, 0.0, 0.6, 0.0, 0.0);
            Self { cols, rows, width, height, square_px, roll_deg, tilt_deg, azimuth_deg, blur_px, noise, vignetting }
        }

        /// Maps target (x, y) in squares, corner 0 at the origin, to pixels.
        fn homography(&self) -> nalgebra::Matrix3<f64> {
            use nalgebra::{Rotation3, Vector3};
            let f = 4000.0;
            let az = self.azimuth_deg.to_radians();
            let tilt = Rotation3::from_axis_angle(
                &nalgebra::Unit::new_normalize(Vector3::new(az.cos(), az.sin(), 0.0)),
                self.tilt_deg.to_radians(),
            );
            let r = Rotation3::from_axis_angle(&Vector3::z_axis(), self.roll_deg.to_radians()) * tilt;
            let centre = Vector3::new((self.cols - 1) as f64 / 2.0, (self.rows - 1) as f64 / 2.0, 0.0);
            let t = Vector3::new(0.0, 0.0, f / self.square_px) - r * centre;
            let k = nalgebra::Matrix3::new(
                f,
                0.0,
                (self.width - 1) as f64 / 2.0,
                0.0,
                f,
                (self.height - 1) as f64 / 2.0,
                0.0,
                0.0,
                1.0,
            );
            let m = r.matrix();
            k * nalgebra::Matrix3::from_columns(&[m.column(0).into_owned(), m.column(1).into_owned(), t])
        }

        fn corners(&self) -> Vec<Point2<f64>> {
            let h = self.homography();
            (0..self.cols * self.rows)
                .map(|k| {
                    let p = h * nalgebra::Vector3::new((k % self.cols) as f64, (k / self.cols) as f64, 1.0);
                    Point2::new(p.x / p.z, p.y / p.z)
                })
                .collect()
        }

        /// Renders 8-bit grey levels: black squares 12, white 200 (the plate too), then blur,
        /// vignetting and noise.
        fn render(&self, seed: u64) -> Gray {
            // Pixels whose corners and centre all see one colour take it; the others are
            // integrated over jittered samples (a regular grid of samples, or a lattice, has
            // rows of samples along some direction and aliases the edges along it).
            const S: usize = 12;
            let inv = self.homography().try_inverse().unwrap();
            let level = |pu: f64, pv: f64| {
                let t = inv * nalgebra::Vector3::new(pu, pv, 1.0);
                let (i, j) = ((t.x / t.z).floor() as i64 + 1, (t.y / t.z).floor() as i64 + 1);
                let on_board = (0..=self.cols as i64).contains(&i) && (0..=self.rows as i64).contains(&j);
                if on_board && (i + j) % 2 == 0 { 12.0 } else { 200.0 }
            };
            let mut rng = crate::numeric::rng::SplitMix64::new(seed);
            let (w, h) = (self.width, self.height);
            let mut img = Gray::new(w, h, 0.0, 255.0);
            for v in 0..h {
                for u in 0..w {
                    let (pu, pv) = (u as f64, v as f64);
                    let centre = level(pu, pv);
                    let plain = [(-0.5, -0.5), (0.5, -0.5), (-0.5, 0.5), (0.5, 0.5)]
                        .iter()
                        .all(|(du, dv)| level(pu + du, pv + dv) == centre);
                    let mut sum = 0.0;
                    for s in 0..if plain { 0 } else { S * S } {
                        let x = ((s % S) as f64 + rng.uniform()) / S as f64 - 0.5;
                        let y = ((s / S) as f64 + rng.uniform()) / S as f64 - 0.5;
                        sum += level(pu + x, pv + y);
                    }
                    img.data[v * w + u] = if plain { centre } else { sum / (S * S) as f64 } as f32;
                }
            }
            if self.blur_px > 0.0 {
                img = gaussian_blur(&img, self.blur_px);
            }
            let r_max2 = ((w * w + h * h) / 4) as f64;
            for (i, p) in img.data.iter_mut().enumerate() {
                let (du, dv) = ((i % w) as f64 - w as f64 / 2.0, (i / w) as f64 - h as f64 / 2.0);
                let light = 1.0 - self.vignetting * (du * du + dv * dv) / r_max2;
                *p = (f64::from(*p) * light + self.noise * rng.normal()).round().clamp(0.0, 255.0) as f32;
            }
            img
        }
    }

    #[test]
    fn a_quarter_turn_puts_the_rows_down_the_image_and_corner_0_top_left() {
        // Rolled +90°: the target's x (rows of 9) runs down the image, y to the left, and
        // corner 0 is at the top right, nearer the top-left than corner 62.
        let scene = Scene::front(COLS, ROWS, 640, 760, 60.0, 90.0);
        let truth = scene.corners();
        let board = find_checkerboard(&scene.render(1), COLS, ROWS).unwrap();
        let (rms, max, reversed) = compare(&board.corners_px, &truth);
        assert!(!reversed && rms < 0.02 && max < 0.05, "rms {rms} max {max} reversed {reversed}");
        let c = &board.corners_px;
        assert!((c[1] - c[0]).y > 50.0 && (c[COLS] - c[0]).x < -50.0 && cross(c, COLS) > 0.0);
        // Rolled −90°: the same board found from the other end.
        let scene = Scene { roll_deg: -90.0, ..scene };
        let board = find_checkerboard(&scene.render(2), COLS, ROWS).unwrap();
        let (rms, max, reversed) = compare(&board.corners_px, &scene.corners());
        assert!(reversed && rms < 0.02 && max < 0.05, "rms {rms} max {max} reversed {reversed}");
    }

    #[test]
    fn a_board_with_an_even_count_is_ordered_by_its_colours() {
        // 8 x 5 inner corners: no half-turn symmetry, so only one order has the black square
        // (1, 1) on the +x+y side of corner 0, whatever the roll.
        for (roll_deg, seed) in [(200.0, 3), (20.0, 4), (-75.0, 5)] {
            let scene = Scene::front(8, 5, 720, 720, 60.0, roll_deg);
            let board = find_checkerboard(&scene.render(seed), 8, 5).unwrap();
            let (rms, max, reversed) = compare(&board.corners_px, &scene.corners());
            assert!(!reversed && rms < 0.02 && max < 0.05, "roll {roll_deg}: rms {rms} max {max} reversed {reversed}");
        }
    }

    #[test]
    fn synthetic_boards_tilted_turned_small_large_noisy_blurred_and_vignetted() {
        let base = Scene {
            cols: COLS,
            rows: ROWS,
            width: 1300,
            height: 1030,
            square_px: 80.0,
            roll_deg: 0.0,
            tilt_deg: 0.0,
            azimuth_deg: 0.0,
            blur_px: 1.0,
            noise: 2.0,
            vignetting: 0.3,
        };
        let cases = [
            (
                "small squares tilted 35°",
                Scene {
                    square_px: 40.0,
                    width: 640,
                    height: 560,
                    tilt_deg: 35.0,
                    azimuth_deg: 60.0,
                    roll_deg: 30.0,
                    ..base
                },
            ),
            (
                "large squares, 5 x 4",
                Scene {
                    cols: 5,
                    rows: 4,
                    square_px: 150.0,
                    tilt_deg: 20.0,
                    azimuth_deg: 10.0,
                    roll_deg: 100.0,
                    ..base
                },
            ),
            (
                "defocused and noisy",
                Scene { tilt_deg: 35.0, azimuth_deg: -30.0, roll_deg: -135.0, blur_px: 2.0, noise: 3.0, ..base },
            ),
            (
                "strong vignetting",
                Scene { roll_deg: 45.0, tilt_deg: 25.0, azimuth_deg: 120.0, vignetting: 0.6, ..base },
            ),
            ("filling the view", Scene { square_px: 100.0, width: 1012, height: 812, blur_px: 0.8, ..base }),
        ];
        for (seed, (name, scene)) in cases.into_iter().enumerate() {
            let board = find_checkerboard(&scene.render(seed as u64 + 10), scene.cols, scene.rows)
                .unwrap_or_else(|e| panic!("{name}: {e}"));
            let (rms, max, _) = compare(&board.corners_px, &scene.corners());
            eprintln!("{name}: rms {rms:.4} px, max {max:.4} px");
            assert!(rms <= RMS_TOL_PX && max <= MAX_TOL_PX, "{name}: rms {rms:.4} px, max {max:.4} px");
            assert!(cross(&board.corners_px, scene.cols) > 0.0, "{name}");
        }
    }
}
