//! Stage 3b: the rim of the located hole, traced along rays in the LED image (the outline of
//! what is seen through it, and the top rim where a wall lies inside it), and the rim as a
//! polar function of the image ([`RimShape`]) for "inside / near the rim" tests.

use super::hole_stage::HoleCandidate;
use super::{ErrorKind, MeasureError, Stage};
use crate::numeric::{degrees_in_turn, median_of};
use crate::vision::Gray;
use crate::vision::rim::{RimEdgeKind, RimEdgel, RimOptions, trace_rim};
use nalgebra::Point2;

/// The rim found by the first pass (rays from inside the hole).
#[derive(Debug, Clone, PartialEq)]
pub struct TopRim {
    /// The sub-pixel rim edgels, px, in ray order: each ray's outline edgel, then its top-rim
    /// edgel where it has one.
    pub edgels: Vec<RimEdgel>,
    /// Rays traced.
    pub rays: usize,
    /// Rays that left the image before reaching the surface.
    pub rays_leaving_image: usize,
    /// The surface's level above the hole's, grey levels (the search's).
    pub span_dn: f32,
}

/// Traces the top rim of `hole` in the LED image along `options.rays` rays.
pub fn trace_top_rim(led: &Gray, hole: &HoleCandidate, options: &RimOptions) -> TopRim {
    let trace = trace_rim(led, &hole.search, options);
    TopRim {
        edgels: trace.edgels,
        rays: options.rays,
        rays_leaving_image: trace.rays_leaving_image,
        span_dn: hole.search.surface_level - hole.search.dark_level,
    }
}

impl TopRim {
    /// Refuses a rim cut by the image border (more than 1 ray in 20 leaves the image) or
    /// found on fewer than half of the rays.
    ///
    /// # Errors
    /// [`ErrorKind::HoleCutByBorder`] at [`Stage::HoleLocation`], or
    /// [`ErrorKind::RimCoverageLow`] at [`Stage::Rim`].
    pub fn check(&self, hole: &HoleCandidate) -> Result<(), MeasureError> {
        if self.rays_leaving_image * 20 > self.rays {
            return Err(MeasureError::new(
                Stage::HoleLocation,
                ErrorKind::HoleCutByBorder,
                format!(
                    "the hole near ({:.0}, {:.0}) px is cut by the LED image border: {} of {} rim rays leave the image",
                    hole.blob.centroid_px[0], hole.blob.centroid_px[1], self.rays_leaving_image, self.rays
                ),
            ));
        }
        let found = self.outline().count();
        if found * 2 < self.rays {
            return Err(MeasureError::new(
                Stage::Rim,
                ErrorKind::RimCoverageLow,
                format!("top rim found on only {found} of {} rays", self.rays),
            ));
        }
        Ok(())
    }

    /// The outline edgels, one per ray that found the rim.
    pub fn outline(&self) -> impl Iterator<Item = &RimEdgel> {
        self.edgels.iter().filter(|e| e.kind == RimEdgeKind::Outline)
    }

    /// Each ray's outermost edgel: its top-rim edgel where it has one, else its outline.
    pub fn outermost(&self) -> Vec<RimEdgel> {
        let mut out: Vec<RimEdgel> = Vec::with_capacity(self.rays);
        for e in &self.edgels {
            match out.last_mut() {
                Some(last) if last.angle_rad == e.angle_rad => *last = *e,
                _ => out.push(*e),
            }
        }
        out
    }

    /// Median rim contrast of the outline (outside minus inside), grey levels; 0 without
    /// edgels.
    pub fn contrast_dn(&self) -> f64 {
        median_of(self.outline().map(|e| f64::from(e.outer_level - e.inner_level)).collect())
    }

    /// Fraction of the rays whose outermost edgel's outer side is clipped; NaN without edgels.
    pub fn clipped_fraction(&self) -> f64 {
        let outermost = self.outermost();
        outermost.iter().filter(|e| e.outer_clipped).count() as f64 / outermost.len() as f64
    }

    /// The rim as a polar function around the point inside `hole` its rays left from (each
    /// ray's outermost edgel).
    pub fn shape(&self, hole: &HoleCandidate) -> RimShape {
        RimShape::from_polyline(hole.search.inside_px, &self.outermost().iter().map(|e| e.pixel).collect::<Vec<_>>())
    }
}

/// The rim as a polar function around a point inside it, px: the median distance of the rim
/// points in each 1° bin, empty bins filled from the nearest filled one.
#[derive(Debug, Clone, PartialEq)]
pub struct RimShape {
    /// The pole, px.
    pub center_px: Point2<f64>,
    /// Rim radius per 1° bin of the direction from the pole (0° along +u, 90° along +v), px;
    /// 360 bins, all 0 without rim points.
    pub radius_by_degree_px: Vec<f64>,
}

impl RimShape {
    /// The shape of rim points (any order) around `center_px`, px.
    pub fn from_polyline(center_px: Point2<f64>, points: &[Point2<f64>]) -> Self {
        let mut bins: Vec<Vec<f64>> = vec![Vec::new(); 360];
        for p in points {
            let d = p - center_px;
            let deg = (degrees_in_turn(d.y.atan2(d.x)) as usize).min(359);
            bins[deg].push(d.norm());
        }
        let mut radius: Vec<f64> =
            bins.into_iter().map(|b| if b.is_empty() { f64::NAN } else { median_of(b) }).collect();
        // Fill empty bins from the nearest filled ones.
        let filled: Vec<usize> = (0..360).filter(|&i| radius[i].is_finite()).collect();
        if !filled.is_empty() {
            for i in 0..360 {
                if !radius[i].is_finite() {
                    let nearest = filled
                        .iter()
                        .min_by_key(|&&j| {
                            let d = (i as i64 - j as i64).rem_euclid(360);
                            d.min(360 - d)
                        })
                        .copied()
                        .unwrap_or(0);
                    radius[i] = radius[nearest];
                }
            }
        } else {
            radius.iter_mut().for_each(|r| *r = 0.0);
        }
        Self { center_px, radius_by_degree_px: radius }
    }

    /// Distance of a pixel from the pole, and the rim radius in its direction (linear
    /// between bins), px.
    pub fn polar(&self, pixel: &Point2<f64>) -> (f64, f64) {
        let d = pixel - self.center_px;
        let deg = degrees_in_turn(d.y.atan2(d.x));
        let i = (deg as usize).min(359);
        let j = (i + 1) % 360;
        let f = deg - i as f64;
        (d.norm(), self.radius_by_degree_px[i] * (1.0 - f) + self.radius_by_degree_px[j] * f)
    }

    /// The largest rim radius, px.
    pub fn max_radius_px(&self) -> f64 {
        self.radius_by_degree_px.iter().copied().fold(0.0, f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::measure::test_support::disc_led;
    use crate::vision::hole::Blob;
    use crate::vision::rim::RimSearch;

    fn candidate(inside_px: Point2<f64>, radius_px: f64) -> HoleCandidate {
        HoleCandidate {
            blob: Blob {
                centroid_px: [inside_px.x, inside_px.y],
                area_px2: std::f64::consts::PI * radius_px * radius_px,
                semi_axes_px: [radius_px, radius_px],
                angle_rad: 0.0,
                bbox_px: [
                    inside_px.x - radius_px,
                    inside_px.y - radius_px,
                    inside_px.x + radius_px,
                    inside_px.y + radius_px,
                ],
                touches_border: false,
            },
            search: RimSearch {
                inside_px,
                min_radius_px: 0.3 * radius_px,
                max_radius_px: 1.8 * radius_px + 6.0,
                surface_level: 200.0,
                dark_level: 20.0,
            },
            other_holes: Vec::new(),
        }
    }

    fn edgel(u: f64, v: f64, outer_level: f32, outer_clipped: bool) -> RimEdgel {
        RimEdgel {
            pixel: Point2::new(u, v),
            angle_rad: u,
            outer_level,
            inner_level: 20.0,
            outer_clipped,
            kind: RimEdgeKind::Outline,
        }
    }

    #[test]
    fn a_round_rim_is_a_constant_radius_and_polar_reads_it() {
        let ring: Vec<Point2<f64>> = (0..360)
            .map(|k| (k as f64 + 0.5).to_radians())
            .map(|a| Point2::new(100.0 + 40.0 * a.cos(), 100.0 + 40.0 * a.sin()))
            .collect();
        let shape = RimShape::from_polyline(Point2::new(100.0, 100.0), &ring);
        assert!(shape.radius_by_degree_px.iter().all(|r| (r - 40.0).abs() < 1e-12));
        let (d, r) = shape.polar(&Point2::new(100.0, 150.0));
        assert!((d - 50.0).abs() < 1e-12 && (r - 40.0).abs() < 1e-12);
        assert!((shape.max_radius_px() - 40.0).abs() < 1e-12);
    }

    #[test]
    fn empty_bins_take_the_nearest_filled_one_and_no_points_give_zero() {
        // Points at 45° (radius 10) and 225° (radius 30) only.
        let shape = RimShape::from_polyline(Point2::origin(), &[Point2::new(7.0, 7.1), Point2::new(-21.0, -21.2)]);
        assert!((shape.radius_by_degree_px[90] - 7.0f64.hypot(7.1)).abs() < 1e-12);
        assert!((shape.radius_by_degree_px[200] - 21.0f64.hypot(21.2)).abs() < 1e-12);
        let empty = RimShape::from_polyline(Point2::origin(), &[]);
        assert!(empty.radius_by_degree_px.iter().all(|r| *r == 0.0));
    }

    #[test]
    fn the_rim_of_a_dark_disc_is_traced_on_every_ray_at_its_radius() {
        let (cu, cv, r) = (640.25, 530.75, 120.0);
        let hole = candidate(Point2::new(641.0, 530.0), r);
        let rim = trace_top_rim(&disc_led(cu, cv, r), &hole, &RimOptions::default());
        rim.check(&hole).unwrap();
        assert_eq!((rim.rays, rim.rays_leaving_image, rim.edgels.len()), (360, 0, 360));
        let worst = rim.edgels.iter().map(|e| ((e.pixel - Point2::new(cu, cv)).norm() - r).abs()).fold(0.0, f64::max);
        assert!(worst < 0.1, "edgels within {worst} px of the circle");
        assert_eq!(rim.clipped_fraction(), 0.0);
        assert!((rim.contrast_dn() - 180.0).abs() < 1.0, "{}", rim.contrast_dn());
        let shape = rim.shape(&hole);
        assert!((shape.polar(&Point2::new(cu + 200.0, cv)).1 - r).abs() < 1.5);
    }

    #[test]
    fn a_rim_found_on_few_rays_or_leaving_the_image_is_refused() {
        let hole = candidate(Point2::new(300.0, 200.0), 50.0);
        let few = TopRim {
            edgels: vec![edgel(350.0, 200.0, 200.0, false); 179],
            rays: 360,
            rays_leaving_image: 18,
            span_dn: 180.0,
        };
        let err = few.check(&hole).unwrap_err();
        assert_eq!((err.stage, err.kind), (Stage::Rim, ErrorKind::RimCoverageLow));
        assert_eq!(err.message, "top rim found on only 179 of 360 rays");
        let cut = TopRim { rays_leaving_image: 19, ..few };
        let err = cut.check(&hole).unwrap_err();
        assert_eq!((err.stage, err.kind), (Stage::HoleLocation, ErrorKind::HoleCutByBorder));
        assert_eq!(
            err.message,
            "the hole near (300, 200) px is cut by the LED image border: 19 of 360 rim rays leave the image"
        );
    }

    #[test]
    fn contrast_is_the_median_and_clipping_the_fraction_of_the_edgels() {
        let rim = TopRim {
            edgels: vec![
                edgel(0.0, 0.0, 100.0, false),
                edgel(1.0, 0.0, 255.0, true),
                edgel(2.0, 0.0, 150.0, false),
                edgel(3.0, 0.0, 120.0, false),
            ],
            rays: 4,
            rays_leaving_image: 0,
            span_dn: 180.0,
        };
        // Outer minus inner: 80, 235, 130, 100; the element of rank 2 is 130.
        assert_eq!(rim.contrast_dn(), 130.0);
        assert_eq!(rim.clipped_fraction(), 0.25);
    }
}
