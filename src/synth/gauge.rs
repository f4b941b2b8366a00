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
use crate::numeric::rng::SplitMix64 as Rng;
use crate::plan::FeaturePlan;
use crate::robot::correct::{COMPONENTS, component_name};
use crate::robot::{Corrections, JointCorrection, JointPositions, PathJoint, Robot};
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
    /// How the true robot differs from the URDF written into the dataset (empty: it does not).
    /// The images are taken at the true robot's pose for the joints the dataset stores.
    pub robot_error: Corrections,
    /// The seed `robot_error` was drawn with, for `robot-error.json`.
    pub robot_error_seed: Option<u64>,
    /// The whole plan moved rigidly in the base frame, as a part that sits off its nominal in
    /// the fixture (identity: where the plan says); applied after `changes`.
    pub part_motion: Isometry3<f64>,
}

impl Default for GaugeOptions {
    fn default() -> Self {
        Self {
            poses_per_hole: 2,
            seed: 1,
            changes: BTreeMap::new(),
            // UR elbow-up, sensor looking down.
            seed_joints: vec![0.0, -1.40, 1.60, -1.77, -std::f64::consts::FRAC_PI_2, 0.0],
            robot_error: Corrections::new(),
            robot_error_seed: None,
            part_motion: Isometry3::identity(),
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

/// Sizes of a seeded robot error: joint zero offsets, joint-origin translations and turns.
pub const ZERO_OFFSET_DEG: (f64, f64) = (0.01, 0.05);
/// Joint-origin translation error, mm.
pub const ORIGIN_MM: (f64, f64) = (0.05, 0.3);
/// Joint-origin orientation error, degrees.
pub const ORIGIN_DEG: (f64, f64) = (0.005, 0.02);

fn random_unit(rng: &mut Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(rng.normal(), rng.normal(), rng.normal());
        if v.norm() > 1e-6 {
            return v.normalize();
        }
    }
}

/// A seeded draw of a real robot's kinematic error over the joints of `path` (base to
/// sensor): every movable joint gets a zero offset of 0.01-0.05° (either sign) and an origin
/// moved 0.05-0.3 mm and turned 0.005-0.02° in a random direction. `mount`, when given as
/// (mm, degrees), moves and turns the sensor mount (the last joint of the path, fixed) by
/// exactly that much, in a random direction.
pub fn seeded_robot_error(path: &[PathJoint], seed: u64, joints: bool, mount: Option<(f64, f64)>) -> Corrections {
    let mut rng = Rng::new(seed ^ 0x726f_626f_7420_6572);
    let mut corrections = Corrections::new();
    if joints {
        for joint in path.iter().filter(|j| j.is_movable()) {
            let sign = if rng.uniform() < 0.5 { -1.0 } else { 1.0 };
            let zero = sign * rng.range(ZERO_OFFSET_DEG.0, ZERO_OFFSET_DEG.1).to_radians();
            let translation_mm = random_unit(&mut rng) * rng.range(ORIGIN_MM.0, ORIGIN_MM.1);
            let rotation_rad = random_unit(&mut rng) * rng.range(ORIGIN_DEG.0, ORIGIN_DEG.1).to_radians();
            corrections.insert(joint.name.clone(), JointCorrection { translation_mm, rotation_rad, zero_offset: zero });
        }
    }
    if let (Some((mm, deg)), Some(last)) = (mount, path.last().filter(|j| !j.is_movable())) {
        let translation_mm = random_unit(&mut rng) * mm;
        let rotation_rad = random_unit(&mut rng) * deg.to_radians();
        corrections.insert(last.name.clone(), JointCorrection { translation_mm, rotation_rad, zero_offset: 0.0 });
    }
    corrections
}

/// `robot-error.json`: the true robot's error, written beside a synthetic dataset for tests and
/// people (never read by the calibration), with the parameter names of the calibration report.
pub fn robot_error_json(path: &[PathJoint], corrections: &Corrections, seed: Option<u64>) -> serde_json::Value {
    let parameters: Vec<serde_json::Value> = path
        .iter()
        .filter_map(|j| corrections.get(&j.name).map(|c| (j, c)))
        .flat_map(|(j, c)| {
            (0..COMPONENTS.len()).filter(move |&k| k > 0 || j.is_movable()).map(move |k| {
                serde_json::json!({
                    "name": component_name(&j.name, k),
                    "value": c.component(k) * j.report_scale(k),
                    "unit": j.report_unit(k),
                })
            })
        })
        .collect();
    serde_json::json!({
        "format": "robot-error/1",
        "note": "how the true robot differs from the dataset's robot.urdf (joint origin' = origin * Trans(x,y,z) * Rot(rotation vector rx,ry,rz) * Rot(axis, zero_offset)); for tests only, never read by the calibration",
        "seed": seed,
        "parameters": parameters,
    })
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

/// The same configuration with the wrist flipped (joints 4 and 6 turned half a turn, joint 5
/// mirrored), wrapped into the limits: a start for the other wrist solution of a pose.
fn wrist_flipped(robot: &Robot, q: &[f64]) -> Option<Vec<f64>> {
    let joints = &robot.base_from_sensor_chain.joints;
    if q.len() < 6 {
        return None;
    }
    let mut flipped = q.to_vec();
    let pi = std::f64::consts::PI;
    flipped[3] += pi;
    flipped[4] = -flipped[4];
    flipped[5] += pi;
    for (v, j) in flipped.iter_mut().zip(joints) {
        while *v > j.upper {
            *v -= 2.0 * pi;
        }
        while *v < j.lower {
            *v += 2.0 * pi;
        }
    }
    Some(flipped)
}

/// Joints that reach `target`: from the branch's last solution (even poses keep the first
/// wrist configuration, odd poses the flipped one, so the dataset has both), then the
/// configured start, zeros and seeded random starts within the limits.
fn solve_pose(
    robot: &Robot,
    target: &Isometry3<f64>,
    k: usize,
    anchors: &mut [Option<Vec<f64>>; 2],
    options: &GaugeOptions,
    draw: u64,
) -> Result<Vec<f64>, (f64, f64)> {
    let joints = &robot.base_from_sensor_chain.joints;
    let branch = k % 2;
    let mut seeds: Vec<Vec<f64>> = Vec::new();
    seeds.extend(anchors[branch].clone());
    if branch == 1 && anchors[1].is_none() {
        seeds.extend(anchors[0].as_deref().and_then(|q| wrist_flipped(robot, q)));
    }
    seeds.push(options.seed_joints.clone());
    seeds.push(vec![0.0; joints.len()]);
    let mut rng = Rng::new(draw);
    for _ in 0..48 {
        let pi = std::f64::consts::PI;
        seeds.push(joints.iter().map(|j| rng.range(j.lower.max(-pi), j.upper.min(pi))).collect());
    }
    let mut best = (f64::INFINITY, f64::INFINITY);
    for seed in &seeds {
        let (q, residual_mm, residual_rad) = inverse_kinematics(robot, target, seed);
        if residual_mm <= 1e-6 && residual_rad <= 1e-9 {
            anchors[branch] = Some(q.clone());
            return Ok(q);
        }
        if residual_mm < best.0 {
            best = (residual_mm, residual_rad);
        }
    }
    Err(best)
}

/// A rigid motion of a whole plan: a shift (mm) and turns about the base's x, y, z axes
/// (roll, pitch, yaw, degrees) through the centroid of its holes.
pub fn part_motion(plan: &FeaturePlan, shift_mm: [f64; 3], turn_deg: [f64; 3]) -> Isometry3<f64> {
    let n = plan.features.len().max(1) as f64;
    let centroid = plan.features.iter().fold(Vector3::zeros(), |a, f| a + f.center_in_base().coords) / n;
    let [r, p, y] = turn_deg.map(f64::to_radians);
    let turn = UnitQuaternion::from_euler_angles(r, p, y);
    Translation3::from(centroid + Vector3::from(shift_mm)) * turn * Translation3::from(-centroid)
}

/// The true robot of a synthetic cell: the URDF with `options.robot_error` applied.
fn true_robot(robot: &Robot, options: &GaugeOptions) -> Result<Robot, GaugeError> {
    if options.robot_error.is_empty() {
        return Ok(robot.clone());
    }
    let model = robot.model.corrected(&options.robot_error)?;
    Ok(Robot::from_model(model, &robot.base_link, &robot.sensor_link, &robot.flange_link)?)
}

/// The robot poses of every hole (inverse kinematics of the true robot, sequential and cheap)
/// and the scenes seen from exactly the stored joints.
fn gauge_jobs(
    calib: &SensorCalibration,
    robot: &Robot,
    plan: &FeaturePlan,
    options: &GaugeOptions,
) -> Result<Vec<GaugeJob>, GaugeError> {
    let x_sheet = calib.laser(crate::calib::LaserId::X);
    let standoff = x_sheet.offset_mm / x_sheet.normal.z;
    let truth_robot = true_robot(robot, options)?;
    let mut jobs = Vec::new();
    for (f, feature) in plan.features.iter().enumerate() {
        let change = options.changes.get(&feature.id).cloned().unwrap_or_default();
        let center = options.part_motion * (feature.center_in_base() + Vector3::from(change.displace_mm));
        let normal = options.part_motion * feature.normal_in_base();
        let diameter = feature.diameter_mm + change.resize_mm;
        let mut anchors = [None, None];
        for k in 0..options.poses_per_hole {
            let target = desired_pose(&center, &normal, standoff, k);
            let draw = options.seed.wrapping_mul(1_000_003).wrapping_add((f * 1000 + k) as u64);
            let q = solve_pose(&truth_robot, &target, k, &mut anchors, options, draw).map_err(
                |(residual_mm, residual_rad)| GaugeError::NoSolution {
                    feature: feature.id.clone(),
                    pose: k,
                    residual_mm,
                    residual_rad,
                },
            )?;
            let joints: JointPositions =
                truth_robot.base_from_sensor_chain.joints.iter().zip(&q).map(|(j, v)| (j.name.clone(), *v)).collect();
            let base_from_sensor =
                truth_robot.frames(&crate::robot::RobotPose::Joints(joints.clone()))?.base_from_sensor;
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

impl GaugeJob {
    /// The dataset entry of this capture (its images named after its id).
    fn capture(&self) -> Capture {
        Capture {
            id: self.id.clone(),
            feature: self.feature.clone(),
            laser_image: format!("images/{}-laser.png", self.id),
            led_image: format!("images/{}-led.png", self.id),
            joints: Some(self.joints.clone()),
            flange_pose: None,
            truth: Some(self.truth.clone()),
        }
    }
}

/// Renders one capture and writes its images.
fn render_job(dir: &Path, calib: &SensorCalibration, job: &GaugeJob) -> std::io::Result<Capture> {
    if !job.fits {
        eprintln!("warning: {}: the rim does not fit in the image", job.id);
    }
    let rendered = render(calib, &job.scene, &RenderOptions { seed: job.seed, ..RenderOptions::default() });
    let capture = job.capture();
    std::fs::write(dir.join(&capture.laser_image), rendered.laser.to_png_8bit())?;
    std::fs::write(dir.join(&capture.led_image), rendered.led.to_png_8bit())?;
    Ok(capture)
}

fn same_dir(a: &Path, b: &Path) -> bool {
    matches!((a.canonicalize(), b.canonicalize()), (Ok(a), Ok(b)) if a == b)
}

/// Where the images of a gauge dataset come from.
#[derive(Debug, Clone, Copy)]
pub enum GaugeImages<'a> {
    /// Rendered here.
    Render,
    /// Linked (or copied) from a dataset rendered with the same sensor, plan, poses per hole
    /// and seed: the sensor's pose at each capture relative to its hole does not depend on
    /// the robot or its error, so neither do the images; only the joints do.
    From(&'a Path),
}

/// Writes a gauge-block dataset into `dir`: the plan's holes from `poses_per_hole` robot poses
/// each, truth in the base frame, the URDF and calibration copied beside, and the true robot's
/// error in `robot-error.json` when it has one.
///
/// # Errors
/// No inverse-kinematics solution, robot or I/O errors (an image of `From` missing).
pub fn write_gauge_dataset_with(
    dir: &Path,
    calib: &SensorCalibration,
    robot: &Robot,
    urdf_text: &str,
    plan: &FeaturePlan,
    options: &GaugeOptions,
    images: GaugeImages,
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
    if !options.robot_error.is_empty() {
        let path = robot.model.serial_path(&robot.base_link, &robot.sensor_link)?;
        let json = robot_error_json(&path, &options.robot_error, options.robot_error_seed);
        let text = serde_json::to_string_pretty(&json).map_err(std::io::Error::other)?;
        std::fs::write(dir.join("robot-error.json"), text + "\n")?;
    }
    let captures = match images {
        GaugeImages::Render => {
            jobs.par_iter().map(|job| render_job(dir, calib, job)).collect::<std::io::Result<Vec<_>>>()?
        }
        GaugeImages::From(source) if same_dir(source, dir) => {
            return Err(GaugeError::Io(std::io::Error::other(format!(
                "--images-from {} is the dataset being written: its images would be removed before being linked",
                source.display()
            ))));
        }
        GaugeImages::From(source) => jobs
            .iter()
            .map(|job| {
                let capture = job.capture();
                for image in [&capture.laser_image, &capture.led_image] {
                    let (from, to) = (source.join(image), dir.join(image));
                    let _ = std::fs::remove_file(&to);
                    if std::fs::hard_link(&from, &to).is_err() {
                        std::fs::copy(&from, &to)
                            .map_err(|e| std::io::Error::new(e.kind(), format!("image {}: {e}", from.display())))?;
                    }
                }
                Ok(capture)
            })
            .collect::<std::io::Result<Vec<_>>>()?,
    };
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

/// [`write_gauge_dataset_with`] rendering the images.
///
/// # Errors
/// As [`write_gauge_dataset_with`].
pub fn write_gauge_dataset(
    dir: &Path,
    calib: &SensorCalibration,
    robot: &Robot,
    urdf_text: &str,
    plan: &FeaturePlan,
    options: &GaugeOptions,
) -> Result<Dataset, GaugeError> {
    write_gauge_dataset_with(dir, calib, robot, urdf_text, plan, options, GaugeImages::Render)
}
