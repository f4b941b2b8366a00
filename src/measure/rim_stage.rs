//! Stage 3b: the top rim of the located hole, traced along rays in the LED image, and the
//! rim as a polar function of the image ([`RimShape`]) for "inside / near the rim" tests.

use super::hole_stage::HoleCandidate;
use super::{ErrorKind, MeasureError, Stage};
use crate::numeric::median_of;
use crate::vision::Gray;
use crate::vision::rim::{RimEdgel, RimOptions, trace_rim};
use nalgebra::Point2;

/// The top rim found by the first pass (rays from inside the hole).
#[derive(Debug, Clone, PartialEq)]
pub struct TopRim {
    /// The sub-pixel rim edgels, px.
    pub edgels: Vec<RimEdgel>,
    /// Rays traced.
    pub rays: usize,
    /// Rays that left the image before reaching the surface.
    pub rays_leaving_image: usize,
}

/// Traces the top rim of `hole` in the LED image along `options.rays` rays.
pub fn trace_top_rim(led: &Gray, hole: &HoleCandidate, options: &RimOptions) -> TopRim {
    let trace = trace_rim(led, &hole.search, options);
    TopRim { edgels: trace.edgels, rays: options.rays, rays_leaving_image: trace.rays_leaving_image }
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
        if self.edgels.len() * 2 < self.rays {
            return Err(MeasureError::new(
                Stage::Rim,
                ErrorKind::RimCoverageLow,
                format!("top rim found on only {} of {} rays", self.edgels.len(), self.rays),
            ));
        }
        Ok(())
    }

    /// Median rim contrast (surface minus inside), grey levels; 0 without edgels.
    pub fn contrast_dn(&self) -> f64 {
        median_of(self.edgels.iter().map(|e| f64::from(e.outer_level - e.inner_level)).collect())
    }

    /// Fraction of the edgels whose outer side is clipped; NaN without edgels.
    pub fn clipped_fraction(&self) -> f64 {
        self.edgels.iter().filter(|e| e.outer_clipped).count() as f64 / self.edgels.len() as f64
    }

    /// The rim as a polar function around the point inside `hole` its rays left from.
    pub fn shape(&self, hole: &HoleCandidate) -> RimShape {
        RimShape::from_polyline(hole.search.inside_px, &self.edgels.iter().map(|e| e.pixel).collect::<Vec<_>>())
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
            let deg = (d.y.atan2(d.x).to_degrees().rem_euclid(360.0) as usize).min(359);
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
        let deg = d.y.atan2(d.x).to_degrees().rem_euclid(360.0);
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
