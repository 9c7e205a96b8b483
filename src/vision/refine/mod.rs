//! Depth-guided refinement of the `color` detector's boxes.
//!
//! Colour alone sees the red blush of a two-tone apple and misses its yellow side, so many boxes
//! cover only part of their apple (a near miss at IoU < 0.5, which costs precision and recall
//! at once), and some yellow apples are not found at all. The depth image says how large an apple
//! at that distance must look, and which pixels around a box lie at the apple's depth. With
//! both, per frame:
//!
//! 1. **Register** the depth image into the detector's reduced grid
//!    ([`register`](fn@register)): every valid depth pixel is moved to the colour camera
//!    (intrinsics and the colour ← depth transform) and splatted on the 2×2 nearest cells, the
//!    nearest depth winning.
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
//! refinement; the connected components and morphology are the ones the detector uses
//! (`vision::mask`).

mod circle;
mod register;
mod seeds;

use super::Detection;
use super::mask::{components, keep_label, most_voted};
use circle::{Patch, disc_box};

pub use circle::{Circle, fit_circle};
pub use register::register;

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
    /// The registered depth of the last [`register`](fn@register).
    pub z: Vec<f32>,
    /// [`register`](fn@register)'s grid with a spare cell all round.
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
    seeds::seeds(&mut out, g, fx, fallback, p, s);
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
    let (best, n) = most_voted(&votes);
    if n == 0 {
        return None;
    }
    keep_label(&mut s.win, &s.labels, best);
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
