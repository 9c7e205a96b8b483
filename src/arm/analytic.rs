//! The exact oracle for the PPRRR arm family with a horizontal gripper (docs/design.md §5).
//!
//! The family: J1 prismatic along x (d1), J2 prismatic along z (d2), then three revolute joints
//! about x with links along the local z (L1, L2) and a tool of length g along z. With the gripper
//! held horizontal (θ3 + θ4 + θ5 ≡ 0) the tip is
//! `(sx + d1, sy − h, sz + d2 + r + g)`, `h = L1 sin θ3 + L2 sin(θ3+θ4)`,
//! `r = L1 cos θ3 + L2 cos(θ3+θ4)`, where (sx, sy, sz) is the shoulder at d1 = d2 = 0. So d1 is
//! fixed by x, h by y, and d2 is the one redundant degree of freedom: every d2 in its travel gives
//! r = z − sz − g − d2, and (r, h) is a planar two-link problem with limits on θ3, θ4 and
//! θ3 + θ4 (from θ5's limits).
//!
//! The 1-D solve over d2 is exact: for a fixed h the feasible set of r is a union of intervals
//! whose ends lie on the workspace's boundary arcs — circles where one constraint is active (θ4
//! at a limit or 0 / π: circles about the shoulder; θ3 at a limit: radius L2 about that elbow
//! position; θ3 + θ4 at a limit: radius L1 about the offset of link 2). The line h = const meets
//! them in at most 16 points; feasibility is constant between consecutive points, so one test per
//! piece decides it. Among feasible pieces the widest is taken and d2 is set at its middle (the
//! largest margin to the limits along the redundancy). The URDF is checked at load time to be of
//! this family, and its own forward kinematics is compared with the formula on sample q.

use super::chain::{ArmError, Chain, JointKind};
use super::{Oracle, Reason};

/// Limits tolerance (rad or m): a value this far outside a limit still counts as inside.
const TOL: f64 = 1e-12;

/// The analytic oracle.
#[derive(Debug, Clone)]
pub struct Pprrr {
    chain: Chain,
    shoulder: [f64; 3],
    l1: f64,
    l2: f64,
    g: f64,
    lim: [(f64, f64); 5],
    /// The smallest r (the wrist's offset in front of the shoulder) a solution may have:
    /// −∞ for the arm itself, the wrist clearance under `collision: margin`.
    r_min: f64,
}

fn near(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

/// `v + 2πk` for the k that puts it within `[lo, hi]` (any k), or `None`.
fn fit_angle(v: f64, lo: f64, hi: f64) -> Option<f64> {
    let tau = std::f64::consts::TAU;
    if !v.is_finite() {
        return None;
    }
    let a = lo + (v - lo).rem_euclid(tau); // in [lo, lo + 2π)
    [a - tau, a, a + tau]
        .into_iter()
        .find(|x| *x >= lo - TOL && *x <= hi + TOL)
}

impl Pprrr {
    /// Check that `chain` is of the family and take its dimensions, or say why not.
    pub fn new(chain: Chain) -> Result<Self, ArmError> {
        use JointKind::*;
        let kinds: Vec<JointKind> = chain.joints.iter().map(|j| j.kind).collect();
        if kinds != [Prismatic, Prismatic, Revolute, Revolute, Revolute] {
            return Err(ArmError::NotPprrr {
                robot: chain.name.clone(),
                kinds,
            });
        }
        let name = chain.name.clone();
        let not_family = |what: String| ArmError::NotPprrrFamily {
            robot: name.clone(),
            what,
        };
        for j in &chain.joints {
            if j.origin.rotation.angle() > 1e-9 {
                return Err(not_family(format!(
                    "joint `{}` has a rotated origin",
                    j.name
                )));
            }
        }
        if chain.tool.rotation.angle() > 1e-9 {
            return Err(not_family("the tool frame is rotated".into()));
        }
        let axis = |i: usize| chain.joints[i].axis.into_inner();
        let want = [
            nalgebra::Vector3::x(),
            nalgebra::Vector3::z(),
            nalgebra::Vector3::x(),
            nalgebra::Vector3::x(),
            nalgebra::Vector3::x(),
        ];
        for (i, w) in want.iter().enumerate() {
            if (axis(i) - w).norm() > 1e-9 {
                return Err(not_family(format!(
                    "joint `{}` moves along/about {:?}, expected {:?}",
                    chain.joints[i].name,
                    axis(i).as_slice(),
                    w.as_slice()
                )));
            }
        }
        let along_z = |v: nalgebra::Vector3<f64>, what: &str| {
            if near(v.x, 0.0) && near(v.y, 0.0) && v.z > 0.0 {
                Ok(v.z)
            } else {
                Err(not_family(format!(
                    "{what} must be an offset along +z, is {:?}",
                    v.as_slice()
                )))
            }
        };
        let l1 = along_z(chain.joints[3].origin.translation.vector, "link 1")?;
        let l2 = along_z(chain.joints[4].origin.translation.vector, "link 2")?;
        let g = along_z(chain.tool.translation.vector, "the gripper")?;
        let s = chain.joints[0].origin.translation.vector
            + chain.joints[1].origin.translation.vector
            + chain.joints[2].origin.translation.vector;
        let mut lim = [(0.0, 0.0); 5];
        for (l, j) in lim.iter_mut().zip(&chain.joints) {
            *l = (j.lower, j.upper);
        }
        let arm = Pprrr {
            chain,
            shoulder: [s.x, s.y, s.z],
            l1,
            l2,
            g,
            lim,
            r_min: f64::NEG_INFINITY,
        };
        // The formula must agree with the URDF's own kinematics everywhere; check a spread of q.
        for k in 0..32 {
            let q: Vec<f64> = arm
                .lim
                .iter()
                .enumerate()
                .map(|(i, (lo, hi))| lo + (hi - lo) * frac(k * 5 + i))
                .collect();
            let (p, _) = super::chain::position_and_approach(&arm.chain.fk(&q));
            let f = arm.tip(&q);
            if (0..3).any(|i| (p[i] - f[i]).abs() > 1e-9) {
                return Err(not_family(format!(
                    "its forward kinematics at q = {q:?} gives {p:?}, the family formula {f:?}"
                )));
            }
        }
        Ok(arm)
    }

    /// The same arm under the margins of `collision: margin` (docs/design.md §5): every joint range
    /// narrowed by the joint margin and, with `clearance`, the wrist at least the clearance in
    /// front of the shoulder. Both stay exact: the narrowed ranges are limits like the arm's
    /// own, and the wrist's offset is r, so the clearance only shortens the d2 interval.
    pub fn with_margins(
        &self,
        m: &crate::arm::margin::MarginConfig,
        clearance: bool,
    ) -> Result<Self, ArmError> {
        let narrowed = m.narrowed(&self.chain)?;
        let mut out = self.clone();
        for (l, j) in out.lim.iter_mut().zip(&narrowed.joints) {
            *l = (j.lower, j.upper);
        }
        if clearance {
            out.r_min = m.wrist_clearance_m;
        }
        Ok(out)
    }

    /// The tip by the family formula (any θ5).
    pub fn tip(&self, q: &[f64]) -> [f64; 3] {
        let [sx, sy, sz] = self.shoulder;
        let (s3, c3) = q[2].sin_cos();
        let (s34, c34) = (q[2] + q[3]).sin_cos();
        let (s5, c5) = (q[2] + q[3] + q[4]).sin_cos();
        [
            sx + q[0],
            sy - self.l1 * s3 - self.l2 * s34 - self.g * s5,
            sz + q[1] + self.l1 * c3 + self.l2 * c34 + self.g * c5,
        ]
    }

    /// (θ3, θ4, θ5) for the planar point (r, h) with the gripper horizontal, the elbow solution
    /// with the larger margin to the limits, or `None`.
    fn planar(&self, r: f64, h: f64) -> Option<[f64; 3]> {
        let (l1, l2) = (self.l1, self.l2);
        let c4 = (r * r + h * h - l1 * l1 - l2 * l2) / (2.0 * l1 * l2);
        if !(-1.0 - 1e-12..=1.0 + 1e-12).contains(&c4) {
            return None;
        }
        let t4a = c4.clamp(-1.0, 1.0).acos();
        let mut best: Option<([f64; 3], f64)> = None;
        for t4 in [t4a, -t4a] {
            let t3 = h.atan2(r) - (l2 * t4.sin()).atan2(l1 + l2 * t4.cos());
            let (Some(t3), Some(t4)) = (
                fit_angle(t3, self.lim[2].0, self.lim[2].1),
                fit_angle(t4, self.lim[3].0, self.lim[3].1),
            ) else {
                continue;
            };
            let Some(t5) = fit_angle(-(t3 + t4), self.lim[4].0, self.lim[4].1) else {
                continue;
            };
            let q = [t3, t4, t5];
            let margin = q
                .iter()
                .zip(&self.lim[2..])
                .map(|(v, (lo, hi))| (v - lo).min(hi - v))
                .fold(f64::INFINITY, f64::min);
            if best.is_none_or(|(_, m)| margin > m) {
                best = Some((q, margin));
            }
        }
        best.map(|(q, _)| q)
    }

    /// The r values in (lo, hi) where the line h = const crosses a boundary arc.
    fn breakpoints(&self, h: f64, lo: f64, hi: f64, out: &mut Vec<f64>) {
        let (l1, l2) = (self.l1, self.l2);
        let mut circle = |cr: f64, ch: f64, rad: f64| {
            let d = rad * rad - (h - ch) * (h - ch);
            if d >= 0.0 {
                let s = d.sqrt();
                for r in [cr - s, cr + s] {
                    if r > lo && r < hi {
                        out.push(r);
                    }
                }
            }
        };
        // θ4 at a limit, straight (0) or folded (π): circles about the shoulder.
        for t4 in [self.lim[3].0, self.lim[3].1, 0.0, std::f64::consts::PI] {
            let rad = (l1 * l1 + l2 * l2 + 2.0 * l1 * l2 * t4.cos())
                .max(0.0)
                .sqrt();
            circle(0.0, 0.0, rad);
        }
        // θ3 at a limit: link 2 sweeps about that elbow position.
        for t3 in [self.lim[2].0, self.lim[2].1] {
            circle(l1 * t3.cos(), l1 * t3.sin(), l2);
        }
        // θ3 + θ4 = −θ5 at a limit: link 1 sweeps with link 2 at a fixed direction.
        for t5 in [self.lim[4].0, self.lim[4].1] {
            circle(l2 * (-t5).cos(), l2 * (-t5).sin(), l1);
        }
    }
}

/// A fixed low-discrepancy fraction in [0, 1) for the load-time check.
fn frac(k: usize) -> f64 {
    ((k as f64 + 1.0) * 0.618_033_988_749_895).fract()
}

impl Oracle for Pprrr {
    fn name(&self) -> &'static str {
        "analytic"
    }

    fn chain(&self) -> &Chain {
        &self.chain
    }

    fn solve(&self, target: [f64; 3]) -> Result<Vec<f64>, Reason> {
        let [x, y, z] = target;
        if !(x.is_finite() && y.is_finite() && z.is_finite()) {
            return Err(Reason::OutOfReach);
        }
        let [sx, sy, sz] = self.shoulder;
        let (lo1, hi1) = self.lim[0];
        let d1 = x - sx;
        if d1 < lo1 - TOL || d1 > hi1 + TOL {
            return Err(Reason::XTravel);
        }
        let d1 = d1.clamp(lo1, hi1);
        let h = sy - y;
        let (lo2, hi2) = self.lim[1];
        // r = z − sz − g − d2 over the d2 travel.
        let r_lo = (z - sz - self.g - hi2).max(self.r_min);
        let r_hi = z - sz - self.g - lo2;
        if r_lo > r_hi + TOL {
            return Err(Reason::ArmClearance);
        }
        // Reach without revolute limits: (L1 − L2)² ≤ r² + h² ≤ (L1 + L2)².
        let (rmax, rmin) = (self.l1 + self.l2, (self.l1 - self.l2).abs());
        if h.abs() > rmax + TOL {
            return Err(Reason::OutOfReach);
        }
        let w = (rmax * rmax - h * h).max(0.0).sqrt();
        let w0 = (rmin * rmin - h * h).max(0.0).sqrt();
        let meets = |a: f64, b: f64| r_lo <= b + TOL && r_hi >= a - TOL;
        if !(meets(-w, -w0) || meets(w0, w)) {
            return Err(Reason::OutOfReach);
        }
        let mut pts = Vec::with_capacity(18);
        pts.push(r_lo);
        self.breakpoints(h, r_lo, r_hi, &mut pts);
        pts.push(r_hi);
        pts.sort_unstable_by(f64::total_cmp);
        let mut best: Option<(f64, f64)> = None; // (width, r)
        if pts.len() == 2 && (r_hi - r_lo) < TOL {
            // d2 has no travel: one r to test.
            if self.planar(r_lo, h).is_some() {
                best = Some((0.0, r_lo));
            }
        }
        for w in pts.windows(2) {
            let (a, b) = (w[0], w[1]);
            if b - a < TOL {
                continue;
            }
            let mid = 0.5 * (a + b);
            if self.planar(mid, h).is_some() && best.is_none_or(|(bw, _)| b - a > bw) {
                best = Some((b - a, mid));
            }
        }
        let Some((_, r)) = best else {
            return Err(Reason::JointLimit);
        };
        let d2 = (z - sz - self.g - r).clamp(lo2, hi2);
        let [t3, t4, t5] = self.planar(r, h).ok_or(Reason::JointLimit)?;
        Ok(vec![d1, d2, t3, t4, t5])
    }
}

#[cfg(test)]
mod tests {
    use super::super::chain::tests::reference;
    use super::*;

    #[test]
    fn reference_arm_is_of_the_family() {
        let a = Pprrr::new(reference()).unwrap();
        assert_eq!(a.shoulder, [0.0, 0.45, 0.35]);
        assert!(near(a.l1, 0.42) && near(a.l2, 0.38) && near(a.g, 0.22));
    }

    #[test]
    fn arms_outside_the_family_say_why() {
        let mut other = reference();
        other.joints[0].kind = JointKind::Revolute;
        let e = Pprrr::new(other).unwrap_err();
        assert!(matches!(e, ArmError::NotPprrr { .. }), "{e:?}");
        let name = reference().name;
        assert_eq!(
            e.to_string(),
            format!(
                "the analytic oracle needs a prismatic, prismatic, revolute, revolute, revolute \
                 chain; `{name}` has [Revolute, Prismatic, Revolute, Revolute, Revolute] (use \
                 `oracle: numeric` for other arms)"
            )
        );
        let mut tilted = reference();
        tilted.tool.rotation = nalgebra::UnitQuaternion::from_euler_angles(0.1, 0.0, 0.0);
        let e = Pprrr::new(tilted).unwrap_err();
        assert!(matches!(e, ArmError::NotPprrrFamily { .. }), "{e:?}");
        assert_eq!(
            e.to_string(),
            format!(
                "`{name}` is not of the PPRRR horizontal-gripper family: the tool frame is \
                 rotated (use `oracle: numeric` for other arms)"
            )
        );
    }

    #[test]
    fn reasons_follow_the_geometry() {
        let a = Pprrr::new(reference()).unwrap();
        // In front of the shoulder at mid height, mid travel: reachable, and exactly on target.
        let t = [0.7, 0.45, 1.5];
        let q = a.solve(t).unwrap();
        let (d, pitch) = super::super::tip_error(a.chain(), &q, t);
        assert!(d < 1e-9 && pitch < 1e-9, "{d} {pitch}");
        assert!(a.chain().within_limits(&q, 1e-12));
        assert_eq!(a.solve([-0.1, 0.45, 1.5]), Err(Reason::XTravel));
        assert_eq!(a.solve([1.6, 0.45, 1.5]), Err(Reason::XTravel));
        // Beyond d2 + L1 + L2 + g: too far.
        assert_eq!(a.solve([0.7, 0.45, 2.0]), Err(Reason::OutOfReach));
        // 1 m above the shoulder: longer than both links.
        assert_eq!(a.solve([0.7, -0.6, 1.2]), Err(Reason::OutOfReach));
        // 0.79 m above the shoulder and a little behind it (r ∈ [−0.6, −0.05] over the d2
        // travel): within L1 + L2 for r ≥ −0.126, but the elevation > 90° needs θ3 past 80°.
        assert_eq!(a.solve([0.7, 0.45 - 0.79, 0.52]), Err(Reason::JointLimit));
        assert_eq!(a.solve([f64::NAN, 0.0, 1.0]), Err(Reason::OutOfReach));
    }

    #[test]
    fn margins_narrow_the_solutions() {
        use crate::arm::margin::{MarginConfig, wrist_forward_m};
        let a = Pprrr::new(reference()).unwrap();
        let m = MarginConfig::default();
        let tight = a.with_margins(&m, true).unwrap();
        // d1 = 0.01 is inside the travel but within its 2 cm margin.
        assert!(a.solve([0.01, 0.45, 1.5]).is_ok());
        assert!(tight.solve([0.01, 0.45, 1.5]).is_err());
        // A target needing d2 at the end of its travel (r = L1 + L2 straight ahead).
        let far = [0.7, 0.45, 0.35 + 0.55 + 0.8 + 0.22 - 0.005];
        assert!(a.solve(far).is_ok());
        assert!(tight.solve(far).is_err());
        // Wherever the margins allow a q, it keeps them.
        let mut n = 0;
        for i in 0..40 {
            for k in 0..40 {
                let t = [0.75, -0.4 + 0.03 * i as f64, 0.9 + 0.03 * k as f64];
                if let Ok(q) = tight.solve(t) {
                    n += 1;
                    let (d, _) = super::super::tip_error(a.chain(), &q, t);
                    assert!(d < 1e-9, "{t:?}");
                    assert!(
                        m.narrowed(a.chain()).unwrap().within_limits(&q, 1e-9),
                        "{t:?}"
                    );
                    assert!(
                        wrist_forward_m(a.chain(), &q).unwrap() >= 0.1 - 1e-9,
                        "{t:?}"
                    );
                    assert!(a.solve(t).is_ok(), "{t:?}");
                }
            }
        }
        assert!(n > 400, "{n}");
        // High and close (r ≤ 0.05 over the d2 travel, h = 0.75): within the joint margins,
        // but the wrist would be under 0.1 m in front of the shoulder.
        let near = [0.7, 0.45 - 0.75, 0.35 + 0.22 + 0.05];
        assert!(a.with_margins(&m, false).unwrap().solve(near).is_ok());
        assert!(tight.solve(near).is_err());
    }
}
