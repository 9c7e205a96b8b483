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

mod classify;
mod split;

use super::Detection;
use super::mask::{close, components, cut_edges};
use crate::image::RgbImage;

pub use super::mask::Comp;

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
    classify::classify(img, p, f, w, h, s);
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
        split::split(c, label as u32 + 1, w as usize, p, f, s, &mut out);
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
}
