//! Stage 3a: the hole in the LED image. The first plane predicts the hole's size in the
//! image; the blob analysis finds the dark blobs of that size, the one nearest the
//! expected position is the hole, and a ring around it gives the lit level the rim search
//! rises to.

use super::{ErrorKind, MeasureError, MeasureOptions, Stage};
use crate::calib::SensorCalibration;
use crate::geometry::{Camera, Plane};
use crate::numeric::median;
use crate::vision::Gray;
use crate::vision::hole::{Blob, BlobAnalysis, fccsp_center, find_dark_blobs};
use crate::vision::rim::RimSearch;
use nalgebra::{Point2, Vector2, Vector3};

/// The hole found in the LED image.
#[derive(Debug, Clone, PartialEq)]
pub struct HoleCandidate {
    /// Its dark blob.
    pub blob: Blob,
    /// Where and between which levels to search its top rim.
    pub search: RimSearch,
    /// The other hole-like blobs (of the expected size), nearest the expected position first.
    pub other_holes: Vec<Blob>,
}

/// Finds the hole in the LED image nearest `expected_px`, with the surface `plane` (sensor
/// frame, from the laser) predicting its size.
///
/// # Errors
/// At [`Stage::HoleLocation`]: [`ErrorKind::LedSaturated`], [`ErrorKind::NoHole`],
/// [`ErrorKind::HoleCutByBorder`] or [`ErrorKind::RimContrastLow`].
pub fn locate_hole(
    calib: &SensorCalibration,
    led: &Gray,
    plane: &Plane,
    expected_px: Point2<f64>,
    options: &MeasureOptions,
) -> Result<HoleCandidate, MeasureError> {
    let size = ExpectedSize::predict(&calib.camera, plane, expected_px, options.nominal_diameter_mm);
    let analysis = find_dark_blobs(led, size.min_area_px2 * 0.5);
    check_not_saturated(&analysis)?;
    let (blob, other_holes) = nearest_hole(&analysis, &size, expected_px)?;
    let search = rim_search(led, &blob, &analysis, options.gates.min_rim_contrast_fraction)?;
    Ok(HoleCandidate { blob, search, other_holes })
}

/// Refuses an LED image of which more than half is at full scale (from the rows the blob
/// analysis read).
fn check_not_saturated(analysis: &BlobAnalysis) -> Result<(), MeasureError> {
    if analysis.clipped_fraction > 0.5 {
        return Err(MeasureError::new(
            Stage::HoleLocation,
            ErrorKind::LedSaturated,
            format!(
                "LED image is saturated: {:.0} % of its pixels are at full scale, the rim has no usable contrast",
                100.0 * analysis.clipped_fraction
            ),
        ));
    }
    Ok(())
}

/// The size a hole may have in the image, from the plane at the expected position.
struct ExpectedSize {
    depth_mm: f64,
    min_diameter_mm: f64,
    max_diameter_mm: f64,
    /// |cos| of the angle between the plane normal and the optical axis (at least 0.3).
    view_cos: f64,
    min_area_px2: f64,
    max_area_px2: f64,
}

impl ExpectedSize {
    fn predict(cam: &Camera, plane: &Plane, expected_px: Point2<f64>, nominal_diameter_mm: Option<f64>) -> Self {
        let depth_mm = cam
            .ray_in_sensor(expected_px)
            .and_then(|ray| plane.intersect_ray(&ray))
            .map(|p| p.coords.norm())
            .unwrap_or(100.0);
        let px_per_mm = (cam.fx + cam.fy) / 2.0 / depth_mm;
        let (d_min, d_max) = match nominal_diameter_mm {
            Some(d) => (0.6 * d, 1.4 * d),
            None => (1.5, 40.0),
        };
        // A tilted hole shows an ellipse, with the wall crescent cut out of the dark part.
        let view_cos = plane.normal.dot(&-Vector3::z()).abs().max(0.3);
        Self {
            depth_mm,
            min_diameter_mm: d_min,
            max_diameter_mm: d_max,
            view_cos,
            min_area_px2: std::f64::consts::PI / 4.0 * (d_min * px_per_mm).powi(2) * view_cos * 0.35,
            max_area_px2: std::f64::consts::PI / 4.0 * (d_max * px_per_mm).powi(2) * 1.1,
        }
    }

    fn admits(&self, b: &Blob) -> bool {
        b.area_px2 >= self.min_area_px2 && b.area_px2 <= self.max_area_px2 && b.aspect() >= 0.25 * self.view_cos
    }
}

/// The blob of the expected size nearest `expected_px`, and the other blobs of that size.
fn nearest_hole(
    analysis: &BlobAnalysis,
    size: &ExpectedSize,
    expected_px: Point2<f64>,
) -> Result<(Blob, Vec<Blob>), MeasureError> {
    let mut holes: Vec<Blob> = analysis.blobs.iter().filter(|b| size.admits(b)).cloned().collect();
    if holes.is_empty() {
        let seen = analysis
            .blobs
            .iter()
            .take(3)
            .map(|b| format!("{:.0} px² at ({:.0}, {:.0})", b.area_px2, b.centroid_px[0], b.centroid_px[1]))
            .collect::<Vec<_>>()
            .join(", ");
        let (d_min, d_max, depth_mm) = (size.min_diameter_mm, size.max_diameter_mm, size.depth_mm);
        return Err(MeasureError::new(
            Stage::HoleLocation,
            ErrorKind::NoHole,
            format!(
                "no hole in the LED image: no dark blob of {:.0} to {:.0} px² (diameter {d_min:.1} to {d_max:.1} mm at {depth_mm:.1} mm){}",
                size.min_area_px2,
                size.max_area_px2,
                if seen.is_empty() { String::new() } else { format!("; blobs seen: {seen}") }
            ),
        ));
    }
    holes.sort_by(|a, b| (a.centroid() - expected_px).norm().total_cmp(&(b.centroid() - expected_px).norm()));
    let blob = holes.remove(0);
    if blob.touches_border {
        return Err(MeasureError::new(
            Stage::HoleLocation,
            ErrorKind::HoleCutByBorder,
            format!(
                "the hole at ({:.0}, {:.0}) px is cut by the LED image border (bounding box {:.0}..{:.0} x {:.0}..{:.0} px)",
                blob.centroid_px[0],
                blob.centroid_px[1],
                blob.bbox_px[0],
                blob.bbox_px[2],
                blob.bbox_px[1],
                blob.bbox_px[3]
            ),
        ));
    }
    Ok((blob, holes))
}

/// The rim search of a hole blob: the FCCSP centre (or the centroid) inside it, the lit
/// level from a ring of samples around it and the dark level inside it, refused when the
/// surface is clipped or the contrast is below `min_contrast_fraction` of full scale.
fn rim_search(
    led: &Gray,
    blob: &Blob,
    analysis: &BlobAnalysis,
    min_contrast_fraction: f64,
) -> Result<RimSearch, MeasureError> {
    let clip = led.full_scale - 0.5;
    let contrast = analysis.lit_level - analysis.dark_level;
    let inside = fccsp_center(led, blob.bbox_px, analysis.threshold)
        .filter(|c| (c - blob.centroid()).norm() < blob.semi_axes_px[1])
        .unwrap_or_else(|| blob.centroid());
    // The lit level around this hole: a ring outside it.
    let ring_radius = blob.semi_axes_px[0] * 1.8 + 8.0;
    let mut ring: Vec<f64> = (0..96)
        .filter_map(|k| {
            let a = std::f64::consts::TAU * k as f64 / 96.0;
            led.sample(inside + Vector2::new(a.cos(), a.sin()) * ring_radius).map(f64::from)
        })
        .collect();
    let surface_level = if ring.len() >= 24 { median(&mut ring) as f32 } else { analysis.lit_level };
    let dark_level =
        led.sample(inside).unwrap_or(analysis.dark_level).min(analysis.dark_level.max(0.0) + 0.5 * contrast);
    if surface_level >= clip {
        return Err(MeasureError::new(
            Stage::HoleLocation,
            ErrorKind::LedSaturated,
            format!(
                "LED image is saturated around the hole: the surface is at full scale ({:.0} DN), the rim has no usable contrast",
                surface_level
            ),
        ));
    }
    let min_contrast = min_contrast_fraction as f32 * led.full_scale;
    if surface_level - dark_level < min_contrast {
        return Err(MeasureError::new(
            Stage::HoleLocation,
            ErrorKind::RimContrastLow,
            format!(
                "LED image: rim contrast {:.1} DN (surface {:.1}, hole {:.1}) is below {:.1} DN",
                surface_level - dark_level,
                surface_level,
                dark_level,
                min_contrast
            ),
        ));
    }
    Ok(RimSearch {
        inside_px: inside,
        min_radius_px: 0.3 * blob.semi_axes_px[1],
        max_radius_px: 1.8 * blob.semi_axes_px[0] + 6.0,
        surface_level,
        dark_level,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::measure::laser_stage::find_laser_lines;
    use crate::measure::plane_stage::fit_first_plane;
    use crate::measure::test_support::{calib, disc_led, taught, taught_center_in_sensor};
    use crate::vision::laser::StripeOptions;
    use nalgebra::Point3;

    /// A frontal plane at z = 100 mm, its normal towards the sensor.
    fn frontal() -> Plane {
        Plane::through(&Point3::new(0.0, 0.0, 100.0), -Vector3::z_axis())
    }

    fn principal_point() -> Point2<f64> {
        Point2::new(calib().camera.cx, calib().camera.cy)
    }

    #[test]
    fn a_dark_disc_is_the_hole_with_its_centre_and_levels() {
        let led = disc_led(640.25, 530.75, 120.0);
        let hole = locate_hole(calib(), &led, &frontal(), principal_point(), &MeasureOptions::default()).unwrap();
        assert!((hole.blob.centroid() - Point2::new(640.25, 530.75)).norm() < 0.5, "{:?}", hole.blob.centroid_px);
        assert!((hole.search.inside_px - Point2::new(640.25, 530.75)).norm() < 0.5, "{}", hole.search.inside_px);
        assert_eq!((hole.search.surface_level, hole.search.dark_level), (200.0, 20.0));
        assert!(hole.search.min_radius_px < 120.0 && hole.search.max_radius_px > 120.0);
        assert!(hole.other_holes.is_empty());
    }

    #[test]
    fn the_nominal_diameter_narrows_the_blob_filter() {
        // The disc is 240 px across: 4.6 mm at 100 mm (5209 px focal length), and a 20 mm
        // hole shows at least 12 mm.
        let led = disc_led(640.0, 530.0, 120.0);
        let options = MeasureOptions { nominal_diameter_mm: Some(20.0), ..MeasureOptions::default() };
        let err = locate_hole(calib(), &led, &frontal(), principal_point(), &options).unwrap_err();
        assert_eq!((err.stage, err.kind), (Stage::HoleLocation, ErrorKind::NoHole));
        assert!(err.message.contains("(diameter 12.0 to 28.0 mm at 100.0 mm)"), "{err}");
    }

    #[test]
    fn a_uniform_and_a_saturated_led_image_are_refused() {
        let options = MeasureOptions::default();
        let uniform = Gray::new(1300, 1030, 120.0, 255.0);
        let err = locate_hole(calib(), &uniform, &frontal(), principal_point(), &options).unwrap_err();
        assert_eq!((err.stage, err.kind), (Stage::HoleLocation, ErrorKind::NoHole));
        let saturated = Gray::new(1300, 1030, 255.0, 255.0);
        let err = locate_hole(calib(), &saturated, &frontal(), principal_point(), &options).unwrap_err();
        assert_eq!((err.stage, err.kind), (Stage::HoleLocation, ErrorKind::LedSaturated));
    }

    #[test]
    fn too_little_rim_contrast_is_refused_before_the_rim_is_traced() {
        let led = disc_led(640.0, 530.0, 120.0);
        let gates = crate::measure::QualityGates { min_rim_contrast_fraction: 0.8, ..Default::default() };
        let options = MeasureOptions { gates, ..MeasureOptions::default() };
        let err = locate_hole(calib(), &led, &frontal(), principal_point(), &options).unwrap_err();
        assert_eq!((err.stage, err.kind), (Stage::HoleLocation, ErrorKind::RimContrastLow));
        assert_eq!(err.message, "LED image: rim contrast 180.0 DN (surface 200.0, hole 20.0) is below 204.0 DN");
    }

    #[test]
    fn the_rendered_hole_is_found_where_its_centre_projects() {
        let calib = calib();
        let lines = find_laser_lines(calib, &taught().laser, &StripeOptions::default()).unwrap();
        let first = fit_first_plane(&lines).unwrap();
        let hole =
            locate_hole(calib, &taught().led, &first.plane, principal_point(), &MeasureOptions::default()).unwrap();
        let center_px = calib.camera.project(&taught_center_in_sensor()).unwrap();
        // The blob of a tilted hole is the see-through part: its centre lies off the rim's.
        assert!((hole.search.inside_px - center_px).norm() < 15.0, "{} vs {center_px}", hole.search.inside_px);
        assert!(hole.search.surface_level - hole.search.dark_level > 0.06 * 255.0);
    }
}
