//! Kinematic chains from URDF files and their forward kinematics.
//!
//! The URDF adapter is the only place that knows `urdf-rs` and metres: joint origins and
//! prismatic limits are converted to millimetres once, here. A joint origin is
//! `parent_from_child` at zero joint position; `rpy` is fixed-axis roll-pitch-yaw,
//! `R = Rz(yaw) Ry(pitch) Rx(roll)`. A chain from link `a` to link `b` is walked through
//! their common ancestor, so `a` need not be an ancestor of `b`: `a_from_b =
//! (root_from_a)^-1 root_from_b`, with only the joints below the common ancestor.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};
use std::collections::{BTreeMap, HashMap};

/// Why a URDF or a joint input was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RobotError {
    /// The URDF could not be read or parsed.
    #[error("URDF {path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The parser's message.
        message: String,
    },
    /// A link named in the configuration is not in the URDF.
    #[error("URDF {path}: no link named {link:?}")]
    UnknownLink {
        /// The file.
        path: String,
        /// The missing link.
        link: String,
    },
    /// The two links are not connected.
    #[error("URDF {path}: no kinematic path from link {from:?} to link {to:?}")]
    NoPath {
        /// The file.
        path: String,
        /// Start link.
        from: String,
        /// End link.
        to: String,
    },
    /// A movable joint has a zero axis.
    #[error("URDF {path}: joint {joint:?} has a zero axis")]
    ZeroAxis {
        /// The file.
        path: String,
        /// The joint.
        joint: String,
    },
    /// A joint type that a serial chain cannot use.
    #[error(
        "URDF {path}: joint {joint:?} of type {kind} is not supported in a chain (revolute, continuous, prismatic, fixed)"
    )]
    UnsupportedJoint {
        /// The file.
        path: String,
        /// The joint.
        joint: String,
        /// Its type.
        kind: String,
    },
    /// A mimic joint follows a joint that is not on the chain.
    #[error("URDF {path}: joint {joint:?} mimics {master:?}, which is not a movable joint of the chain")]
    BadMimic {
        /// The file.
        path: String,
        /// The mimic joint.
        joint: String,
        /// The joint it follows.
        master: String,
    },
    /// A link has two parent joints.
    #[error("URDF {path}: link {link:?} is the child of two joints")]
    TwoParents {
        /// The file.
        path: String,
        /// The link.
        link: String,
    },
    /// A movable joint of the chain was not given.
    #[error("joint {joint:?} is missing from the joint positions")]
    MissingJoint {
        /// The joint.
        joint: String,
    },
    /// A joint name that the robot does not have.
    #[error("joint {joint:?} is not a movable joint of the robot")]
    UnknownJoint {
        /// The name given.
        joint: String,
    },
    /// A joint position is NaN or infinite.
    #[error("joint {joint:?} position {value} is not a finite number")]
    NotFinite {
        /// The joint.
        joint: String,
        /// The value given.
        value: f64,
    },
    /// A joint position is outside the URDF limits.
    #[error("joint {joint:?} position {value} {unit} is outside its limits [{lower}, {upper}] {unit}")]
    OutOfLimits {
        /// The joint.
        joint: String,
        /// The value, in `unit`.
        value: f64,
        /// Lower limit, in `unit`.
        lower: f64,
        /// Upper limit, in `unit`.
        upper: f64,
        /// `rad` or `mm`.
        unit: &'static str,
    },
    /// A sub-chain that must be rigid contains a movable joint.
    #[error(
        "the chain from {from:?} to {to:?} has the movable joint {joint:?}: a flange pose needs a rigid chain there"
    )]
    NotRigid {
        /// Start link.
        from: String,
        /// End link.
        to: String,
        /// The movable joint.
        joint: String,
    },
    /// A flange pose is malformed.
    #[error("flange pose: {0}")]
    BadFlangePose(String),
    /// The pose puts the sensor where no robot reaches (or nowhere: not a finite pose).
    #[error(
        "the pose puts the sensor {distance_mm:.6e} mm from the base: beyond any robot's reach ({max_mm} mm); check the units and values sent"
    )]
    OutOfReach {
        /// The sensor's distance from the base, mm (NaN when the pose is not finite).
        distance_mm: f64,
        /// The largest accepted.
        max_mm: f64,
    },
    /// A serial path must run down from an ancestor link.
    #[error("URDF {path}: link {from:?} is not above link {to:?} in the tree (a serial path runs down from it)")]
    NotAbove {
        /// The file.
        path: String,
        /// Start link.
        from: String,
        /// End link.
        to: String,
    },
    /// A corrected URDF could not be written.
    #[error("URDF {path}: {message}")]
    Write {
        /// The file.
        path: String,
        /// What went wrong.
        message: String,
    },
}

/// How a joint moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis, within limits (rad).
    Revolute,
    /// Rotation about the axis, unlimited (rad).
    Continuous,
    /// Translation along the axis (mm).
    Prismatic,
}

/// The motion of a joint of this kind by `q` along or about its unit axis (mm or rad).
pub(super) fn joint_motion(kind: JointKind, axis: &Unit<Vector3<f64>>, q: f64) -> Isometry3<f64> {
    match kind {
        JointKind::Prismatic => {
            Isometry3::from_parts(Translation3::from(axis.into_inner() * q), UnitQuaternion::identity())
        }
        _ => Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(axis, q)),
    }
}

/// A movable joint of a chain.
#[derive(Debug, Clone, PartialEq)]
pub struct MovableJoint {
    /// Joint name.
    pub name: String,
    /// Its kind.
    pub kind: JointKind,
    /// Unit axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    /// Lower limit (rad or mm); `-inf` when unlimited.
    pub lower: f64,
    /// Upper limit (rad or mm); `+inf` when unlimited.
    pub upper: f64,
    /// `Some((master, multiplier, offset))` for a mimic joint.
    pub mimic: Option<(String, f64, f64)>,
}

impl MovableJoint {
    /// `rad` or `mm`.
    pub fn unit(&self) -> &'static str {
        if self.kind == JointKind::Prismatic { "mm" } else { "rad" }
    }

    fn motion(&self, q: f64) -> Isometry3<f64> {
        joint_motion(self.kind, &self.axis, q)
    }
}

/// One step of a chain: a fixed transform (the joint origin, and any fixed joints merged
/// into it), then an optional joint motion.
#[derive(Debug, Clone, PartialEq)]
struct Step {
    parent_from_origin: Isometry3<f64>,
    /// Index into `Chain::joints`.
    joint: Option<usize>,
}

/// A serial chain between two links: `from_from_to(q)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Chain {
    /// The link the poses are expressed in.
    pub from_link: String,
    /// The link whose pose is computed.
    pub to_link: String,
    /// The movable joints, in chain order (mimic joints included, not given by users).
    pub joints: Vec<MovableJoint>,
    /// Steps from the common ancestor down to `from_link` (inverted at evaluation).
    up: Vec<Step>,
    up_tail: Isometry3<f64>,
    /// Steps from the common ancestor down to `to_link`.
    down: Vec<Step>,
    down_tail: Isometry3<f64>,
}

/// A URDF model: its joints by child link, kept to build chains between any two links.
#[derive(Debug, Clone)]
pub struct UrdfModel {
    /// Where it came from (for messages).
    pub path: String,
    /// The robot name.
    pub name: String,
    links: Vec<String>,
    /// Joint whose child is the link.
    pub(super) parent_joint: HashMap<String, urdf_rs::Joint>,
}

/// Origin of a URDF joint as `parent_from_child` at zero position, in mm.
pub(super) fn origin_mm(pose: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = pose.xyz.0;
    let [roll, pitch, yaw] = pose.rpy.0;
    Isometry3::from_parts(Translation3::new(x * 1000.0, y * 1000.0, z * 1000.0), rpy_to_quaternion(roll, pitch, yaw))
}

/// `R = Rz(yaw) Ry(pitch) Rx(roll)` (URDF fixed-axis roll-pitch-yaw) as a quaternion.
pub fn rpy_to_quaternion(roll: f64, pitch: f64, yaw: f64) -> UnitQuaternion<f64> {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    let m = Matrix3::new(
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    );
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
}

/// Refuses a joint whose numbers the chains would use are not finite (URDF text may spell
/// `nan` and `inf`, and metres of 1e308 are no finite millimetres): the origin, and for a
/// movable joint its axis, its limits (but a continuous joint's) and its mimic factors.
fn check_joint_numbers(joint: &urdf_rs::Joint, origin: &str) -> Result<(), RobotError> {
    use urdf_rs::JointType;
    let unit = if matches!(joint.joint_type, JointType::Prismatic) { 1000.0 } else { 1.0 };
    let (xyz, rpy) = (joint.origin.xyz.0, joint.origin.rpy.0);
    // (what, the values as written, the values as used: mm and rad)
    let mut fields = vec![
        ("origin xyz", xyz.to_vec(), xyz.map(|v| v * 1000.0).to_vec()),
        ("origin rpy", rpy.to_vec(), rpy.to_vec()),
    ];
    if !matches!(joint.joint_type, JointType::Fixed) {
        fields.push(("axis xyz", joint.axis.xyz.0.to_vec(), joint.axis.xyz.0.to_vec()));
    }
    if matches!(joint.joint_type, JointType::Revolute | JointType::Prismatic) {
        let limits = [joint.limit.lower, joint.limit.upper];
        fields.push(("limit lower, upper", limits.to_vec(), limits.map(|v| v * unit).to_vec()));
    }
    if let Some(m) = &joint.mimic {
        let (multiplier, offset) = (m.multiplier.unwrap_or(1.0), m.offset.unwrap_or(0.0));
        fields.push(("mimic multiplier, offset", vec![multiplier, offset], vec![multiplier, offset * unit]));
    }
    for (what, written, used) in fields {
        if !used.iter().all(|v| v.is_finite()) {
            return Err(RobotError::Parse {
                path: origin.into(),
                message: format!("joint {:?}: {what} {written:?} must be finite numbers", joint.name),
            });
        }
    }
    Ok(())
}

impl UrdfModel {
    /// Reads a URDF file. Meshes and `package://` paths are not touched.
    ///
    /// # Errors
    /// [`RobotError::Parse`] naming the file.
    pub fn load(path: &std::path::Path) -> Result<Self, RobotError> {
        let p = path.display().to_string();
        let text =
            std::fs::read_to_string(path).map_err(|e| RobotError::Parse { path: p.clone(), message: e.to_string() })?;
        Self::from_str(&text, &p)
    }

    /// Parses URDF text; `origin` names it in messages.
    ///
    /// # Errors
    /// [`RobotError::Parse`] (also for a joint number that is not finite, naming the joint),
    /// [`RobotError::TwoParents`].
    pub fn from_str(text: &str, origin: &str) -> Result<Self, RobotError> {
        let robot = urdf_rs::read_from_string(text)
            .map_err(|e| RobotError::Parse { path: origin.into(), message: e.to_string() })?;
        let mut parent_joint = HashMap::new();
        for joint in &robot.joints {
            check_joint_numbers(joint, origin)?;
            if parent_joint.insert(joint.child.link.clone(), joint.clone()).is_some() {
                return Err(RobotError::TwoParents { path: origin.into(), link: joint.child.link.clone() });
            }
        }
        Ok(Self {
            path: origin.into(),
            name: robot.name.clone(),
            links: robot.links.iter().map(|l| l.name.clone()).collect(),
            parent_joint,
        })
    }

    /// Whether the model has a link of this name.
    pub fn has_link(&self, name: &str) -> bool {
        self.links.iter().any(|l| l == name)
    }

    /// Names of all movable joints of the robot.
    pub fn movable_joint_names(&self) -> Vec<String> {
        self.parent_joint
            .values()
            .filter(|j| !matches!(j.joint_type, urdf_rs::JointType::Fixed))
            .map(|j| j.name.clone())
            .collect()
    }

    /// Joints from the root down to `link`, root first.
    pub(super) fn path_to(&self, link: &str) -> Result<Vec<&urdf_rs::Joint>, RobotError> {
        if !self.links.iter().any(|l| l == link) {
            return Err(RobotError::UnknownLink { path: self.path.clone(), link: link.into() });
        }
        let mut path = Vec::new();
        let mut current = link;
        while let Some(joint) = self.parent_joint.get(current) {
            path.push(joint);
            current = &joint.parent.link;
            if path.len() > self.parent_joint.len() {
                return Err(RobotError::Parse {
                    path: self.path.clone(),
                    message: format!("the joints above link {link:?} form a cycle"),
                });
            }
        }
        path.reverse();
        Ok(path)
    }

    /// The chain `from_from_to(q)`.
    ///
    /// # Errors
    /// Unknown links, no path, zero axes, unsupported joint types, bad mimic joints.
    pub fn chain(&self, from: &str, to: &str) -> Result<Chain, RobotError> {
        let path_from = self.path_to(from)?;
        let path_to = self.path_to(to)?;
        let root_of = |p: &[&urdf_rs::Joint], link: &str| {
            p.first().map(|j| j.parent.link.clone()).unwrap_or_else(|| link.to_string())
        };
        if root_of(&path_from, from) != root_of(&path_to, to) {
            return Err(RobotError::NoPath { path: self.path.clone(), from: from.into(), to: to.into() });
        }
        let common = path_from.iter().zip(&path_to).take_while(|(a, b)| a.name == b.name).count();
        let mut joints = Vec::new();
        let (up, up_tail) = self.steps(&path_from[common..], &mut joints)?;
        let (down, down_tail) = self.steps(&path_to[common..], &mut joints)?;
        for j in &joints {
            if let Some((master, _, _)) = &j.mimic {
                if !joints.iter().any(|m| &m.name == master && m.mimic.is_none()) {
                    return Err(RobotError::BadMimic {
                        path: self.path.clone(),
                        joint: j.name.clone(),
                        master: master.clone(),
                    });
                }
            }
        }
        Ok(Chain { from_link: from.into(), to_link: to.into(), joints, up, up_tail, down, down_tail })
    }

    fn steps(
        &self,
        path: &[&urdf_rs::Joint],
        joints: &mut Vec<MovableJoint>,
    ) -> Result<(Vec<Step>, Isometry3<f64>), RobotError> {
        let mut steps = Vec::new();
        let mut pending = Isometry3::identity();
        for joint in path {
            pending *= origin_mm(&joint.origin);
            let kind = match joint.joint_type {
                urdf_rs::JointType::Fixed => continue,
                urdf_rs::JointType::Revolute => JointKind::Revolute,
                urdf_rs::JointType::Continuous => JointKind::Continuous,
                urdf_rs::JointType::Prismatic => JointKind::Prismatic,
                ref other => {
                    return Err(RobotError::UnsupportedJoint {
                        path: self.path.clone(),
                        joint: joint.name.clone(),
                        kind: format!("{other:?}").to_lowercase(),
                    });
                }
            };
            let axis = Vector3::from(joint.axis.xyz.0);
            if !(axis.norm() > 1e-12) || !axis.iter().all(|a| a.is_finite()) {
                return Err(RobotError::ZeroAxis { path: self.path.clone(), joint: joint.name.clone() });
            }
            let scale = if kind == JointKind::Prismatic { 1000.0 } else { 1.0 };
            let (lower, upper) = match kind {
                JointKind::Continuous => (f64::NEG_INFINITY, f64::INFINITY),
                _ => (joint.limit.lower * scale, joint.limit.upper * scale),
            };
            let mimic = joint
                .mimic
                .as_ref()
                .map(|m| (m.joint.clone(), m.multiplier.unwrap_or(1.0), m.offset.unwrap_or(0.0) * scale));
            joints.push(MovableJoint {
                name: joint.name.clone(),
                kind,
                // Scaled first: the norm of an axis of 1e308 components is infinite, and
                // normalising by it would leave a zero axis.
                axis: Unit::new_normalize(axis / axis.amax()),
                lower,
                upper,
                mimic,
            });
            steps.push(Step { parent_from_origin: pending, joint: Some(joints.len() - 1) });
            pending = Isometry3::identity();
        }
        Ok((steps, pending))
    }
}

/// Joint positions by name: rad for revolute and continuous joints, mm for prismatic ones.
pub type JointPositions = BTreeMap<String, f64>;

/// Options of the joint-position checks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimitTolerance {
    /// How far past a limit a position is still accepted (rad or mm).
    pub tolerance: f64,
}

impl Default for LimitTolerance {
    fn default() -> Self {
        Self { tolerance: 1e-4 }
    }
}

impl Chain {
    /// The names of the joints a user gives (mimic joints excluded).
    pub fn input_joints(&self) -> impl Iterator<Item = &MovableJoint> {
        self.joints.iter().filter(|j| j.mimic.is_none())
    }

    /// True when the chain has no movable joint.
    pub fn is_rigid(&self) -> bool {
        self.joints.is_empty()
    }

    /// Checks joint positions and orders them for [`Chain::forward_with`].
    /// `known` lists every movable joint name of the robot: names off this chain are
    /// ignored, names the robot does not have are refused.
    ///
    /// # Errors
    /// Missing, unknown, non-finite and out-of-limit joints, naming the joint.
    pub fn resolve(
        &self,
        positions: &JointPositions,
        known: &[String],
        limits: LimitTolerance,
    ) -> Result<Vec<f64>, RobotError> {
        for name in positions.keys() {
            if !known.iter().any(|k| k == name) {
                return Err(RobotError::UnknownJoint { joint: name.clone() });
            }
        }
        let mut values = vec![0.0; self.joints.len()];
        for (i, j) in self.joints.iter().enumerate() {
            if j.mimic.is_some() {
                continue;
            }
            let q = *positions.get(&j.name).ok_or_else(|| RobotError::MissingJoint { joint: j.name.clone() })?;
            if !q.is_finite() {
                return Err(RobotError::NotFinite { joint: j.name.clone(), value: q });
            }
            if q < j.lower - limits.tolerance || q > j.upper + limits.tolerance {
                return Err(RobotError::OutOfLimits {
                    joint: j.name.clone(),
                    value: q,
                    lower: j.lower,
                    upper: j.upper,
                    unit: j.unit(),
                });
            }
            values[i] = q;
        }
        for (i, j) in self.joints.iter().enumerate() {
            if let Some((master, multiplier, offset)) = &j.mimic {
                let m = self.joints.iter().position(|k| &k.name == master).unwrap_or(i);
                values[i] = values[m] * multiplier + offset;
            }
        }
        Ok(values)
    }

    /// `from_from_to` at ordered joint values (from [`Chain::resolve`]), mm.
    pub fn forward_with(&self, values: &[f64]) -> Isometry3<f64> {
        let walk = |steps: &[Step], tail: &Isometry3<f64>| {
            let mut t = Isometry3::identity();
            for step in steps {
                t *= step.parent_from_origin;
                if let Some(j) = step.joint {
                    t *= self.joints[j].motion(values[j]);
                }
            }
            t * tail
        };
        let ancestor_from_to = walk(&self.down, &self.down_tail);
        if self.up.is_empty() && self.up_tail == Isometry3::identity() {
            ancestor_from_to
        } else {
            walk(&self.up, &self.up_tail).inverse() * ancestor_from_to
        }
    }

    /// `from_from_to` of a rigid chain.
    ///
    /// # Errors
    /// [`RobotError::NotRigid`] when the chain has a movable joint.
    pub fn rigid(&self) -> Result<Isometry3<f64>, RobotError> {
        if let Some(j) = self.joints.first() {
            return Err(RobotError::NotRigid {
                from: self.from_link.clone(),
                to: self.to_link.clone(),
                joint: j.name.clone(),
            });
        }
        Ok(self.forward_with(&[]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWO_LINK: &str = r#"<robot name="t">
      <link name="base_link"/><link name="a"/><link name="b"/><link name="tool0"/><link name="cam"/>
      <joint name="j1" type="revolute"><parent link="base_link"/><child link="a"/>
        <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 2"/><limit lower="-2" upper="2" effort="0" velocity="1"/></joint>
      <joint name="j2" type="prismatic"><parent link="a"/><child link="b"/>
        <origin xyz="0.2 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="0" upper="0.5" effort="0" velocity="1"/></joint>
      <joint name="f" type="fixed"><parent link="b"/><child link="tool0"/><origin xyz="0 0 0.05" rpy="0 1.5707963267948966 0"/></joint>
      <joint name="m" type="fixed"><parent link="tool0"/><child link="cam"/><origin xyz="0 0.01 0" rpy="0 0 0"/></joint>
    </robot>"#;

    #[test]
    fn hand_computed_pose_of_a_two_joint_arm() {
        let model = UrdfModel::from_str(TWO_LINK, "t.urdf").unwrap();
        let chain = model.chain("base_link", "cam").unwrap();
        let q: JointPositions = [("j1".to_string(), std::f64::consts::FRAC_PI_2), ("j2".to_string(), 100.0)].into();
        let values = chain.resolve(&q, &model.movable_joint_names(), LimitTolerance::default()).unwrap();
        let t = chain.forward_with(&values);
        // j1 turns +90° about z at z = 100 mm; j2 slides 200 + 100 mm along the turned x (= base y);
        // tool0 is 50 mm up, pitched +90° about y; cam is 10 mm along tool0's y (= base y... turned: -x).
        // tool0's y axis: Rz(90) Ry(90) e_y = Rz(90) e_y = -e_x.
        let p = t.translation.vector;
        assert!((p - Vector3::new(-10.0, 300.0, 150.0)).norm() < 1e-12, "{p}");
        let z_axis = t.rotation * Vector3::z();
        // Ry(90) e_z = e_x; Rz(90) e_x = e_y.
        assert!((z_axis - Vector3::y()).norm() < 1e-12);
        let back = model.chain("cam", "base_link").unwrap().forward_with(&values);
        assert!((back * t).translation.vector.norm() < 1e-12);
    }

    #[test]
    fn refuses_bad_joint_inputs_naming_the_joint() {
        let model = UrdfModel::from_str(TWO_LINK, "t.urdf").unwrap();
        let chain = model.chain("base_link", "cam").unwrap();
        let known = model.movable_joint_names();
        let tol = LimitTolerance::default();
        let q = |pairs: &[(&str, f64)]| pairs.iter().map(|(k, v)| (k.to_string(), *v)).collect::<JointPositions>();
        assert_eq!(
            chain.resolve(&q(&[("j1", 0.0)]), &known, tol),
            Err(RobotError::MissingJoint { joint: "j2".into() })
        );
        assert_eq!(
            chain.resolve(&q(&[("j1", 0.0), ("j2", 0.0), ("jx", 0.0)]), &known, tol),
            Err(RobotError::UnknownJoint { joint: "jx".into() })
        );
        assert!(matches!(
            chain.resolve(&q(&[("j1", f64::NAN), ("j2", 0.0)]), &known, tol),
            Err(RobotError::NotFinite { .. })
        ));
        assert_eq!(
            chain.resolve(&q(&[("j1", 0.0), ("j2", 600.0)]), &known, tol).unwrap_err().to_string(),
            "joint \"j2\" position 600 mm is outside its limits [0, 500] mm"
        );
        assert!(chain.resolve(&q(&[("j1", 2.00005), ("j2", 0.0)]), &known, tol).is_ok());
    }

    #[test]
    fn a_mimic_joint_follows_its_master() {
        // j3 mimics j1 with multiplier -0.5 and offset 0.1 rad: at j1 = 0.4, j3 = -0.1.
        let mimic = TWO_LINK.replace(
            "<link name=\"cam\"/>",
            "<link name=\"cam\"/><link name=\"c\"/>",
        ).replace(
            "</robot>",
            r#"<joint name="j3" type="revolute"><parent link="cam"/><child link="c"/><origin xyz="0.1 0 0" rpy="0 0 0"/>
               <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="0" velocity="1"/><mimic joint="j1" multiplier="-0.5" offset="0.1"/></joint></robot>"#,
        );
        let model = UrdfModel::from_str(&mimic, "m.urdf").unwrap();
        let chain = model.chain("base_link", "c").unwrap();
        assert_eq!(chain.input_joints().count(), 2, "a mimic joint is not given by users");
        let q: JointPositions = [("j1".to_string(), 0.4), ("j2".to_string(), 0.0)].into();
        let values = chain.resolve(&q, &model.movable_joint_names(), LimitTolerance::default()).unwrap();
        assert!((values[2] + 0.1).abs() < 1e-15, "{values:?}");
        let t = chain.forward_with(&values);
        // Total rotation about z: 0.4 (j1) - 0.1 (j3), with the pitch of tool0 in between; the
        // frame's x axis is Rz(0.4) Ry(90°) Rz(-0.1) e_x.
        let expected = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), 0.4)
            * nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2)
            * nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), -0.1);
        assert!((t.rotation.to_rotation_matrix().into_inner() - expected.into_inner()).abs().max() < 1e-12);
    }

    #[test]
    fn refuses_bad_urdfs_naming_the_culprit() {
        let zero = TWO_LINK.replace("<axis xyz=\"0 0 2\"/>", "<axis xyz=\"0 0 0\"/>");
        let model = UrdfModel::from_str(&zero, "z.urdf").unwrap();
        assert_eq!(
            model.chain("base_link", "cam").unwrap_err().to_string(),
            "URDF z.urdf: joint \"j1\" has a zero axis"
        );
        let model = UrdfModel::from_str(TWO_LINK, "t.urdf").unwrap();
        assert_eq!(
            model.chain("base_link", "sensor_optical_frame").unwrap_err(),
            RobotError::UnknownLink { path: "t.urdf".into(), link: "sensor_optical_frame".into() }
        );
        let island = TWO_LINK.replace("<link name=\"cam\"/>", "<link name=\"cam\"/><link name=\"island\"/>");
        let model = UrdfModel::from_str(&island, "i.urdf").unwrap();
        assert!(matches!(model.chain("base_link", "island"), Err(RobotError::NoPath { .. })));
        assert!(matches!(UrdfModel::from_str("<robot><link", "b.urdf"), Err(RobotError::Parse { .. })));
    }
}
