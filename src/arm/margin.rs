//! The collision-avoidance margin of the paper's oracle (`collision: margin`, the default).
//!
//! The paper labels a candidate with "a constrained IK check for each candidate 3-D point (joint
//! limits, prismatic travel bounds, a collision-avoidance margin)": a function of the point and
//! the arm alone. reachflow defines the margin as two constraints on the configuration q that
//! the oracle finds, both checked by the analytic and the numeric oracle:
//!
//! 1. **Joint margin.** Every joint stays at least a margin inside its limits: revolute joints
//!    by `joint_margin_deg`, prismatic joints by `travel_margin_m`. A joint at its mechanical
//!    stop is where a real arm collides with itself or its end stops, and where tracking errors
//!    would push it past them.
//! 2. **Arm clearance.** The wrist (the origin of the last joint, where the gripper is mounted)
//!    lies at least `wrist_clearance_m` in front of the shoulder (the first revolute joint)
//!    along the approach axis (+z of the arm frame). A wrist folded back toward the platform
//!    sweeps the forearm through the carriage and the mast.
//!
//! A target that is reachable within the limits but not within the margins gets the reason
//! `joint_margin` (when the joint margin alone rules it out) or `arm_clearance`; its q within
//! the plain limits is kept in the labels table.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::chain::{ArmError, Chain, JointKind};

/// The margins of `collision: margin`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct MarginConfig {
    /// Every revolute joint at least this far inside its limits, degrees.
    #[schemars(range(min = 0.0, max = 45.0))]
    pub joint_margin_deg: f64,
    /// Every prismatic joint at least this far inside its travel, metres.
    #[schemars(range(min = 0.0, max = 0.5))]
    pub travel_margin_m: f64,
    /// The wrist at least this far in front of the shoulder along +z, metres (negative allows
    /// a wrist behind the shoulder).
    #[schemars(range(min = -2.0, max = 2.0))]
    pub wrist_clearance_m: f64,
}

impl Default for MarginConfig {
    fn default() -> Self {
        MarginConfig {
            joint_margin_deg: 5.0,
            travel_margin_m: 0.02,
            wrist_clearance_m: 0.10,
        }
    }
}

impl MarginConfig {
    /// Whether every value is finite (the schema checks the ranges).
    pub fn is_finite(&self) -> bool {
        self.joint_margin_deg.is_finite()
            && self.travel_margin_m.is_finite()
            && self.wrist_clearance_m.is_finite()
    }

    /// `chain` with every joint's range narrowed by the joint margin, or which joint has no
    /// range left.
    pub fn narrowed(&self, chain: &Chain) -> Result<Chain, ArmError> {
        let mut out = chain.clone();
        for j in &mut out.joints {
            let (m, key, margin, unit) = match j.kind {
                JointKind::Revolute => (
                    self.joint_margin_deg.to_radians(),
                    "joint_margin_deg",
                    self.joint_margin_deg,
                    "°",
                ),
                JointKind::Prismatic => (
                    self.travel_margin_m,
                    "travel_margin_m",
                    self.travel_margin_m,
                    " m",
                ),
            };
            if !m.is_finite() || j.upper - j.lower <= 2.0 * m {
                return Err(ArmError::NoRangeLeft {
                    joint: j.name.clone(),
                    lower: j.lower,
                    upper: j.upper,
                    margin,
                    unit,
                    key,
                });
            }
            j.lower += m;
            j.upper -= m;
        }
        Ok(out)
    }
}

/// How far the wrist (the last joint's origin) lies in front of the shoulder (the first
/// revolute joint's origin) along +z at `q`; `None` for a chain without a revolute joint.
pub fn wrist_forward_m(chain: &Chain, q: &[f64]) -> Option<f64> {
    let shoulder = chain
        .joints
        .iter()
        .position(|j| j.kind == JointKind::Revolute)?;
    let st = chain.state(q);
    let wrist = st.joint_pos.last()?;
    Some(wrist.z - st.joint_pos[shoulder].z)
}

#[cfg(test)]
mod tests {
    use super::super::chain::tests::reference;
    use super::*;

    #[test]
    fn narrowing_moves_every_limit_inward() {
        let arm = reference();
        let m = MarginConfig::default();
        let n = m.narrowed(&arm).unwrap();
        for (a, b) in arm.joints.iter().zip(&n.joints) {
            let want = match a.kind {
                JointKind::Revolute => 5f64.to_radians(),
                JointKind::Prismatic => 0.02,
            };
            assert!((b.lower - a.lower - want).abs() < 1e-12, "{}", a.name);
            assert!((a.upper - b.upper - want).abs() < 1e-12, "{}", a.name);
        }
        let wide = MarginConfig {
            travel_margin_m: 0.3,
            ..m
        };
        let e = wide.narrowed(&arm).unwrap_err();
        assert!(
            matches!(&e, ArmError::NoRangeLeft { joint, key: "travel_margin_m", .. } if joint == "d2_reach"),
            "{e:?}"
        );
        assert_eq!(
            e.to_string(),
            "joint `d2_reach` ranges over [0, 0.55]: a margin of 0.3 m on both sides leaves \
             nothing (lower `margin.travel_margin_m`)"
        );
    }

    #[test]
    fn the_wrist_is_measured_from_the_shoulder() {
        let arm = reference();
        // Both links straight ahead: the wrist is L1 + L2 in front of the shoulder.
        let w = wrist_forward_m(&arm, &[0.3, 0.2, 0.0, 0.0, 0.0]).unwrap();
        assert!((w - 0.80).abs() < 1e-12, "{w}");
        // Link 1 up at 80°, link 2 folded back to 170°: the wrist is behind the shoulder.
        let q = [
            0.3,
            0.2,
            80f64.to_radians(),
            90f64.to_radians(),
            -170f64.to_radians(),
        ];
        let w = wrist_forward_m(&arm, &q).unwrap();
        let want = 0.42 * 80f64.to_radians().cos() + 0.38 * 170f64.to_radians().cos();
        assert!((w - want).abs() < 1e-12 && w < 0.0, "{w} {want}");
    }
}
