//! The `color` detector: apples from colour and shape, no model needed.
//!
//! 1. **Downsample and classify** in one pass: each `factor × factor` block of the colour image
//!    is averaged and called apple-coloured when it is red or pink (`r − g ≥ red_min +
//!    brown_slope·max(0, g − b)` and `g − b ≤ pink_max`, so that brown wood stays out), strongly red (`r − g ≥ strong_red_min`), or
//!    blush yellow (`r − g ≥ yellow_red_min`, `r − b ≥ yellow_blue_min`, `r ≥ yellow_r_min`).
//! 2. **Close** the mask (`close`, 3×3 dilation then erosion) to fill highlights and leaf-edge
//!    nicks, and optionally **cut** it where redness has a strong edge (`edge_max`, off by
//!    default: it fragments shaded apples).
//! 3. **Connected components** (8-connected); components smaller than `min_area_px` go.
//! 4. **Split touching apples**: a chamfer distance transform of each component's bright core
//!    (pixels at least `core_luma_ratio` (0.8) of the component's median brightness: the shaded rims
//!    between touching apples drop out); its local maxima
//!    are apple centres with the inscribed radius as their value. Peaks are taken largest first;
//!    a peak joins an earlier one unless the distance transform dips along the segment between
//!    them below `neck_ratio` of the smaller radius (a neck between two discs). Apples that
//!    overlap without a neck: the discs of the peaks (× `cover_scale`) cover the component; an
//!    uncovered part whose inscribed radius is still `split_ratio` of the largest is one more.
//! 5. **Boxes**: a marker-controlled watershed on the distance transform gives each peak its
//!    pixels; the box is their extent in colour pixels. The confidence is the product of the
//!    square roots of how much of the box's inscribed ellipse the pixels fill, of the box's
//!    aspect (none for a box that reaches the image edge: the edge cut the apple) and of the
//!    region's redness (mean r − g against `full_red`), times the size against `full_radius_px`.
//! 6. **Merge pieces** of one apple (parted by a leaf): touching boxes whose union is about
//!    square and at most `merge_area_ratio` times the larger one merge; then `min_confidence`.
//!
//! Everything runs at reduced resolution in flat `Vec`s without per-pixel allocation; a 1080p
//! frame at `factor` 2 takes a few milliseconds of one core.

use super::Detection;
use crate::image::RgbImage;

/// The colour detector's parameters (see the module docs for what each does).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColorParams {
    /// Downsampling factor (block size) before segmentation.
    pub factor: u32,
    /// Red/pink pixels: minimum `r − g`.
    pub red_min: i32,
    /// Red/pink pixels: maximum `g − b` (brown wood has `g` well above `b`).
    pub pink_max: i32,
    /// Red/pink pixels need `r − g ≥ red_min + brown_slope·max(0, g − b)`: the browner, the
    /// redder a pixel must be.
    pub brown_slope: i32,
    /// Strongly red pixels: minimum `r − g`, whatever `b` is.
    pub strong_red_min: i32,
    /// Yellow blush: minimum `r − g`.
    pub yellow_red_min: i32,
    /// Yellow blush: minimum `r − b`.
    pub yellow_blue_min: i32,
    /// Yellow blush: minimum `r`.
    pub yellow_r_min: i32,
    /// Close the mask (3×3) before labelling.
    pub close: bool,
    /// Smallest component kept, in reduced pixels.
    pub min_area_px: u32,
    /// Smallest peak radius (inscribed radius) that makes an apple, reduced pixels.
    pub min_radius_px: f32,
    /// Radius from which the size factor of the confidence is 1, reduced pixels.
    pub full_radius_px: f32,
    /// Overlapping apples: an uncovered part whose inscribed radius reaches this share of the
    /// component's largest is one more apple; 0 turns it off.
    pub split_ratio: f32,
    /// Peaks and necks are looked for among pixels at least this share of the component's
    /// median brightness (the dark rims between touching apples drop out); 0 uses every pixel.
    pub core_luma_ratio: f32,
    /// Peaks cover their disc of this many radii when looking for uncovered parts.
    pub cover_scale: f32,
    /// Mean `r − g` of a region from which colour no longer lowers the confidence (wood is
    /// barely redder than `red_min`; apples are much redder).
    pub full_red: f32,
    /// Two peaks are two apples when the distance transform between them dips below this share
    /// of the smaller radius.
    pub neck_ratio: f32,
    /// Mask pixels where the red channel's Sobel gradient (per pixel, 0–255 units) reaches this
    /// are cut, to separate overlapping apples at their rims; 0 turns it off.
    pub edge_max: f32,
    /// Touching boxes whose union is at most this many times the larger box (and about square)
    /// are pieces of one apple and merge; 0 turns merging off.
    pub merge_area_ratio: f32,
    /// …and whose union's longer side is at most this many times the longer side of the
    /// larger box (two whole apples side by side or diagonal never merge).
    pub merge_side_ratio: f32,
    /// Also build the loose mask ([`Scratch::loose`]: strict, or `r − g ≥ 0` and `r − b ≥`
    /// this), for [`super::refine`]; `None` skips it.
    pub loose_rb_min: Option<i32>,
    /// Detections below this confidence are dropped.
    pub min_confidence: f32,
}

impl Default for ColorParams {
    fn default() -> Self {
        ColorParams {
            factor: 2,
            red_min: 18,
            pink_max: 8,
            brown_slope: 2,
            strong_red_min: 60,
            yellow_red_min: 5,
            yellow_blue_min: 70,
            yellow_r_min: 120,
            close: true,
            min_area_px: 12,
            min_radius_px: 1.5,
            full_radius_px: 5.0,
            full_red: 45.0,
            split_ratio: 0.0,
            core_luma_ratio: 0.8,
            cover_scale: 1.1,
            neck_ratio: 0.6,
            edge_max: 0.0,
            merge_area_ratio: 1.6,
            merge_side_ratio: 1.25,
            min_confidence: 0.5,
            loose_rb_min: None,
        }
    }
}

impl ColorParams {
    /// The strict colour rule (module docs, step 1) for one pixel or block mean, as defined
    /// (saturating), for callers that classify a few pixels; `classify` applies the same rule
    /// to whole rows.
    pub fn is_apple(&self, r: i32, g: i32, b: i32) -> bool {
        let (rg, gb) = (r - g, g - b);
        let brown = self
            .red_min
            .saturating_add(self.brown_slope.saturating_mul(gb.max(0)));
        (rg >= brown && gb <= self.pink_max)
            || rg >= self.strong_red_min
            || (rg >= self.yellow_red_min
                && r - b >= self.yellow_blue_min
                && r >= self.yellow_r_min)
    }
}

/// Reusable buffers, so that a detector called frame after frame does not allocate.
#[derive(Debug, Default)]
pub struct Scratch {
    /// The closed strict mask of the last frame (reduced grid, 1 = apple-coloured).
    pub mask: Vec<u8>,
    /// The closed loose mask of the last frame, when `loose_rb_min` is set.
    pub loose: Vec<u8>,
    red: Vec<u8>,
    luma: Vec<u8>,
    member: Vec<bool>,
    tmp: Vec<u8>,
    labels: Vec<u32>,
    parent: Vec<u32>,
    dist: Vec<u16>,
    /// One reduced row's block means (red, green, blue) while classifying.
    means: Vec<i32>,
    /// The components of `mask` behind `labels`, when the labels are this frame's.
    comps: Vec<Comp>,
    labels_are_mask: bool,
}

impl Scratch {
    /// The last frame's labelling of [`Scratch::mask`] (8-connected, 1-based labels, one per
    /// cell) and its components; `None` when the last frame was not labelled. (With `edge_max`,
    /// the mask is cut in place before it is labelled, so the two still agree.)
    pub fn mask_labels(&self) -> Option<(&[u32], &[Comp])> {
        (self.labels_are_mask && self.labels.len() == self.mask.len())
            .then_some((&self.labels[..], &self.comps[..]))
    }
}

/// A component's extent in reduced pixels (inclusive) and its pixel count.
#[derive(Debug, Clone, Copy)]
pub struct Comp {
    pub x0: u32,
    pub y0: u32,
    pub x1: u32,
    pub y1: u32,
    pub area: u32,
}

/// Chamfer weights (3-4): distances are in thirds of a pixel.
const D1: u16 = 3;
const D2: u16 = 4;

/// Detect apples in `img`.
pub fn detect(img: &RgbImage, p: &ColorParams, s: &mut Scratch) -> Vec<Detection> {
    let f = p.factor.max(1);
    let (w, h) = (img.width / f, img.height / f);
    if w < 3 || h < 3 || img.data.len() < (img.width as usize * img.height as usize * 3) {
        // No masks for this frame (none of the last frame's may be taken for it).
        s.mask.clear();
        s.loose.clear();
        s.labels_are_mask = false;
        return Vec::new();
    }
    classify(img, p, f, w, h, s);
    if p.close {
        close(&mut s.mask, &mut s.tmp, w as usize, h as usize);
        if p.loose_rb_min.is_some() {
            close(&mut s.loose, &mut s.tmp, w as usize, h as usize);
        }
    }
    if p.edge_max > 0.0 {
        cut_edges(&mut s.mask, &s.red, w as usize, h as usize, p.edge_max);
    }
    let comps = components(
        &s.mask,
        w as usize,
        h as usize,
        &mut s.labels,
        &mut s.parent,
    );
    let mut out = Vec::new();
    for (label, c) in comps.iter().enumerate() {
        if c.area < p.min_area_px {
            continue;
        }
        split(c, label as u32 + 1, w as usize, p, f, s, &mut out);
    }
    s.comps = comps;
    s.labels_are_mask = true;
    if p.merge_area_ratio > 0.0 {
        merge_fragments(&mut out, p, f as f32);
    }
    out.retain(|d| d.confidence >= p.min_confidence);
    out
}

/// Merge pieces of one apple (parted by a leaf, or split at a highlight): two boxes that touch
/// or overlap are merged when their union is apple-shaped (aspect ≥ 0.7) and at most
/// `merge_area_ratio` times the larger box. Repeats until nothing merges; the merged box keeps
/// the higher confidence.
fn merge_fragments(dets: &mut Vec<Detection>, p: &ColorParams, f: f32) {
    let gap = 2.0 * f;
    loop {
        let mut best: Option<(usize, usize, f32)> = None;
        for i in 0..dets.len() {
            for j in i + 1..dets.len() {
                let (a, b) = (dets[i], dets[j]);
                let touching = a.x0 <= b.x1 + gap
                    && b.x0 <= a.x1 + gap
                    && a.y0 <= b.y1 + gap
                    && b.y0 <= a.y1 + gap;
                if !touching {
                    continue;
                }
                let u = [
                    a.x0.min(b.x0),
                    a.y0.min(b.y0),
                    a.x1.max(b.x1),
                    a.y1.max(b.y1),
                ];
                let (uw, uh) = (u[2] - u[0], u[3] - u[1]);
                let ratio = uw * uh / a.area().max(b.area()).max(1.0);
                let aspect = uw.min(uh) / uw.max(uh).max(1.0);
                let side = |d: &Detection| (d.x1 - d.x0).max(d.y1 - d.y0);
                let grows = uw.max(uh) / side(&a).max(side(&b)).max(1.0);
                if aspect >= 0.7
                    && ratio <= p.merge_area_ratio
                    && grows <= p.merge_side_ratio
                    && best.is_none_or(|x| ratio < x.2)
                {
                    best = Some((i, j, ratio));
                }
            }
        }
        let Some((i, j, _)) = best else { break };
        let b = dets.swap_remove(j);
        let a = &mut dets[i];
        a.x0 = a.x0.min(b.x0);
        a.y0 = a.y0.min(b.y0);
        a.x1 = a.x1.max(b.x1);
        a.y1 = a.y1.max(b.y1);
        a.confidence = a.confidence.max(b.confidence);
    }
}

/// Step 1 (downsample and classify) for the whole frame, one reduced row at a time: the row's
/// block means first ([`block_means`]), then the colour rules over them ([`classify_row`]).
///
/// Two passes instead of one per-pixel loop: the rules then run over plain `i32` rows with no
/// branches and no bounds checks, which the compiler turns into vector code (the one-pass loop
/// was the detector's largest cost, about 27 cycles a reduced pixel).
fn classify(img: &RgbImage, p: &ColorParams, f: u32, w: u32, h: u32, s: &mut Scratch) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: `classify_avx2` only requires AVX2, which the CPU has just reported.
        return unsafe { classify_avx2(img, p, f, w, h, s) };
    }
    classify_any(img, p, f, w, h, s)
}

/// [`classify_any`] compiled for AVX2: the same code and the same bits (integer arithmetic
/// only), with the block sums and the rules twice as many lanes wide as the baseline's.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn classify_avx2(img: &RgbImage, p: &ColorParams, f: u32, w: u32, h: u32, s: &mut Scratch) {
    classify_any(img, p, f, w, h, s)
}

/// [`classify`] for any CPU; inlined into each compiled variant.
#[inline(always)]
fn classify_any(img: &RgbImage, p: &ColorParams, f: u32, w: u32, h: u32, s: &mut Scratch) {
    let Scratch {
        mask,
        loose,
        red,
        luma,
        means,
        ..
    } = s;
    let (w, h, f) = (w as usize, h as usize, f as usize);
    for v in [&mut *mask, &mut *red, &mut *luma] {
        v.clear();
        v.resize(w * h, 0);
    }
    loose.clear();
    if p.loose_rb_min.is_some() {
        loose.resize(w * h, 0);
    }
    means.resize(3 * w, 0);
    for y in 0..h {
        block_means(img, f, y, w, means);
        let (r, rest) = means.split_at(w);
        let (g, b) = rest.split_at(w);
        let row = y * w..(y + 1) * w;
        let rows = Rows {
            mask: &mut mask[row.clone()],
            red: &mut red[row.clone()],
            luma: &mut luma[row.clone()],
            loose: loose.get_mut(row),
        };
        classify_row(p, (r, g, b), rows);
    }
}

/// The means of the `f × f` blocks of reduced row `y`: red, green and blue, `w` each, one after
/// another in `out`. Sums are non-negative, so for the default factor 2 a shift is the division.
#[inline(always)]
fn block_means(img: &RgbImage, f: usize, y: usize, w: usize, out: &mut [i32]) {
    let stride = img.width as usize * 3;
    let (r, rest) = out.split_at_mut(w);
    let (g, b) = rest.split_at_mut(w);
    if f == 2 {
        let r0 = &img.data[2 * y * stride..2 * y * stride + w * 6];
        let r1 = &img.data[(2 * y + 1) * stride..(2 * y + 1) * stride + w * 6];
        // The two rows' sum first (a plain vector loop), then the pixel pairs of that sum, as
        // arrays so that every index is known to be in bounds.
        let mut pairs = [[0u16; 6]; 64];
        for (((r0, r1), r), (g, b)) in r0
            .as_chunks::<384>()
            .0
            .iter()
            .zip(r1.as_chunks::<384>().0)
            .zip(r.chunks_exact_mut(64))
            .zip(g.chunks_exact_mut(64).zip(b.chunks_exact_mut(64)))
        {
            for (p, (a, c)) in pairs.as_flattened_mut().iter_mut().zip(r0.iter().zip(r1)) {
                *p = *a as u16 + *c as u16;
            }
            for (i, p) in pairs.iter().enumerate() {
                r[i] = ((p[0] + p[3]) >> 2) as i32;
                g[i] = ((p[1] + p[4]) >> 2) as i32;
                b[i] = ((p[2] + p[5]) >> 2) as i32;
            }
        }
        // The last pixels of a row that is not a whole number of 64.
        block_means_any(img, f, y, w / 64 * 64..w, (r, g, b));
        return;
    }
    block_means_any(img, f, y, 0..w, (r, g, b));
}

/// [`block_means`] for any factor, one block at a time, for the blocks `xs` of the row.
#[inline(always)]
fn block_means_any(
    img: &RgbImage,
    f: usize,
    y: usize,
    xs: std::ops::Range<usize>,
    (r, g, b): (&mut [i32], &mut [i32], &mut [i32]),
) {
    let stride = img.width as usize * 3;
    let n = (f * f) as i32;
    for x in xs {
        let (mut sr, mut sg, mut sb) = (0i32, 0i32, 0i32);
        for dy in 0..f {
            let base = (y * f + dy) * stride + x * f * 3;
            for px in img.data[base..base + f * 3].chunks_exact(3) {
                sr += px[0] as i32;
                sg += px[1] as i32;
                sb += px[2] as i32;
            }
        }
        (r[x], g[x], b[x]) = (sr / n, sg / n, sb / n);
    }
}

/// One reduced row's outputs of [`classify_row`].
struct Rows<'a> {
    mask: &'a mut [u8],
    red: &'a mut [u8],
    luma: &'a mut [u8],
    loose: Option<&'a mut [u8]>,
}

/// The colour rules (module docs, step 1) over one row of block means `(r, g, b)`: the strict
/// mask, redness `r − g` and brightness, and the loose mask when asked for. Non-short-circuit
/// `&`/`|` keep the loop branch-free.
#[inline(always)]
fn classify_row(p: &ColorParams, rgb: (&[i32], &[i32], &[i32]), out: Rows<'_>) {
    // The thresholds as plain locals. Within ±4,096 (every sensible setting) the sums below
    // cannot overflow and plain arithmetic is the rule's saturating arithmetic exactly; a
    // setting beyond that takes the rule as defined, saturating, per pixel (slower, same bits).
    // The choice is made once per row, outside the loops, so that the plain loops vectorise.
    let params = [
        p.red_min,
        p.brown_slope,
        p.pink_max,
        p.strong_red_min,
        p.yellow_red_min,
        p.yellow_blue_min,
        p.yellow_r_min,
        p.loose_rb_min.unwrap_or(0),
    ];
    if params.iter().all(|v| v.abs() <= 4096) {
        classify_row_with::<true>(params, rgb, out);
    } else {
        classify_row_with::<false>(params, rgb, out);
    }
}

/// [`classify_row`] with the thresholds `params` (in its order), in plain (`PLAIN`) or
/// saturating arithmetic.
#[inline(always)]
fn classify_row_with<const PLAIN: bool>(
    params: [i32; 8],
    (r, g, b): (&[i32], &[i32], &[i32]),
    out: Rows<'_>,
) {
    let [
        red_min,
        slope,
        pink_max,
        strong,
        yellow_rg,
        yellow_rb,
        yellow_r,
        loose_rb,
    ] = params;
    let apple = move |r: i32, g: i32, b: i32| {
        let (rg, gb) = (r - g, g - b);
        let brown = if PLAIN {
            red_min + slope * gb.max(0)
        } else {
            red_min.saturating_add(slope.saturating_mul(gb.max(0)))
        };
        ((rg >= brown) & (gb <= pink_max))
            | (rg >= strong)
            | ((rg >= yellow_rg) & (r - b >= yellow_rb) & (r >= yellow_r))
    };
    let n = [
        r.len(),
        g.len(),
        b.len(),
        out.mask.len(),
        out.red.len(),
        out.luma.len(),
    ]
    .into_iter()
    .min()
    .unwrap_or(0);
    let (r, g, b) = (&r[..n], &g[..n], &b[..n]);
    let (mask, red, luma) = (&mut out.mask[..n], &mut out.red[..n], &mut out.luma[..n]);
    for i in 0..n {
        let (r, g, b) = (r[i], g[i], b[i]);
        red[i] = (r - g).clamp(0, 255) as u8;
        luma[i] = ((r + g + b) as u32 / 3).min(255) as u8;
        mask[i] = apple(r, g, b) as u8;
    }
    if let Some(loose) = out.loose {
        let n = n.min(loose.len());
        let loose = &mut loose[..n];
        for i in 0..n {
            let (r, g, b) = (r[i], g[i], b[i]);
            loose[i] = (apple(r, g, b) | ((r - g >= 0) & (r - b >= loose_rb))) as u8;
        }
    }
}

/// Remove mask pixels on strong edges of the redness (r − g) channel (Sobel magnitude / 8 ≥ `edge_max`):
/// the rim of a front apple against one behind it, which colour alone cannot separate.
fn cut_edges(mask: &mut [u8], red: &[u8], w: usize, h: usize, edge_max: f32) {
    let t = (edge_max.clamp(0.0, 1e6) * 8.0) as i64;
    let t2 = t * t;
    for y in 1..h.saturating_sub(1) {
        for x in 1..w - 1 {
            let i = y * w + x;
            if mask[i] == 0 {
                continue;
            }
            let v = |dx: isize, dy: isize| red[(i as isize + dy * w as isize + dx) as usize] as i32;
            let gx = v(1, -1) + 2 * v(1, 0) + v(1, 1) - v(-1, -1) - 2 * v(-1, 0) - v(-1, 1);
            let gy = v(-1, 1) + 2 * v(0, 1) + v(1, 1) - v(-1, -1) - 2 * v(0, -1) - v(1, -1);
            if (gx as i64) * (gx as i64) + (gy as i64) * (gy as i64) >= t2 {
                // Marked 2 so that later pixels still see the original neighbourhood.
                mask[i] = 2;
            }
        }
    }
    for m in mask.iter_mut() {
        if *m == 2 {
            *m = 0;
        }
    }
}

/// 3×3 closing: dilation then erosion, each separable (rows, then columns). The image border
/// counts as background for the erosion, so nothing grows into the edge.
fn close(mask: &mut [u8], tmp: &mut Vec<u8>, w: usize, h: usize) {
    tmp.clear();
    tmp.resize(w * h, 0);
    morph(mask, tmp, w, h, true);
    morph(mask, tmp, w, h, false);
}

/// One 3×3 dilation (`dilate`) or erosion of `mask`, separable; outside the image counts as
/// background for the dilation and as foreground for the erosion.
pub(super) fn morph(mask: &mut [u8], tmp: &mut [u8], w: usize, h: usize, dilate: bool) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: `morph_avx2` only requires AVX2, which the CPU has just reported.
        return unsafe { morph_avx2(mask, tmp, w, h, dilate) };
    }
    morph_any(mask, tmp, w, h, dilate)
}

/// [`morph_any`] compiled for AVX2 (32 cells a step; the same bits).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn morph_avx2(mask: &mut [u8], tmp: &mut [u8], w: usize, h: usize, dilate: bool) {
    morph_any(mask, tmp, w, h, dilate)
}

#[inline(always)]
fn morph_any(mask: &mut [u8], tmp: &mut [u8], w: usize, h: usize, dilate: bool) {
    if dilate {
        morph_op::<true>(mask, tmp, w, h);
    } else {
        morph_op::<false>(mask, tmp, w, h);
    }
}

/// [`morph`] for one operation, with the image edges handled apart so that the inner loops over
/// whole rows have no branches (they vectorise; a check per pixel made this several times
/// slower).
#[inline(always)]
fn morph_op<const DILATE: bool>(mask: &mut [u8], tmp: &mut [u8], w: usize, h: usize) {
    let op = |a: u8, b: u8| if DILATE { a | b } else { a & b };
    let edge = if DILATE { 0 } else { 1 };
    if w == 0 || h == 0 || mask.len() < w * h || tmp.len() < w * h {
        return;
    }
    for (src, dst) in mask.chunks_exact(w).zip(tmp.chunks_exact_mut(w)).take(h) {
        if w == 1 {
            dst[0] = op(op(edge, src[0]), edge);
            continue;
        }
        dst[0] = op(op(edge, src[0]), src[1]);
        dst[w - 1] = op(op(src[w - 2], src[w - 1]), edge);
        for (d, s) in dst[1..w - 1].iter_mut().zip(src.windows(3)) {
            *d = op(op(s[0], s[1]), s[2]);
        }
    }
    for y in 0..h {
        let row = |r: usize| &tmp[r * w..(r + 1) * w];
        let out = &mut mask[y * w..(y + 1) * w];
        match (y > 0, y + 1 < h) {
            (true, true) => {
                let (u, m, d) = (row(y - 1), row(y), row(y + 1));
                for (((o, &u), &m), &d) in out.iter_mut().zip(u).zip(m).zip(d) {
                    *o = op(op(u, m), d);
                }
            }
            (up, down) => {
                let m = row(y);
                for (x, o) in out.iter_mut().enumerate() {
                    let u = if up { tmp[(y - 1) * w + x] } else { edge };
                    let d = if down { tmp[(y + 1) * w + x] } else { edge };
                    *o = op(op(u, m[x]), d);
                }
            }
        }
    }
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let g = parent[parent[i as usize] as usize];
        parent[i as usize] = g;
        i = g;
    }
    i
}

/// Two-pass 8-connected labelling with union-find; labels are 1-based and dense, in raster
/// order of each component's first pixel.
pub(super) fn components(
    mask: &[u8],
    w: usize,
    h: usize,
    labels: &mut Vec<u32>,
    parent: &mut Vec<u32>,
) -> Vec<Comp> {
    labels.clear();
    labels.resize(w * h, 0);
    parent.clear();
    parent.push(0);
    for y in 0..h {
        let row = &mask[y * w..(y + 1) * w];
        let mut x = next_set(row, 0);
        while x < w {
            let mut best = 0u32;
            let mut neigh = [0u32; 4];
            if x > 0 {
                neigh[0] = labels[y * w + x - 1];
            }
            if y > 0 {
                neigh[1] = labels[(y - 1) * w + x];
                if x > 0 {
                    neigh[2] = labels[(y - 1) * w + x - 1];
                }
                if x + 1 < w {
                    neigh[3] = labels[(y - 1) * w + x + 1];
                }
            }
            for &l in &neigh {
                if l != 0 {
                    let r = find(parent, l);
                    if best == 0 {
                        best = r;
                    } else if r != best {
                        let (a, b) = (best.min(r), best.max(r));
                        parent[b as usize] = a;
                        best = a;
                    }
                }
            }
            if best == 0 {
                best = parent.len() as u32;
                parent.push(best);
            }
            labels[y * w + x] = best;
            x = next_set(row, x + 1);
        }
    }
    // Dense relabelling.
    let mut dense = vec![0u32; parent.len()];
    let mut comps: Vec<Comp> = Vec::new();
    for y in 0..h {
        let row = &mask[y * w..(y + 1) * w];
        let mut x = next_set(row, 0);
        while x < w {
            let l = labels[y * w + x];
            let root = find(parent, l) as usize;
            if dense[root] == 0 {
                comps.push(Comp {
                    x0: x as u32,
                    y0: y as u32,
                    x1: x as u32,
                    y1: y as u32,
                    area: 0,
                });
                dense[root] = comps.len() as u32;
            }
            let d = dense[root];
            labels[y * w + x] = d;
            let c = &mut comps[d as usize - 1];
            c.x0 = c.x0.min(x as u32);
            c.x1 = c.x1.max(x as u32);
            c.y1 = y as u32;
            c.area += 1;
            x = next_set(row, x + 1);
        }
    }
    comps
}

/// The first position at or after `x` where `row` is not 0 (`row.len()` if none), eight bytes
/// at a time: masks are mostly background, and labelling skipped it one pixel at a time.
fn next_set(row: &[u8], mut x: usize) -> usize {
    while let Some(bytes) = row.get(x..x + 8) {
        let word = u64::from_le_bytes(bytes.try_into().expect("eight bytes"));
        if word != 0 {
            return x + (word.trailing_zeros() / 8) as usize;
        }
        x += 8;
    }
    while x < row.len() && row[x] == 0 {
        x += 1;
    }
    x.min(row.len())
}

/// A candidate apple centre inside a component (box-local reduced pixels).
#[derive(Debug, Clone, Copy)]
struct Peak {
    x: usize,
    y: usize,
    /// Inscribed radius, reduced pixels.
    r: f32,
}

/// Apples that overlap without a neck between them: cover the component with the discs of the
/// peaks found so far (radius `cover_scale`·r); while an uncovered part still holds a pixel whose
/// distance transform reaches `split_ratio` of the largest radius, that pixel is one more apple.
fn cover_split(
    kept: &mut Vec<Peak>,
    dist: &[u16],
    bw: usize,
    bh: usize,
    p: &ColorParams,
    min_d: u16,
) {
    let Some(r_max) = kept.iter().map(|k| k.r).reduce(f32::max) else {
        return;
    };
    let need = ((p.split_ratio * r_max * D1 as f32) as u16)
        .max(min_d)
        .max(1);
    let mut covered = vec![false; bw * bh];
    let cover = |covered: &mut [bool], k: &Peak| {
        let rc = k.r * p.cover_scale;
        let (x0, x1) = (
            (k.x as f32 - rc).floor().max(0.0) as usize,
            ((k.x as f32 + rc).ceil() as usize).min(bw - 1),
        );
        let (y0, y1) = (
            (k.y as f32 - rc).floor().max(0.0) as usize,
            ((k.y as f32 + rc).ceil() as usize).min(bh - 1),
        );
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (dx, dy) = (x as f32 - k.x as f32, y as f32 - k.y as f32);
                if dx * dx + dy * dy <= rc * rc {
                    covered[y * bw + x] = true;
                }
            }
        }
    };
    for k in kept.iter() {
        cover(&mut covered, k);
    }
    // A handful of apples per component at most; each round is one scan of the box.
    for _ in 0..16 {
        let mut best: Option<(u16, usize)> = None;
        for (i, &d) in dist.iter().enumerate() {
            if d >= need && !covered[i] && best.is_none_or(|(bd, _)| d > bd) {
                best = Some((d, i));
            }
        }
        let Some((d, i)) = best else { break };
        let k = Peak {
            x: i % bw,
            y: i / bw,
            r: d as f32 / D1 as f32,
        };
        cover(&mut covered, &k);
        kept.push(k);
    }
}

fn split(
    c: &Comp,
    label: u32,
    w: usize,
    p: &ColorParams,
    f: u32,
    s: &mut Scratch,
    out: &mut Vec<Detection>,
) {
    // Work in the component's box with a 1-pixel frame of background.
    let bw = (c.x1 - c.x0 + 3) as usize;
    let bh = (c.y1 - c.y0 + 3) as usize;
    let dist = &mut s.dist;
    dist.clear();
    dist.resize(bw * bh, 0);
    let inside = |bx: usize, by: usize| -> bool {
        if bx == 0 || by == 0 || bx + 1 >= bw || by + 1 >= bh {
            return false;
        }
        let gx = c.x0 as usize + bx - 1;
        let gy = c.y0 as usize + by - 1;
        s.labels[gy * w + gx] == label
    };
    let member = &mut s.member;
    member.clear();
    member.resize(bw * bh, false);
    let mut hist = [0u32; 256];
    for by in 0..bh {
        for bx in 0..bw {
            if inside(bx, by) {
                member[by * bw + bx] = true;
                let gi = (c.y0 as usize + by - 1) * w + c.x0 as usize + bx - 1;
                hist[s.luma[gi] as usize] += 1;
            }
        }
    }
    // The bright core: the rims of touching apples are darker than their lit faces, so peaks
    // and necks are looked for in pixels at least `core_luma_ratio` of the component's median
    // brightness (all pixels when that leaves too little).
    let mut median = 0usize;
    let mut acc = 0u32;
    for (v, &n) in hist.iter().enumerate() {
        acc += n;
        if acc * 2 >= c.area {
            median = v;
            break;
        }
    }
    let cut = (p.core_luma_ratio * median as f32) as u8;
    let mut core_n = 0u32;
    for by in 0..bh {
        for bx in 0..bw {
            let i = by * bw + bx;
            let gi = if member[i] {
                (c.y0 as usize + by - 1) * w + c.x0 as usize + bx - 1
            } else {
                0
            };
            let core = member[i] && s.luma[gi] >= cut;
            core_n += core as u32;
            dist[i] = if core { u16::MAX / 2 } else { 0 };
        }
    }
    if core_n * 4 < c.area {
        for (d, &m) in dist.iter_mut().zip(member.iter()) {
            *d = if m { u16::MAX / 2 } else { 0 };
        }
    }
    // Forward and backward chamfer passes.
    for by in 1..bh - 1 {
        for bx in 1..bw - 1 {
            let i = by * bw + bx;
            if dist[i] == 0 {
                continue;
            }
            let v = dist[i]
                .min(dist[i - 1] + D1)
                .min(dist[i - bw] + D1)
                .min(dist[i - bw - 1] + D2)
                .min(dist[i - bw + 1] + D2);
            dist[i] = v;
        }
    }
    for by in (1..bh - 1).rev() {
        for bx in (1..bw - 1).rev() {
            let i = by * bw + bx;
            if dist[i] == 0 {
                continue;
            }
            let v = dist[i]
                .min(dist[i + 1] + D1)
                .min(dist[i + bw] + D1)
                .min(dist[i + bw + 1] + D2)
                .min(dist[i + bw - 1] + D2);
            dist[i] = v;
        }
    }
    // Local maxima (plateaus keep their first pixel in raster order).
    let mut peaks: Vec<Peak> = Vec::new();
    let min_d = (p.min_radius_px * D1 as f32) as u16;
    for by in 1..bh - 1 {
        for bx in 1..bw - 1 {
            let i = by * bw + bx;
            let d = dist[i];
            if d == 0 || d < min_d {
                continue;
            }
            let n = [
                dist[i - bw - 1],
                dist[i - bw],
                dist[i - bw + 1],
                dist[i - 1],
                dist[i + 1],
                dist[i + bw - 1],
                dist[i + bw],
                dist[i + bw + 1],
            ];
            // Strictly greater than earlier neighbours, at least later ones: one pixel per plateau.
            let earlier_ok = n[..4].iter().all(|&v| d > v);
            let later_ok = n[4..].iter().all(|&v| d >= v);
            if earlier_ok && later_ok {
                peaks.push(Peak {
                    x: bx,
                    y: by,
                    r: d as f32 / D1 as f32,
                });
            }
        }
    }
    if peaks.is_empty() {
        // A thin component (all of it within `min_radius_px` of an edge): not an apple.
        return;
    }
    peaks.sort_by(|a, b| b.r.total_cmp(&a.r).then((a.y, a.x).cmp(&(b.y, b.x))));
    let mut kept: Vec<Peak> = Vec::new();
    for pk in peaks {
        let separate = kept.iter().all(|k| {
            let (dx, dy) = (pk.x as f32 - k.x as f32, pk.y as f32 - k.y as f32);
            let d = (dx * dx + dy * dy).sqrt();
            if d <= k.r.max(pk.r) * 0.5 {
                return false;
            }
            // Minimum of the distance transform along the segment.
            let steps = d.ceil() as usize * 2;
            let mut low = f32::MAX;
            for t in 0..=steps {
                let a = t as f32 / steps.max(1) as f32;
                let x = (k.x as f32 + a * dx).round() as usize;
                let y = (k.y as f32 + a * dy).round() as usize;
                low = low.min(dist[y * bw + x] as f32 / D1 as f32);
            }
            low < p.neck_ratio * pk.r.min(k.r)
        });
        if separate {
            kept.push(pk);
        }
    }
    if p.split_ratio > 0.0 {
        cover_split(&mut kept, dist, bw, bh, p, min_d);
    }
    // Marker-controlled watershed on the distance transform: flood from the kept peaks, highest
    // distance first, so regions meet at the necks between apples.
    let mut owner: Vec<u32> = vec![u32::MAX; bw * bh];
    // Highest distance first, then lowest index: one u64 key (distance above, the index's
    // complement below) orders as (dist, Reverse(index)) and compares in one instruction.
    let key = |i: usize| (dist[i] as u64) << 32 | (u32::MAX - i as u32) as u64;
    let mut heap = std::collections::BinaryHeap::new();
    for (j, k) in kept.iter().enumerate() {
        let i = k.y * bw + k.x;
        owner[i] = j as u32;
        heap.push(key(i));
    }
    let mut ext: Vec<(usize, usize, usize, usize, u32)> = kept
        .iter()
        .map(|_| (usize::MAX, usize::MAX, 0, 0, 0))
        .collect();
    let mut redness = vec![0u64; kept.len()];
    while let Some(k) = heap.pop() {
        let i = (u32::MAX - k as u32) as usize;
        let (bx, by) = (i % bw, i / bw);
        let j = owner[i];
        let gi = (c.y0 as usize + by - 1) * w + c.x0 as usize + bx - 1;
        redness[j as usize] += s.red[gi] as u64;
        let e = &mut ext[j as usize];
        e.0 = e.0.min(bx);
        e.1 = e.1.min(by);
        e.2 = e.2.max(bx);
        e.3 = e.3.max(by);
        e.4 += 1;
        for q in [
            i - bw - 1,
            i - bw,
            i - bw + 1,
            i - 1,
            i + 1,
            i + bw - 1,
            i + bw,
            i + bw + 1,
        ] {
            if member[q] && owner[q] == u32::MAX {
                owner[q] = j;
                heap.push(key(q));
            }
        }
    }
    let fs = f as f32;
    let h = s.labels.len() / w.max(1);
    for ((k, e), red) in kept.iter().zip(&ext).zip(&redness) {
        if e.4 == 0 {
            continue;
        }
        let mean_rg = *red as f32 / e.4 as f32;
        let colour = ((mean_rg - p.red_min as f32) / (p.full_red - p.red_min as f32).max(1.0))
            .clamp(0.0, 1.0);
        let (bw_px, bh_px) = ((e.2 - e.0 + 1) as f32, (e.3 - e.1 + 1) as f32);
        let ellipse = std::f32::consts::FRAC_PI_4 * bw_px * bh_px;
        let fill = (e.4 as f32 / ellipse).min(1.0);
        // An apple cut by the image edge is as wide or tall as the edge lets it be: no aspect
        // penalty for a box that reaches the edge.
        let at_edge = c.x0 as usize + e.0 == 1
            || c.y0 as usize + e.1 == 1
            || c.x0 as usize + e.2 == w
            || c.y0 as usize + e.3 == h;
        let aspect = if at_edge {
            1.0
        } else {
            bw_px.min(bh_px) / bw_px.max(bh_px)
        };
        let size = (k.r / p.full_radius_px).min(1.0);
        let confidence = (fill.sqrt() * aspect.sqrt() * size * colour.sqrt()).clamp(0.0, 1.0);
        // Weak pieces may still merge into an apple; the threshold applies after merging.
        if confidence < p.min_confidence * 0.5 {
            continue;
        }
        let gx0 = (c.x0 as usize + e.0 - 1) as f32;
        let gy0 = (c.y0 as usize + e.1 - 1) as f32;
        let gx1 = (c.x0 as usize + e.2) as f32;
        let gy1 = (c.y0 as usize + e.3) as f32;
        out.push(Detection {
            x0: gx0 * fs,
            y0: gy0 * fs,
            x1: gx1 * fs,
            y1: gy1 * fs,
            confidence,
            class_id: 0,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A grey-green image with red discs at `(cx, cy, r)` in full-resolution pixels.
    fn scene(w: u32, h: u32, discs: &[(f32, f32, f32)]) -> RgbImage {
        let mut data = vec![0u8; (w * h * 3) as usize];
        for y in 0..h {
            for x in 0..w {
                let i = ((y * w + x) * 3) as usize;
                let inside = discs.iter().any(|&(cx, cy, r)| {
                    let (dx, dy) = (x as f32 + 0.5 - cx, y as f32 + 0.5 - cy);
                    dx * dx + dy * dy <= r * r
                });
                let px = if inside { [180, 40, 50] } else { [70, 110, 60] };
                data[i..i + 3].copy_from_slice(&px);
            }
        }
        RgbImage {
            width: w,
            height: h,
            data,
        }
    }

    fn run(img: &RgbImage) -> Vec<Detection> {
        detect(img, &ColorParams::default(), &mut Scratch::default())
    }

    #[test]
    fn one_disc_gives_one_tight_box() {
        let d = run(&scene(400, 300, &[(200.0, 150.0, 40.0)]));
        assert_eq!(d.len(), 1, "{d:?}");
        let b = d[0];
        for (got, want) in [(b.x0, 160.0), (b.y0, 110.0), (b.x1, 240.0), (b.y1, 190.0)] {
            assert!((got - want).abs() <= 2.0, "{b:?}");
        }
        assert!(b.confidence > 0.9, "{b:?}");
    }

    #[test]
    fn touching_discs_are_split() {
        let d = run(&scene(
            400,
            300,
            &[
                (150.0, 150.0, 40.0),
                (230.0, 150.0, 40.0),
                (300.0, 230.0, 30.0),
            ],
        ));
        assert_eq!(d.len(), 3, "{d:?}");
        let mut xs: Vec<f32> = d.iter().map(|b| b.centre().0).collect();
        xs.sort_by(f32::total_cmp);
        for (got, want) in xs.iter().zip([150.0, 230.0, 300.0]) {
            assert!((got - want).abs() <= 4.0, "{xs:?}");
        }
    }

    #[test]
    fn wood_and_leaves_and_thin_lines_are_not_apples() {
        let mut img = scene(200, 200, &[]);
        // A brown bar (trunk colour) and a thin red wire.
        for y in 0..200u32 {
            for x in 0..200u32 {
                let i = ((y * 200 + x) * 3) as usize;
                if (40..80).contains(&x) {
                    img.data[i..i + 3].copy_from_slice(&[110, 80, 60]);
                }
                if (120..122).contains(&x) {
                    img.data[i..i + 3].copy_from_slice(&[200, 30, 30]);
                }
            }
        }
        assert!(run(&img).is_empty());
    }

    #[test]
    fn apple_cut_by_the_image_edge_keeps_its_confidence() {
        // A disc whose centre lies 10 px inside the top edge: a 80 × 50 sliver box.
        let d = run(&scene(400, 300, &[(200.0, 10.0, 40.0)]));
        assert_eq!(d.len(), 1, "{d:?}");
        let b = d[0];
        assert!(b.y0 <= 1.0 && (b.y1 - 50.0).abs() <= 3.0, "{b:?}");
        assert!(b.confidence > 0.7, "{b:?}");
        // The same sliver inside the image (not at an edge) is not apple-shaped.
        let mut img = scene(400, 300, &[]);
        for y in 100..150u32 {
            for x in 160..240u32 {
                let (dx, dy) = (x as f32 + 0.5 - 200.0, y as f32 + 0.5 - 110.0);
                if dx * dx + dy * dy <= 1600.0 {
                    let i = ((y * 400 + x) * 3) as usize;
                    img.data[i..i + 3].copy_from_slice(&[180, 40, 50]);
                }
            }
        }
        let inner = run(&img);
        assert!(
            inner.iter().all(|d| d.confidence < b.confidence),
            "{inner:?}"
        );
    }

    #[test]
    fn tiny_or_degenerate_images_give_nothing() {
        let img = RgbImage {
            width: 2,
            height: 2,
            data: vec![255; 12],
        };
        assert!(run(&img).is_empty());
        let short = RgbImage {
            width: 100,
            height: 100,
            data: vec![0; 10],
        };
        assert!(run(&short).is_empty());
    }

    #[test]
    fn the_vectorised_classification_matches_the_rules_pixel_by_pixel() {
        // Noise over the whole colour cube, so that every rule and its boundaries are hit.
        // 77 reduced pixels a row: one whole run of 64 and a rest.
        let (w, h) = (154u32, 48u32);
        let mut r = crate::learn::rng::Rng::new(11, 0);
        let data = (0..w * h * 3).map(|_| r.below(256) as u8).collect();
        let img = RgbImage {
            width: w,
            height: h,
            data,
        };
        // The defaults, and settings far out of range (the saturating definition applies).
        for p in [
            ColorParams {
                loose_rb_min: Some(20),
                ..ColorParams::default()
            },
            ColorParams {
                loose_rb_min: Some(20),
                red_min: 10_000,
                brown_slope: -40,
                ..ColorParams::default()
            },
            ColorParams {
                loose_rb_min: Some(20),
                red_min: -4096,
                brown_slope: 4200,
                ..ColorParams::default()
            },
        ] {
            check_classification(&img, &p);
        }
    }

    fn check_classification(img: &RgbImage, p: &ColorParams) {
        let (w, h) = (img.width, img.height);
        let mut s = Scratch::default();
        classify(img, p, 2, w / 2, h / 2, &mut s);
        let (rw, rh) = ((w / 2) as usize, (h / 2) as usize);
        let mut fast = vec![0i32; 3 * rw];
        let mut any = vec![0i32; 3 * rw];
        for y in 0..rh {
            block_means(img, 2, y, rw, &mut fast);
            let (ar, rest) = any.split_at_mut(rw);
            let (ag, ab) = rest.split_at_mut(rw);
            block_means_any(img, 2, y, 0..rw, (ar, ag, ab));
            assert_eq!(fast, any, "row {y}");
            for x in 0..rw {
                let (r, g, b) = (fast[x], fast[rw + x], fast[2 * rw + x]);
                let rg = r - g;
                let apple = p.is_apple(r, g, b);
                let i = y * rw + x;
                assert_eq!(s.mask[i], apple as u8, "strict at ({x}, {y}), {p:?}");
                assert_eq!(s.loose[i], (apple || (rg >= 0 && r - b >= 20)) as u8);
                assert_eq!(s.red[i], rg.clamp(0, 255) as u8);
                assert_eq!(s.luma[i], ((r + g + b) / 3) as u8);
            }
        }
        assert!(s.mask.contains(&1) && s.mask.contains(&0));
    }

    #[test]
    fn the_dispatched_classification_and_morphology_give_the_portable_bits() {
        // `classify` and `morph` run their AVX2 builds on a CPU that has AVX2: noise (every
        // colour, a width that is not a multiple of 64) must give the same masks, redness and
        // brightness as the portable code, with and without the loose mask.
        let (w, h) = (2 * 101 + 1, 2 * 37);
        let mut seed = 99u32;
        let data: Vec<u8> = (0..w * h * 3)
            .map(|_| {
                seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (seed >> 24) as u8
            })
            .collect();
        let img = RgbImage {
            width: w,
            height: h,
            data,
        };
        for loose in [None, Some(40)] {
            let p = ColorParams {
                loose_rb_min: loose,
                ..ColorParams::default()
            };
            let (rw, rh) = (w / 2, h / 2);
            let (mut a, mut b) = (Scratch::default(), Scratch::default());
            classify(&img, &p, 2, rw, rh, &mut a);
            classify_any(&img, &p, 2, rw, rh, &mut b);
            assert_eq!(
                (&a.mask, &a.red, &a.luma, &a.loose),
                (&b.mask, &b.red, &b.luma, &b.loose)
            );
            assert!(a.mask.contains(&1) && a.mask.contains(&0));
            let (rw, rh) = (rw as usize, rh as usize);
            for dilate in [true, false] {
                let (mut ma, mut mb) = (a.red.clone(), a.red.clone());
                let (mut ta, mut tb) = (vec![0; rw * rh], vec![0; rw * rh]);
                morph(&mut ma, &mut ta, rw, rh, dilate);
                morph_any(&mut mb, &mut tb, rw, rh, dilate);
                assert_eq!(ma, mb);
            }
        }
    }

    #[test]
    fn dilation_and_erosion_match_their_definition_at_every_pixel_and_edge() {
        let mut r = crate::learn::rng::Rng::new(12, 0);
        for (w, h) in [(1, 1), (1, 5), (5, 1), (2, 2), (17, 9), (64, 33)] {
            let mask: Vec<u8> = (0..w * h).map(|_| (r.below(3) > 0) as u8).collect();
            for dilate in [true, false] {
                // 3×3 neighbourhood; outside is 0 for the dilation and 1 for the erosion.
                let at = |x: isize, y: isize| {
                    if x < 0 || y < 0 || x >= w as isize || y >= h as isize {
                        (!dilate) as u8
                    } else {
                        mask[y as usize * w + x as usize]
                    }
                };
                let mut got = mask.clone();
                morph(&mut got, &mut vec![0; w * h], w, h, dilate);
                for y in 0..h as isize {
                    for x in 0..w as isize {
                        let n = (-1..=1).flat_map(|dy| (-1..=1).map(move |dx| (dx, dy)));
                        let mut vals = n.map(|(dx, dy)| at(x + dx, y + dy));
                        let want = if dilate {
                            vals.any(|v| v == 1)
                        } else {
                            vals.all(|v| v == 1)
                        };
                        let i = y as usize * w + x as usize;
                        assert_eq!(got[i], want as u8, "{w}×{h} dilate {dilate} at ({x}, {y})");
                    }
                }
            }
        }
    }

    #[test]
    fn labelling_matches_a_flood_fill_on_sparse_and_dense_masks() {
        let mut r = crate::learn::rng::Rng::new(13, 0);
        for (w, h, ones) in [(1, 1, 2), (7, 3, 2), (37, 21, 10), (64, 40, 2), (45, 30, 1)] {
            // About one pixel in `ones` set (clusters through the 8-neighbourhood).
            let mask: Vec<u8> = (0..w * h).map(|_| (r.below(ones) == 0) as u8).collect();
            let (mut labels, mut parent) = (Vec::new(), Vec::new());
            let comps = components(&mask, w, h, &mut labels, &mut parent);
            // Flood fill in raster order: the same dense labels and extents.
            let mut want = vec![0u32; w * h];
            let mut n = 0;
            for start in 0..w * h {
                if mask[start] == 0 || want[start] != 0 {
                    continue;
                }
                n += 1;
                let (mut area, mut stack) = (0, vec![start]);
                want[start] = n;
                let (mut x0, mut x1, mut y1) = (usize::MAX, 0, 0);
                while let Some(i) = stack.pop() {
                    let (x, y) = (i % w, i / w);
                    (area, x0, x1, y1) = (area + 1, x0.min(x), x1.max(x), y1.max(y));
                    for (dx, dy) in (-1isize..=1).flat_map(|a| (-1isize..=1).map(move |b| (a, b))) {
                        let (nx, ny) = (x as isize + dx, y as isize + dy);
                        if nx < 0 || ny < 0 || nx >= w as isize || ny >= h as isize {
                            continue;
                        }
                        let j = ny as usize * w + nx as usize;
                        if mask[j] == 1 && want[j] == 0 {
                            want[j] = n;
                            stack.push(j);
                        }
                    }
                }
                let c = comps[n as usize - 1];
                assert_eq!(
                    (c.area, c.x0, c.x1, c.y0, c.y1),
                    (area, x0 as u32, x1 as u32, (start / w) as u32, y1 as u32)
                );
            }
            assert_eq!(labels, want, "{w}×{h}");
            assert_eq!(comps.len(), n as usize);
        }
        assert_eq!(next_set(&[0; 20], 3), 20);
        assert_eq!(next_set(&[0, 0, 0, 0, 0, 0, 0, 0, 0, 1], 0), 9);
        assert_eq!(next_set(&[1, 0, 0, 0, 0, 0, 0, 0, 0, 1], 1), 9);
    }
}
