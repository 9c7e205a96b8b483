//! Depth-guided refinement of the `color` detector's boxes.
//!
//! Colour alone sees the red blush of a two-tone apple and misses its yellow side, so many boxes
//! cover only part of their apple (a near miss at IoU < 0.5, which costs precision and recall
//! at once), and some yellow apples are not found at all. The depth image says how large an apple
//! at that distance must look, and which pixels around a box lie at the apple's depth. With
//! both, per frame:
//!
//! 1. **Register** the depth image into the detector's reduced grid ([`register`]): every valid
//!    depth pixel is moved to the colour camera (intrinsics and the colour ← depth transform)
//!    and splatted on the 2×2 nearest cells, the nearest depth winning.
//! 2. **Depth of each box**: the median registered depth over the box's strict-colour pixels
//!    (at least 4), else over the valid cells of its central half; boxes without depth borrow the
//!    frame's median depth of boxes whose size already agrees with their depth (≥ 3 such boxes,
//!    and only for boxes at least [`RefineParams::fallback_min_px`] long).
//! 3. **Refine boxes that are too small** for their depth (longer side < `keep_min` × the
//!    expected diameter): in a window around the box, the cells of the loose colour mask
//!    (strict, or `r − g ≥ 0` and `r − b ≥ loose_rb_min`) at the box's depth (within `dz`, or
//!    without depth) form components; the one holding most of the box's strict pixels is the
//!    apple. A circle is fitted to its boundary ([`fit_circle`]: least squares on the outer
//!    envelope, the radius kept within `r_lo`–`r_hi` of the expected one); the new box is the
//!    disc, limited to the component's extent inside it. A fit that fails, or whose disc the
//!    component covers less than `min_support`, drops the box, except at the image edge, where
//!    the box stays as it was. Larger boxes are left alone.
//! 4. **New seeds**: loose-mask components that no box covers (an opening removes slivers), at
//!    least `seed_min_area` cells, at a front-row depth (≤ `z_max_front`), are fitted the same
//!    way and become boxes of confidence 0.5 when the disc is well covered (`seed_support`) and
//!    holds most of the component (`seed_inside`): yellow apples that colour missed.
//! 5. **Non-maximum suppression** at IoU `nms_iou` over everything.
//!
//! The constants were tuned on the built-in simulator's orchard (apples 35–45 mm in radius, one
//! development subset of frames, checked on held-out frames), where they take detection precision
//! from 0.84 to 0.91 and front-row recall from 0.84 to 0.90; a real orchard may need other values
//! (`apple_radius_m` in the pipeline file). Written here because no crate does depth-aware box
//! refinement; the connected components and morphology are the detector's own.

use super::Detection;
use super::mask::{Comp, components, morph};
use crate::geometry::{Intrinsics, Pose};
use crate::io::image::DepthImage;

/// The refinement's constants (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineParams {
    /// Nominal apple radius, metres.
    pub apple_radius_m: f64,
    /// Visible diameter over the pinhole diameter `2·fx·R / (z + R)` (off-axis stretch).
    pub k_diam: f64,
    /// Boxes whose longer side is below this share of the expected diameter are refined.
    pub keep_min: f64,
    /// Fitted diameters stay within these shares of the expected one.
    pub r_lo: f64,
    pub r_hi: f64,
    /// Cells farther than this from the box's depth are not its apple, metres.
    pub dz: f64,
    /// A refined disc must be covered this much by its component.
    pub min_support: f64,
    /// Margin added around the component's extent, full-resolution pixels.
    pub margin: f64,
    /// Suppression threshold of the final NMS.
    pub nms_iou: f32,
    /// Boxes at least this long (full-resolution px) may borrow the frame's depth.
    pub fallback_min_px: f64,
    /// New seeds: smallest uncovered loose component, reduced cells.
    pub seed_min_area: u32,
    /// New seeds: disc coverage and share of the component inside the disc.
    pub seed_support: f64,
    pub seed_inside: f64,
    /// New seeds: the depth-consistent part must fill this share of the expected disc.
    pub seed_min_fill: f64,
    /// New seeds and the fallback depth: front-row depths only, metres.
    pub z_max_front: f64,
    /// Loose colour mask: minimum r − b (with r − g ≥ 0).
    pub loose_rb_min: i32,
}

impl Default for RefineParams {
    fn default() -> Self {
        RefineParams {
            apple_radius_m: 0.040,
            k_diam: 1.10,
            keep_min: 0.75,
            r_lo: 0.85,
            r_hi: 1.20,
            dz: 0.06,
            min_support: 0.30,
            margin: 2.0,
            nms_iou: 0.5,
            fallback_min_px: 28.0,
            seed_min_area: 150,
            seed_support: 0.60,
            seed_inside: 0.75,
            seed_min_fill: 0.35,
            z_max_front: 2.5,
            loose_rb_min: 40,
        }
    }
}

/// What the refinement reads: the detector's masks and the registered depth, all on the
/// reduced grid of `w × h` cells of `factor` × `factor` colour pixels.
pub struct Grid<'a> {
    pub w: usize,
    pub h: usize,
    pub factor: u32,
    /// Full-resolution image size.
    pub width: u32,
    pub height: u32,
    /// The closed strict colour mask (the detector's).
    pub strict: &'a [u8],
    /// The closed loose colour mask.
    pub loose: &'a [u8],
    /// Registered depth, metres (0: none).
    pub z: &'a [f32],
}

impl Grid<'_> {
    /// The cells `[x0, x1) × [y0, y1)` a box covers, grown by `grow` cells on every side and
    /// clipped to the grid (computed in `f64` and clamped before the casts, so that any box, even
    /// one outside the image or not finite, gives a valid range).
    fn cells(&self, d: &Detection, grow: f64) -> (usize, usize, usize, usize) {
        let f = self.factor.max(1) as f64;
        let at = |v: f32, up: bool, hi: usize| {
            let c = v as f64 / f;
            let c = if up {
                c.ceil() + grow
            } else {
                c.floor() - grow
            };
            // A NaN clamps to NaN, which casts to 0.
            c.clamp(0.0, hi as f64) as usize
        };
        (
            at(d.x0, false, self.w),
            at(d.y0, false, self.h),
            at(d.x1, true, self.w),
            at(d.y1, true, self.h),
        )
    }
}

/// Reusable buffers.
#[derive(Debug, Default)]
pub struct Scratch {
    /// The registered depth of the last [`register`].
    pub z: Vec<f32>,
    /// [`register`]'s grid with a spare cell all round.
    padded: Vec<f32>,
    win: Vec<u8>,
    labels: Vec<u32>,
    parent: Vec<u32>,
    labels2: Vec<u32>,
    parent2: Vec<u32>,
    cover: Vec<u8>,
    tmp: Vec<u8>,
    values: Vec<f32>,
    /// Boundary points of the component being fitted.
    px: Vec<f64>,
    py: Vec<f64>,
}

/// Move the depth image into the colour camera's reduced grid (`w × h` cells of `factor` px):
/// into `s.z`, metres along the colour camera's axis, 0 where no depth pixel landed.
pub fn register(
    depth: &DepthImage,
    depth_k: &Intrinsics,
    rgb_k: &Intrinsics,
    rgb_from_depth: &Pose,
    grid: (usize, usize, u32),
    s: &mut Scratch,
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: `register_avx2` only requires AVX2, which the CPU has just reported.
        return unsafe { register_avx2(depth, depth_k, rgb_k, rgb_from_depth, grid, s) };
    }
    register_any(depth, depth_k, rgb_k, rgb_from_depth, grid, s)
}

/// [`register_any`] compiled for AVX2: the landing points 8 pixels a step. The same bits: the
/// arithmetic is the same IEEE operations in the same order (Rust never fuses a multiply and an
/// add on its own, and FMA is not enabled).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn register_avx2(
    depth: &DepthImage,
    depth_k: &Intrinsics,
    rgb_k: &Intrinsics,
    rgb_from_depth: &Pose,
    grid: (usize, usize, u32),
    s: &mut Scratch,
) {
    register_any(depth, depth_k, rgb_k, rgb_from_depth, grid, s)
}

#[inline(always)]
fn register_any(
    depth: &DepthImage,
    depth_k: &Intrinsics,
    rgb_k: &Intrinsics,
    rgb_from_depth: &Pose,
    (w, h, factor): (usize, usize, u32),
    s: &mut Scratch,
) {
    s.z.clear();
    let (dw, dh) = (depth.width as usize, depth.height as usize);
    if depth.m.len() < dw * dh || depth_k.fx == 0.0 || depth_k.fy == 0.0 {
        s.z.resize(w * h, 0.0);
        return;
    }
    // q = R·(z·(rx, ry, 1)) + t = z·(rx·R₀ + ry·R₁ + R₂) + t: the ray's rotated direction is a
    // per-column term plus a per-row term, so a pixel costs a few multiply-adds, one division
    // and the splat (this runs on every depth pixel of every frame). `f32` is ample for pixel
    // coordinates.
    let r = rgb_from_depth.0.rotation.to_rotation_matrix();
    let r = r.matrix();
    let t = rgb_from_depth.0.translation.vector;
    let col = |j: usize| [r[(0, j)], r[(1, j)], r[(2, j)]];
    let (r0, r1, r2) = (col(0), col(1), col(2));
    let per_u: Vec<[f32; 3]> = (0..dw)
        .map(|u| {
            let rx = (u as f64 - depth_k.cx) / depth_k.fx;
            [
                (rx * r0[0]) as f32,
                (rx * r0[1]) as f32,
                (rx * r0[2]) as f32,
            ]
        })
        .collect();
    let f = factor.max(1) as f64;
    let (sx, sy) = ((rgb_k.fx / f) as f32, (rgb_k.fy / f) as f32);
    // Cell coordinate of the colour pixel centre, minus the half cell of the 2×2 splat.
    let (ox, oy) = ((rgb_k.cx / f - 0.5) as f32, (rgb_k.cy / f - 0.5) as f32);
    let (t0, t1, t2) = (t.x as f32, t.y as f32, t.z as f32);
    // The splat writes into a grid with one spare cell all round, so that the 2×2 cells of
    // any landing point inside (−1, w) × (−1, h) need no bounds checks.
    let pw = w + 2;
    s.padded.clear();
    s.padded.resize(pw * (h + 2), f32::INFINITY);
    // Per row: the landing points of all its pixels first (a loop without branches, which the
    // compiler vectorises), then the splat.
    let (mut cus, mut cvs, mut zs) = (vec![0f32; dw], vec![0f32; dw], vec![0f32; dw]);
    for v in 0..dh {
        let ry = (v as f64 - depth_k.cy) / depth_k.fy;
        let row = [
            (ry * r1[0] + r2[0]) as f32,
            (ry * r1[1] + r2[1]) as f32,
            (ry * r1[2] + r2[2]) as f32,
        ];
        let line = &depth.m[v * dw..(v + 1) * dw];
        for (((pu, &z), (cu, cv)), zq) in per_u
            .iter()
            .zip(line)
            .zip(cus.iter_mut().zip(cvs.iter_mut()))
            .zip(zs.iter_mut())
        {
            let q2 = z * (pu[2] + row[2]) + t2;
            let inv = 1.0 / q2;
            *cu = (z * (pu[0] + row[0]) + t0) * inv * sx + ox;
            *cv = (z * (pu[1] + row[1]) + t1) * inv * sy + oy;
            // Invalid depth (0, negative, NaN, infinite) or a point behind the camera: NaN,
            // which fails every test below.
            let ok = z > 0.0 && z < f32::INFINITY && q2 > 1e-6;
            *zq = if ok { q2 } else { f32::NAN };
        }
        for ((&cu, &cv), &q2) in cus.iter().zip(&cvs).zip(&zs) {
            if !(q2 > 0.0 && cu > -1.0 && cv > -1.0 && cu < w as f32 && cv < h as f32) {
                continue;
            }
            // floor() of values above −1, shifted by the spare cell: truncation.
            let (x, y) = ((cu + 1.0) as usize, (cv + 1.0) as usize);
            let at = y * pw + x;
            // Nearest wins, without branches: which point is nearer is as good as random, and
            // a mispredicted branch per cell cost more than the rest of the registration.
            for row in [at, at + pw] {
                if let Some(pair) = s.padded.get_mut(row..row + 2) {
                    for c in pair {
                        let v = *c;
                        *c = if q2 < v { q2 } else { v };
                    }
                }
            }
        }
    }
    for y in 0..h {
        let src = &s.padded[(y + 1) * pw + 1..(y + 1) * pw + 1 + w];
        s.z.extend(src.iter().map(|&p| if p.is_finite() { p } else { 0.0 }));
    }
}

/// The median of `v` (the mean of the two middle values for an even count); `v` is reordered.
fn median(v: &mut [f32]) -> Option<f64> {
    let n = v.len();
    if n == 0 {
        return None;
    }
    let (_, &mut hi, _) = v.select_nth_unstable_by(n / 2, f32::total_cmp);
    if n % 2 == 1 {
        return Some(hi as f64);
    }
    let lo = v[..n / 2].iter().copied().fold(f32::NEG_INFINITY, f32::max);
    Some((lo as f64 + hi as f64) / 2.0)
}

/// A fitted circle in reduced cells: centre and radius.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Circle {
    pub cx: f64,
    pub cy: f64,
    pub r: f64,
}

/// Fit a circle to boundary points, with the radius kept within `[r_lo, r_hi]`: six rounds of
/// a least-squares (Kåsa) fit on the inliers; when its radius is out of range, the radius is
/// clamped and the centre moved by five Gauss–Newton steps; inliers are the points within
/// `[r − tol, r + 2·tol]` of the centre (`tol` = max(1, 0.08 r)), so that the outer envelope
/// wins over inner edges. `None` with fewer than 8 points.
pub fn fit_circle(px: &[f64], py: &[f64], r_lo: f64, r_hi: f64) -> Option<Circle> {
    if px.len() < 8 || px.len() != py.len() {
        return None;
    }
    let mut inl = vec![true; px.len()];
    let mut res = None;
    for _ in 0..6 {
        let pts = || {
            px.iter()
                .zip(py)
                .zip(&inl)
                .filter(|(_, k)| **k)
                .map(|(p, _)| p)
        };
        let n = pts().count();
        if n < 8 {
            break;
        }
        // Normal equations of [2x 2y 1]·(cx, cy, c) = x² + y².
        let mut a = [[0.0f64; 3]; 3];
        let mut b = [0.0f64; 3];
        for (&x, &y) in pts() {
            let row = [2.0 * x, 2.0 * y, 1.0];
            let rhs = x * x + y * y;
            for i in 0..3 {
                for j in 0..3 {
                    a[i][j] += row[i] * row[j];
                }
                b[i] += row[i] * rhs;
            }
        }
        let m = nalgebra::Matrix3::from_fn(|i, j| a[i][j]);
        let Some(sol) = m.lu().solve(&nalgebra::Vector3::new(b[0], b[1], b[2])) else {
            break;
        };
        let (mut cx, mut cy) = (sol[0], sol[1]);
        let mut r = (sol[2] + cx * cx + cy * cy).max(1e-6).sqrt();
        if !(r_lo..=r_hi).contains(&r) {
            r = r.clamp(r_lo.min(r_hi), r_hi.max(r_lo));
            for _ in 0..5 {
                let (mut jj, mut jr) = ([0.0f64; 3], [0.0f64; 2]);
                for (&x, &y) in pts() {
                    let (dx, dy) = (x - cx, y - cy);
                    let d = (dx * dx + dy * dy).sqrt() + 1e-9;
                    let (gx, gy) = (dx / d, dy / d);
                    jj[0] += gx * gx;
                    jj[1] += gx * gy;
                    jj[2] += gy * gy;
                    jr[0] += gx * (d - r);
                    jr[1] += gy * (d - r);
                }
                let det = jj[0] * jj[2] - jj[1] * jj[1];
                if det.abs() < 1e-12 {
                    break;
                }
                cx += (jj[2] * jr[0] - jj[1] * jr[1]) / det;
                cy += (jj[0] * jr[1] - jj[1] * jr[0]) / det;
            }
        }
        if !(cx.is_finite() && cy.is_finite() && r.is_finite()) {
            break;
        }
        res = Some(Circle { cx, cy, r });
        let tol = (0.08 * r).max(1.0);
        for ((k, &x), &y) in inl.iter_mut().zip(px).zip(py) {
            let d = ((x - cx).powi(2) + (y - cy).powi(2)).sqrt();
            *k = d >= r - tol && d <= r + 2.0 * tol;
        }
    }
    res
}

/// A component on a sub-rectangle of the grid: `mask[(y - oy) * w + (x - ox)]`.
struct Patch<'a> {
    mask: &'a [u8],
    w: usize,
    h: usize,
    /// Grid coordinates of the patch's cell (0, 0) (−1 for a padded patch at the image edge).
    ox: isize,
    oy: isize,
}

impl Patch<'_> {
    fn at(&self, x: usize, y: usize) -> bool {
        self.mask[y * self.w + x] != 0
    }

    /// Boundary points (grid coordinates): cells with a 4-neighbour inside the patch that is
    /// not in it. Cells on the patch's own border are not used when `skip_border`.
    fn boundary(&self, skip_border: bool, px: &mut Vec<f64>, py: &mut Vec<f64>) {
        px.clear();
        py.clear();
        for y in 0..self.h {
            for x in 0..self.w {
                if !self.at(x, y) {
                    continue;
                }
                let border = x == 0 || y == 0 || x + 1 == self.w || y + 1 == self.h;
                if border && skip_border {
                    continue;
                }
                let out = (x > 0 && !self.at(x - 1, y))
                    || (x + 1 < self.w && !self.at(x + 1, y))
                    || (y > 0 && !self.at(x, y - 1))
                    || (y + 1 < self.h && !self.at(x, y + 1));
                if out {
                    px.push((x as isize + self.ox) as f64);
                    py.push((y as isize + self.oy) as f64);
                }
            }
        }
    }
}

/// The box of a fitted disc limited to the component's extent inside it (full-resolution
/// pixel edges, clipped to the image), the disc's coverage by the component and the component's
/// share inside the disc.
fn disc_box(
    patch: &Patch<'_>,
    c: Circle,
    g: &Grid<'_>,
    p: &RefineParams,
) -> Option<([f32; 4], f64, f64)> {
    let (mut n, mut inside) = (0usize, 0usize);
    let (mut x0, mut y0, mut x1, mut y1) = (isize::MAX, isize::MAX, isize::MIN, isize::MIN);
    for y in 0..patch.h {
        for x in 0..patch.w {
            if !patch.at(x, y) {
                continue;
            }
            n += 1;
            let (gx, gy) = (x as isize + patch.ox, y as isize + patch.oy);
            let d = ((gx as f64 - c.cx).powi(2) + (gy as f64 - c.cy).powi(2)).sqrt();
            if d <= c.r {
                inside += 1;
                x0 = x0.min(gx);
                y0 = y0.min(gy);
                x1 = x1.max(gx);
                y1 = y1.max(gy);
            }
        }
    }
    if inside == 0 {
        return None;
    }
    let f = g.factor as f64;
    let (cxf, cyf, rf) = (f * c.cx + f / 2.0, f * c.cy + f / 2.0, f * c.r + f / 2.0);
    let m = p.margin;
    let (w, h) = (g.width as f64, g.height as f64);
    let b = [
        (cxf - rf).max(f * x0 as f64 - m).clamp(0.0, w),
        (cyf - rf).max(f * y0 as f64 - m).clamp(0.0, h),
        (cxf + rf).min(f * x1 as f64 + f + m).clamp(0.0, w),
        (cyf + rf).min(f * y1 as f64 + f + m).clamp(0.0, h),
    ];
    let support = inside as f64 / (std::f64::consts::PI * c.r * c.r);
    Some((b.map(|v| v as f32), support, inside as f64 / n as f64))
}

impl RefineParams {
    /// Expected apple diameter at depth `z` (metres), full-resolution pixels, for colour `fx`.
    fn expected(&self, fx: f64, z: f64) -> f64 {
        self.k_diam * 2.0 * fx * self.apple_radius_m / (z + self.apple_radius_m)
    }

    /// Radius range of a fit in reduced cells for an expected diameter `d` (full-res px).
    fn radius_range(&self, d: f64, f: f64) -> (f64, f64) {
        (
            (self.r_lo * d - 1.0) / (2.0 * f),
            (self.r_hi * d - 1.0) / (2.0 * f),
        )
    }
}

/// Refine the detector's boxes `dets` of one frame (see the module docs); `fx` is the colour
/// camera's focal length in pixels.
pub fn refine(
    dets: Vec<Detection>,
    g: &Grid<'_>,
    fx: f64,
    p: &RefineParams,
    s: &mut Scratch,
) -> Vec<Detection> {
    let (w, h) = (g.w, g.h);
    let usable =
        fx.is_finite() && fx > 0.0 && p.apple_radius_m.is_finite() && p.apple_radius_m > 0.0;
    if !usable
        || w < 3
        || h < 3
        || g.strict.len() < w * h
        || g.loose.len() < w * h
        || g.z.len() < w * h
    {
        return dets;
    }
    let side = |d: &Detection| (d.x1 - d.x0).max(d.y1 - d.y0) as f64;
    // 2. Each box's depth.
    let mut zs = Vec::with_capacity(dets.len());
    for d in &dets {
        let (bx0, by0, bx1, by1) = g.cells(d, 0.0);
        s.values.clear();
        for y in by0..by1 {
            for x in bx0..bx1 {
                let z = g.z[y * w + x];
                if g.strict[y * w + x] != 0 && z > 0.0 {
                    s.values.push(z);
                }
            }
        }
        if s.values.len() < 4 {
            s.values.clear();
            let (qw, qh) = (bx1.saturating_sub(bx0) / 4, by1.saturating_sub(by0) / 4);
            for y in by0 + qh..by1.saturating_sub(qh) {
                for x in bx0 + qw..bx1.saturating_sub(qw) {
                    let z = g.z[y * w + x];
                    if z > 0.0 {
                        s.values.push(z);
                    }
                }
            }
        }
        zs.push(if s.values.len() >= 4 {
            median(&mut s.values)
        } else {
            None
        });
    }
    s.values.clear();
    for (d, z) in dets.iter().zip(&zs) {
        if let Some(z) = *z
            && z < p.z_max_front
        {
            let ratio = side(d) / p.expected(fx, z);
            if ratio > 0.8 && ratio < 1.5 {
                s.values.push(z as f32);
            }
        }
    }
    let fallback = if s.values.len() >= 3 {
        median(&mut s.values)
    } else {
        None
    };
    // 3. Refine the boxes that are too small for their depth.
    let mut out = Vec::with_capacity(dets.len());
    for (d, z) in dets.into_iter().zip(zs) {
        let s0 = side(&d);
        let edge = d.x0 <= 1.0
            || d.y0 <= 1.0
            || d.x1 as f64 >= g.width as f64 - 1.0
            || d.y1 as f64 >= g.height as f64 - 1.0;
        let z = z.or(fallback.filter(|_| s0 >= p.fallback_min_px));
        let Some(z) = z else {
            out.push(d);
            continue;
        };
        let dexp = p.expected(fx, z);
        if s0 >= p.keep_min * dexp {
            out.push(d);
            continue;
        }
        let refined = refine_box(&d, z, dexp, g, p, s);
        match refined {
            Some(b) => out.push(Detection {
                x0: b[0],
                y0: b[1],
                x1: b[2],
                y1: b[3],
                ..d
            }),
            None if edge => out.push(d),
            None => {}
        }
    }
    // 4. New seeds.
    seeds(&mut out, g, fx, fallback, p, s);
    // 5. NMS.
    super::nms(out, p.nms_iou, false)
}

/// The refined box of `d` at depth `z` (expected diameter `dexp`), or `None` when the fit fails.
fn refine_box(
    d: &Detection,
    z: f64,
    dexp: f64,
    g: &Grid<'_>,
    p: &RefineParams,
    s: &mut Scratch,
) -> Option<[f32; 4]> {
    let (w, h) = (g.w, g.h);
    let f = g.factor.max(1) as f64;
    let s0 = (d.x1 - d.x0).max(d.y1 - d.y0) as f64;
    let half = s0 / (2.0 * f) + dexp / f;
    let (cxb, cyb) = (
        (d.x0 + d.x1) as f64 / (2.0 * f),
        (d.y0 + d.y1) as f64 / (2.0 * f),
    );
    let wx0 = (cxb - half).clamp(0.0, w as f64) as usize;
    let wy0 = (cyb - half).clamp(0.0, h as f64) as usize;
    let wx1 = ((cxb + half).clamp(0.0, w as f64) as usize)
        .saturating_add(1)
        .min(w);
    let wy1 = ((cyb + half).clamp(0.0, h as f64) as usize)
        .saturating_add(1)
        .min(h);
    if wx1 <= wx0 + 1 || wy1 <= wy0 + 1 {
        return None;
    }
    let (ww, wh) = (wx1 - wx0, wy1 - wy0);
    s.win.clear();
    s.win.resize(ww * wh, 0);
    for y in 0..wh {
        for x in 0..ww {
            let i = (y + wy0) * w + x + wx0;
            let zc = g.z[i] as f64;
            s.win[y * ww + x] = (g.loose[i] != 0 && (zc == 0.0 || (zc - z).abs() <= p.dz)) as u8;
        }
    }
    let comps = components(&s.win, ww, wh, &mut s.labels, &mut s.parent);
    if comps.is_empty() {
        return None;
    }
    // The component holding most of the box's strict pixels.
    let mut votes = vec![0u32; comps.len() + 1];
    let (bx0, by0, bx1, by1) = g.cells(d, 0.0);
    let (bx0, by0, bx1, by1) = (bx0.max(wx0), by0.max(wy0), bx1.min(wx1), by1.min(wy1));
    for y in by0..by1 {
        for x in bx0..bx1 {
            if g.strict[y * w + x] != 0 {
                votes[s.labels[(y - wy0) * ww + x - wx0] as usize] += 1;
            }
        }
    }
    votes[0] = 0;
    let (best, &n) = votes
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0)))?;
    if n == 0 {
        return None;
    }
    for (m, &l) in s.win.iter_mut().zip(&s.labels) {
        *m = (l == best as u32) as u8;
    }
    let patch = Patch {
        mask: &s.win,
        w: ww,
        h: wh,
        ox: wx0 as isize,
        oy: wy0 as isize,
    };
    patch.boundary(true, &mut s.px, &mut s.py);
    let (r_lo, r_hi) = p.radius_range(dexp, f);
    let c = fit_circle(&s.px, &s.py, r_lo, r_hi)?;
    let (b, support, _) = disc_box(&patch, c, g, p)?;
    (support >= p.min_support).then_some(b)
}

/// Add boxes for apple-coloured components no box covers (see the module docs).
fn seeds(
    out: &mut Vec<Detection>,
    g: &Grid<'_>,
    fx: f64,
    fallback: Option<f64>,
    p: &RefineParams,
    s: &mut Scratch,
) {
    let (w, h) = (g.w, g.h);
    s.cover.clear();
    s.cover.resize(w * h, 0);
    for d in out.iter() {
        let (x0, y0, x1, y1) = g.cells(d, 2.0);
        for y in y0..y1 {
            s.cover[y * w + x0..y * w + x1.max(x0)]
                .iter_mut()
                .for_each(|c| *c = 1);
        }
    }
    for (c, &l) in s.cover.iter_mut().zip(g.loose) {
        *c = (l != 0 && *c == 0) as u8;
    }
    // Opening: erosion (the image border does not erode), then dilation.
    s.tmp.clear();
    s.tmp.resize(w * h, 0);
    morph(&mut s.cover, &mut s.tmp, w, h, false);
    morph(&mut s.cover, &mut s.tmp, w, h, true);
    let comps = components(&s.cover, w, h, &mut s.labels, &mut s.parent);
    for (k, c) in comps.iter().enumerate() {
        if c.area < p.seed_min_area {
            continue;
        }
        if let Some(b) = seed(k as u32 + 1, c, g, fx, fallback, p, s) {
            out.push(Detection {
                x0: b[0],
                y0: b[1],
                x1: b[2],
                y1: b[3],
                confidence: 0.5,
                class_id: 0,
            });
        }
    }
}

/// The box of one uncovered component `label` (extent `c`), if it is disc-like at a front-row
/// depth.
fn seed(
    label: u32,
    c: &Comp,
    g: &Grid<'_>,
    fx: f64,
    fallback: Option<f64>,
    p: &RefineParams,
    s: &mut Scratch,
) -> Option<[f32; 4]> {
    let w = g.w;
    let f = g.factor.max(1) as f64;
    let (x0, y0, x1, y1) = (
        c.x0 as usize,
        c.y0 as usize,
        c.x1 as usize + 1,
        c.y1 as usize + 1,
    );
    s.values.clear();
    for y in y0..y1 {
        for x in x0..x1 {
            let z = g.z[y * w + x];
            if s.labels[y * w + x] == label && z > 0.0 {
                s.values.push(z);
            }
        }
    }
    let z = if s.values.len() >= 10 {
        median(&mut s.values)
    } else {
        fallback
    }?;
    if z > p.z_max_front {
        return None;
    }
    let dexp = p.expected(fx, z);
    let rexp = dexp / (2.0 * f);
    // The depth-consistent part, padded by one empty cell all round.
    let (pw, ph) = (x1 - x0 + 2, y1 - y0 + 2);
    s.win.clear();
    s.win.resize(pw * ph, 0);
    for y in y0..y1 {
        for x in x0..x1 {
            let zc = g.z[y * w + x] as f64;
            let keep = s.labels[y * w + x] == label && (zc == 0.0 || (zc - z).abs() <= p.dz);
            s.win[(y - y0 + 1) * pw + x - x0 + 1] = keep as u8;
        }
    }
    let pieces = components(&s.win, pw, ph, &mut s.labels2, &mut s.parent2);
    let (k, piece) = pieces
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.area.cmp(&b.1.area).then(b.0.cmp(&a.0)))?;
    if (piece.area as f64) < p.seed_min_fill * std::f64::consts::PI * rexp * rexp {
        return None;
    }
    let keep = k as u32 + 1;
    for (m, &l) in s.win.iter_mut().zip(&s.labels2) {
        *m = (l == keep) as u8;
    }
    let patch = Patch {
        mask: &s.win,
        w: pw,
        h: ph,
        ox: x0 as isize - 1,
        oy: y0 as isize - 1,
    };
    // Boundary points in grid coordinates, without the image's border cells.
    let (ox, oy) = (x0 as f64 - 1.0, y0 as f64 - 1.0);
    let (px, py) = (&mut s.px, &mut s.py);
    px.clear();
    py.clear();
    for y in 0..ph {
        for x in 0..pw {
            if !patch.at(x, y) {
                continue;
            }
            let out = !patch.at(x - 1, y)
                || !patch.at(x + 1, y)
                || !patch.at(x, y - 1)
                || !patch.at(x, y + 1);
            let (gx, gy) = (x as f64 + ox, y as f64 + oy);
            let inner = gx > 0.0 && gy > 0.0 && gx < (g.w - 1) as f64 && gy < (g.h - 1) as f64;
            if out && inner {
                px.push(gx);
                py.push(gy);
            }
        }
    }
    let (r_lo, r_hi) = p.radius_range(dexp, f);
    let circle = fit_circle(&s.px, &s.py, r_lo, r_hi)?;
    let (b, support, inside) = disc_box(&patch, circle, g, p)?;
    (support >= p.seed_support && inside >= p.seed_inside).then_some(b)
}

#[cfg(test)]
mod tests {
    use super::*;

    const FX: f64 = 1000.0;

    /// A `w × h` grid with one apple disc (centre, radius in cells) at depth `z`: its loose
    /// mask is the disc, its strict mask only the disc's left third (a red blush), and the
    /// depth is `z` on the disc and 3 m behind.
    fn scene(
        w: usize,
        h: usize,
        (cx, cy, r): (f64, f64, f64),
        z: f32,
    ) -> (Vec<u8>, Vec<u8>, Vec<f32>) {
        let mut strict = vec![0u8; w * h];
        let mut loose = vec![0u8; w * h];
        let mut depth = vec![3.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as f64 - cx, y as f64 - cy);
                if dx * dx + dy * dy <= r * r {
                    loose[y * w + x] = 1;
                    depth[y * w + x] = z;
                    if dx < -r / 3.0 {
                        strict[y * w + x] = 1;
                    }
                }
            }
        }
        (strict, loose, depth)
    }

    fn grid<'a>(w: usize, h: usize, s: &'a [u8], l: &'a [u8], z: &'a [f32]) -> Grid<'a> {
        Grid {
            w,
            h,
            factor: 2,
            width: 2 * w as u32,
            height: 2 * h as u32,
            strict: s,
            loose: l,
            z,
        }
    }

    /// The disc's expected radius in cells at depth `z` for the default parameters.
    fn radius_at(z: f64) -> f64 {
        RefineParams::default().expected(FX, z) / 4.0
    }

    /// The full-resolution box of a disc of the grid (centre, radius in cells).
    fn apple_box(cx: f64, cy: f64, r: f64) -> [f32; 4] {
        [
            2.0 * (cx - r) as f32,
            2.0 * (cy - r) as f32,
            2.0 * (cx + r + 1.0) as f32,
            2.0 * (cy + r + 1.0) as f32,
        ]
    }

    /// [`refine`] with the default parameters and fresh scratch.
    fn run(dets: Vec<Detection>, g: &Grid<'_>) -> Vec<Detection> {
        refine(
            dets,
            g,
            FX,
            &RefineParams::default(),
            &mut Scratch::default(),
        )
    }

    fn det(b: [f32; 4], confidence: f32) -> Detection {
        Detection {
            x0: b[0],
            y0: b[1],
            x1: b[2],
            y1: b[3],
            confidence,
            class_id: 0,
        }
    }

    #[test]
    fn a_circle_is_recovered_from_its_boundary_and_its_radius_kept_in_range() {
        let (px, py): (Vec<f64>, Vec<f64>) = (0..40)
            .map(|k| {
                let a = k as f64 / 40.0 * std::f64::consts::TAU;
                (30.0 + 12.0 * a.cos(), 20.0 + 12.0 * a.sin())
            })
            .unzip();
        let c = fit_circle(&px, &py, 5.0, 20.0).expect("a fit");
        assert!(
            (c.cx - 30.0).abs() < 0.01 && (c.cy - 20.0).abs() < 0.01,
            "{c:?}"
        );
        assert!((c.r - 12.0).abs() < 0.01, "{c:?}");
        let clamped = fit_circle(&px, &py, 5.0, 10.0).expect("a fit");
        assert!(clamped.r <= 10.0 + 1e-9, "{clamped:?}");
        assert!((clamped.cx - 30.0).abs() < 0.5, "{clamped:?}");
        assert_eq!(fit_circle(&px[..7], &py[..7], 5.0, 20.0), None);
    }

    #[test]
    fn a_box_over_the_blush_only_grows_to_the_whole_apple() {
        let (w, h, z) = (160, 120, 1.2);
        let r = radius_at(z);
        let (s, l, d) = scene(w, h, (80.0, 60.0, r), z as f32);
        let g = grid(w, h, &s, &l, &d);
        // The blush's box: the left third of the disc, in full-resolution pixels.
        let blush = det(
            [
                2.0 * (80.0 - r) as f32,
                2.0 * (60.0 - 0.7 * r) as f32,
                2.0 * (80.0 - r / 3.0) as f32,
                2.0 * (60.0 + 0.7 * r) as f32,
            ],
            0.8,
        );
        let out = run(vec![blush], &g);
        assert_eq!(out.len(), 1, "{out:?}");
        let truth = apple_box(80.0, 60.0, r);
        let iou = super::super::iou(out[0].rect(), truth);
        assert!(
            iou > 0.8,
            "IoU {iou} of {:?} with the apple {truth:?}",
            out[0]
        );
        assert!(
            super::super::iou(blush.rect(), truth) < 0.5,
            "the blush box was a near miss"
        );
        assert_eq!(out[0].confidence, 0.8);
    }

    #[test]
    fn an_apple_colour_missed_is_seeded_and_a_box_right_for_its_depth_is_kept() {
        let (w, h, z) = (200, 120, 1.0);
        let r = radius_at(z);
        let (_, mut l, d) = scene(w, h, (50.0, 60.0, r), z as f32);
        let s = vec![0u8; w * h];
        // A second apple, found by colour with a box of the right size: left alone.
        let (s2, l2, _) = scene(w, h, (150.0, 60.0, r), z as f32);
        let mut s = s;
        let mut d = d;
        for i in 0..w * h {
            if l2[i] != 0 {
                l[i] = 1;
                s[i] = s2[i] | 1;
                d[i] = z as f32;
            }
        }
        let good = det(apple_box(150.0, 60.0, r), 0.9);
        let g = grid(w, h, &s, &l, &d);
        let out = run(vec![good], &g);
        assert_eq!(out.len(), 2, "{out:?}");
        assert!(out.contains(&good));
        let seed = out.iter().find(|b| **b != good).expect("a seed");
        assert_eq!(seed.confidence, 0.5);
        let truth = apple_box(50.0, 60.0, r);
        assert!(
            super::super::iou(seed.rect(), truth) > 0.8,
            "{seed:?} vs {truth:?}"
        );
    }

    #[test]
    fn a_box_that_cannot_be_fitted_is_dropped_inside_the_image_and_kept_at_its_edge() {
        let (w, h) = (160, 120);
        // Depth says "an apple at 1 m" but the colour masks hold only a few stray cells.
        let mut s = vec![0u8; w * h];
        for (x, y) in [(40, 40), (41, 40), (0, 60), (1, 60)] {
            s[y * w + x] = 1;
        }
        let l = s.clone();
        let d = vec![1.0f32; w * h];
        let g = grid(w, h, &s, &l, &d);
        // Both boxes are far too small for an apple at 1 m, and their few apple-coloured cells
        // give fewer than 8 boundary points.
        let inside = det([76.0, 76.0, 90.0, 90.0], 0.7);
        let edge = det([0.0, 110.0, 14.0, 124.0], 0.7);
        let out = run(vec![inside, edge], &g);
        assert_eq!(out, vec![edge]);
    }

    #[test]
    fn a_wall_registers_at_its_depth_and_missing_depth_stays_empty() {
        let k = Intrinsics {
            width: 64,
            height: 48,
            fx: 50.0,
            fy: 50.0,
            cx: 31.5,
            cy: 23.5,
        };
        let mut m = vec![2.0f32; 64 * 48];
        m[0] = f32::NAN;
        m[1] = 0.0;
        let img = DepthImage {
            width: 64,
            height: 48,
            m,
        };
        let mut s = Scratch::default();
        register(&img, &k, &k, &Pose::identity(), (32, 24, 2), &mut s);
        assert_eq!(s.z.len(), 32 * 24);
        let filled = s.z.iter().filter(|&&z| z > 0.0).count();
        assert!(filled >= 32 * 24 - 2, "{filled} cells with depth");
        assert!(s.z.iter().all(|&z| z == 0.0 || (z - 2.0).abs() < 1e-6));
        // An empty depth image registers to nothing.
        let empty = DepthImage {
            width: 64,
            height: 48,
            m: vec![0.0; 64 * 48],
        };
        register(&empty, &k, &k, &Pose::identity(), (32, 24, 2), &mut s);
        assert!(s.z.iter().all(|&z| z == 0.0));
    }

    #[test]
    fn the_dispatched_registration_gives_the_portable_bits() {
        // A tilted, shifted camera pair and a depth image with every kind of value (valid,
        // 0, NaN, infinite, negative, behind the camera after the move): `register` (AVX2 on
        // a CPU that has it) must fill the same cells with the same bits as `register_any`.
        let depth_k = Intrinsics {
            width: 61,
            height: 47,
            fx: 52.0,
            fy: 51.0,
            cx: 30.2,
            cy: 22.9,
        };
        let rgb_k = Intrinsics {
            width: 96,
            height: 70,
            fx: 70.0,
            fy: 70.5,
            cx: 47.3,
            cy: 34.6,
        };
        let half = 0.1f64.sin();
        let pose = Pose::from_tq([0.05, -0.02, 0.01], [0.0, half, 0.0, 0.1f64.cos()]).unwrap();
        let mut seed = 12345u32;
        let m: Vec<f32> = (0..61 * 47)
            .map(|_| {
                seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                match seed >> 28 {
                    0 => 0.0,
                    1 => f32::NAN,
                    2 => f32::INFINITY,
                    3 => -1.0,
                    4 => 1e-4,
                    _ => 0.5 + (seed >> 8) as f32 / (1u32 << 24) as f32 * 4.0,
                }
            })
            .collect();
        let img = DepthImage {
            width: 61,
            height: 47,
            m,
        };
        let (mut a, mut b) = (Scratch::default(), Scratch::default());
        register(&img, &depth_k, &rgb_k, &pose, (48, 35, 2), &mut a);
        register_any(&img, &depth_k, &rgb_k, &pose, (48, 35, 2), &mut b);
        let bits = |s: &Scratch| s.z.iter().map(|z| z.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a), bits(&b));
        assert!(a.z.iter().filter(|&&z| z > 0.0).count() > 500);
    }

    #[test]
    fn boxes_outside_the_image_or_not_finite_and_bad_parameters_do_not_panic() {
        let (w, h, z) = (160, 120, 1.2);
        let (s, l, d) = scene(w, h, (80.0, 60.0, radius_at(z)), z as f32);
        let g = grid(w, h, &s, &l, &d);
        let odd = vec![
            det([400.0, 230.0, 410.0, 240.0], 0.9),
            det([f32::NEG_INFINITY, 10.0, f32::INFINITY, 20.0], 0.9),
            det([f32::NAN, 10.0, 20.0, f32::NAN], 0.9),
            det([50.0, 50.0, 40.0, 40.0], 0.9),
            det([1e30, 1e30, 1e30 + 1.0, 1e30 + 1.0], 0.9),
        ];
        let p = RefineParams::default();
        let mut sc = Scratch::default();
        let _ = refine(odd.clone(), &g, FX, &p, &mut sc);
        // Unusable parameters leave the boxes as they are (compared as text: NaN ≠ NaN).
        let same = |a: Vec<Detection>| assert_eq!(format!("{a:?}"), format!("{odd:?}"));
        for fx in [f64::NAN, 0.0, -5.0] {
            same(refine(odd.clone(), &g, fx, &p, &mut sc));
        }
        let nan = RefineParams {
            apple_radius_m: f64::NAN,
            ..p
        };
        same(refine(odd.clone(), &g, FX, &nan, &mut sc));
    }
}
