//! The numeric oracle: damped least squares (Levenberg–Marquardt style) with joint limits, from
//! several deterministic seeds, for any serial chain.
//!
//! The task has six residuals: the tip position error (m) and the approach-axis error (the tip's
//! +z minus the arm frame's +z, weighted by [`AXIS_WEIGHT_M`]); each step solves
//! `(JᵀJ + λ²I) Δq = Jᵀe`, caps the step, and clamps q to the limits (a projected step). A seed
//! succeeds when the tip is within 0.5 mm and the axis within 0.5 mrad; otherwise the next seed
//! is tried. Seed 0 is the middle of every joint range, the others a fixed low-discrepancy
//! spread over the ranges, so the answer is the same on every run. This is the realistic
//! "expensive" IK the learned filter saves calls to: it knows nothing about the arm's family.
//!
//! When every seed fails, [`Dls::diagnose`] (not part of the timed call) says why, coarsely:
//! with the revolute limits lifted a solution exists → `joint_limit`; otherwise a prismatic
//! joint along x stuck at its travel with the residual along x → `x_travel`; else
//! `out_of_reach`.

use nalgebra::{DMatrix, DVector, Vector3};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::chain::{ArmError, Chain, JointKind};
use super::{Oracle, Reason};

/// Metres of position error that weigh as much as one unit of axis error.
pub const AXIS_WEIGHT_M: f64 = 0.5;
const POS_TOL_M: f64 = 5e-4;
const AXIS_TOL: f64 = 5e-4;
const MAX_STEP: f64 = 0.3;

/// Settings of the numeric oracle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct NumericConfig {
    /// Starting configurations tried in turn (seed 0 is the middle of the joint ranges).
    #[schemars(range(min = 1, max = 1000))]
    pub seeds: u32,
    /// Iterations per seed before giving up on it.
    #[schemars(range(min = 1, max = 100000))]
    pub max_iterations: u32,
    /// The damping λ of (JᵀJ + λ²I).
    #[schemars(range(min = 0.0))]
    pub damping: f64,
}

impl Default for NumericConfig {
    fn default() -> Self {
        NumericConfig {
            seeds: 16,
            max_iterations: 100,
            damping: 0.05,
        }
    }
}

/// The numeric oracle.
#[derive(Debug, Clone)]
pub struct Dls {
    chain: Chain,
    seeds: Vec<Vec<f64>>,
    max_iterations: u32,
    damping: f64,
    /// A converged q counts only with the wrist at least this far in front of the shoulder
    /// (`collision: margin`'s clearance; see [`crate::arm::margin`]).
    wrist_clearance_m: Option<f64>,
}

/// The best a descent got: its q and residuals.
#[derive(Debug, Clone)]
struct Attempt {
    q: Vec<f64>,
    pos_err: Vector3<f64>,
}

impl Dls {
    /// The oracle for `chain` with `cfg`.
    pub fn new(chain: Chain, cfg: &NumericConfig) -> Self {
        let n = chain.dof();
        let seeds = (0..cfg.seeds.max(1) as usize)
            .map(|s| {
                (0..n)
                    .map(|i| {
                        let j = &chain.joints[i];
                        let f = if s == 0 {
                            0.5
                        } else {
                            // Additive recurrence with a different irrational step per joint.
                            let step = [0.618_034, 0.414_214, 0.732_051, 0.236_068, 0.162_278]
                                [i % 5]
                                + 0.01 * (i / 5) as f64;
                            (0.5 + s as f64 * step).fract()
                        };
                        j.lower + (j.upper - j.lower) * f
                    })
                    .collect()
            })
            .collect();
        Dls {
            chain,
            seeds,
            max_iterations: cfg.max_iterations.max(1),
            damping: cfg.damping.max(0.0),
            wrist_clearance_m: None,
        }
    }

    /// The oracle for `chain` under the margins of `collision: margin`: the joint ranges
    /// narrowed by the joint margin, and with `clearance` a converged q that folds the wrist
    /// back within the clearance is passed over for the next seed's.
    pub fn with_margins(
        chain: &Chain,
        cfg: &NumericConfig,
        m: &crate::arm::margin::MarginConfig,
        clearance: bool,
    ) -> Result<Self, ArmError> {
        let mut out = Dls::new(m.narrowed(chain)?, cfg);
        if clearance {
            out.wrist_clearance_m = Some(m.wrist_clearance_m);
        }
        Ok(out)
    }

    /// Whether `q` keeps the wrist clearance (always, without one).
    fn clear(&self, q: &[f64]) -> bool {
        match self.wrist_clearance_m {
            None => true,
            Some(c) => {
                crate::arm::margin::wrist_forward_m(&self.chain, q).is_none_or(|w| w >= c - 1e-9)
            }
        }
    }

    /// One descent from `q0`; with `limit_revolute` false the revolute limits are lifted.
    fn descend(
        &self,
        q0: &[f64],
        target: Vector3<f64>,
        limit_revolute: bool,
    ) -> Result<Vec<f64>, Attempt> {
        let n = self.chain.dof();
        let mut q = q0.to_vec();
        let mut jac = DMatrix::<f64>::zeros(6, n);
        let mut e = DVector::<f64>::zeros(6);
        let lam2 = self.damping * self.damping;
        let mut best: Option<(f64, Attempt)> = None;
        for _ in 0..self.max_iterations {
            let st = self.chain.state(&q);
            let p = st.tip.translation.vector;
            let a = st.tip.rotation * Vector3::z();
            let ep = target - p;
            let ea = Vector3::z() - a;
            let cost = ep.norm_squared() + (AXIS_WEIGHT_M * ea).norm_squared();
            if best.as_ref().is_none_or(|(c, _)| cost < *c) {
                best = Some((
                    cost,
                    Attempt {
                        q: q.clone(),
                        pos_err: ep,
                    },
                ));
            }
            if ep.norm() < POS_TOL_M && a.z.clamp(-1.0, 1.0).acos() < AXIS_TOL {
                return Ok(q);
            }
            for i in 0..n {
                let w = st.joint_axis[i];
                let (jp, ja) = match self.chain.joints[i].kind {
                    JointKind::Revolute => (w.cross(&(p - st.joint_pos[i])), w.cross(&a)),
                    JointKind::Prismatic => (w, Vector3::zeros()),
                };
                for k in 0..3 {
                    jac[(k, i)] = jp[k];
                    jac[(3 + k, i)] = AXIS_WEIGHT_M * ja[k];
                }
            }
            for k in 0..3 {
                e[k] = ep[k];
                e[3 + k] = AXIS_WEIGHT_M * ea[k];
            }
            let jt = jac.transpose();
            let mut a_mat = &jt * &jac;
            for i in 0..n {
                a_mat[(i, i)] += lam2;
            }
            let rhs = &jt * &e;
            let Some(chol) = a_mat.cholesky() else {
                break;
            };
            let mut dq = chol.solve(&rhs);
            let norm = dq.norm();
            if !norm.is_finite() {
                break;
            }
            if norm > MAX_STEP {
                dq *= MAX_STEP / norm;
            }
            for (i, v) in q.iter_mut().enumerate() {
                let j = &self.chain.joints[i];
                *v += dq[i];
                if limit_revolute || j.kind == JointKind::Prismatic {
                    *v = v.clamp(j.lower, j.upper);
                }
            }
        }
        Err(best.map(|(_, a)| a).unwrap_or(Attempt {
            q,
            pos_err: Vector3::repeat(f64::INFINITY),
        }))
    }

    /// Why `target` has no solution (a second, untimed search; see the module docs).
    pub fn diagnose(&self, target: [f64; 3]) -> Reason {
        let t = Vector3::from(target);
        let mut best: Option<Attempt> = None;
        for s in &self.seeds {
            match self.descend(s, t, false) {
                Ok(_) => return Reason::JointLimit,
                Err(a) => {
                    if best
                        .as_ref()
                        .is_none_or(|b| a.pos_err.norm() < b.pos_err.norm())
                    {
                        best = Some(a);
                    }
                }
            }
        }
        let Some(b) = best else {
            return Reason::OutOfReach;
        };
        let stuck_x = self.chain.joints.iter().zip(&b.q).any(|(j, v)| {
            j.kind == JointKind::Prismatic
                && j.axis.x.abs() > 0.99
                && (*v <= j.lower + 1e-9 || *v >= j.upper - 1e-9)
        });
        if stuck_x && b.pos_err.x.abs() > 1e-3 {
            Reason::XTravel
        } else {
            Reason::OutOfReach
        }
    }
}

impl Oracle for Dls {
    fn name(&self) -> &'static str {
        "numeric"
    }

    fn chain(&self) -> &Chain {
        &self.chain
    }

    /// The timed call: every seed until one converges. On failure the reason is `out_of_reach`;
    /// the label stage asks [`Dls::diagnose`] for the finer reason outside the timing.
    fn solve(&self, target: [f64; 3]) -> Result<Vec<f64>, Reason> {
        if !target.iter().all(|v| v.is_finite()) {
            return Err(Reason::OutOfReach);
        }
        let t = Vector3::from(target);
        for s in &self.seeds {
            if let Ok(q) = self.descend(s, t, true)
                && self.clear(&q)
            {
                return Ok(q);
            }
        }
        Err(Reason::OutOfReach)
    }
}

#[cfg(test)]
mod tests {
    use super::super::analytic::Pprrr;
    use super::super::chain::tests::reference;
    use super::super::tip_error;
    use super::*;
    use crate::arm::Chain;

    /// A deterministic stream of uniform numbers (SplitMix64).
    fn uniform(state: &mut u64) -> f64 {
        *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = *state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }

    #[test]
    fn both_oracles_agree_on_ten_thousand_random_targets() {
        let analytic = Pprrr::new(reference()).unwrap();
        let numeric = Dls::new(reference(), &NumericConfig::default());
        let mut s = 42u64;
        let n = 10_000;
        let (mut agree, mut reach_a, mut reach_n, mut boundary) = (0, 0, 0, 0);
        let mut disagreements = Vec::new();
        for _ in 0..n {
            // A box around the workspace, wider than it on every side.
            let t = [
                -0.2 + 1.9 * uniform(&mut s),
                -0.5 + 1.8 * uniform(&mut s),
                0.4 + 1.7 * uniform(&mut s),
            ];
            let a = analytic.solve(t);
            let m = numeric.solve(t);
            for q in [a.as_ref(), m.as_ref()].into_iter().flatten() {
                assert!(analytic.chain().within_limits(q, 1e-9), "{t:?}: {q:?}");
                let (d, pitch) = tip_error(analytic.chain(), q, t);
                assert!(
                    d <= 1e-3 && pitch <= 1e-3,
                    "{t:?}: {q:?} misses by {d} m, {pitch} rad"
                );
            }
            reach_a += a.is_ok() as usize;
            reach_n += m.is_ok() as usize;
            if a.is_ok() == m.is_ok() {
                agree += 1;
            } else {
                if m.is_ok() {
                    // The numeric answer misses by up to 0.5 mm and 0.5 mrad of pitch, so at the
                    // envelope's edge it may succeed where the exact answer is no; then a point
                    // within 1 mm of the target must be exactly reachable.
                    let near = (0..27).any(|k| {
                        // ±0.55 mm per axis: the cube's corners are 0.95 mm away.
                        let d = [k % 3, (k / 3) % 3, k / 9].map(|i| (i as f64 - 1.0) * 5.5e-4);
                        analytic
                            .solve([t[0] + d[0], t[1] + d[1], t[2] + d[2]])
                            .is_ok()
                    });
                    assert!(
                        near,
                        "{t:?}: numeric reaches it, nothing within 1 mm is exact"
                    );
                    boundary += 1;
                }
                disagreements.push((t, a.err(), m.is_ok()));
            }
        }
        let share = agree as f64 / n as f64;
        eprintln!(
            "oracles agree on {agree}/{n} targets ({:.2} %); analytic reachable {reach_a}, \
             numeric {reach_n}; {boundary} disagreements are numeric solutions within its \
             tolerance of an exactly reachable point, {} analytic solutions the numeric search \
             missed; first disagreements: {:?}",
            100.0 * share,
            n - agree - boundary,
            &disagreements[..disagreements.len().min(5)]
        );
        // Both classes must be well represented for the comparison to mean anything.
        assert!(reach_a > n / 10 && reach_a < 9 * n / 10, "{reach_a}");
        assert!(share >= 0.99, "agreement {share}");
    }

    #[test]
    fn numeric_solves_an_arm_of_another_family() {
        // Five revolute joints (not PPRRR): targets made by forward kinematics from random q
        // with the gripper levelled are found again, within limits and on target.
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/arms/rrrrr.urdf");
        let chain = Chain::from_urdf_file(&path).unwrap();
        assert!(
            matches!(Pprrr::new(chain.clone()), Err(ArmError::NotPprrr { ref kinds, .. }) if kinds.len() == 5),
        );
        let numeric = Dls::new(chain.clone(), &NumericConfig::default());
        let axis_z = |q: &[f64]| crate::arm::chain::position_and_approach(&chain.fk(q)).1[2];
        let mut s = 5u64;
        let (mut tried, mut solved, mut draws) = (0, 0, 0);
        while tried < 40 && draws < 4000 {
            draws += 1;
            let mut q: Vec<f64> = chain
                .joints
                .iter()
                .map(|j| j.lower + (j.upper - j.lower) * uniform(&mut s))
                .collect();
            // The tool points along +z when the pitch joints cancel (q4 = −(q2 + q3)) and the
            // two joints about y cancel (q5 = −q1).
            q[3] = -(q[1] + q[2]);
            q[4] = -q[0];
            if !chain.within_limits(&q, 0.0) {
                continue;
            }
            if axis_z(&q) < 1.0 - 1e-9 {
                continue;
            }
            let (p, _) = crate::arm::chain::position_and_approach(&chain.fk(&q));
            tried += 1;
            if let Ok(sol) = numeric.solve(p) {
                let (d, pitch) = tip_error(&chain, &sol, p);
                assert!(chain.within_limits(&sol, 1e-9), "{sol:?}");
                assert!(d <= 1e-3 && pitch <= 1e-3, "{p:?}: {d} {pitch}");
                solved += 1;
            }
        }
        eprintln!("rrrrr: solved {solved}/{tried} horizontal-gripper targets ({draws} draws)");
        assert!(tried >= 20, "{tried} targets from {draws} draws");
        assert!(solved as f64 >= 0.9 * tried as f64, "{solved}/{tried}");
    }

    #[test]
    fn diagnosis_names_the_reason_on_clear_cases() {
        let numeric = Dls::new(reference(), &NumericConfig::default());
        assert!(numeric.solve([0.7, 0.45, 1.5]).is_ok());
        assert_eq!(numeric.solve([1.8, 0.45, 1.5]), Err(Reason::OutOfReach));
        assert_eq!(numeric.diagnose([1.8, 0.45, 1.5]), Reason::XTravel);
        assert_eq!(numeric.diagnose([0.7, 0.45, 2.2]), Reason::OutOfReach);
        assert_eq!(numeric.solve([f64::NAN, 0.0, 1.0]), Err(Reason::OutOfReach));
    }
}
