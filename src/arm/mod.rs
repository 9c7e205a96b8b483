//! The harvesting arm and its labelling oracles (docs/design.md §5).
//!
//! - [`chain`]: the arm as a serial chain read from a URDF (urdf-rs), forward kinematics.
//! - [`analytic`]: the exact oracle for the PPRRR-with-horizontal-gripper family (checked against
//!   the URDF's own kinematics at load time).
//! - [`numeric`]: damped least squares with joint limits from several seeds, for any chain; the
//!   realistic "expensive" IK a learned filter saves calls to.
//! - [`margin`]: the collision-avoidance margin of the paper's oracle (`collision: margin`): every
//!   joint a margin inside its limits and the wrist clear of the arm's own carriage.
//! - [`corridor`]: the approach-corridor check against the frame's other candidates and depth
//!   points, with a per-frame grid index.
//! - [`envelope`]: the reachable workspace sampled over the joint space, drawn in three views.
//!
//! An oracle answers one question: is there a q within all limits that puts the tool tip on the
//! target (≤ 1 mm) with the gripper horizontal (its approach axis, the tip's +z, along the arm
//! frame's +z)? It returns that q or the reason there is none. The label stage asks it twice:
//! with the arm's own limits (the kinematic verdict) and with the limits narrowed by the margins
//! of [`margin`] (the paper's collision-avoidance margin, the default). The corridor check
//! (`collision: corridor`) comes instead of the margins and can only turn a kinematically
//! reachable target into `blocked_fruit` or `blocked_canopy`.

pub mod analytic;
pub mod chain;
pub mod corridor;
pub mod envelope;
pub mod margin;
pub mod numeric;

pub use chain::{ArmError, Chain};

/// Why a target is (not) reachable; the `reason` column of the labels table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Reason {
    /// A q exists and the corridor is clear.
    Reachable,
    /// The target is outside the travel of the aisle axis (d1).
    XTravel,
    /// No configuration reaches the target, whatever the joint limits of the revolute joints.
    OutOfReach,
    /// The target is within reach, but only with a joint beyond its limits.
    JointLimit,
    /// Reachable within the joint limits, but only with some joint closer to a limit than the
    /// margin (`collision: margin`).
    JointMargin,
    /// Reachable within the margins only with the wrist folded back toward the arm's carriage
    /// (closer to the shoulder plane than the clearance; `collision: margin`).
    ArmClearance,
    /// Another candidate apple is in the approach corridor.
    BlockedFruit,
    /// Too many depth points (leaves, wood) are in the approach corridor.
    BlockedCanopy,
}

impl Reason {
    /// Every reason, in table order.
    pub const ALL: [Reason; 8] = [
        Reason::Reachable,
        Reason::XTravel,
        Reason::OutOfReach,
        Reason::JointLimit,
        Reason::JointMargin,
        Reason::ArmClearance,
        Reason::BlockedFruit,
        Reason::BlockedCanopy,
    ];

    /// The word in the labels table.
    pub fn as_str(self) -> &'static str {
        match self {
            Reason::Reachable => "reachable",
            Reason::XTravel => "x_travel",
            Reason::OutOfReach => "out_of_reach",
            Reason::JointLimit => "joint_limit",
            Reason::JointMargin => "joint_margin",
            Reason::ArmClearance => "arm_clearance",
            Reason::BlockedFruit => "blocked_fruit",
            Reason::BlockedCanopy => "blocked_canopy",
        }
    }
}

/// An IK oracle: q for a target, or why there is none.
pub trait Oracle: Send + Sync {
    /// `analytic` or `numeric`.
    fn name(&self) -> &'static str;
    /// The arm it solves for.
    fn chain(&self) -> &Chain;
    /// Joint values (chain order) that put the tip on `target` (arm frame, metres) with the
    /// gripper horizontal, or the kinematic reason (never a `Blocked*` reason).
    fn solve(&self, target: [f64; 3]) -> Result<Vec<f64>, Reason>;
}

/// How far a q's tip is from `target` (m) and how far its approach axis is from +z (rad).
pub fn tip_error(chain: &Chain, q: &[f64], target: [f64; 3]) -> (f64, f64) {
    let (p, a) = chain::position_and_approach(&chain.fk(q));
    let d = ((p[0] - target[0]).powi(2) + (p[1] - target[1]).powi(2) + (p[2] - target[2]).powi(2))
        .sqrt();
    (d, a[2].clamp(-1.0, 1.0).acos())
}
