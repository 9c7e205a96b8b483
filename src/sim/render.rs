//! Rendering a [`Scene`] as a Kinect v2 would see it: 1080p colour, 512×424 depth, ground truth.
//!
//! # Model
//! * **Visibility** is rasterised, not ray traced against everything: the primitives whose x
//!   range meets the view are gathered from the x-sorted scene lists; each one's silhouette is
//!   an exact conic in the image (sphere → cone, elliptic disc → ellipse, cylinder → strip), so
//!   every pixel row is filled over the span where the conic's quadratic form is ≤ 0, clipped to
//!   the projected bounding box. For each pixel of the span the pixel's ray is intersected with
//!   that one primitive and the nearest hit is kept in an inverse-depth buffer plus id buffer.
//!   Ground (plane y = ground) and sky are analytic and fill what no primitive covers.
//! * **Colour** (1920×1080, colour camera) is shaded once per pixel from (primitive, hit point,
//!   normal): Lambert sun × per-primitive sun visibility (the scene's shade field) + a hemispheric
//!   ambient term; leaves are two-toned about the midrib and transmit light when backlit; apples
//!   have a per-apple blush, streaks, a stem cavity and a Blinn–Phong highlight. Then exposure
//!   (per session, auto-exposed on the canopy), cos⁴-like vignetting, gamma 1/2.2 and sensor
//!   noise (≈ Gaussian, σ ≈ 1.6 DN in highlights to ≈ 4 DN in the deepest shade).
//! * **Depth** (512×424 u16 mm, depth camera at colour + [`DEPTH_OFFSET_M`]) is rasterised
//!   separately from its own viewpoint, so parallax and field of view differ from colour as on
//!   a real Kinect. Noise σ(z) = 1.5 mm + 1.5 mm·z²; valid 0.5–4.5 m, else 0; sky 0; flying
//!   pixels (6 % of the pixels next to a > 5 cm discontinuity take a value between foreground
//!   and background); dropouts with probability 0.5 % (overcast) … 6 % (full sun), scaled up on
//!   bright sunlit surfaces and raised steeply at grazing angles.
//! * **Ground truth**: every apple in front of the colour camera whose centre projects into the
//!   colour image or of which any pixel is visible (apples cut by the image edge count), with its visible fraction (visible / full silhouette pixels in the
//!   colour image), the full silhouette's tight analytic box and the visible pixels' box.
//!   Pixel coordinates follow the pinhole model (pixel centres at integers); boxes are clipped
//!   to `[0, W−1] × [0, H−1]`.
//!
//! Every random draw is seeded from (seed, session, frame, pixel row or object index) with a
//! splitmix64 hash, and rendering is single-threaded, so a frame is a pure function of
//! (scene, frame) whatever the caller's thread count.

use std::cell::RefCell;
use std::sync::OnceLock;

use super::scene::{
    self, COLOR_INTRINSICS, CylinderKind, DEPTH_INTRINSICS, DEPTH_MAX_M, DEPTH_MIN_M,
    DEPTH_OFFSET_M, GROUND_TEX, GROUND_TEXEL_M, Intrinsics, Scene, V3, add, dot, hash_words, norm,
    normalize, scale, sub,
};

/// An 8-bit RGB image, row-major, 3 bytes per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rgb8 {
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
    /// `width · height · 3` bytes, R G B.
    pub data: Vec<u8>,
}

/// Ground truth of one apple in one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct GtApple {
    /// Stable id of the apple within its session.
    pub id: u64,
    /// Centre in the colour camera frame (m).
    pub centre_cam: [f64; 3],
    /// Radius (m).
    pub radius_m: f64,
    /// Visible silhouette pixels / full silhouette pixels in the colour image, in [0, 1].
    pub visible_fraction: f64,
    /// Tight box (x0, y0, x1, y1) of the full silhouette in colour pixels, clipped to the image;
    /// contains the centre's projection.
    pub bbox: [f64; 4],
    /// Tight box of the visible pixels (pixel centres ± 0.5, clipped); `None` when not visible.
    pub visible_bbox: Option<[f64; 4]>,
    /// The apple belongs to the next row (never reachable).
    pub next_row: bool,
}

/// One rendered frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Colour image, 1920×1080.
    pub rgb: Rgb8,
    /// Depth image, 512×424 row-major, millimetres, 0 = invalid.
    pub depth_mm: Vec<u16>,
    /// Ground truth of the apples in the colour image.
    pub apples: Vec<GtApple>,
    /// Colour camera x in the world frame (m).
    pub camera_x_m: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Leaf,
    Apple,
    Cyl,
}

#[derive(Debug, Clone, Copy)]
struct Ref {
    kind: Kind,
    idx: u32,
}

/// A camera: intrinsics and optical centre (world).
#[derive(Debug, Clone, Copy)]
struct Cam {
    k: Intrinsics,
    pos: V3,
}

impl Cam {
    fn w(&self) -> usize {
        self.k.width as usize
    }
    fn h(&self) -> usize {
        self.k.height as usize
    }
    /// Normalised ray (z = 1) of pixel column `i`.
    fn x_of(&self, i: usize) -> f64 {
        (i as f64 - self.k.cx) / self.k.fx
    }
    fn y_of(&self, j: usize) -> f64 {
        (j as f64 - self.k.cy) / self.k.fy
    }
}

/// `x.floor()` without a libm call (baseline x86-64 has no rounding instruction); saturates.
#[inline(always)]
fn ffloor(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x { t - 1.0 } else { t }
}

/// `x.ceil()` without a libm call; saturates.
#[inline(always)]
fn fceil(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t < x { t + 1.0 } else { t }
}

/// `x.floor()` for f32 without a libm call; saturates.
#[inline(always)]
fn ffloor32(x: f32) -> f32 {
    let t = x as i32 as f32;
    if t > x { t - 1.0 } else { t }
}

/// The colour camera at half resolution (960×540, same field of view): visibility and shading
/// run at this size and the result is upsampled bilinearly (a soft, Kinect-like image) before
/// vignetting and noise are applied at full resolution.
const COLOR_HALF: Intrinsics = Intrinsics {
    width: COLOR_INTRINSICS.width / 2,
    height: COLOR_INTRINSICS.height / 2,
    fx: COLOR_INTRINSICS.fx / 2.0,
    fy: COLOR_INTRINSICS.fy / 2.0,
    cx: (COLOR_INTRINSICS.cx + 0.5) / 2.0 - 0.5,
    cy: (COLOR_INTRINSICS.cy + 0.5) / 2.0 - 0.5,
};

/// Distance of the plane standing in for the rows beyond the next one (m; out of depth range).
const FAR_ROW_Z_M: f64 = 6.8;

/// Nearest depth at which primitives are rasterised (m).
const NEAR_M: f64 = 0.05;

/// Pixel bounding box `[i0, i1] × [j0, j1]` (inclusive) of an axis-aligned box relative to the
/// camera, or `None` when it is off-image or crosses the near plane.
fn bbox_of(cam: &Cam, lo: V3, hi: V3) -> Option<[usize; 4]> {
    if lo[2] <= NEAR_M || !lo.iter().chain(hi.iter()).all(|v| v.is_finite()) {
        return None;
    }
    let (mut u0, mut u1, mut v0, mut v1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &z in &[lo[2], hi[2]] {
        for &x in &[lo[0], hi[0]] {
            let u = cam.k.fx * x / z + cam.k.cx;
            u0 = u0.min(u);
            u1 = u1.max(u);
        }
        for &y in &[lo[1], hi[1]] {
            let v = cam.k.fy * y / z + cam.k.cy;
            v0 = v0.min(v);
            v1 = v1.max(v);
        }
    }
    let (w, h) = (cam.w() as f64, cam.h() as f64);
    if u1 < 0.0 || v1 < 0.0 || u0 > w - 1.0 || v0 > h - 1.0 {
        return None;
    }
    let i0 = u0.floor().max(0.0) as usize;
    let i1 = u1.ceil().min(w - 1.0) as usize;
    let j0 = v0.floor().max(0.0) as usize;
    let j1 = v1.ceil().min(h - 1.0) as usize;
    Some([i0, i1, j0, j1])
}

/// Symmetric 3×3 quadratic form: a ray d = (x, y, 1) is inside where dᵀ M d ≤ 0.
type Quad = [[f64; 3]; 3];

fn outer(a: V3, b: V3, s: f64) -> Quad {
    let mut m = [[0.0; 3]; 3];
    for (r, row) in m.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = s * a[r] * b[c];
        }
    }
    m
}

fn qadd(a: Quad, b: Quad) -> Quad {
    let mut m = a;
    for r in 0..3 {
        for c in 0..3 {
            m[r][c] += b[r][c];
        }
    }
    m
}

/// Calls `f(j, y, i_lo, i_hi)` for every pixel run of rows `j0..=j1` where the quadratic form
/// is ≤ 0, clipped to columns `i0..=i1`.
#[inline(always)]
fn for_spans(cam: &Cam, m: &Quad, bb: [usize; 4], mut f: impl FnMut(usize, f64, usize, usize)) {
    let [i0, i1, j0, j1] = bb;
    let sc = m
        .iter()
        .flat_map(|r| r.iter())
        .fold(0.0f64, |a, v| a.max(v.abs()));
    if sc == 0.0 || !sc.is_finite() {
        return;
    }
    let eps = sc * 1e-12;
    let (fx, cx) = (cam.k.fx, cam.k.cx);
    let lo = (i0 as f64 - cx) / fx;
    let hi = (i1 as f64 - cx) / fx;
    let a = m[0][0];
    for j in j0..=j1 {
        let y = cam.y_of(j);
        let b = 2.0 * (m[0][1] * y + m[0][2]);
        let c = m[1][1] * y * y + 2.0 * m[1][2] * y + m[2][2];
        let mut runs = [(1.0, 0.0); 2];
        if a.abs() <= eps {
            if b.abs() <= eps {
                if c <= 0.0 {
                    runs[0] = (lo, hi);
                }
            } else {
                let r = -c / b;
                runs[0] = if b > 0.0 {
                    (lo, hi.min(r))
                } else {
                    (lo.max(r), hi)
                };
            }
        } else {
            let disc = b * b - 4.0 * a * c;
            if a > 0.0 {
                if disc >= 0.0 {
                    let s = disc.sqrt();
                    let ia = 0.5 / a;
                    runs[0] = (lo.max((-b - s) * ia), hi.min((-b + s) * ia));
                }
            } else if disc < 0.0 {
                runs[0] = (lo, hi);
            } else {
                let s = disc.sqrt();
                let (r1, r2) = ((-b - s) / (2.0 * a), (-b + s) / (2.0 * a));
                runs[0] = (lo, hi.min(r1.min(r2)));
                runs[1] = (lo.max(r1.max(r2)), hi);
            }
        }
        for &(x0, x1) in &runs {
            // Also skips NaN bounds.
            if x0
                .partial_cmp(&x1)
                .is_none_or(|o| o == std::cmp::Ordering::Greater)
            {
                continue;
            }
            let a0 = fceil(cx + fx * x0).max(i0 as f64);
            let a1 = ffloor(cx + fx * x1).min(i1 as f64);
            if a0 <= a1 {
                f(j, y, a0 as usize, a1 as usize);
            }
        }
    }
}

/// Rasterises `refs` (ids `k + 1`) into an inverse-depth and id buffer. When `full` is given,
/// adds each apple's full silhouette pixel count to `full[k]`.
fn raster(
    scene: &Scene,
    cam: &Cam,
    refs: &[Ref],
    wbuf: &mut [f32],
    idbuf: &mut [u32],
    mut full: Option<&mut [u32]>,
) {
    let w = cam.w();
    for (k, r) in refs.iter().enumerate() {
        let id = k as u32 + 1;
        match r.kind {
            Kind::Leaf => {
                let l = &scene.leaves[r.idx as usize];
                let c = sub(l.centre, cam.pos);
                let (u, v, n) = (l.axis_u, l.axis_v, l.normal);
                let (a, b) = (l.half_length, l.half_width);
                let ext = [0, 1, 2].map(|i| ((a * u[i]).powi(2) + (b * v[i]).powi(2)).sqrt());
                let Some(bb) = bbox_of(cam, sub(c, ext), add(c, ext)) else {
                    continue;
                };
                let nc = dot(n, c);
                if nc.abs() < 1e-9 {
                    continue;
                }
                let l1 = sub(scale(u, nc), scale(n, dot(c, u)));
                let l2 = sub(scale(v, nc), scale(n, dot(c, v)));
                let m = qadd(
                    qadd(outer(l1, l1, 1.0 / (a * a)), outer(l2, l2, 1.0 / (b * b))),
                    outer(n, n, -1.0),
                );
                let (wx, wy, wz) = (n[0] / nc, n[1] / nc, n[2] / nc);
                let dw = (wx / cam.k.fx) as f32;
                for_spans(cam, &m, bb, |j, y, i_lo, i_hi| {
                    let mut wv = (wx * cam.x_of(i_lo) + wy * y + wz) as f32;
                    let row = j * w;
                    let ws = &mut wbuf[row + i_lo..=row + i_hi];
                    let ids = &mut idbuf[row + i_lo..=row + i_hi];
                    for (wp, ip) in ws.iter_mut().zip(ids.iter_mut()) {
                        // The buffer starts at 0 and only holds positive values.
                        if wv > *wp {
                            *wp = wv;
                            *ip = id;
                        }
                        wv += dw;
                    }
                });
            }
            Kind::Apple => {
                let ap = &scene.apples[r.idx as usize];
                let c = sub(ap.centre, cam.pos);
                let rr = ap.radius;
                let e = [rr; 3];
                let Some(bb) = bbox_of(cam, sub(c, e), add(c, e)) else {
                    continue;
                };
                let k2 = dot(c, c) - rr * rr;
                if k2 <= 0.0 {
                    continue;
                }
                let m = qadd(
                    [[k2, 0.0, 0.0], [0.0, k2, 0.0], [0.0, 0.0, k2]],
                    outer(c, c, -1.0),
                );
                let mut count = 0u32;
                for_spans(cam, &m, bb, |j, y, i_lo, i_hi| {
                    count += (i_hi - i_lo + 1) as u32;
                    let row = j * w;
                    let dx = 1.0 / cam.k.fx;
                    let mut x = cam.x_of(i_lo);
                    let (by, yy) = (y * c[1] + c[2], y * y + 1.0);
                    let ws = &mut wbuf[row + i_lo..=row + i_hi];
                    let ids = &mut idbuf[row + i_lo..=row + i_hi];
                    for (wp, ip) in ws.iter_mut().zip(ids.iter_mut()) {
                        let bd = x * c[0] + by;
                        let dd = x * x + yy;
                        x += dx;
                        let disc = (bd * bd - dd * k2).max(0.0);
                        // t = den / dd; keep when 1/t > w, i.e. dd > w · den.
                        let den = bd - disc.sqrt();
                        if den > NEAR_M * dd && dd > f64::from(*wp) * den {
                            *wp = (dd / den) as f32;
                            *ip = id;
                        }
                    }
                });
                if let Some(f) = full.as_deref_mut() {
                    f[k] += count;
                }
            }
            Kind::Cyl => {
                let cy = &scene.cylinders[r.idx as usize];
                let p0 = sub(cy.p0, cam.pos);
                let p1 = sub(cy.p1, cam.pos);
                let axis = sub(p1, p0);
                let len = norm(axis);
                if len < 1e-6 {
                    continue;
                }
                let ax = scale(axis, 1.0 / len);
                let rr = cy.radius;
                let ext = [0, 1, 2].map(|i| rr * (1.0 - ax[i] * ax[i]).max(0.0).sqrt() + 1e-4);
                let lo = [0, 1, 2].map(|i| p0[i].min(p1[i]) - ext[i]);
                let hi = [0, 1, 2].map(|i| p0[i].max(p1[i]) + ext[i]);
                let Some(bb) = bbox_of(cam, lo, hi) else {
                    continue;
                };
                let q = sub(p0, scale(ax, dot(p0, ax)));
                let kq = dot(q, q) - rr * rr;
                if kq <= 0.0 {
                    continue;
                }
                // (|q|² − r²)(I − a aᵀ) − q qᵀ
                let id3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
                let mut m = qadd(id3, outer(ax, ax, -1.0));
                for row in m.iter_mut() {
                    for v in row.iter_mut() {
                        *v *= kq;
                    }
                }
                let m = qadd(m, outer(q, q, -1.0));
                let p0a = dot(p0, ax);
                for_spans(cam, &m, bb, |j, y, i_lo, i_hi| {
                    let row = j * w;
                    let dx = 1.0 / cam.k.fx;
                    let mut x = cam.x_of(i_lo);
                    let (ay, qy, yy) = (y * ax[1] + ax[2], y * q[1] + q[2], y * y + 1.0);
                    let ws = &mut wbuf[row + i_lo..=row + i_hi];
                    let ids = &mut idbuf[row + i_lo..=row + i_hi];
                    for (wp, ip) in ws.iter_mut().zip(ids.iter_mut()) {
                        let da = x * ax[0] + ay;
                        let pa = x * x + yy - da * da;
                        let pb = x * q[0] + qy;
                        x += dx;
                        let disc = pb * pb - pa * kq;
                        if disc < 0.0 || pa <= 1e-12 {
                            continue;
                        }
                        // t = den / pa; axial position s = t·da − p0a must lie in [0, len].
                        let den = pb - disc.sqrt();
                        let sd = den * da;
                        if den > NEAR_M * pa
                            && sd >= p0a * pa
                            && sd <= (len + p0a) * pa
                            && pa > f64::from(*wp) * den
                        {
                            *wp = (pa / den) as f32;
                            *ip = id;
                        }
                    }
                });
            }
        }
    }
}

/// xorshift64* stream.
struct Xs(u64);

impl Xs {
    fn new(words: &[u64]) -> Self {
        Self(hash_words(words) | 1)
    }
    #[inline(always)]
    fn next(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    /// Uniform in [0, 1).
    #[inline(always)]
    fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
    }
}

/// Approximately standard normal from 48 random bits (Irwin–Hall of three 16-bit uniforms).
#[inline(always)]
fn gauss48(h: u64) -> f32 {
    let s = (h & 0xFFFF) + ((h >> 16) & 0xFFFF) + ((h >> 32) & 0xFFFF);
    (s as f32 - 98302.5) * (1.0 / 37837.0)
}

/// Rows of the shared noise field.
const NOISE_ROWS: usize = 1080;
/// Random start offset range within a noise row.
const NOISE_SLACK: usize = 1024;
/// Length of one noise row (one colour row of samples plus slack).
const NOISE_STRIDE: usize = 3 * COLOR_INTRINSICS.width as usize + NOISE_SLACK;
/// Noise field units per standard deviation.
const NOISE_UNIT: f32 = 24.0;

/// A fixed field of standard normal samples (× [`NOISE_UNIT`], as i8) shared by all renderers.
/// Each frame reads every colour row from a row and offset drawn from (seed, session, frame,
/// row), so noise differs between frames and is a pure function of them.
fn noise_field() -> &'static [i8] {
    static FIELD: OnceLock<Vec<i8>> = OnceLock::new();
    FIELD.get_or_init(|| {
        let mut rng = Xs::new(&[0x004E_015E, 0x000F_1E1D]);
        (0..NOISE_ROWS * NOISE_STRIDE + 3 * COLOR_INTRINSICS.width as usize)
            .map(|_| {
                let h = rng.next();
                (gauss48(h) * NOISE_UNIT) as i8
            })
            .collect()
    })
}

/// Per-reference colour shading data (colour camera).
#[derive(Debug, Clone, Copy, Default)]
struct Shade {
    /// Leaf: colours of the two halves; apple: base, blush; cylinder: albedo × light terms.
    c0: [f32; 3],
    c1: [f32; 3],
    /// Apple: blush direction; cylinder: unit axis; leaf: plane normal.
    v2: [f32; 3],
    /// Scalars: apple 1/r, blush amount, sun visibility; cylinder 1/r, sun visibility.
    s: [f32; 4],
    /// Apple: Blinn half vector; leaf: midrib line coefficients.
    h: [f32; 3],
    /// Apple: centre; cylinder: p0 (camera-relative, f32).
    p: [f32; 3],
}

const LUT_N: usize = 16384;
/// Linear value mapped to the LUT's last entry.
const LUT_MAX: f32 = 1.6;

/// Reusable buffers for rendering frames (one per thread is plenty).
pub struct Renderer {
    refs: Vec<Ref>,
    cw: Vec<f32>,
    cid: Vec<u32>,
    dw: Vec<f32>,
    did: Vec<u32>,
    dz: Vec<f32>,
    ddrop: Vec<u8>,
    full: Vec<u32>,
    vis: Vec<[u32; 5]>,
    shade: Vec<Shade>,
    vig_y: Vec<f32>,
    sky_row: Vec<[f32; 3]>,
    lut: Box<[f32; LUT_N]>,
    xs: Vec<f32>,
    dn_half: Vec<f32>,
    tmp_row: Vec<f32>,
    vig_x3: Vec<f32>,
    dn_row: Vec<f32>,
}

impl Default for Renderer {
    fn default() -> Self {
        Self::new()
    }
}

#[inline(always)]
fn dot3(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn f3(v: V3) -> [f32; 3] {
    [v[0] as f32, v[1] as f32, v[2] as f32]
}

#[inline(always)]
fn pow_n(x: f32, n: u32) -> f32 {
    let mut r = x.max(0.0);
    let mut k = 1;
    while k < n {
        r *= r;
        k *= 2;
    }
    r
}

impl Renderer {
    /// Allocates the buffers for Kinect v2 colour and depth images.
    pub fn new() -> Self {
        let (cw, ch) = (
            COLOR_INTRINSICS.width as usize,
            COLOR_INTRINSICS.height as usize,
        );
        let (hw, hh) = (COLOR_HALF.width as usize, COLOR_HALF.height as usize);
        let (dw, dh) = (
            DEPTH_INTRINSICS.width as usize,
            DEPTH_INTRINSICS.height as usize,
        );
        // Natural vignetting ≈ cos⁴ of the field angle, split into separable factors.
        let vig = |n: usize, c: f64, f: f64| -> Vec<f32> {
            (0..n)
                .map(|i| {
                    let t = (i as f64 - c) / f;
                    (1.0 / (1.0 + 0.55 * t * t)).powi(2).powf(1.0 / 2.2) as f32
                })
                .collect()
        };
        let lut: Vec<f32> = (0..LUT_N)
            .map(|i| {
                let lin = i as f64 / (LUT_N - 1) as f64 * f64::from(LUT_MAX);
                // Gamma 2.2 with a soft shoulder into the highlights.
                let toned = lin / (1.0 + 0.12 * lin) * 1.12;
                (255.0 * toned.min(1.0).powf(1.0 / 2.2)) as f32
            })
            .collect();
        Self {
            refs: Vec::new(),
            cw: vec![0.0; hw * hh],
            cid: vec![0; hw * hh],
            dn_half: vec![0.0; 3 * hw * hh],
            tmp_row: vec![0.0; 3 * hw],
            dw: vec![0.0; dw * dh],
            did: vec![0; dw * dh],
            dz: vec![0.0; dw * dh],
            ddrop: vec![0; dw * dh],
            full: Vec::new(),
            vis: Vec::new(),
            shade: Vec::new(),
            vig_y: vig(ch, COLOR_INTRINSICS.cy, COLOR_INTRINSICS.fx * 1.15),
            sky_row: vec![[0.0; 3]; hh],
            lut: lut.try_into().unwrap_or_else(|_| Box::new([0.0; LUT_N])),
            vig_x3: vig(cw, COLOR_INTRINSICS.cx, COLOR_INTRINSICS.fx * 1.15)
                .iter()
                .flat_map(|&v| [v, v, v])
                .collect(),
            dn_row: vec![0.0; 3 * cw],
            xs: (0..hw)
                .map(|i| ((i as f64 - COLOR_HALF.cx) / COLOR_HALF.fx) as f32)
                .collect(),
        }
    }

    /// Gathers the primitives whose x range can meet the view of a camera at `cam_x`.
    fn gather(&mut self, scene: &Scene, cam_x: f64) {
        self.refs.clear();
        let half = |z: f64| z * (COLOR_INTRINSICS.cx + 1.0) / COLOR_INTRINSICS.fx + 0.06;
        let (fz, nz) = (
            scene.wall_z_m + scene.wall_drift_m + 0.45,
            scene.next_row_z_m + 0.45,
        );
        let ext = scene.half_extent_x;
        let front = (cam_x - half(fz), cam_x + half(fz));
        let back = (cam_x - half(nz) - 0.06, cam_x + half(nz) + 0.06);
        let r = Scene::x_range(&scene.leaves, |l| l.centre[0], ext[0], back.0, back.1);
        for i in r {
            let l = &scene.leaves[i];
            let (a, b) = if l.next_row { back } else { front };
            let x = l.centre[0];
            if x + ext[0] >= a && x - ext[0] <= b {
                self.refs.push(Ref {
                    kind: Kind::Leaf,
                    idx: i as u32,
                });
            }
        }
        let r = Scene::x_range(&scene.apples, |a| a.centre[0], ext[1], back.0, back.1);
        for i in r {
            self.refs.push(Ref {
                kind: Kind::Apple,
                idx: i as u32,
            });
        }
        let mid = |c: &scene::Cylinder| 0.5 * (c.p0[0] + c.p1[0]);
        let r = Scene::x_range(&scene.cylinders, mid, ext[2], back.0, back.1);
        for i in r {
            self.refs.push(Ref {
                kind: Kind::Cyl,
                idx: i as u32,
            });
        }
    }

    /// Renders frame `frame` of `scene`.
    pub fn render(&mut self, scene: &Scene, frame: u32) -> Frame {
        let cpos = scene.camera_position(frame);
        let ccam = Cam {
            k: COLOR_HALF,
            pos: cpos,
        };
        let dcam = Cam {
            k: DEPTH_INTRINSICS,
            pos: add(cpos, DEPTH_OFFSET_M),
        };
        self.gather(scene, cpos[0]);
        let n = self.refs.len();
        self.full.clear();
        self.full.resize(n, 0);
        self.vis.clear();
        self.vis.resize(n + 1, [0, u32::MAX, 0, u32::MAX, 0]);
        self.cw.fill(0.0);
        self.cid.fill(0);
        raster(
            scene,
            &ccam,
            &self.refs,
            &mut self.cw,
            &mut self.cid,
            Some(&mut self.full),
        );
        let rgb = self.shade_colour(scene, &ccam, frame);
        let apples = self.ground_truth(
            scene,
            &Cam {
                k: COLOR_INTRINSICS,
                pos: cpos,
            },
        );
        self.dw.fill(0.0);
        self.did.fill(0);
        raster(scene, &dcam, &self.refs, &mut self.dw, &mut self.did, None);
        let depth_mm = self.depth(scene, &dcam, frame);
        Frame {
            rgb,
            depth_mm,
            apples,
            camera_x_m: cpos[0],
        }
    }

    fn prepare_shading(&mut self, scene: &Scene, cam: &Cam) {
        let lt = &scene.light;
        let l = lt.sun_dir;
        let lf = f3(l);
        let sun = lt.sun_strength as f32;
        let amb = lt.ambient as f32;
        self.shade.clear();
        self.shade.push(Shade::default()); // id 0 = background
        for r in &self.refs {
            let mut s = Shade::default();
            match r.kind {
                Kind::Leaf => {
                    let lf_ = &scene.leaves[r.idx as usize];
                    let c = sub(lf_.centre, cam.pos);
                    let mut nrm = lf_.normal;
                    if dot(nrm, c) > 0.0 {
                        nrm = scale(nrm, -1.0);
                    }
                    let view = normalize(scale(c, -1.0));
                    let hv = normalize(add(view, l));
                    let sv = lf_.sun_vis;
                    let light = |nn: V3| -> [f32; 3] {
                        let ndl = dot(nn, l) as f32;
                        let amb_t = amb * (0.62 - 0.38 * nn[1] as f32) * (0.45 + 0.55 * sv);
                        let direct = sun * sv * ndl.max(0.0);
                        let trans = sun * sv * 0.3 * (-ndl).max(0.0);
                        let spec = sun * sv * 0.10 * pow_n(dot(nn, hv) as f32, 16)
                            + amb * 0.025 * (1.0 - (-nn[2] as f32).max(0.0));
                        let a = lf_.albedo;
                        let tint = [1.1, 1.3, 0.55];
                        [0, 1, 2].map(|i| a[i] * (amb_t + direct + trans * tint[i]) + spec)
                    };
                    let v = lf_.axis_v;
                    s.s[3] = -1.0;
                    s.c0 = light(normalize(add(nrm, scale(v, 0.3))));
                    s.c1 = light(normalize(sub(nrm, scale(v, 0.3))));
                    // Side of the midrib: sign of (L2·d)(n·d) with d = (x, y, 1).
                    let nc = dot(lf_.normal, c);
                    s.h = f3(sub(scale(v, nc), scale(lf_.normal, dot(c, v))));
                    s.v2 = f3(lf_.normal);
                }
                Kind::Apple => {
                    let ap = &scene.apples[r.idx as usize];
                    let c = sub(ap.centre, cam.pos);
                    let view = normalize(scale(c, -1.0));
                    s.c0 = ap.base;
                    s.c1 = ap.blush;
                    s.p = f3(c);
                    s.v2 = f3(ap.blush_dir);
                    s.s = [(1.0 / ap.radius) as f32, ap.blush_amount, ap.sun_vis, 0.0];
                    s.h = f3(normalize(add(view, l)));
                }
                Kind::Cyl => {
                    let cy = &scene.cylinders[r.idx as usize];
                    let p0 = sub(cy.p0, cam.pos);
                    let ax = normalize(sub(cy.p1, cy.p0));
                    s.c0 = cy.albedo;
                    s.p = f3(p0);
                    s.v2 = f3(ax);
                    s.s = [
                        (1.0 / cy.radius) as f32,
                        cy.sun_vis,
                        if cy.kind == CylinderKind::Wire {
                            1.0
                        } else {
                            0.0
                        },
                        match cy.kind {
                            CylinderKind::Post => 0.0,
                            _ => 1.0,
                        },
                    ];
                }
            }
            self.shade.push(s);
        }
        let _ = lf;
    }

    fn shade_colour(&mut self, scene: &Scene, cam: &Cam, frame: u32) -> Rgb8 {
        self.prepare_shading(scene, cam);
        let (w, h) = (cam.w(), cam.h());
        let lt = &scene.light;
        let lf = f3(lt.sun_dir);
        let sun = lt.sun_strength as f32;
        let amb = lt.ambient as f32;
        // Auto exposure on the canopy (mid-grey leaves), plus the session's offset.
        let exposure =
            (2f64.powf(lt.exposure_ev) * 1.9 / (lt.ambient * 0.8 + 0.5 * lt.sun_strength)) as f32;
        // Sky per row: horizon haze to zenith blue; overcast is grey-white. Bright: clips.
        let overcast = ((1.0 - lt.sun_strength) / 0.7).clamp(0.0, 1.0) as f32;
        for (j, s) in self.sky_row.iter_mut().enumerate() {
            let y = cam.y_of(j);
            let el = (-y / (1.0 + y * y).sqrt()).max(0.0) as f32;
            let t = el.powf(0.6);
            let clear_h = [0.85, 0.92, 1.05];
            let clear_z = [0.32, 0.5, 0.95];
            let grey = [0.95, 0.97, 1.0];
            let k = 0.55 + 0.45 * sun + 0.6 * amb;
            *s = [0, 1, 2].map(|i| {
                let clear = clear_h[i] + (clear_z[i] - clear_h[i]) * t;
                (clear + (grey[i] - clear) * overcast) * k
            });
        }
        let gy = (scene.ground_y_m - cam.pos[1]) as f32;
        let far_t = (FAR_ROW_Z_M - cam.pos[2]) as f32;
        let (cx0, cy0) = (cam.pos[0] as f32, cam.pos[1] as f32);
        let far_top = (scene.ground_y_m - 2.3) as f32;
        let far_k = (0.5 / GROUND_TEXEL_M) as f32;
        let far_dark = scene::srgb([28.0, 42.0, 22.0]);
        let far_lit = scene::srgb([70.0, 96.0, 40.0]);
        let far_light = amb * 0.9 + sun * 0.35;
        let soil = scene::srgb([112.0, 95.0, 74.0]);
        let grass = scene::srgb([62.0, 96.0, 36.0]);
        let ground_light = amb * 0.9 + sun * 0.55 * (lt.sun_dir[1] as f32).abs();
        let lut: &[f32; LUT_N] = &self.lut;
        let tex = &scene.ground_tex;
        let vis = &mut self.vis;
        let refs = &self.refs;
        let xs = &self.xs;
        let inv_texel = (1.0 / GROUND_TEXEL_M) as f32;
        let cxf = (cam.pos[0] / GROUND_TEXEL_M) as f32;
        let czf = (cam.pos[2] / GROUND_TEXEL_M) as f32;
        let lut_scale = (LUT_N - 1) as f32 / LUT_MAX * exposure;
        // Linear radiance → DN before vignetting (vignetting is applied in DN, which is exact
        // for a pure power law and close with the shoulder).
        let tone = |v: f32| lut[((v * lut_scale) as usize).min(LUT_N - 1)];
        // Leaves are flat: both halves' DN once per leaf.
        for s in self.shade.iter_mut().skip(1) {
            if s.s[3] < 0.0 {
                s.c0 = s.c0.map(tone);
                s.c1 = s.c1.map(tone);
            }
        }
        let shade = &self.shade;
        let noise = noise_field();
        for j in 0..h {
            let y = cam.y_of(j) as f32;
            let sky_lin = self.sky_row[j];
            let sky = [tone(sky_lin[0]), tone(sky_lin[1]), tone(sky_lin[2])];
            let row = j * w;
            let ids = &self.cid[row..row + w];
            let wsr = &self.cw[row..row + w];
            for (i, ((o, &idu), &wv)) in self.dn_half[row * 3..(row + w) * 3]
                .chunks_exact_mut(3)
                .zip(ids.iter())
                .zip(wsr.iter())
                .enumerate()
            {
                let id = idu as usize;
                let x = xs[i];
                if id == 0 {
                    let tex_at = |gx: f32, gz: f32| -> f32 {
                        let (fx0, fz0) = (ffloor32(gx), ffloor32(gz));
                        let (tx, tz) = (gx - fx0, gz - fz0);
                        let m = GROUND_TEX - 1;
                        let ix = (fx0 as i64 as usize) & m;
                        let iz = (fz0 as i64 as usize) & m;
                        let ix1 = (ix + 1) & m;
                        let iz1 = (iz + 1) & m;
                        let at = |a: usize, b: usize| {
                            tex[(b * GROUND_TEX + a) & (GROUND_TEX * GROUND_TEX - 1)]
                        };
                        let v0 = at(ix, iz) + (at(ix1, iz) - at(ix, iz)) * tx;
                        let v1 = at(ix, iz1) + (at(ix1, iz1) - at(ix, iz1)) * tx;
                        v0 + (v1 - v0) * tz
                    };
                    // Rows further away: a mottled canopy band on a plane at FAR_ROW_Z.
                    let yf = y * far_t + cy0;
                    if yf > far_top && (y <= 0.0 || far_t * y < gy) {
                        let v = tex_at((cx0 + far_t * x) * far_k, yf * far_k);
                        let edge = far_top + 0.35 * v;
                        if v > 0.36 && yf > edge {
                            let k = (v - 0.36) * 1.6;
                            for c in 0..3 {
                                let base =
                                    (far_dark[c] + (far_lit[c] - far_dark[c]) * k) * far_light;
                                o[c] = tone(base + (sky_lin[c] * 0.6 - base) * 0.3);
                            }
                            continue;
                        }
                    }
                    if y > 0.0 {
                        // Ground plane, bilinear texture lookup.
                        let t = gy / y;
                        let v = tex_at(cxf + t * x * inv_texel, czf + t * inv_texel);
                        let g = ((v - 0.3) * 4.0).clamp(0.0, 1.0);
                        let bright = (0.7 + 0.6 * v) * ground_light;
                        let haze = (t * (1.0 / 30.0)).min(0.5);
                        for c in 0..3 {
                            let base = (soil[c] + (grass[c] - soil[c]) * g) * bright;
                            o[c] = tone(base + (sky_lin[c] * 0.5 - base) * haze);
                        }
                    } else {
                        o.copy_from_slice(&sky);
                    }
                    continue;
                }
                let s = &shade[id];
                match refs[id - 1].kind {
                    Kind::Leaf => {
                        let a = s.h;
                        let b = s.v2;
                        let side = (a[0] * x + a[1] * y + a[2]) * (b[0] * x + b[1] * y + b[2]);
                        o.copy_from_slice(if side >= 0.0 { &s.c0 } else { &s.c1 });
                    }
                    Kind::Apple => {
                        let v = &mut vis[id];
                        v[0] += 1;
                        v[1] = v[1].min(i as u32);
                        v[2] = v[2].max(i as u32);
                        v[3] = v[3].min(j as u32);
                        v[4] = v[4].max(j as u32);
                        let inv_w = 1.0 / wv;
                        let c = s.p;
                        let ir = s.s[0];
                        let n = [
                            (x * inv_w - c[0]) * ir,
                            (y * inv_w - c[1]) * ir,
                            (inv_w - c[2]) * ir,
                        ];
                        let sv = s.s[2];
                        let ndl = dot3(n, lf);
                        let direct = sun * sv * ((ndl + 0.08) * (1.0 / 1.08)).max(0.0);
                        let ambt = amb * (0.6 - 0.4 * n[1]) * (0.5 + 0.5 * sv);
                        // Blush and meridian streaks.
                        let bd = dot3(n, s.v2);
                        let lon = n[0] / ((n[0] * n[0] + n[2] * n[2]).sqrt() + 0.05);
                        let f = lon * 9.0;
                        let streak = ((f - ffloor32(f)) - 0.5).abs() * 0.5 - 0.125;
                        let bl = ((bd - (1.0 - 2.0 * s.s[1])) * 1.4 + streak).clamp(0.0, 1.0);
                        let cav = if -n[1] > 0.94 { 0.55 } else { 1.0 };
                        let e = (direct + ambt) * cav;
                        let spec = sun * sv * 0.45 * pow_n(dot3(n, s.h), 32)
                            + amb * 0.06 * pow_n(-n[2], 4);
                        for (k, ok) in o.iter_mut().enumerate() {
                            *ok = tone((s.c0[k] + (s.c1[k] - s.c0[k]) * bl) * e + spec);
                        }
                    }
                    Kind::Cyl => {
                        let inv_w = 1.0 / wv;
                        let p0 = s.p;
                        let ax = s.v2;
                        let pt = [x * inv_w - p0[0], y * inv_w - p0[1], inv_w - p0[2]];
                        let along = dot3(pt, ax);
                        let ir = s.s[0];
                        let ny = (pt[1] - along * ax[1]) * ir;
                        let nx = (pt[0] - along * ax[0]) * ir;
                        let nz = (pt[2] - along * ax[2]) * ir;
                        let sv = s.s[1];
                        let ndl = nx * lf[0] + ny * lf[1] + nz * lf[2];
                        let direct = sun * sv * ndl.max(0.0);
                        let ambt = amb * (0.6 - 0.4 * ny) * (0.45 + 0.55 * sv);
                        // Bark rings / wood grain: a cheap hash of the axial position.
                        let cell = (along * 40.0 * s.s[3]) as i32 as u32;
                        let hb = (cell ^ id as u32).wrapping_mul(0x9E37_79B1);
                        let grain = 0.85 + 0.3 * ((hb >> 8) as f32 * (1.0 / (1u32 << 24) as f32));
                        let spec = s.s[2] * sun * sv * 0.5 * pow_n(ndl.max(0.0), 8);
                        let e = (direct + ambt) * grain;
                        for (ok, &a) in o.iter_mut().zip(s.c0.iter()) {
                            *ok = tone(a * e + spec);
                        }
                    }
                }
            }
        }
        // Bilinear 2× upsampling, then vignetting and sensor noise (σ grows in the shadows).
        let (fw, fh) = (2 * w, 2 * h);
        let mut data = vec![0u8; fw * fh * 3];
        let (n3h, n3) = (3 * w, 3 * fw);
        for jf in 0..fh {
            let m = jf / 2;
            let (a, b, wa) = if jf % 2 == 0 {
                (m.saturating_sub(1), m, 0.25f32)
            } else {
                (m, (m + 1).min(h - 1), 0.75f32)
            };
            let ra = &self.dn_half[a * n3h..(a + 1) * n3h];
            let rb = &self.dn_half[b * n3h..(b + 1) * n3h];
            let tmp = &mut self.tmp_row[..n3h];
            for ((t, &x), &y) in tmp.iter_mut().zip(ra).zip(rb) {
                *t = x * wa + y * (1.0 - wa);
            }
            let dn_row = &mut self.dn_row[..n3];
            for i in [0, w - 1] {
                let (il, ir) = (i.saturating_sub(1), (i + 1).min(w - 1));
                for c in 0..3 {
                    let mid = tmp[3 * i + c];
                    dn_row[6 * i + c] = 0.25 * tmp[3 * il + c] + 0.75 * mid;
                    dn_row[6 * i + 3 + c] = 0.75 * mid + 0.25 * tmp[3 * ir + c];
                }
            }
            for (o, w9) in dn_row[6..n3 - 6]
                .chunks_exact_mut(6)
                .zip(tmp.windows(9).step_by(3))
            {
                for c in 0..3 {
                    let (l, m, r) = (w9[c], w9[3 + c], w9[6 + c]);
                    o[c] = 0.25 * l + 0.75 * m;
                    o[3 + c] = 0.75 * m + 0.25 * r;
                }
            }
            let hr = hash_words(&[
                scene.seed,
                u64::from(scene.session),
                u64::from(frame),
                0xC0_10E7,
                jf as u64,
            ]);
            let src = (hr % NOISE_ROWS as u64) as usize * NOISE_STRIDE
                + ((hr >> 32) % NOISE_SLACK as u64) as usize;
            let row_vig = self.vig_y[jf];
            let out = &mut data[jf * n3..(jf + 1) * n3];
            let (d, nz, vg) = (&dn_row[..n3], &noise[src..src + n3], &self.vig_x3[..n3]);
            for k in 0..n3 {
                let dark = 1.0 - d[k] * (1.0 / 255.0);
                let sigma = (1.6 + 2.6 * dark * dark) * (1.0 / NOISE_UNIT);
                let v = d[k] * vg[k] * row_vig + f32::from(nz[k]) * sigma;
                // Round to nearest via the 1.5·2²³ trick: the low mantissa byte is the DN.
                out[k] = (v.clamp(0.0, 255.0) + 12_582_912.0).to_bits() as u8;
            }
        }
        Rgb8 {
            width: fw as u32,
            height: fh as u32,
            data,
        }
    }
    /// The apples in view. Boxes are in pixel-edge coordinates, as the detectors' (a box over
    /// pixels 10..=19 has x0 = 10, x1 = 20): the projection's coordinates (a pixel's centre at
    /// integer coordinates, as the intrinsics' cx, cy) plus half a pixel.
    fn ground_truth(&self, scene: &Scene, cam: &Cam) -> Vec<GtApple> {
        let k = cam.k;
        let (wm, hm) = (f64::from(k.width), f64::from(k.height));
        let mut out = Vec::new();
        for (ri, r) in self.refs.iter().enumerate() {
            if r.kind != Kind::Apple {
                continue;
            }
            let ap = &scene.apples[r.idx as usize];
            let c = sub(ap.centre, cam.pos);
            let Some(uv) = k.project(c) else { continue };
            // Apples cut by the image edge are in the truth when any of their pixels shows.
            if !k.contains(uv) && self.vis[ri + 1][0] == 0 {
                continue;
            }
            // Tangent lines from the optical centre in the xz and yz planes.
            let ext = |a: f64, z: f64, f: f64, pc: f64| -> Option<(f64, f64)> {
                let rho = (a * a + z * z).sqrt();
                if rho <= ap.radius {
                    return None;
                }
                let th = a.atan2(z);
                let al = (ap.radius / rho).asin();
                let lim = std::f64::consts::FRAC_PI_2 - 1e-9;
                let lo = (th - al).max(-lim);
                let hi = (th + al).min(lim);
                Some((f * lo.tan() + pc + 0.5, f * hi.tan() + pc + 0.5))
            };
            let (Some((u0, u1)), Some((v0, v1))) =
                (ext(c[0], c[2], k.fx, k.cx), ext(c[1], c[2], k.fy, k.cy))
            else {
                continue;
            };
            let bbox = [
                u0.clamp(0.0, wm),
                v0.clamp(0.0, hm),
                u1.clamp(0.0, wm),
                v1.clamp(0.0, hm),
            ];
            let v = self.vis[ri + 1];
            let full = self.full[ri].max(v[0]);
            let visible_fraction = if full == 0 {
                0.0
            } else {
                (f64::from(v[0]) / f64::from(full)).clamp(0.0, 1.0)
            };
            let visible_bbox = (v[0] > 0).then(|| {
                [
                    // Half-resolution pixel i covers full-resolution pixels 2i and 2i + 1.
                    (2.0 * f64::from(v[1])).clamp(0.0, wm),
                    (2.0 * f64::from(v[3])).clamp(0.0, hm),
                    (2.0 * f64::from(v[2]) + 2.0).clamp(0.0, wm),
                    (2.0 * f64::from(v[4]) + 2.0).clamp(0.0, hm),
                ]
            });
            out.push(GtApple {
                id: ap.id,
                centre_cam: c,
                radius_m: ap.radius,
                visible_fraction,
                bbox,
                visible_bbox,
                next_row: ap.next_row,
            });
        }
        out.sort_by_key(|a| a.id);
        out
    }

    fn depth(&mut self, scene: &Scene, cam: &Cam, frame: u32) -> Vec<u16> {
        let (w, h) = (cam.w(), cam.h());
        let lt = &scene.light;
        let l = lt.sun_dir;
        let sun = lt.sun_strength;
        let base_p = 0.005 + 0.055 * ((sun - 0.3) / 0.7).clamp(0.0, 1.0);
        let gy = scene.ground_y_m - cam.pos[1];
        // Pass 1: clean depth and dropout flags.
        for j in 0..h {
            let mut rng = Xs::new(&[
                scene.seed,
                u64::from(scene.session),
                u64::from(frame),
                0xDE_9701,
                j as u64,
            ]);
            let y = cam.y_of(j);
            for i in 0..w {
                let p = j * w + i;
                let x = cam.x_of(i);
                let d = [x, y, 1.0];
                let dn = (x * x + y * y + 1.0).sqrt();
                let id = self.did[p] as usize;
                let (z, cosv, lit) = if id == 0 {
                    if y > 0.0 {
                        let z = gy / y;
                        (z, y / dn, sun * 0.5 * l[1].abs())
                    } else {
                        (0.0, 1.0, 0.0)
                    }
                } else {
                    let z = 1.0 / f64::from(self.dw[p]);
                    let pt = scale(d, z);
                    let r = self.refs[id - 1];
                    let (nrm, sv) = match r.kind {
                        Kind::Leaf => {
                            let lf = &scene.leaves[r.idx as usize];
                            let n = if dot(lf.normal, d) > 0.0 {
                                scale(lf.normal, -1.0)
                            } else {
                                lf.normal
                            };
                            (n, f64::from(lf.sun_vis))
                        }
                        Kind::Apple => {
                            let ap = &scene.apples[r.idx as usize];
                            let c = sub(ap.centre, cam.pos);
                            (scale(sub(pt, c), 1.0 / ap.radius), f64::from(ap.sun_vis))
                        }
                        Kind::Cyl => {
                            let cy = &scene.cylinders[r.idx as usize];
                            let p0 = sub(cy.p0, cam.pos);
                            let ax = normalize(sub(cy.p1, cy.p0));
                            let q = sub(pt, p0);
                            let rad = sub(q, scale(ax, dot(q, ax)));
                            (normalize(rad), f64::from(cy.sun_vis))
                        }
                    };
                    let cosv = (-dot(nrm, d) / dn).clamp(0.0, 1.0);
                    (z, cosv, sun * sv * dot(nrm, l).max(0.0))
                };
                self.dz[p] = z as f32;
                let mut pd = base_p * (0.35 + 2.2 * lit);
                if cosv < 0.3 {
                    pd += 0.5 * (1.0 - cosv / 0.3).powi(2);
                }
                self.ddrop[p] = u8::from(f64::from(rng.unit()) < pd);
            }
        }
        // Pass 2: flying pixels, noise, range.
        let mut out = vec![0u16; w * h];
        for j in 0..h {
            let mut rng = Xs::new(&[
                scene.seed,
                u64::from(scene.session),
                u64::from(frame),
                0xDE_9702,
                j as u64,
            ]);
            for i in 0..w {
                let p = j * w + i;
                let r1 = rng.next();
                let r2 = rng.next();
                let z0 = self.dz[p];
                if z0 <= 0.0 || self.ddrop[p] != 0 {
                    continue;
                }
                let mut z = z0;
                if (r1 >> 58) < 4 {
                    // 4/64 ≈ 6 % of edge pixels fly.
                    let mut best = 0.0f32;
                    let mut zn = z0;
                    let nb = [
                        (i > 0).then(|| p - 1),
                        (i + 1 < w).then(|| p + 1),
                        (j > 0).then(|| p - w),
                        (j + 1 < h).then(|| p + w),
                    ];
                    for q in nb.into_iter().flatten() {
                        let zq = self.dz[q];
                        if zq > 0.0 && (zq - z0).abs() > best {
                            best = (zq - z0).abs();
                            zn = zq;
                        }
                    }
                    if best > 0.05 {
                        let t = 0.15 + 0.7 * (r2 & 0xFFFF) as f32 / 65535.0;
                        z = z0 + (zn - z0) * t;
                    }
                }
                let zf = f64::from(z);
                let zn = zf + scene::depth_sigma_m(zf) * f64::from(gauss48(r1));
                if (DEPTH_MIN_M..=DEPTH_MAX_M).contains(&zn) {
                    out[p] = (zn * 1000.0).round() as u16;
                }
            }
        }
        out
    }
}

thread_local! {
    static RENDERER: RefCell<Option<Renderer>> = const { RefCell::new(None) };
}

/// Renders frame `frame` of `scene` (single-threaded; buffers are reused per thread).
pub fn render_frame(scene: &Scene, frame: u32) -> Frame {
    RENDERER.with(|r| {
        let mut r = r.borrow_mut();
        r.get_or_insert_with(Renderer::new).render(scene, frame)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scene::{depth_sigma_m, session_scene};

    fn scene(session: u32) -> Scene {
        session_scene(42, session, 12.0)
    }

    #[test]
    fn deterministic_across_threads_and_frames_differ() {
        let s = scene(1);
        let a = render_frame(&s, 3);
        let b = Renderer::new().render(&s, 3);
        assert!(a == b, "two renders of one frame differ");
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        let par: Vec<Frame> = pool.install(|| {
            use rayon::prelude::*;
            (2..6u32)
                .into_par_iter()
                .map(|f| render_frame(&s, f))
                .collect()
        });
        assert!(par[1] == a, "parallel render differs");
        assert!(par[0].rgb.data != a.rgb.data);
        assert!(par[0].depth_mm != a.depth_mm);
        assert_eq!(a.rgb.data.len(), 1920 * 1080 * 3);
        assert_eq!(a.depth_mm.len(), 512 * 424);
    }

    #[test]
    fn boxes_inside_image_and_contain_centre_or_show_at_the_edge() {
        let k = COLOR_INTRINSICS;
        for session in 0..3 {
            let s = scene(session);
            for f in [0u32, 7, 19] {
                let fr = render_frame(&s, f);
                assert!(!fr.apples.is_empty());
                for a in &fr.apples {
                    // Pixel-centre coordinates to pixel edges, the boxes' convention.
                    let uv = k.project(a.centre_cam).unwrap().map(|c| c + 0.5);
                    let [x0, y0, x1, y1] = a.bbox;
                    assert!(0.0 <= x0 && x0 <= x1 && x1 <= 1920.0, "{a:?}");
                    assert!(0.0 <= y0 && y0 <= y1 && y1 <= 1080.0, "{a:?}");
                    let centre_in =
                        (0.0..=1920.0).contains(&uv[0]) && (0.0..=1080.0).contains(&uv[1]);
                    if centre_in {
                        assert!(
                            x0 <= uv[0] && uv[0] <= x1 && y0 <= uv[1] && uv[1] <= y1,
                            "{a:?}"
                        );
                    } else {
                        // Cut by the image edge: in the truth because some of it shows.
                        assert!(
                            a.visible_bbox.is_some() && a.visible_fraction > 0.0,
                            "{a:?}"
                        );
                        assert!(
                            x0 == 0.0 || y0 == 0.0 || x1 == 1920.0 || y1 == 1080.0,
                            "{a:?}"
                        );
                    }
                    assert!((0.0..=1.0).contains(&a.visible_fraction));
                    match a.visible_bbox {
                        Some([vx0, vy0, vx1, vy1]) => {
                            assert!(a.visible_fraction > 0.0);
                            assert!(vx0 >= x0 - 1.0 && vx1 <= x1 + 1.0, "{a:?}");
                            assert!(vy0 >= y0 - 1.0 && vy1 <= y1 + 1.0, "{a:?}");
                        }
                        None => assert_eq!(a.visible_fraction, 0.0),
                    }
                }
            }
        }
    }

    #[test]
    fn depth_reads_apple_surfaces() {
        let k = DEPTH_INTRINSICS;
        let (mut good, mut total) = (0, 0);
        for session in 0..4 {
            let s = scene(session);
            for f in (0..40).step_by(8) {
                let fr = render_frame(&s, f);
                // The next row is beyond the depth range: front-row apples only.
                for a in fr
                    .apples
                    .iter()
                    .filter(|a| a.visible_fraction >= 0.9 && !a.next_row)
                {
                    let c = a.centre_cam;
                    let front = [
                        c[0] - DEPTH_OFFSET_M[0],
                        c[1] - DEPTH_OFFSET_M[1],
                        c[2] - a.radius_m - DEPTH_OFFSET_M[2],
                    ];
                    let Some(uv) = k.project(front) else { continue };
                    let (u, v) = (uv[0].round(), uv[1].round());
                    if u < 0.0 || v < 0.0 || u > 511.0 || v > 423.0 {
                        continue;
                    }
                    total += 1;
                    let d = fr.depth_mm[v as usize * 512 + u as usize];
                    let z = front[2];
                    let tol = 4.0 * depth_sigma_m(z) + 0.005;
                    if d != 0 && (f64::from(d) / 1000.0 - z).abs() <= tol {
                        good += 1;
                    }
                }
            }
        }
        eprintln!("depth at apple fronts: {good}/{total}");
        assert!(total >= 20, "{total}");
        assert!(good as f64 >= 0.8 * total as f64, "{good}/{total}");
    }

    #[test]
    fn invalid_depth_share_overcast_and_sunny() {
        let mut seen = [false, false];
        for session in 0..40 {
            let s = scene(session);
            let sun = s.light.sun_strength;
            let kind = if sun < 0.45 {
                0
            } else if sun > 0.85 {
                1
            } else {
                continue;
            };
            if seen[kind] {
                continue;
            }
            seen[kind] = true;
            let mut inv = 0usize;
            let frames = 5;
            for f in 0..frames {
                let fr = render_frame(&s, f * 5);
                inv += fr.depth_mm.iter().filter(|&&d| d == 0).count();
            }
            let share = inv as f64 / (frames as f64 * 512.0 * 424.0);
            eprintln!(
                "session {session}: sun {sun:.2}, invalid depth {:.1} %",
                share * 100.0
            );
            // Dropouts plus the gaps where only the next row (beyond 4.5 m) is seen.
            assert!((0.01..=0.40).contains(&share), "{share}");
        }
        assert!(seen[0] && seen[1]);
    }

    #[test]
    fn visible_apples_are_apple_coloured_and_counts_in_range() {
        let mut r = Renderer::new();
        let (mut ok, mut tested) = (0, 0);
        let (mut counted, mut frames, mut occluded) = (0usize, 0usize, 0usize);
        let mut next = 0usize;
        for session in 0..4 {
            let s = scene(session);
            for f in 0..5u32 {
                let fr = r.render(&s, f * 6);
                frames += 1;
                counted += fr
                    .apples
                    .iter()
                    .filter(|a| a.visible_fraction >= 0.5)
                    .count();
                occluded += fr
                    .apples
                    .iter()
                    .filter(|a| a.visible_fraction > 0.0 && a.visible_fraction < 0.7)
                    .count();
                for a in fr.apples.iter().filter(|a| a.next_row) {
                    assert!((4.4..=5.5).contains(&a.centre_cam[2]), "{a:?}");
                    next += 1;
                }
                // Colour of each visible apple's pixels, from the id buffer.
                for (k, rf) in r.refs.iter().enumerate() {
                    if rf.kind != Kind::Apple || r.vis[k + 1][0] < 40 {
                        continue;
                    }
                    let id = k as u32 + 1;
                    let (mut good, mut n) = (0, 0);
                    let hw = COLOR_HALF.width as usize;
                    for (p, &pid) in r.cid.iter().enumerate() {
                        if pid == id {
                            // The full-resolution pixel at this half-resolution pixel.
                            let (i, j) = (p % hw, p / hw);
                            let q = 2 * j * 1920 + 2 * i + 1920 + 1;
                            let px = &fr.rgb.data[q * 3..q * 3 + 3];
                            let (rr, g, b) = (f64::from(px[0]), f64::from(px[1]), f64::from(px[2]));
                            n += 1;
                            if rr > 0.9 * g && rr > 1.4 * b {
                                good += 1;
                            }
                        }
                    }
                    tested += 1;
                    if good as f64 >= 0.7 * n as f64 {
                        ok += 1;
                    }
                }
            }
        }
        let mean = counted as f64 / frames as f64;
        eprintln!(
            "apple-coloured {ok}/{tested}; mean visible (≥ 0.5) per frame {mean:.1}; \
             partly occluded {occluded}; next-row GT {next}"
        );
        assert!(ok as f64 >= 0.9 * tested as f64, "{ok}/{tested}");
        // Thinned fruit on the fruiting face, the wall 1.0–1.5 m away (its view wider the
        // farther it is): about 35–50 a frame.
        assert!((20.0..=60.0).contains(&mean), "{mean}");
        assert!(occluded > 10);
        assert!(next > 0);
    }

    #[test]
    fn odd_frames_do_not_panic() {
        let s = scene(2);
        for f in [u32::MAX, u32::MAX / 2, 1_000_000] {
            let fr = render_frame(&s, f);
            assert!(fr.apples.is_empty());
            assert_eq!(fr.depth_mm.len(), 512 * 424);
        }
        let mut s = session_scene(0, 0, 3.0);
        s.station_step_m = f64::NAN;
        s.wobble_m = f64::INFINITY;
        let _ = render_frame(&s, 5);
    }

    /// `WRITE_PREVIEW=1 cargo test --release preview -- --nocapture` writes colour frames and
    /// depth colour maps to /tmp/orchard-preview/.
    #[test]
    fn preview() {
        if std::env::var_os("WRITE_PREVIEW").is_none() {
            return;
        }
        let dir = std::path::Path::new("/tmp/orchard-preview");
        std::fs::create_dir_all(dir).unwrap();
        let write = |name: &str, w: u32, h: u32, data: &[u8]| {
            let f = std::fs::File::create(dir.join(name)).unwrap();
            let mut e = png::Encoder::new(std::io::BufWriter::new(f), w, h);
            e.set_color(png::ColorType::Rgb);
            e.set_depth(png::BitDepth::Eight);
            e.write_header().unwrap().write_image_data(data).unwrap();
        };
        for session in 0..4 {
            let s = scene(session);
            let fr = render_frame(&s, 10);
            eprintln!(
                "session {session}: sun {:.2} el {:.0}° az {:.0}°, wall {:.2} m, {} GT apples",
                s.light.sun_strength,
                s.light.sun_elevation_deg,
                s.light.sun_azimuth_deg,
                s.wall_z_m,
                fr.apples.len()
            );
            write(&format!("colour-{session}.png"), 1920, 1080, &fr.rgb.data);
            let mut dm = vec![0u8; 512 * 424 * 3];
            for (i, &d) in fr.depth_mm.iter().enumerate() {
                if d > 0 {
                    let t = ((f32::from(d) - 500.0) / 3500.0).clamp(0.0, 1.0);
                    dm[i * 3] = (255.0 * t) as u8;
                    dm[i * 3 + 1] = (255.0 * (1.0 - (2.0 * t - 1.0).abs())) as u8;
                    dm[i * 3 + 2] = (255.0 * (1.0 - t)) as u8;
                }
            }
            write(&format!("depth-{session}.png"), 512, 424, &dm);
        }
    }
}
