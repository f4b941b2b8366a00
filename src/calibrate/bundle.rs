//! The bundle adjustment: Levenberg-Marquardt over the intrinsics, every view's pose and
//! (when given laser views) both laser sheets, on the reprojection residuals of the target
//! corners (px) and the distances of the laser stripe points from their sheets (mm), each
//! group scaled by its own σ; a Huber loss by reweighting; the parameter covariance from the
//! Jacobian at the optimum and the residual variances with their degrees of freedom.
//!
//! The Jacobian is numeric (central differences) and block-sparse: a view's residuals depend
//! on the intrinsics, its own pose and, for its stripes, the sheets; the normal equations are
//! accumulated block by block, so a 23-view calibration solves in well under a second.

use super::model::{CornerSeen, Layout, Model, corner_residual, laser_residual, surface_plane};
use nalgebra::{DMatrix, DVector, Point2};

/// What the images showed.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Observed {
    /// The target corners found, per view (in the model's view order).
    pub corners: Vec<Vec<CornerSeen>>,
    /// The laser stripe centres of the views that have a laser image.
    pub laser: Vec<LaserSeen>,
}

/// The stripe centres of one laser view.
#[derive(Debug, Clone, PartialEq)]
pub struct LaserSeen {
    /// The view (index into [`Observed::corners`]) whose target pose gives the surface.
    pub view: usize,
    /// Stripe centres of lines x and y, px.
    pub pixels: [Vec<Point2<f64>>; 2],
    /// The surface's offset along the target's z, mm (`laser_surface_offset_mm`).
    pub surface_offset_mm: f64,
}

/// Huber's constant, in σ: residuals beyond it lose weight (k / |r|).
const HUBER_K: f64 = 3.0;
/// Residuals beyond this many σ are reported as outliers.
pub const OUTLIER_SIGMAS: f64 = 5.0;

/// The solved model with its statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    /// The model at the optimum.
    pub model: Model,
    /// The parameter layout of `covariance`.
    pub layout: Layout,
    /// Covariance of the parameters (local increments, [`Layout`] order).
    pub covariance: DMatrix<f64>,
    /// σ of a corner coordinate, px (from the weighted residuals and their degrees of freedom).
    pub sigma_px: f64,
    /// σ of a stripe point's distance from its sheet, mm, per sheet (0 without sheets).
    pub sigma_laser_mm: [f64; 2],
    /// Reprojection residuals per view and corner, px.
    pub corner_residuals: Vec<Vec<[f64; 2]>>,
    /// Huber weight per view and corner.
    pub corner_weights: Vec<Vec<f64>>,
    /// Distances of the stripe points from their sheets, mm, per laser view and sheet.
    pub laser_residuals: Vec<[Vec<f64>; 2]>,
    /// Levenberg-Marquardt iterations, all rounds.
    pub iterations: usize,
}

/// Why the bundle adjustment failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BundleError {
    /// The start projects corners behind the camera, or a step gave no valid camera.
    #[error("the model does not project every corner (a view's pose or the start is wrong)")]
    Unprojectable,
    /// The normal equations are singular: the data do not determine the parameters.
    #[error("the normal equations are singular: the views do not determine {0}")]
    Singular(String),
}

/// Solves for the free intrinsics, the poses and (when `with_sheets`) the sheets.
///
/// # Errors
/// [`BundleError`] when the start does not project or the parameters are not determined.
pub fn adjust(
    start: &Model,
    observed: &Observed,
    free_intrinsics: Vec<usize>,
    with_sheets: bool,
) -> Result<Solution, BundleError> {
    let layout = Layout::new(free_intrinsics, start.poses.len(), with_sheets && !observed.laser.is_empty());
    let mut problem = Problem {
        observed,
        layout,
        sigma_px: 0.1,
        sigma_laser_mm: [0.005; 2],
        corner_weights: observed.corners.iter().map(|c| vec![1.0; c.len()]).collect(),
        laser_weights: observed
            .laser
            .iter()
            .map(|l| [vec![1.0; l.pixels[0].len()], vec![1.0; l.pixels[1].len()]])
            .collect(),
    };
    let mut model = start.clone();
    let mut iterations = 0;
    // Rounds of reweighting: solve, re-estimate σ and the Huber weights, solve again.
    for _ in 0..4 {
        let (solved, n) = problem.levenberg_marquardt(model)?;
        model = solved;
        iterations += n;
        let before = (problem.sigma_px, problem.sigma_laser_mm);
        problem.reweight(&model)?;
        let change = (problem.sigma_px / before.0 - 1.0).abs();
        if change < 0.01 {
            break;
        }
    }
    problem.solution(model, iterations)
}

struct Problem<'a> {
    observed: &'a Observed,
    layout: Layout,
    sigma_px: f64,
    sigma_laser_mm: [f64; 2],
    corner_weights: Vec<Vec<f64>>,
    laser_weights: Vec<[Vec<f64>; 2]>,
}

/// Raw residuals of one view: its corners (u, v interleaved, px) then, for a laser view with
/// the sheets solved, its stripe points (sheet x, then y, mm).
struct BlockResiduals {
    corners: Vec<[f64; 2]>,
    laser: Option<[Vec<f64>; 2]>,
}

impl Problem<'_> {
    fn laser_of(&self, view: usize) -> Option<usize> {
        self.layout.sheets?;
        self.observed.laser.iter().position(|l| l.view == view)
    }

    fn raw_block(&self, model: &Model, view: usize) -> Option<BlockResiduals> {
        let camera = model.camera()?;
        let pose = &model.poses[view];
        let corners = self.observed.corners[view]
            .iter()
            .map(|c| corner_residual(&camera, pose, c))
            .collect::<Option<Vec<_>>>()?;
        let laser = match self.laser_of(view) {
            Some(l) => {
                let seen = &self.observed.laser[l];
                let surface = surface_plane(pose, seen.surface_offset_mm);
                let sheet = |k: usize| {
                    seen.pixels[k]
                        .iter()
                        .map(|&px| laser_residual(&camera, &surface, &model.sheets[k], px))
                        .collect::<Option<Vec<f64>>>()
                };
                Some([sheet(0)?, sheet(1)?])
            }
            None => None,
        };
        Some(BlockResiduals { corners, laser })
    }

    /// The residuals of a view scaled by their σ and the square root of their weight.
    fn scaled_block(&self, model: &Model, view: usize) -> Option<Vec<f64>> {
        let raw = self.raw_block(model, view)?;
        let mut out = Vec::with_capacity(2 * raw.corners.len());
        for (r, w) in raw.corners.iter().zip(&self.corner_weights[view]) {
            let s = w.sqrt() / self.sigma_px;
            out.extend_from_slice(&[r[0] * s, r[1] * s]);
        }
        if let (Some(laser), Some(l)) = (raw.laser, self.laser_of(view)) {
            for ((residuals, weights), sigma) in laser.iter().zip(&self.laser_weights[l]).zip(self.sigma_laser_mm) {
                for (r, w) in residuals.iter().zip(weights) {
                    out.push(r * w.sqrt() / sigma);
                }
            }
        }
        Some(out)
    }

    fn cost(&self, model: &Model) -> Option<f64> {
        let mut cost = 0.0;
        for v in 0..model.poses.len() {
            cost += self.scaled_block(model, v)?.iter().map(|r| r * r).sum::<f64>();
        }
        Some(cost)
    }

    /// The parameters a view's residuals depend on (indices into the flat vector).
    fn block_params(&self, view: usize) -> Vec<usize> {
        let mut params: Vec<usize> = (0..self.layout.free_intrinsics.len()).collect();
        params.extend(self.layout.pose(view)..self.layout.pose(view) + 6);
        if let (Some(s), Some(_)) = (self.layout.sheets, self.laser_of(view)) {
            params.extend(s..s + 6);
        }
        params
    }

    /// `JᵀJ`, `Jᵀr` and the cost at `model`, block by block.
    fn normal_equations(&self, model: &Model) -> Option<(DMatrix<f64>, DVector<f64>, f64)> {
        let n = self.layout.len();
        let steps = self.layout.steps();
        let (mut a, mut g, mut cost) = (DMatrix::<f64>::zeros(n, n), DVector::<f64>::zeros(n), 0.0);
        for v in 0..model.poses.len() {
            let r = self.scaled_block(model, v)?;
            let params = self.block_params(v);
            let mut jac = DMatrix::<f64>::zeros(r.len(), params.len());
            for (c, &p) in params.iter().enumerate() {
                let mut delta = vec![0.0; n];
                delta[p] = steps[p];
                let plus = self.scaled_block(&model.stepped(&self.layout, &delta), v)?;
                delta[p] = -steps[p];
                let minus = self.scaled_block(&model.stepped(&self.layout, &delta), v)?;
                for i in 0..r.len() {
                    jac[(i, c)] = (plus[i] - minus[i]) / (2.0 * steps[p]);
                }
            }
            let jtj = jac.transpose() * &jac;
            let jtr = jac.transpose() * DVector::from_column_slice(&r);
            for (i, &pi) in params.iter().enumerate() {
                g[pi] += jtr[i];
                for (j, &pj) in params.iter().enumerate() {
                    a[(pi, pj)] += jtj[(i, j)];
                }
            }
            cost += r.iter().map(|x| x * x).sum::<f64>();
        }
        Some((a, g, cost))
    }

    fn levenberg_marquardt(&self, mut model: Model) -> Result<(Model, usize), BundleError> {
        let mut lambda = 1e-4;
        let mut iterations = 0;
        for _ in 0..100 {
            iterations += 1;
            let (a, g, cost) = self.normal_equations(&model).ok_or(BundleError::Unprojectable)?;
            let mut improved = None;
            while lambda < 1e10 {
                let mut damped = a.clone();
                for i in 0..damped.nrows() {
                    damped[(i, i)] += lambda * a[(i, i)].max(1e-12);
                }
                let Some(chol) = damped.cholesky() else {
                    lambda *= 10.0;
                    continue;
                };
                let delta = chol.solve(&(-&g));
                let trial = model.stepped(&self.layout, delta.as_slice());
                match self.cost(&trial) {
                    Some(c) if c < cost => {
                        improved = Some((trial, c));
                        lambda = (lambda / 10.0).max(1e-12);
                        break;
                    }
                    _ => lambda *= 10.0,
                }
            }
            let Some((trial, trial_cost)) = improved else { break };
            model = trial;
            if cost - trial_cost < 1e-10 * cost.max(1e-300) {
                break;
            }
        }
        Ok((model, iterations))
    }

    /// New σ per group (weighted residuals over their degrees of freedom) and Huber weights.
    fn reweight(&mut self, model: &Model) -> Result<(), BundleError> {
        let blocks: Vec<BlockResiduals> = (0..model.poses.len())
            .map(|v| self.raw_block(model, v))
            .collect::<Option<_>>()
            .ok_or(BundleError::Unprojectable)?;
        let corner_rows: usize = blocks.iter().map(|b| 2 * b.corners.len()).sum();
        let corner_params = self.layout.free_intrinsics.len() + 6 * self.layout.views;
        let mut sum = 0.0;
        for (b, w) in blocks.iter().zip(&self.corner_weights) {
            sum += b.corners.iter().zip(w).map(|(r, w)| w * (r[0] * r[0] + r[1] * r[1])).sum::<f64>();
        }
        self.sigma_px = (sum / corner_rows.saturating_sub(corner_params).max(1) as f64).sqrt().max(1e-5);
        for (b, w) in blocks.iter().zip(&mut self.corner_weights) {
            for (r, w) in b.corners.iter().zip(w.iter_mut()) {
                // A corner's two coordinates together: |r| / σ of a 2D residual.
                let d = (r[0] * r[0] + r[1] * r[1]).sqrt() / (self.sigma_px * std::f64::consts::SQRT_2);
                *w = huber_weight(d);
            }
        }
        if self.layout.sheets.is_some() {
            for k in 0..2 {
                let (mut sum, mut rows) = (0.0, 0usize);
                for (l, seen) in self.observed.laser.iter().enumerate() {
                    if let Some(laser) = &blocks[seen.view].laser {
                        sum += laser[k].iter().zip(&self.laser_weights[l][k]).map(|(r, w)| w * r * r).sum::<f64>();
                        rows += laser[k].len();
                    }
                }
                self.sigma_laser_mm[k] = (sum / rows.saturating_sub(3).max(1) as f64).sqrt().max(1e-7);
                for (l, seen) in self.observed.laser.iter().enumerate() {
                    if let Some(laser) = &blocks[seen.view].laser {
                        for (r, w) in laser[k].iter().zip(self.laser_weights[l][k].iter_mut()) {
                            *w = huber_weight(r.abs() / self.sigma_laser_mm[k]);
                        }
                    }
                }
            }
        }
        Ok(())
    }

    fn solution(&self, model: Model, iterations: usize) -> Result<Solution, BundleError> {
        let (a, _, _) = self.normal_equations(&model).ok_or(BundleError::Unprojectable)?;
        let covariance = a.clone().cholesky().map(|c| c.inverse()).ok_or_else(|| {
            let weakest = (0..a.nrows()).min_by(|&i, &j| a[(i, i)].total_cmp(&a[(j, j)])).unwrap_or(0);
            BundleError::Singular(parameter_name(&self.layout, weakest))
        })?;
        let blocks: Vec<BlockResiduals> = (0..model.poses.len())
            .map(|v| self.raw_block(&model, v))
            .collect::<Option<_>>()
            .ok_or(BundleError::Unprojectable)?;
        let laser_residuals =
            self.observed.laser.iter().map(|seen| blocks[seen.view].laser.clone().unwrap_or_default()).collect();
        Ok(Solution {
            covariance,
            layout: self.layout.clone(),
            sigma_px: self.sigma_px,
            sigma_laser_mm: if self.layout.sheets.is_some() { self.sigma_laser_mm } else { [0.0; 2] },
            corner_residuals: blocks.into_iter().map(|b| b.corners).collect(),
            corner_weights: self.corner_weights.clone(),
            laser_residuals,
            iterations,
            model,
        })
    }
}

fn huber_weight(d: f64) -> f64 {
    if d <= HUBER_K { 1.0 } else { HUBER_K / d }
}

/// A readable name of a parameter of the flat vector.
pub fn parameter_name(layout: &Layout, index: usize) -> String {
    let n = layout.free_intrinsics.len();
    if index < n {
        return super::model::INTRINSIC_NAMES[layout.free_intrinsics[index]].to_string();
    }
    match layout.sheets {
        Some(s) if index >= s => format!("the laser sheet {}", ["x", "y"][(index - s) / 3]),
        _ => format!("the pose of view {}", (index - n) / 6),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Plane;
    use crate::numeric::rng::SplitMix64;
    use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

    fn truth() -> Model {
        let sheet = |n: [f64; 3], d: f64| Plane { normal: Unit::new_normalize(Vector3::from(n)), offset_mm: d };
        let pose = |axis: [f64; 3], deg: f64, z: f64| {
            Isometry3::from_parts(
                Translation3::new(-8.0, -6.0, z),
                UnitQuaternion::from_axis_angle(&Unit::new_normalize(Vector3::from(axis)), deg.to_radians()),
            )
        };
        Model {
            intrinsics: [5203.8, 5203.8, 652.37, 511.06, -0.042, 0.015, 0.0003, -0.0002, 0.0],
            size: (1300, 1030),
            poses: vec![
                pose([1.0, 0.0, 0.0], 30.0, 92.0),
                pose([0.0, 1.0, 0.0], -28.0, 98.0),
                pose([1.0, 1.0, 0.0], 25.0, 104.0),
                pose([0.3, -1.0, 0.1], 33.0, 96.0),
                pose([1.0, -0.5, 0.0], 20.0, 108.0),
                pose([0.0, 0.0, 1.0], 1.0, 100.0),
            ],
            sheets: [sheet([0.0017, 0.8931, 0.4499], 44.985), sheet([0.8941, 0.0001, 0.4478], 44.777)],
        }
    }

    /// Observations of `truth` with Gaussian noise: corners at σ = 0.05 px, stripe centres
    /// where the true sheet meets the surface, moved along the image by 0.05 px.
    fn observe(truth: &Model, seed: u64) -> Observed {
        let camera = truth.camera().unwrap();
        let mut rng = SplitMix64::new(seed);
        let corners = truth
            .poses
            .iter()
            .map(|pose| {
                (0..63)
                    .map(|k| {
                        let target_mm = Point2::new(2.0 * (k % 9) as f64, 2.0 * (k / 9) as f64);
                        let q = camera.project(&(pose * Point3::new(target_mm.x, target_mm.y, 0.0))).unwrap();
                        CornerSeen {
                            target_mm,
                            pixel: Point2::new(q.x + 0.05 * rng.normal(), q.y + 0.05 * rng.normal()),
                        }
                    })
                    .collect()
            })
            .collect();
        let laser = [0usize, 1, 2]
            .iter()
            .map(|&view| {
                let surface = surface_plane(&truth.poses[view], 0.0);
                let pixels = std::array::from_fn(|k| {
                    let sheet = truth.sheets[k];
                    let dir = surface.normal.cross(&sheet.normal).normalize();
                    // A point on both planes: least-norm solution of the two plane equations.
                    let (n1, n2) = (surface.normal.into_inner(), sheet.normal.into_inner());
                    let m = nalgebra::Matrix2::new(1.0, n1.dot(&n2), n1.dot(&n2), 1.0);
                    let ab = m.try_inverse().unwrap() * nalgebra::Vector2::new(surface.offset_mm, sheet.offset_mm);
                    let on = Point3::from(n1 * ab.x + n2 * ab.y);
                    // Centred on the point nearest the optical axis's hit on the surface.
                    let axis_hit = surface.intersect_ray(&Vector3::z()).unwrap();
                    let on = on + dir * dir.dot(&(axis_hit - on));
                    (-60..=60)
                        .filter_map(|i| camera.project(&(on + dir * (0.2 * f64::from(i)))))
                        .filter(|q| camera.contains(*q))
                        .map(|q| Point2::new(q.x + 0.05 * rng.normal(), q.y + 0.05 * rng.normal()))
                        .collect()
                });
                LaserSeen { view, pixels, surface_offset_mm: 0.0 }
            })
            .collect();
        Observed { corners, laser }
    }

    /// From a start off by what a design differs from a real sensor, the bundle finds the
    /// true camera and sheets within a few of its own σ, and its σ of a corner is the noise.
    #[test]
    fn the_bundle_recovers_a_known_sensor_within_its_uncertainty() {
        let truth = truth();
        let observed = observe(&truth, 7);
        let mut start = truth.clone();
        start.intrinsics = [5209.0, 5209.0, 649.5, 514.5, 0.0, 0.0, 0.0, 0.0, 0.0];
        for pose in &mut start.poses {
            pose.translation.vector += Vector3::new(0.1, -0.1, 0.3);
        }
        start.step_sheet(0, &[2e-3, -1e-3, 0.2]);
        start.step_sheet(1, &[-1e-3, 2e-3, -0.2]);
        let s = adjust(&start, &observed, (0..8).collect(), true).unwrap();
        assert!((s.sigma_px - 0.05).abs() < 0.01, "σ {} px", s.sigma_px);
        for (k, &i) in s.layout.free_intrinsics.iter().enumerate() {
            let sigma = s.covariance[(k, k)].sqrt();
            let err = s.model.intrinsics[i] - truth.intrinsics[i];
            assert!(
                err.abs() < 4.0 * sigma,
                "{}: error {err:.3e}, σ {sigma:.3e}",
                super::super::model::INTRINSIC_NAMES[i]
            );
        }
        let sheets = s.layout.sheets.unwrap();
        for k in 0..2 {
            let angle = s.model.sheets[k].normal.angle(&truth.sheets[k].normal);
            let var =
                s.covariance[(sheets + 3 * k, sheets + 3 * k)] + s.covariance[(sheets + 3 * k + 1, sheets + 3 * k + 1)];
            assert!(angle < 4.0 * var.sqrt() && angle < 1e-3, "sheet {k}: {angle:.2e} rad, σ {:.2e}", var.sqrt());
            let d_err = s.model.sheets[k].offset_mm - truth.sheets[k].offset_mm;
            assert!(
                d_err.abs() < 4.0 * s.covariance[(sheets + 3 * k + 2, sheets + 3 * k + 2)].sqrt(),
                "offset {d_err}"
            );
        }
    }

    /// Laser views whose stripes were all lost leave the sheets undetermined: the solver
    /// says which parameter, instead of handing over a number.
    #[test]
    fn sheets_without_stripes_are_reported_as_undetermined() {
        let truth = truth();
        let mut observed = observe(&truth, 3);
        for l in &mut observed.laser {
            l.pixels = [Vec::new(), Vec::new()];
        }
        let err = adjust(&truth, &observed, (0..8).collect(), true).unwrap_err();
        assert_eq!(err, BundleError::Singular("the laser sheet x".into()), "{err}");
    }
}
