//! The orchard scene: a trellised apple row seen by a Kinect v2 on a harvester (docs/design.md §3.3).
//!
//! # Model
//! * **Frames.** The world frame is the colour camera's optical frame at frame 0 of the session:
//!   x right (along the aisle), y down, z forward (toward the fruit wall). The platform moves
//!   along +x in stations: frame `k`'s colour camera sits at `(k · station_step_m, 0, 0)` plus a
//!   small seeded wobble (± [`Scene::wobble_m`] on each axis, orientation unchanged). The depth
//!   camera has the same orientation and its optical centre at colour + [`DEPTH_OFFSET_M`].
//! * **Cameras.** Ideal pinholes with the Kinect v2 intrinsics [`COLOR_INTRINSICS`] and
//!   [`DEPTH_INTRINSICS`] (pixel centres at integer coordinates, no distortion).
//! * **Front row.** A fruiting wall whose mean plane lies at z = 1.19–1.31 m (drawn per
//!   session), leaning slightly (z changes with y), undulating along x and drifting ±0.14–0.24 m
//!   over 4–8 m of row: the platform's distance to the wall varies along and between sessions,
//!   so part of the wall lies beyond the arm's reach toward the wall (d2), and the wider view of a
//!   farther wall reaches past the aisle axis's travel (d1), as the paper's Fig. 3 shows. Tall spindle trees every
//!   0.8–1.0 m: a trunk (vertical cylinder, r 4–6 cm, from the ground up) continued by a thinner
//!   leader, roughly horizontal branches (r 1–2 cm, tips ±0.2 m in z about the wall), leaves as
//!   oriented elliptic discs (5–10 cm long, normals biased toward the camera, dark to light
//!   green, a few yellowish) clustered along branches and the leader (a little behind them) and
//!   scattered through the canopy (mostly behind the fruiting face), and apples as spheres
//!   (r 35–45 mm, red to blush-yellow with a per-apple blush) hanging below the branches as a
//!   thinned crop: singles, a touching pair one time in four, 12 cm between clusters. The canopy
//!   (up to 2.0–2.45 m above the ground) is taller than the arm's vertical reach. Trellis posts
//!   (r 5 cm) every 8–10 m carry 2–3 horizontal wires (r 2 mm).
//! * **Next row.** A second wall at z = 4.7–5.2 m (rows 3.5–4.35 m apart; beyond the depth range) with its own trees, leaves and apples (coarser
//!   leaves: it is only ever seen small). Its apples are real apples of the ground truth.
//! * **Ground and sky.** The ground is the plane y = 1.0–1.2 m (grass/soil texture); the sky is
//!   what no ray hits above it.
//! * **Light.** Per session: sun elevation 20–70°, any azimuth, strength 0.3 (overcast) … 1.0
//!   (full sun), an ambient term, and an exposure offset of ±0.3 EV. A smooth seeded shade field
//!   over the wall (times a fall-off into the canopy away from the sun) gives each primitive a
//!   sun visibility in [0, 1].
//!
//! Everything is drawn from a splitmix64 hash of (seed, session, object kind, object index), so
//! a scene is a pure function of its arguments and every object is stable within its session.

mod builder;
mod draw;

pub use builder::session_scene;
use draw::{Draw, K_WOBBLE};

use crate::geometry::Intrinsics;
pub use draw::{hash_words, splitmix64, unit_from_hash};

/// Colour image width (px).
pub const COLOR_WIDTH: u32 = 1920;
/// Colour image height (px).
pub const COLOR_HEIGHT: u32 = 1080;
/// Colour focal length, x (px).
pub const COLOR_FX: f64 = 1081.37;
/// Colour focal length, y (px).
pub const COLOR_FY: f64 = 1081.37;
/// Colour principal point, x (px).
pub const COLOR_CX: f64 = 959.5;
/// Colour principal point, y (px).
pub const COLOR_CY: f64 = 539.5;
/// Depth image width (px).
pub const DEPTH_WIDTH: u32 = 512;
/// Depth image height (px).
pub const DEPTH_HEIGHT: u32 = 424;
/// Depth focal length, x (px).
pub const DEPTH_FX: f64 = 365.5;
/// Depth focal length, y (px).
pub const DEPTH_FY: f64 = 365.5;
/// Depth principal point, x (px).
pub const DEPTH_CX: f64 = 257.0;
/// Depth principal point, y (px).
pub const DEPTH_CY: f64 = 205.0;
/// Depth optical centre relative to the colour optical centre (m, same orientation).
pub const DEPTH_OFFSET_M: [f64; 3] = [-0.052, 0.0, 0.0];
/// Default distance between consecutive stations (m).
pub const DEFAULT_STATION_STEP_M: f64 = 0.10;
/// Longest row [`session_scene`] plants (m); memory grows by about 0.25 MB per metre.
pub const MAX_ROW_LENGTH_M: f64 = 400.0;
/// Nearest valid depth (m).
pub const DEPTH_MIN_M: f64 = 0.5;
/// Farthest valid depth (m).
pub const DEPTH_MAX_M: f64 = 4.5;

/// Kinect v2 colour camera.
pub const COLOR_INTRINSICS: Intrinsics = Intrinsics {
    width: COLOR_WIDTH,
    height: COLOR_HEIGHT,
    fx: COLOR_FX,
    fy: COLOR_FY,
    cx: COLOR_CX,
    cy: COLOR_CY,
};

/// Kinect v2 depth camera.
pub const DEPTH_INTRINSICS: Intrinsics = Intrinsics {
    width: DEPTH_WIDTH,
    height: DEPTH_HEIGHT,
    fx: DEPTH_FX,
    fy: DEPTH_FY,
    cx: DEPTH_CX,
    cy: DEPTH_CY,
};

/// Depth noise standard deviation at depth `z_m` (m): 1.5 mm + 1.5 mm·z².
pub fn depth_sigma_m(z_m: f64) -> f64 {
    0.0015 + 0.0015 * z_m * z_m
}

// ---------------------------------------------------------------------------------------------
// Small vector helpers.

pub(crate) type V3 = [f64; 3];

pub(crate) fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
pub(crate) fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub(crate) fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
pub(crate) fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub(crate) fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
pub(crate) fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}
pub(crate) fn normalize(a: V3) -> V3 {
    let n = norm(a);
    if n > 1e-12 && n.is_finite() {
        scale(a, 1.0 / n)
    } else {
        [0.0, 0.0, -1.0]
    }
}

/// sRGB 8-bit value → linear reflectance.
pub(crate) fn srgb(c: [f64; 3]) -> [f32; 3] {
    let f = |v: f64| ((v / 255.0).clamp(0.0, 1.0)).powf(2.2) as f32;
    [f(c[0]), f(c[1]), f(c[2])]
}

// ---------------------------------------------------------------------------------------------
// Scene types.

/// Session lighting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Light {
    /// Unit vector toward the sun (world = camera axes: x right, y down, z forward).
    pub sun_dir: [f64; 3],
    /// Sun elevation above the horizon (degrees, 20–70).
    pub sun_elevation_deg: f64,
    /// Sun azimuth (degrees; 0 = behind the camera, lighting the wall's face; 180 = behind
    /// the wall).
    pub sun_azimuth_deg: f64,
    /// Direct light strength: 0.3 overcast … 1.0 full sun.
    pub sun_strength: f64,
    /// Ambient (sky) light strength.
    pub ambient: f64,
    /// Exposure offset (EV, ±0.3).
    pub exposure_ev: f64,
}

/// What a cylinder is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CylinderKind {
    /// Trunk or leader of a tree.
    Trunk,
    /// A branch.
    Branch,
    /// A trellis post.
    Post,
    /// A trellis wire.
    Wire,
}

/// A finite open cylinder (no caps).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cylinder {
    /// Axis start (world, m).
    pub p0: [f64; 3],
    /// Axis end (world, m).
    pub p1: [f64; 3],
    /// Radius (m).
    pub radius: f64,
    /// What it is.
    pub kind: CylinderKind,
    /// Linear albedo.
    pub albedo: [f32; 3],
    /// Sun visibility in [0, 1].
    pub sun_vis: f32,
    /// Belongs to the next row.
    pub next_row: bool,
}

/// A leaf: a flat elliptic disc.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leaf {
    /// Centre (world, m).
    pub centre: [f64; 3],
    /// Unit normal (either face; shading uses the face toward the viewer).
    pub normal: [f64; 3],
    /// Unit long axis (in the leaf plane).
    pub axis_u: [f64; 3],
    /// Unit short axis (in the leaf plane, `normal × axis_u`).
    pub axis_v: [f64; 3],
    /// Half length along `axis_u` (m).
    pub half_length: f64,
    /// Half width along `axis_v` (m).
    pub half_width: f64,
    /// Linear albedo.
    pub albedo: [f32; 3],
    /// Sun visibility in [0, 1].
    pub sun_vis: f32,
    /// Belongs to the next row.
    pub next_row: bool,
}

/// An apple: a sphere with a base colour and a blush.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Apple {
    /// Stable id within the session (a hash of seed, session, row, tree and index).
    pub id: u64,
    /// Centre (world, m).
    pub centre: [f64; 3],
    /// Radius (m).
    pub radius: f64,
    /// Linear base colour.
    pub base: [f32; 3],
    /// Linear blush colour.
    pub blush: [f32; 3],
    /// Unit direction of the blush's centre on the skin.
    pub blush_dir: [f64; 3],
    /// Blush coverage in [0, 1].
    pub blush_amount: f32,
    /// Sun visibility in [0, 1].
    pub sun_vis: f32,
    /// Belongs to the next row (never reachable).
    pub next_row: bool,
}

/// One session's orchard row, light and camera path.
#[derive(Debug, Clone)]
pub struct Scene {
    /// Seed of the run.
    pub seed: u64,
    /// Session number.
    pub session: u32,
    /// Length of the planted row (m), starting at x = 0.
    pub row_length_m: f64,
    /// Platform advance per frame (m).
    pub station_step_m: f64,
    /// Amplitude of the seeded camera wobble per axis (m); 0 disables it.
    pub wobble_m: f64,
    /// Mean z of the front wall plane (m).
    pub wall_z_m: f64,
    /// Amplitude of the front wall's drift along the row (m): its plane lies within
    /// `wall_z_m ± (wall_drift_m + undulation + lean)`.
    pub wall_drift_m: f64,
    /// Mean z of the next row's wall plane (m).
    pub next_row_z_m: f64,
    /// The ground plane is y = `ground_y_m` (m).
    pub ground_y_m: f64,
    /// Session light.
    pub light: Light,
    /// Leaves, sorted by centre x.
    pub leaves: Vec<Leaf>,
    /// Apples, sorted by centre x.
    pub apples: Vec<Apple>,
    /// Trunks, branches, posts and wires, sorted by axis midpoint x.
    pub cylinders: Vec<Cylinder>,
    /// Max |x − centre x| over each list's objects (m): leaves, apples, cylinders.
    pub(crate) half_extent_x: [f64; 3],
    /// 256×256 tileable ground texture in [0, 1] at 4 cm per texel.
    pub(crate) ground_tex: Vec<f32>,
}

/// Side of the ground texture (texels).
pub(crate) const GROUND_TEX: usize = 256;
/// Ground texel size (m).
pub(crate) const GROUND_TEXEL_M: f64 = 0.04;

impl Scene {
    /// Colour camera position (world, m) at `frame`.
    pub fn camera_position(&self, frame: u32) -> [f64; 3] {
        let x = f64::from(frame) * self.station_step_m;
        if self.wobble_m <= 0.0 || !self.wobble_m.is_finite() {
            return [x, 0.0, 0.0];
        }
        let mut d = Draw::new(&[
            self.seed,
            u64::from(self.session),
            K_WOBBLE,
            u64::from(frame),
        ]);
        let w = self.wobble_m.min(0.05);
        [x + d.range(-w, w), d.range(-w, w), d.range(-w, w)]
    }

    /// Depth camera position (world, m) at `frame`.
    pub fn depth_camera_position(&self, frame: u32) -> [f64; 3] {
        add(self.camera_position(frame), DEPTH_OFFSET_M)
    }

    /// Number of frames whose station lies on the planted row.
    pub fn frames_on_row(&self) -> u32 {
        let n = (self.row_length_m / self.station_step_m).floor();
        if n.is_finite() && n >= 0.0 {
            (n as u64).min(u64::from(u32::MAX)) as u32 + 1
        } else {
            1
        }
    }

    /// Index range of a list sorted by x whose objects may overlap [x0, x1].
    pub(crate) fn x_range<T>(
        list: &[T],
        key: impl Fn(&T) -> f64,
        ext: f64,
        x0: f64,
        x1: f64,
    ) -> std::ops::Range<usize> {
        let lo = list.partition_point(|o| key(o) < x0 - ext);
        let hi = list.partition_point(|o| key(o) <= x1 + ext);
        lo..hi.max(lo)
    }
}
