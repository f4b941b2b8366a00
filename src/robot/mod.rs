//! The robot: URDF chains, forward kinematics, flange-pose conventions, and the mapping of a
//! measurement from the sensor frame to the base frame. The only place that knows `urdf-rs`.

pub mod chain;
pub mod correct;
pub mod pose;

pub use chain::{Chain, JointPositions, LimitTolerance, RobotError, UrdfModel};
pub use correct::{Corrections, JointCorrection, PathJoint};
pub use pose::{FlangePose, PoseConventions, RotationConvention};

use nalgebra::Isometry3;
use std::collections::BTreeMap;

/// The URDF links a chain runs between: the one place of their default names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LinkNames {
    /// The robot base (the frame of results and nominal holes).
    pub base_link: String,
    /// The camera's optical frame on the sensor.
    pub sensor_link: String,
    /// The flange (the controller's TCP set to zero), for flange poses.
    pub flange_link: String,
}

impl LinkNames {
    /// Default base link.
    pub const BASE: &'static str = "base_link";
    /// Default sensor link.
    pub const SENSOR: &'static str = "sensor_optical_frame";
    /// Default flange link.
    pub const FLANGE: &'static str = "tool0";
}

impl Default for LinkNames {
    fn default() -> Self {
        Self { base_link: Self::BASE.into(), sensor_link: Self::SENSOR.into(), flange_link: Self::FLANGE.into() }
    }
}

/// How a capture's robot pose was given.
#[derive(Debug, Clone, PartialEq)]
pub enum RobotPose {
    /// Joint positions, rad (mm for prismatic joints).
    Joints(BTreeMap<String, f64>),
    /// Joint positions with revolute joints in degrees (prismatic in mm).
    JointsDeg(BTreeMap<String, f64>),
    /// A flange pose from the controller.
    FlangePose(FlangePose),
}

/// A robot ready for forward kinematics: the base-to-sensor chain, with the names used.
#[derive(Debug, Clone)]
pub struct Robot {
    /// The URDF.
    pub model: UrdfModel,
    /// `base_from_sensor(q)`.
    pub base_from_sensor_chain: Chain,
    /// Base link name.
    pub base_link: String,
    /// Sensor link name.
    pub sensor_link: String,
    /// Flange link name for [`Robot::base_from_flange`].
    pub flange_link: String,
    /// Limit tolerance.
    pub limits: LimitTolerance,
    /// What the robot's calibration states of its poses (none for a nominal robot).
    pub pose_uncertainty: Option<PoseUncertainty>,
    movable: Vec<String>,
}

/// The standard uncertainty (k = 1) a robot calibration states for the sensor poses it gives:
/// what it adds to a hole in the base frame, the same for every pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseUncertainty {
    /// Of a centre, per base-frame coordinate, µm.
    pub center_um: f64,
    /// Of a normal, per axis, degrees.
    pub normal_deg: f64,
}

/// The farthest from its base a pose may put the sensor, mm: ten times the reach of the
/// largest industrial robots, so that only nonsense is refused.
pub const MAX_REACH_MM: f64 = 50_000.0;

/// The poses of one robot configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotFrames {
    /// `base_from_sensor`, mm.
    pub base_from_sensor: Isometry3<f64>,
    /// `base_from_flange`, mm, when the flange link is on the chain.
    pub base_from_flange: Option<Isometry3<f64>>,
    /// The robot's stated pose uncertainty ([`Robot::pose_uncertainty`]), for poses given as
    /// joint positions.
    pub pose_uncertainty: Option<PoseUncertainty>,
    /// The convention of the pose asked for (a flange pose's; the default for joints), in
    /// which a suggested flange pose is written back.
    pub convention: RotationConvention,
    /// The configured flange link seen from the sensor (the rigid mount), whatever link a
    /// flange pose named; `None` when a movable joint lies between them.
    pub sensor_from_flange: Option<Isometry3<f64>>,
}

impl Robot {
    /// Builds the chain `base_link -> sensor_link` of a URDF file.
    ///
    /// # Errors
    /// Parse errors, unknown links, no path, zero axes, naming the file.
    pub fn load(
        path: &std::path::Path,
        base_link: &str,
        sensor_link: &str,
        flange_link: &str,
    ) -> Result<Self, RobotError> {
        Self::from_model(UrdfModel::load(path)?, base_link, sensor_link, flange_link)
    }

    /// As [`Robot::load`], from a parsed model.
    ///
    /// # Errors
    /// As [`Robot::load`].
    pub fn from_model(
        model: UrdfModel,
        base_link: &str,
        sensor_link: &str,
        flange_link: &str,
    ) -> Result<Self, RobotError> {
        let chain = model.chain(base_link, sensor_link)?;
        // A misspelt flange link must not pass unnoticed (the flange pose would be missing
        // from every answer): it must be a link of the model.
        model.chain(sensor_link, flange_link)?;
        let movable = model.movable_joint_names();
        Ok(Self {
            model,
            base_from_sensor_chain: chain,
            base_link: base_link.into(),
            sensor_link: sensor_link.into(),
            flange_link: flange_link.into(),
            limits: LimitTolerance::default(),
            pose_uncertainty: None,
            movable,
        })
    }

    /// Joint positions in rad/mm from a pose given in degrees (revolute and continuous
    /// joints converted, prismatic kept in mm).
    pub fn joints_from_deg(&self, joints_deg: &BTreeMap<String, f64>) -> JointPositions {
        joints_deg
            .iter()
            .map(|(name, &v)| {
                let prismatic = self
                    .base_from_sensor_chain
                    .joints
                    .iter()
                    .any(|j| &j.name == name && j.kind == chain::JointKind::Prismatic);
                (name.clone(), if prismatic { v } else { v.to_radians() })
            })
            .collect()
    }

    /// `base_from_sensor` (and `base_from_flange`) for a robot pose.
    ///
    /// # Errors
    /// Bad joints (missing, unknown, not finite, out of limits) or a bad flange pose.
    pub fn frames(&self, pose: &RobotPose) -> Result<RobotFrames, RobotError> {
        let frames = self.unchecked_frames(pose)?;
        // Finite but absurd inputs (a position of 1e308 mm, a rotation vector of 1e308 rad, a
        // continuous joint turned 1e300 times) must not become numbers that are stored.
        let finite = |p: &Isometry3<f64>| p.to_homogeneous().iter().all(|v| v.is_finite());
        let distance_mm = frames.base_from_sensor.translation.vector.norm();
        let flange_ok = frames.base_from_flange.as_ref().is_none_or(finite);
        if !(finite(&frames.base_from_sensor) && flange_ok && distance_mm <= MAX_REACH_MM) {
            return Err(RobotError::OutOfReach { distance_mm, max_mm: MAX_REACH_MM });
        }
        Ok(frames)
    }

    fn unchecked_frames(&self, pose: &RobotPose) -> Result<RobotFrames, RobotError> {
        match pose {
            RobotPose::Joints(q) => self.frames_at_joints(q),
            RobotPose::JointsDeg(q) => self.frames_at_joints(&self.joints_from_deg(q)),
            RobotPose::FlangePose(f) => {
                let frame_from_flange = f.frame_from_flange()?;
                let frame_link = f.frame_link.as_deref().unwrap_or(&self.base_link);
                let flange_link = f.flange_link.as_deref().unwrap_or(&self.flange_link);
                let base_from_frame = self.model.chain(&self.base_link, frame_link)?.rigid()?;
                let flange_from_sensor = self.model.chain(flange_link, &self.sensor_link)?.rigid()?;
                let base_from_flange = base_from_frame * frame_from_flange;
                // The flange pose is the controller's own: the calibration's pose uncertainty
                // is of the URDF chain at joint positions, so none is stated here.
                Ok(RobotFrames {
                    base_from_sensor: base_from_flange * flange_from_sensor,
                    base_from_flange: Some(base_from_flange),
                    pose_uncertainty: None,
                    convention: f.convention(),
                    sensor_from_flange: self.sensor_from_configured_flange(),
                })
            }
        }
    }

    fn frames_at_joints(&self, q: &JointPositions) -> Result<RobotFrames, RobotError> {
        let values = self.base_from_sensor_chain.resolve(q, &self.movable, self.limits)?;
        let base_from_sensor = self.base_from_sensor_chain.forward_with(&values);
        // The flange is usually on the way to the sensor: its pose is the sensor's times
        // the rigid mount, when that part of the chain is rigid (the link itself was checked
        // when the robot was built; a movable joint in between means no flange pose).
        let sensor_from_flange = self.sensor_from_configured_flange();
        let base_from_flange = sensor_from_flange.map(|sensor_from_flange| base_from_sensor * sensor_from_flange);
        Ok(RobotFrames {
            base_from_sensor,
            base_from_flange,
            pose_uncertainty: self.pose_uncertainty,
            convention: RotationConvention::default(),
            sensor_from_flange,
        })
    }

    /// The configured flange link seen from the sensor, when the chain between is rigid.
    fn sensor_from_configured_flange(&self) -> Option<Isometry3<f64>> {
        self.model.chain(&self.sensor_link, &self.flange_link).ok().and_then(|c| c.rigid().ok())
    }
}
