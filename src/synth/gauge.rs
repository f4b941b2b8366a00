//! Synthetic gauge-block datasets: the holes of a feature plan seen from robot poses.
//!
//! For each hole and pose, a desired sensor pose (the optical axis into the hole at the
//! sensor's working distance, with a relative tilt and a roll that vary from pose to pose)
//! is solved for the robot's joints by damped least squares on the URDF chain; the images are
//! then rendered from `base_from_sensor` given by the forward kinematics of exactly the
//! stored joints, so FK of the stored joints reproduces the rendered view. One source of
//! truth: the plan file (holes may be displaced or resized on purpose, to make failing
//! parts; the truth is then the rendered hole).

use super::plate::{PlateScene, RenderOptions, render};
use super::rim_fits;
use crate::calib::SensorCalibration;
use crate::dataset::{Capture, DATASET_FORMAT, Dataset, DatasetDir, Frame, RobotRef, Truth};
use crate::plan::FeaturePlan;
use crate::robot::{JointPositions, Robot};
use nalgebra::{DMatrix, DVector, Isometry3, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

/// A change of one hole from its nominal, to make a failing part.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct HoleChange {
    /// Displacement of the centre, base frame, mm.
    pub displace_mm: [f64; 3],
    /// Change of the diameter, mm.
    pub resize_mm: f64,
}

/// Options of a gauge-block dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct GaugeOptions {
    /// Poses per hole.
    pub poses_per_hole: usize,
    /// Seed of the noise.
    pub seed: u64,
    /// Holes changed from nominal, by feature id.
    pub changes: BTreeMap<String, HoleChange>,
    /// The robot configuration the inverse kinematics starts from, rad, in chain order.
    pub seed_joints: Vec<f64>,
}

impl Default for GaugeOptions {
    fn default() -> Self {
        Self {
            poses_per_hole: 2,
            seed: 1,
            changes: BTreeMap::new(),
            // UR elbow-up, sensor looking down.
            seed_joints: vec![0.0, -1.40, 1.60, -1.77, -std::f64::consts::FRAC_PI_2, 0.0],
        }
    }
}

/// Why a dataset could not be made.
#[derive(Debug, thiserror::Error)]
pub enum GaugeError {
    /// The inverse kinematics found no pose.
    #[error(
        "feature {feature}: no joint solution for pose {pose} (residual {residual_mm:.3e} mm / {residual_rad:.3e} rad)"
    )]
    NoSolution {
        /// The feature.
        feature: String,
        /// The pose index.
        pose: usize,
        /// Position residual.
        residual_mm: f64,
        /// Orientation residual.
        residual_rad: f64,
    },
    /// A robot error.
    #[error(transparent)]
    Robot(#[from] crate::robot::RobotError),
    /// An I/O error.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// A change names a feature the plan does not have.
    #[error("no feature {0:?} in the plan")]
    UnknownFeature(String),
}

/// Pose error `target vs current` as a 6-vector: translation (mm) and rotation vector
/// (rad, scaled by 100 mm/rad so both weigh alike).
fn pose_error(target: &Isometry3<f64>, current: &Isometry3<f64>) -> DVector<f64> {
    let dt = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis() * 100.0;
    DVector::from_vec(vec![dt.x, dt.y, dt.z, dr.x, dr.y, dr.z])
}

/// Joints that put `base_from_sensor` at `target`, by damped least squares from `seed`.
/// Returns the joints and the residual (mm, rad).
pub fn inverse_kinematics(robot: &Robot, target: &Isometry3<f64>, seed: &[f64]) -> (Vec<f64>, f64, f64) {
    let chain = &robot.base_from_sensor_chain;
    let n = chain.joints.len();
    let mut q: Vec<f64> = (0..n).map(|i| seed.get(i).copied().unwrap_or(0.0)).collect();
    let clamp = |q: &mut Vec<f64>| {
        for (v, j) in q.iter_mut().zip(&chain.joints) {
            *v = v.clamp(j.lower, j.upper);
        }
    };
    let mut lambda = 1e-2;
    for _ in 0..500 {
        let current = chain.forward_with(&q);
        let e = pose_error(target, &current);
        if e.norm() < 1e-11 {
            break;
        }
        let mut jac = DMatrix::zeros(6, n);
        for i in 0..n {
            let mut qh = q.clone();
            let h = 1e-7;
            qh[i] += h;
            let d = pose_error(&chain.forward_with(&qh), &current);
            jac.set_column(i, &(d / h));
        }
        let jt = jac.transpose();
        let step = (&jt * &jac + DMatrix::identity(n, n) * lambda).lu().solve(&(&jt * &e));
        let Some(step) = step else { break };
        let mut trial = q.clone();
        for i in 0..n {
            trial[i] += step[i];
        }
        clamp(&mut trial);
        if pose_error(target, &chain.forward_with(&trial)).norm() < e.norm() {
            q = trial;
            lambda = (lambda * 0.3).max(1e-12);
        } else {
            lambda *= 10.0;
        }
    }
    let current = chain.forward_with(&q);
    let residual_mm = (target.translation.vector - current.translation.vector).norm();
    let residual_rad = target.rotation.angle_to(&current.rotation);
    (q, residual_mm, residual_rad)
}

/// The desired sensor pose for pose `k` of a hole: the optical axis tilted `tilt_deg` from the
/// hole axis, rolled, the hole at `standoff_mm` along it, aimed up to 0.6 mm off centre.
fn desired_pose(center: &Point3<f64>, normal: &Unit<Vector3<f64>>, standoff_mm: f64, k: usize) -> Isometry3<f64> {
    let tilt_deg: f64 = [0.0, 12.0, 6.0, 18.0][k % 4];
    let roll_deg = -40.0 + 37.0 * k as f64;
    let n = normal.into_inner();
    let helper = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let side = (helper - n * n.dot(&helper)).normalize();
    let tilt_axis = Rotation3::from_axis_angle(&Unit::new_normalize(n), (50.0 * k as f64).to_radians()) * side;
    let z = Rotation3::from_axis_angle(&Unit::new_normalize(tilt_axis), tilt_deg.to_radians()) * -n;
    let x0 = (Vector3::x() - z * z.dot(&Vector3::x())).normalize();
    let x = Rotation3::from_axis_angle(&Unit::new_normalize(z), roll_deg.to_radians()) * x0;
    let y = z.cross(&x);
    let aim = center + side * (0.3 * (k % 3) as f64) + n.cross(&side) * (0.2 * (k % 2) as f64);
    let origin = aim - z * standoff_mm;
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_basis_unchecked(&[x, y, z]));
    Isometry3::from_parts(Translation3::from(origin.coords), rotation)
}

/// One capture to render: its robot pose and what the sensor sees from it.
struct GaugeJob {
    id: String,
    feature: String,
    joints: JointPositions,
    scene: PlateScene,
    seed: u64,
    fits: bool,
    truth: Truth,
}

/// The robot poses of every hole (inverse kinematics, sequential and cheap) and the scenes
/// seen from exactly the stored joints.
fn gauge_jobs(
    calib: &SensorCalibration,
    robot: &Robot,
    plan: &FeaturePlan,
    options: &GaugeOptions,
) -> Result<Vec<GaugeJob>, GaugeError> {
    let x_sheet = calib.laser(crate::calib::LaserId::X);
    let standoff = x_sheet.offset_mm / x_sheet.normal.z;
    let mut jobs = Vec::new();
    for feature in &plan.features {
        let change = options.changes.get(&feature.id).cloned().unwrap_or_default();
        let center = feature.center_in_base() + Vector3::from(change.displace_mm);
        let normal = feature.normal_in_base();
        let diameter = feature.diameter_mm + change.resize_mm;
        for k in 0..options.poses_per_hole {
            let target = desired_pose(&center, &normal, standoff, k);
            let (q, residual_mm, residual_rad) = inverse_kinematics(robot, &target, &options.seed_joints);
            if residual_mm > 1e-6 || residual_rad > 1e-9 {
                return Err(GaugeError::NoSolution { feature: feature.id.clone(), pose: k, residual_mm, residual_rad });
            }
            let joints: JointPositions =
                robot.base_from_sensor_chain.joints.iter().zip(&q).map(|(j, v)| (j.name.clone(), *v)).collect();
            let base_from_sensor = robot.frames(&crate::robot::RobotPose::Joints(joints.clone()))?.base_from_sensor;
            let sensor_from_base = base_from_sensor.inverse();
            let center_in_sensor = sensor_from_base * center;
            let normal_in_sensor = Unit::new_normalize(sensor_from_base.rotation * normal.into_inner());
            let scene = PlateScene::new(center_in_sensor, normal_in_sensor, diameter, feature.thickness_mm);
            let truth = Truth {
                frame: Frame::Base,
                center_mm: center.coords.into(),
                normal: normal.into_inner().into(),
                diameter_mm: diameter,
            };
            jobs.push(GaugeJob {
                id: format!("{}-{:02}", feature.id, k + 1),
                feature: feature.id.clone(),
                joints,
                fits: rim_fits(calib, &scene, 10.0),
                scene,
                seed: options.seed.wrapping_mul(7919).wrapping_add(jobs.len() as u64),
                truth,
            });
        }
    }
    Ok(jobs)
}

/// Renders one capture and writes its images.
fn render_job(dir: &Path, calib: &SensorCalibration, job: GaugeJob) -> std::io::Result<Capture> {
    if !job.fits {
        eprintln!("warning: {}: the rim does not fit in the image", job.id);
    }
    let rendered = render(calib, &job.scene, &RenderOptions { seed: job.seed, ..RenderOptions::default() });
    let laser = format!("images/{}-laser.png", job.id);
    let led = format!("images/{}-led.png", job.id);
    std::fs::write(dir.join(&laser), rendered.laser.to_png_8bit())?;
    std::fs::write(dir.join(&led), rendered.led.to_png_8bit())?;
    Ok(Capture {
        id: job.id,
        feature: job.feature,
        laser_image: laser,
        led_image: led,
        joints: Some(job.joints),
        flange_pose: None,
        truth: Some(job.truth),
    })
}

/// Renders a gauge-block dataset into `dir`: the plan's holes from `poses_per_hole` robot poses
/// each, truth in the base frame, the URDF and calibration copied beside.
///
/// # Errors
/// No inverse-kinematics solution, robot or I/O errors.
pub fn write_gauge_dataset(
    dir: &Path,
    calib: &SensorCalibration,
    robot: &Robot,
    urdf_text: &str,
    plan: &FeaturePlan,
    options: &GaugeOptions,
) -> Result<Dataset, GaugeError> {
    for id in options.changes.keys() {
        if plan.feature(id).is_none() {
            return Err(GaugeError::UnknownFeature(id.clone()));
        }
    }
    std::fs::create_dir_all(dir.join("images"))?;
    std::fs::write(dir.join("sensor.toml"), calib.to_toml().map_err(std::io::Error::other)?)?;
    std::fs::write(dir.join("robot.urdf"), urdf_text)?;
    let jobs = gauge_jobs(calib, robot, plan, options)?;
    let captures = jobs.into_par_iter().map(|job| render_job(dir, calib, job)).collect::<std::io::Result<Vec<_>>>()?;
    let dataset = Dataset {
        format: DATASET_FORMAT.into(),
        name: plan.name.clone(),
        sensor: "sensor.toml".into(),
        robot: Some(RobotRef {
            urdf: "robot.urdf".into(),
            base_link: robot.base_link.clone(),
            sensor_link: robot.sensor_link.clone(),
        }),
        captures,
    };
    DatasetDir::write_json(dir, &dataset)?;
    Ok(dataset)
}
