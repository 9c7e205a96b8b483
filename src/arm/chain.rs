//! A serial chain of revolute and prismatic joints read from a URDF, and its forward kinematics.
//!
//! The URDF is parsed by urdf-rs; this module walks it from the root link (the link that is no
//! joint's child) to the single leaf, folding fixed joints into the next joint's origin, so the
//! chain is `T_tip = Π (origin_i · motion_i(q_i)) · tool`. A branching tree, a floating or planar
//! joint, or a joint whose limits are not finite and ordered is an error naming the joint. The
//! tool's approach axis is the tip link's +z (the gripper points along it).

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};

/// What is wrong with an arm: it cannot be read, or an oracle cannot use it. The variants that
/// carry no path name the robot instead; callers put the URDF's path in front.
#[derive(Debug, thiserror::Error)]
pub enum ArmError {
    /// The file does not parse as URDF.
    #[error("{path}: not a readable URDF: {what}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        what: String,
    },
    /// The robot is not a chain reachflow can use.
    #[error("{path}: {what}")]
    Chain {
        /// The file.
        path: PathBuf,
        /// What is wrong and how to fix it.
        what: String,
    },
    /// The analytic oracle was asked for a chain whose joints are not P, P, R, R, R.
    #[error(
        "the analytic oracle needs a prismatic, prismatic, revolute, revolute, revolute chain; \
         `{robot}` has {kinds:?} (use `oracle: numeric` for other arms)"
    )]
    NotPprrr {
        /// The robot's name in the URDF.
        robot: String,
        /// Its joints' kinds, base to tip.
        kinds: Vec<JointKind>,
    },
    /// A PPRRR chain whose geometry is not the analytic oracle's horizontal-gripper family.
    #[error(
        "`{robot}` is not of the PPRRR horizontal-gripper family: {what} (use `oracle: numeric` \
         for other arms)"
    )]
    NotPprrrFamily {
        /// The robot's name in the URDF.
        robot: String,
        /// Which joint, link or check departs from the family, and how.
        what: String,
    },
    /// The joint margin of `collision: margin` leaves a joint no range.
    #[error(
        "joint `{joint}` ranges over [{lower}, {upper}]: a margin of {margin}{unit} on both sides \
         leaves nothing (lower `margin.{key}`)"
    )]
    NoRangeLeft {
        /// The joint.
        joint: String,
        /// Its lower limit (rad or m).
        lower: f64,
        /// Its upper limit (rad or m).
        upper: f64,
        /// The margin, in the unit of its config key (degrees or metres).
        margin: f64,
        /// That unit as shown after the number (`°`, ` m`).
        unit: &'static str,
        /// The config key under `margin:` that sets it.
        key: &'static str,
    },
}

/// How a joint moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis by q radians.
    Revolute,
    /// Translation along the axis by q metres.
    Prismatic,
}

/// One movable joint.
#[derive(Debug, Clone)]
pub struct Joint {
    /// The URDF joint name.
    pub name: String,
    /// Revolute or prismatic.
    pub kind: JointKind,
    /// Parent frame ← joint frame at q = 0 (fixed joints before it folded in).
    pub origin: Isometry3<f64>,
    /// Axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    /// Lower limit (rad or m).
    pub lower: f64,
    /// Upper limit (rad or m).
    pub upper: f64,
}

impl Joint {
    /// The joint's motion at `q`.
    pub fn motion(&self, q: f64) -> Isometry3<f64> {
        match self.kind {
            JointKind::Revolute => Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&self.axis, q),
            ),
            JointKind::Prismatic => Isometry3::from_parts(
                Translation3::from(self.axis.into_inner() * q),
                UnitQuaternion::identity(),
            ),
        }
    }
}

/// A serial chain from the base link to the tool tip.
#[derive(Debug, Clone)]
pub struct Chain {
    /// The robot's name in the URDF.
    pub name: String,
    /// The base link (the arm frame).
    pub base_link: String,
    /// The tip link (the tool).
    pub tip_link: String,
    /// The movable joints, base to tip.
    pub joints: Vec<Joint>,
    /// Last joint frame ← tip frame (the fixed joints after the last movable joint).
    pub tool: Isometry3<f64>,
}

/// The tip pose and, per joint, where its axis is (for Jacobians), at one q.
#[derive(Debug, Clone)]
pub struct ChainState {
    /// Base ← tip.
    pub tip: Isometry3<f64>,
    /// Each joint's axis origin in the base frame.
    pub joint_pos: Vec<Vector3<f64>>,
    /// Each joint's axis direction in the base frame.
    pub joint_axis: Vec<Vector3<f64>>,
}

fn pose_of(p: &urdf_rs::Pose) -> Isometry3<f64> {
    let r = Rotation3::from_euler_angles(p.rpy[0], p.rpy[1], p.rpy[2]);
    Isometry3::from_parts(
        Translation3::new(p.xyz[0], p.xyz[1], p.xyz[2]),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

impl Chain {
    /// Read a URDF file.
    pub fn from_urdf_file(path: &Path) -> Result<Self, ArmError> {
        let text = std::fs::read_to_string(path).map_err(|e| ArmError::Parse {
            path: path.to_path_buf(),
            what: e.to_string(),
        })?;
        Self::from_urdf_str(&text, path)
    }

    /// Parse URDF text (`path` names it in errors).
    pub fn from_urdf_str(text: &str, path: &Path) -> Result<Self, ArmError> {
        // urdf-rs parses with serde and its XML backends; a parser panic on odd input must not
        // take reachflow down.
        let robot = std::panic::catch_unwind(|| urdf_rs::read_from_string(text))
            .map_err(|_| ArmError::Parse {
                path: path.to_path_buf(),
                what: "the URDF parser failed on this file".into(),
            })?
            .map_err(|e| ArmError::Parse {
                path: path.to_path_buf(),
                what: e.to_string(),
            })?;
        let err = |what: String| ArmError::Chain {
            path: path.to_path_buf(),
            what,
        };
        if robot.joints.is_empty() {
            return Err(err("the robot has no joints".into()));
        }
        let is_child = |l: &str| robot.joints.iter().any(|j| j.child.link == l);
        let mut roots: Vec<&str> = robot
            .joints
            .iter()
            .map(|j| j.parent.link.as_str())
            .filter(|l| !is_child(l))
            .collect();
        roots.sort_unstable();
        roots.dedup();
        let [root] = roots[..] else {
            return Err(err(format!(
                "expected one root link (a link that is no joint's child), found {}: {}",
                roots.len(),
                roots.join(", ")
            )));
        };
        let mut link = root.to_string();
        let mut pending = Isometry3::identity();
        let mut joints = Vec::new();
        let mut seen = 0usize;
        loop {
            let next: Vec<&urdf_rs::Joint> = robot
                .joints
                .iter()
                .filter(|j| j.parent.link == link)
                .collect();
            let j = match next[..] {
                [] => break,
                [j] => j,
                _ => {
                    let names: Vec<&str> = next.iter().map(|j| j.name.as_str()).collect();
                    return Err(err(format!(
                        "link `{link}` has {} child joints ({}); reachflow needs a serial chain",
                        next.len(),
                        names.join(", ")
                    )));
                }
            };
            seen += 1;
            if seen > robot.joints.len() {
                return Err(err(format!("the joints form a loop at link `{link}`")));
            }
            let origin = pending * pose_of(&j.origin);
            let kind = match j.joint_type {
                urdf_rs::JointType::Fixed => {
                    pending = origin;
                    link = j.child.link.clone();
                    continue;
                }
                urdf_rs::JointType::Revolute => JointKind::Revolute,
                urdf_rs::JointType::Continuous => JointKind::Revolute,
                urdf_rs::JointType::Prismatic => JointKind::Prismatic,
                ref other => {
                    return Err(err(format!(
                        "joint `{}` is of type {other:?}; only revolute, continuous, prismatic \
                         and fixed joints are supported",
                        j.name
                    )));
                }
            };
            let axis = Vector3::new(j.axis.xyz[0], j.axis.xyz[1], j.axis.xyz[2]);
            let axis = Unit::try_new(axis, 1e-9)
                .ok_or_else(|| err(format!("joint `{}` has a zero or invalid axis", j.name)))?;
            let (lower, upper) = if matches!(j.joint_type, urdf_rs::JointType::Continuous) {
                (-std::f64::consts::PI, std::f64::consts::PI)
            } else {
                (j.limit.lower, j.limit.upper)
            };
            if !(lower.is_finite() && upper.is_finite() && lower <= upper) {
                return Err(err(format!(
                    "joint `{}` has limits [{lower}, {upper}]; they must be finite with lower ≤ upper",
                    j.name
                )));
            }
            if !origin.translation.vector.iter().all(|v| v.is_finite())
                || !origin.rotation.coords.iter().all(|v| v.is_finite())
            {
                return Err(err(format!("joint `{}` has a non-finite origin", j.name)));
            }
            joints.push(Joint {
                name: j.name.clone(),
                kind,
                origin,
                axis,
                lower,
                upper,
            });
            pending = Isometry3::identity();
            link = j.child.link.clone();
        }
        if joints.is_empty() {
            return Err(err("the chain has no movable joints".into()));
        }
        Ok(Chain {
            name: robot.name.clone(),
            base_link: root.to_string(),
            tip_link: link,
            joints,
            tool: pending,
        })
    }

    /// Number of movable joints.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// Whether every value of `q` is within its joint's limits (with `tol`).
    pub fn within_limits(&self, q: &[f64], tol: f64) -> bool {
        q.len() == self.joints.len()
            && self
                .joints
                .iter()
                .zip(q)
                .all(|(j, &v)| v >= j.lower - tol && v <= j.upper + tol)
    }

    /// Base ← tip at `q` (`q.len()` must equal [`Chain::dof`]).
    pub fn fk(&self, q: &[f64]) -> Isometry3<f64> {
        let mut t = Isometry3::identity();
        for (j, &v) in self.joints.iter().zip(q) {
            t = t * j.origin * j.motion(v);
        }
        t * self.tool
    }

    /// The tip pose and every joint's axis in the base frame at `q`.
    pub fn state(&self, q: &[f64]) -> ChainState {
        let mut t = Isometry3::identity();
        let mut joint_pos = Vec::with_capacity(self.joints.len());
        let mut joint_axis = Vec::with_capacity(self.joints.len());
        for (j, &v) in self.joints.iter().zip(q) {
            t *= j.origin;
            joint_pos.push(t.translation.vector);
            joint_axis.push(t.rotation * j.axis.into_inner());
            t *= j.motion(v);
        }
        ChainState {
            tip: t * self.tool,
            joint_pos,
            joint_axis,
        }
    }
}

/// The tip position and approach axis (tip +z) of a pose, as arrays.
pub fn position_and_approach(t: &Isometry3<f64>) -> ([f64; 3], [f64; 3]) {
    let p = t.translation.vector;
    let a = t.rotation * Vector3::z();
    ([p.x, p.y, p.z], [a.x, a.y, a.z])
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The reference arm shipped in data/arms.
    pub(crate) fn reference() -> Chain {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/arms/orchard_pprrr.urdf");
        Chain::from_urdf_file(&path).expect("the reference URDF loads")
    }

    #[test]
    fn reference_arm_is_a_five_joint_chain_with_the_design_limits() {
        let c = reference();
        assert_eq!(c.dof(), 5);
        assert_eq!(c.base_link, "base_link");
        assert_eq!(c.tip_link, "gripper_tip");
        let kinds: Vec<JointKind> = c.joints.iter().map(|j| j.kind).collect();
        use JointKind::*;
        assert_eq!(kinds, [Prismatic, Prismatic, Revolute, Revolute, Revolute]);
        assert_eq!((c.joints[0].lower, c.joints[0].upper), (0.0, 1.5));
        assert!((c.joints[2].lower.to_degrees() + 70.0).abs() < 1e-9);
        assert!((c.joints[2].upper.to_degrees() - 80.0).abs() < 1e-9);
    }

    #[test]
    fn forward_kinematics_matches_the_design_formula() {
        // docs/design.md §5: tip = (d1, 0.45 − h, 0.35 + d2 + r + 0.22),
        // h = L1 sin θ3 + L2 sin(θ3+θ4), r = L1 cos θ3 + L2 cos(θ3+θ4).
        let c = reference();
        for q in [
            [0.0, 0.0, 0.0, 0.0, 0.0],
            [0.7, 0.3, 0.5, -0.9, 0.4],
            [1.5, 0.55, -1.0, 2.0, -1.0],
        ] {
            let (p, a) = position_and_approach(&c.fk(&q));
            let h = 0.42 * q[2].sin() + 0.38 * (q[2] + q[3]).sin();
            let r = 0.42 * q[2].cos() + 0.38 * (q[2] + q[3]).cos();
            let want = [q[0], 0.45 - h, 0.35 + q[1] + r + 0.22];
            for k in 0..3 {
                assert!((p[k] - want[k]).abs() < 1e-12, "{q:?}: {p:?} vs {want:?}");
            }
            // θ3 + θ4 + θ5 = 0 → the gripper points along +z.
            let pitch = q[2] + q[3] + q[4];
            assert!((a[2] - pitch.cos()).abs() < 1e-12);
        }
    }

    #[test]
    fn broken_urdfs_are_errors_that_name_the_problem() {
        let p = Path::new("arm.urdf");
        let e = Chain::from_urdf_str("<robot name='x'><link", p).unwrap_err();
        assert!(
            e.to_string().starts_with("arm.urdf: not a readable URDF"),
            "{e}"
        );
        let branch = r#"<robot name="b"><link name="a"/><link name="b"/><link name="c"/>
            <joint name="j1" type="revolute"><parent link="a"/><child link="b"/>
              <axis xyz="1 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
            <joint name="j2" type="revolute"><parent link="a"/><child link="c"/>
              <axis xyz="1 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
            </robot>"#;
        let e = Chain::from_urdf_str(branch, p).unwrap_err().to_string();
        assert!(e.contains("link `a` has 2 child joints"), "{e}");
        let bad_limits = r#"<robot name="b"><link name="a"/><link name="b"/>
            <joint name="j1" type="prismatic"><parent link="a"/><child link="b"/>
              <axis xyz="1 0 0"/><limit lower="1" upper="-1" effort="1" velocity="1"/></joint>
            </robot>"#;
        let e = Chain::from_urdf_str(bad_limits, p).unwrap_err().to_string();
        assert!(e.contains("joint `j1` has limits [1, -1]"), "{e}");
        let zero_axis = r#"<robot name="b"><link name="a"/><link name="b"/>
            <joint name="j1" type="revolute"><parent link="a"/><child link="b"/>
              <axis xyz="0 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
            </robot>"#;
        let e = Chain::from_urdf_str(zero_axis, p).unwrap_err().to_string();
        assert!(e.contains("zero or invalid axis"), "{e}");
    }
}
