//! Stage 1: the laser stripes of the laser image → sub-pixel centres → rays → points on the
//! calibrated laser sheets, per line.
//!
//! Both scans run first: a steep piece of one line (its arc on a hole's wall) also shows in
//! the other line's scan, and what both scans found belongs to neither line. Each line's
//! centres are then filtered for continuity and triangulated through the camera model.

use super::{ErrorKind, MeasureError, Stage};
use crate::calib::{LaserId, SensorCalibration};
use crate::numeric::median_of;
use crate::vision::Gray;
use crate::vision::laser::{LineRun, StripeOptions, StripePoint, background_level, keep_continuous, scan_stripes};
use nalgebra::{Point2, Point3, Vector3};

/// One laser line as seen: its stripe centres that triangulate onto its sheet.
#[derive(Debug, Clone, PartialEq)]
pub struct LaserLine {
    /// Which line.
    pub id: LaserId,
    /// Along which image axis it runs (so which way it was scanned).
    pub run: LineRun,
    /// The points on the laser sheet, mm, sensor frame; one per entry of `pixels`.
    pub points_in_sensor: Vec<Point3<f64>>,
    /// The stripe centres, px.
    pub pixels: Vec<Point2<f64>>,
    /// Median peak level of the stripe, grey levels (0 without centres).
    pub peak_level_dn: f64,
    /// Clipped pixels in the stripe runs.
    pub clipped_px: usize,
}

/// Both laser lines of a laser image.
#[derive(Debug, Clone, PartialEq)]
pub struct LaserLines {
    /// Lines x and y, in the order of [`LaserId::BOTH`] (position = [`LaserId::index`]).
    pub lines: [LaserLine; 2],
    /// Clipped pixels in the whole laser image.
    pub image_clipped_px: usize,
    /// The level a stripe peak must reach to be detected, grey levels.
    pub detect_level_dn: f32,
}

impl LaserLines {
    /// One line.
    pub fn line(&self, id: LaserId) -> &LaserLine {
        &self.lines[id.index()]
    }

    /// Every point of both lines, mm, sensor frame, with its line's index as its group
    /// (line x first).
    pub fn points_with_groups(&self) -> (Vec<Point3<f64>>, Vec<usize>) {
        let points = self.lines.iter().flat_map(|l| l.points_in_sensor.iter().copied()).collect();
        let groups =
            self.lines.iter().flat_map(|l| std::iter::repeat_n(l.id.index(), l.points_in_sensor.len())).collect();
        (points, groups)
    }

    /// Refuses a line (x first) with fewer than `min_points_per_line` points.
    ///
    /// # Errors
    /// [`ErrorKind::LaserLineMissing`] at [`Stage::LaserLines`], naming the line.
    pub fn check_points_per_line(&self, min_points_per_line: usize) -> Result<(), MeasureError> {
        for line in &self.lines {
            let found = line.points_in_sensor.len();
            if found < min_points_per_line {
                let (axis, along) = match line.run {
                    LineRun::AlongU => ("columns", "rows"),
                    LineRun::AlongV => ("rows", "columns"),
                };
                return Err(MeasureError::new(
                    Stage::LaserLines,
                    ErrorKind::LaserLineMissing,
                    format!(
                        "laser line {} not found in the laser image: {found} stripe centres in the {axis} scanned across {along} (at least {min_points_per_line} needed above {:.0} DN)",
                        line.id, self.detect_level_dn
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Finds both laser lines in the laser image (grey levels, the calibration's size) and
/// triangulates their stripe centres onto the calibrated laser sheets.
///
/// # Errors
/// [`ErrorKind::LaserImageBlack`] at [`Stage::LaserLines`] when no pixel reaches the
/// detection level.
pub fn find_laser_lines(
    calib: &SensorCalibration,
    laser: &Gray,
    options: &StripeOptions,
) -> Result<LaserLines, MeasureError> {
    let bg = background_level(laser);
    let detect_level = bg.detect_level(options, laser.full_scale);
    let scan = scan_stripes(laser, &bg, options);
    if scan.max < detect_level {
        return Err(MeasureError::new(
            Stage::LaserLines,
            ErrorKind::LaserImageBlack,
            format!(
                "laser image is black: brightest pixel {:.0} DN, background {:.1} DN, a stripe needs {:.0} DN",
                scan.max, bg.median, detect_level
            ),
        ));
    }
    let raw = LaserId::BOTH.map(|id| scan.of(line_run(calib, id)).to_vec());
    let [raw_x, raw_y] = drop_shared_detections(raw);
    let triangulate = |id: LaserId, raw: Vec<StripePoint>| {
        let run = line_run(calib, id);
        triangulate_line(calib, id, run, &keep_continuous(raw, run, options.continuity_px))
    };
    // The two lines on two threads where a core is free.
    let (x, y) = rayon::join(|| triangulate(LaserId::X, raw_x), || triangulate(LaserId::Y, raw_y));
    Ok(LaserLines { lines: [x, y], image_clipped_px: scan.clipped_pixels, detect_level_dn: detect_level })
}

/// The stripe centres of one line whose rays meet its laser sheet, with those points.
fn triangulate_line(calib: &SensorCalibration, id: LaserId, run: LineRun, stripe: &[StripePoint]) -> LaserLine {
    let mut points = Vec::with_capacity(stripe.len());
    let mut pixels = Vec::with_capacity(stripe.len());
    let mut kept = Vec::with_capacity(stripe.len());
    for s in stripe {
        if let Some(p) = calib.camera.ray_in_sensor(s.pixel).and_then(|ray| calib.laser(id).intersect_ray(&ray)) {
            points.push(p);
            pixels.push(s.pixel);
            kept.push(*s);
        }
    }
    LaserLine {
        id,
        run,
        points_in_sensor: points,
        pixels,
        peak_level_dn: median_of(kept.iter().map(|s| f64::from(s.peak)).collect()),
        clipped_px: kept.iter().map(|s| usize::from(s.clipped)).sum(),
    }
}

/// Drops the stripe centres that both scans found (within 2 px of each other, by 2 px cells).
fn drop_shared_detections(raw: [Vec<StripePoint>; 2]) -> [Vec<StripePoint>; 2] {
    let cells = raw.each_ref().map(|line| CellSet::of(line));
    let not_in = |line: Vec<StripePoint>, other: &CellSet| -> Vec<StripePoint> {
        line.into_iter().filter(|s| !other.near(&s.pixel)).collect()
    };
    let [x, y] = raw;
    [not_in(x, &cells[1]), not_in(y, &cells[0])]
}

/// The 2 px cells that hold a stripe centre of one line, as a bitmap over the centres'
/// bounding box (a margin of one cell all round).
struct CellSet {
    origin: (i64, i64),
    width: usize,
    height: usize,
    bits: Vec<u64>,
}

impl CellSet {
    const CELL: f64 = 2.0;

    fn key(p: &Point2<f64>) -> (i64, i64) {
        ((p.x / Self::CELL).floor() as i64, (p.y / Self::CELL).floor() as i64)
    }

    fn of(line: &[StripePoint]) -> Self {
        let keys: Vec<(i64, i64)> = line.iter().map(|s| Self::key(&s.pixel)).collect();
        let lo = keys.iter().fold((i64::MAX, i64::MAX), |a, k| (a.0.min(k.0), a.1.min(k.1)));
        let hi = keys.iter().fold((i64::MIN, i64::MIN), |a, k| (a.0.max(k.0), a.1.max(k.1)));
        if keys.is_empty() {
            return Self { origin: (0, 0), width: 0, height: 0, bits: Vec::new() };
        }
        let origin = (lo.0 - 1, lo.1 - 1);
        let (width, height) = ((hi.0 - origin.0 + 2) as usize, (hi.1 - origin.1 + 2) as usize);
        let mut set = Self { origin, width, height, bits: vec![0; (width * height).div_ceil(64)] };
        for k in keys {
            let i = set.index(k).expect("inside the bounding box");
            set.bits[i / 64] |= 1 << (i % 64);
        }
        set
    }

    fn index(&self, (x, y): (i64, i64)) -> Option<usize> {
        let (dx, dy) = (x - self.origin.0, y - self.origin.1);
        (dx >= 0 && dy >= 0 && (dx as usize) < self.width && (dy as usize) < self.height)
            .then(|| dy as usize * self.width + dx as usize)
    }

    /// A cell of the set is this pixel's cell or one of its eight neighbours.
    fn near(&self, p: &Point2<f64>) -> bool {
        let (x, y) = Self::key(p);
        (-1..=1).any(|dy| {
            (-1..=1).any(|dx| self.index((x + dx, y + dy)).is_some_and(|i| self.bits[i / 64] & (1 << (i % 64)) != 0))
        })
    }
}

/// Along which image axis a laser line runs: the direction of the sheet's intersection
/// with a frontal plane, seen in the image.
pub fn line_run(calib: &SensorCalibration, id: LaserId) -> LineRun {
    let dir = calib.laser(id).normal.cross(&Vector3::z());
    if (dir.x * calib.camera.fx).abs() >= (dir.y * calib.camera.fy).abs() { LineRun::AlongU } else { LineRun::AlongV }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::measure::test_support::{calib, taught};

    /// A laser image with one stripe along u: a symmetric profile about row `v0` in every column.
    fn stripe_along_u(v0: usize) -> Gray {
        let mut img = Gray::new(1300, 1030, 10.0, 255.0);
        for (dv, level) in [(0usize, 200.0f32), (1, 150.0), (2, 60.0)] {
            for u in 0..img.width {
                img.data[(v0 + dv) * img.width + u] = level;
                img.data[(v0 - dv) * img.width + u] = level;
            }
        }
        img
    }

    #[test]
    fn a_hand_drawn_stripe_is_found_at_its_centre_and_triangulated_onto_its_sheet() {
        let calib = calib();
        // The spec's sheets: line x has the normal (0, 2, 1)/sqrt 5, so it runs along u.
        assert_eq!(line_run(calib, LaserId::X), LineRun::AlongU);
        assert_eq!(line_run(calib, LaserId::Y), LineRun::AlongV);
        let lines = find_laser_lines(calib, &stripe_along_u(600), &StripeOptions::default()).unwrap();
        let x = lines.line(LaserId::X);
        assert!(x.pixels.len() > 1200, "{} centres", x.pixels.len());
        for (px, p) in x.pixels.iter().zip(&x.points_in_sensor) {
            assert!((px.y - 600.0).abs() < 1e-9, "{px}");
            assert!(calib.laser(LaserId::X).signed_distance(p).abs() < 1e-9);
            assert!((calib.camera.project(p).unwrap() - px).norm() < 1e-6);
        }
        assert_eq!((x.peak_level_dn, x.clipped_px), (200.0, 0));
        // The stripe is one wide run in every row scanned for line y: no centre there.
        assert!(lines.line(LaserId::Y).pixels.is_empty());
        let err = lines.check_points_per_line(30).unwrap_err();
        assert_eq!((err.stage, err.kind), (Stage::LaserLines, ErrorKind::LaserLineMissing));
        assert!(err.message.starts_with("laser line y not found in the laser image: 0 stripe centres in the rows"));
    }

    #[test]
    fn a_black_laser_image_is_refused() {
        let err =
            find_laser_lines(calib(), &Gray::new(1300, 1030, 12.0, 255.0), &StripeOptions::default()).unwrap_err();
        assert_eq!((err.stage, err.kind), (Stage::LaserLines, ErrorKind::LaserImageBlack));
        assert!(err.message.starts_with("laser image is black: brightest pixel 12 DN"), "{err}");
    }

    #[test]
    fn both_lines_of_a_rendered_capture_lie_on_their_sheets() {
        let calib = calib();
        let lines = find_laser_lines(calib, &taught().laser, &StripeOptions::default()).unwrap();
        lines.check_points_per_line(30).unwrap();
        for id in LaserId::BOTH {
            let line = lines.line(id);
            assert_eq!((line.id, line.run), (id, line_run(calib, id)));
            assert_eq!(line.points_in_sensor.len(), line.pixels.len());
            assert!(line.pixels.len() > 300, "line {id}: {} centres", line.pixels.len());
            assert!(line.points_in_sensor.iter().all(|p| calib.laser(id).signed_distance(p).abs() < 1e-9));
            assert!(line.peak_level_dn > f64::from(lines.detect_level_dn));
        }
        let (points, groups) = lines.points_with_groups();
        assert_eq!(points.len(), lines.lines[0].pixels.len() + lines.lines[1].pixels.len());
        assert_eq!(groups.iter().filter(|g| **g == 1).count(), lines.lines[1].pixels.len());
    }

    #[test]
    fn centres_found_by_both_scans_are_dropped_from_both() {
        let at = |u: f64, v: f64| StripePoint { pixel: Point2::new(u, v), peak: 100.0, clipped: 0 };
        // (10.5, 20.5) and (11.9, 21.0) share a 2 px cell neighbourhood; (30, 20) and (10, 40) do not.
        let kept = drop_shared_detections([vec![at(10.5, 20.5), at(30.0, 20.0)], vec![at(11.9, 21.0), at(10.0, 40.0)]]);
        assert_eq!(kept, [vec![at(30.0, 20.0)], vec![at(10.0, 40.0)]]);
    }
}
