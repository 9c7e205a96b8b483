//! Camera geometry: pinhole intrinsics, rigid transforms and the calibration of a session.
//!
//! Conventions (docs/design.md §4): camera frames are optical frames (x right, y down, z forward);
//! a transform `a_from_b` maps points of frame `b` into frame `a`: `p_a = R·p_b + t`. Lens
//! distortion is not modelled (the Kinect v2 bridge publishes rectified images; the simulator's
//! cameras are ideal pinholes).

pub mod depth;

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};

/// Pinhole intrinsics from a CameraInfo (or a calibration file).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Focal length x (px).
    pub fx: f64,
    /// Focal length y (px).
    pub fy: f64,
    /// Principal point x (px).
    pub cx: f64,
    /// Principal point y (px).
    pub cy: f64,
}

impl Intrinsics {
    /// The camera-frame point at pixel `(u, v)` and depth `z` (metres):
    /// X = (u − cx)·Z/fx, Y = (v − cy)·Z/fy (paper).
    pub fn back_project(&self, u: f64, v: f64, z: f64) -> [f64; 3] {
        [(u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z]
    }

    /// The pixel a camera-frame point projects to, or `None` behind the camera.
    pub fn project(&self, p: [f64; 3]) -> Option<(f64, f64)> {
        (p[2] > 1e-9).then(|| {
            (
                self.fx * p[0] / p[2] + self.cx,
                self.fy * p[1] / p[2] + self.cy,
            )
        })
    }

    /// Whether every value is finite and the focal lengths are positive.
    pub fn is_valid(&self) -> bool {
        [self.fx, self.fy, self.cx, self.cy]
            .iter()
            .all(|v| v.is_finite())
            && self.fx > 0.0
            && self.fy > 0.0
            && self.width > 0
            && self.height > 0
    }

    /// Whether pixel `(u, v)` lies in the image, `[0, width − 1] × [0, height − 1]` (pixel
    /// centres at integer coordinates).
    pub fn contains(&self, u: f64, v: f64) -> bool {
        u >= 0.0
            && u <= f64::from(self.width) - 1.0
            && v >= 0.0
            && v <= f64::from(self.height) - 1.0
    }
}

/// A rigid transform `p_a = R·p_b + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose(pub Isometry3<f64>);

impl Pose {
    /// The identity.
    pub fn identity() -> Self {
        Pose(Isometry3::identity())
    }

    /// From a translation (m) and a quaternion (x, y, z, w; normalised here). `None` when the
    /// values are not finite or the quaternion is zero.
    pub fn from_tq(t: [f64; 3], q: [f64; 4]) -> Option<Self> {
        if !t.iter().chain(q.iter()).all(|v| v.is_finite()) {
            return None;
        }
        let quat = Quaternion::new(q[3], q[0], q[1], q[2]);
        if quat.norm() < 1e-12 {
            return None;
        }
        Some(Pose(Isometry3::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            UnitQuaternion::from_quaternion(quat),
        )))
    }

    /// From a translation only (R = I).
    pub fn from_translation(t: [f64; 3]) -> Self {
        Pose(Isometry3::translation(t[0], t[1], t[2]))
    }

    /// Map a point.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let q = self.0 * Point3::new(p[0], p[1], p[2]);
        [q.x, q.y, q.z]
    }

    /// The inverse transform (`b_from_a`).
    pub fn inverse(&self) -> Self {
        Pose(self.0.inverse())
    }

    /// The translation.
    pub fn translation(&self) -> [f64; 3] {
        let t: Vector3<f64> = self.0.translation.vector;
        [t.x, t.y, t.z]
    }
}

/// What a session's recording says about its cameras.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SessionCalib {
    /// Colour camera intrinsics (CameraInfo), when recorded.
    pub rgb: Option<Intrinsics>,
    /// Depth camera intrinsics, when recorded.
    pub depth: Option<Intrinsics>,
    /// `arm_base` ← colour optical frame, from /tf_static, when recorded.
    pub arm_from_rgb: Option<Pose>,
    /// Colour optical ← depth optical frame, from /tf_static, when recorded.
    pub rgb_from_depth: Option<Pose>,
}

#[cfg(test)]
mod tests {
    use super::*;

    const K: Intrinsics = Intrinsics {
        width: 1920,
        height: 1080,
        fx: 1081.37,
        fy: 1081.37,
        cx: 959.5,
        cy: 539.5,
    };

    #[test]
    fn back_projection_inverts_projection() {
        let p = K.back_project(1200.0, 300.0, 1.25);
        let (u, v) = K.project(p).unwrap();
        assert!((u - 1200.0).abs() < 1e-9 && (v - 300.0).abs() < 1e-9);
        assert_eq!(K.back_project(959.5, 539.5, 2.0), [0.0, 0.0, 2.0]);
        assert!(K.project([0.0, 0.0, -1.0]).is_none());
    }

    #[test]
    fn contains_spans_the_pixel_centres() {
        assert!(K.contains(0.0, 0.0) && K.contains(1919.0, 1079.0));
        assert!(!K.contains(-0.01, 500.0) && !K.contains(1919.01, 500.0));
        assert!(!K.contains(500.0, 1079.5) && !K.contains(f64::NAN, 500.0));
    }

    #[test]
    fn poses_map_and_invert() {
        // 90° about z: x → y.
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let p = Pose::from_tq([1.0, 2.0, 3.0], [0.0, 0.0, s, s]).unwrap();
        let q = p.apply([1.0, 0.0, 0.0]);
        assert!(
            (q[0] - 1.0).abs() < 1e-12 && (q[1] - 3.0).abs() < 1e-12 && (q[2] - 3.0).abs() < 1e-12
        );
        let back = p.inverse().apply(q);
        assert!((back[0] - 1.0).abs() < 1e-12 && back[1].abs() < 1e-12 && back[2].abs() < 1e-12);
        assert!(Pose::from_tq([0.0; 3], [0.0; 4]).is_none());
        assert!(Pose::from_tq([f64::NAN, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]).is_none());
        assert_eq!(
            Pose::from_translation([0.76, 0.44, 0.485]).apply([0.0; 3]),
            [0.76, 0.44, 0.485]
        );
    }
}
