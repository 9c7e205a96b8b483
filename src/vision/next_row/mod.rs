//! Apples of the next row: small red discs seen through the gaps of the front row, beyond the
//! depth camera's range, found after the depth refinement ([`super::refine`]).
//!
//! **Input**, per frame: the boxes found so far (`dets`, full-resolution pixels); the
//! refinement's [`Grid`], of which the pass reads the detector's closed strict mask and the
//! registered depth on the reduced grid; the colour image the grid was made from; the colour
//! rule ([`ColorParams`]); and the detector's labelling of the strict mask when it has one
//! ([`super::color::Scratch::mask_labels`]), else the mask is labelled here.
//!
//! **What it does** ([`NextRowParams`] documents each threshold):
//!
//! 1. **Candidates**: small components of the strict mask that the ellipses of `dets` leave
//!    mostly uncovered and that lie mostly without a front-row depth.
//! 2. **One apple** (`single.rs`): its box is the mean of the extents, at full resolution, of
//!    the loose colour component under it at three thresholds.
//! 3. **A cluster** (`cluster.rs`): split among the peaks of its distance transform.
//! 4. **Checks** on every box: its size, and its red channel (bright somewhere, and shaded).
//!
//! **Output**: new boxes only (the caller adds them to `dets`), in full-resolution pixel edges
//! inside the image, of confidence [`NextRowParams::confidence`], none two overlapping above
//! [`NextRowParams::nms_iou`]. Their own pixels have no depth, so the depth stage mostly gives
//! them `no_depth`, or `too_small` when its patch reaches the leaves around the gap.
//!
//! **Guarantees**: no boxes, and no panic, when the grid is not of 2 × 2 pixels (the sizes the
//! constants are in), is empty or larger than the image, or its strict mask or depth is shorter
//! than the grid or the image's data shorter than its size; boxes in `dets` that are not finite
//! or lie outside the image cover nothing. The detector's labelling gives the same boxes as
//! labelling the mask anew. The buffers in [`Scratch`] are reused from frame to frame.
//!
//! How the constants were chosen and what they measured: CHANGELOG.md, "Tuning notes: the
//! next-row detector".

mod cluster;
mod single;

use super::Detection;
use super::color::ColorParams;
use super::mask::{Comp, components};
use super::refine::Grid;
use crate::image::RgbImage;

/// The pass's constants (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NextRowParams {
    /// Smallest candidate, reduced cells.
    pub min_area: u32,
    /// Shortest longer side of a candidate, reduced cells.
    pub min_side: u32,
    /// Longest side of a single apple, reduced cells.
    pub single_max: u32,
    /// Longest side of a cluster that is split, reduced cells; longer candidates are not apples.
    pub split_max: u32,
    /// Largest aspect (longer over shorter side) of a single apple.
    pub max_aspect: f64,
    /// Smallest share of its extent a single apple fills.
    pub min_fill: f64,
    /// Largest share of a candidate's cells inside a detection's ellipse.
    pub max_cover: f64,
    /// The ellipse inscribed in a detection's box, scaled by this, is what it covers.
    pub cover_ellipse: f64,
    /// Largest share of a candidate's cells at a front-row depth.
    pub max_near: f64,
    /// Depths below this are the front row, metres.
    pub near_m: f32,
    /// Window margin around a single apple's candidate, full-resolution pixels.
    pub margin_px: usize,
    /// Smallest loose component at full resolution, pixels.
    pub min_pixels: u32,
    /// Clusters: smallest peak of the distance transform, pixels.
    pub peak_min_px: f32,
    /// Clusters: smallest distance between two peaks, pixels.
    pub peak_sep_px: f32,
    /// Clusters: smallest region of a peak, pixels.
    pub region_min_px: usize,
    /// Clusters: a pixel joins its peak's region only within `region_radius_scale` times the
    /// peak's radius plus `region_margin_px` of the peak (a piece too thin for a peak of its
    /// own stays out of its neighbour's box).
    pub region_radius_scale: f32,
    /// See `region_radius_scale`, pixels.
    pub region_margin_px: f32,
    /// Smallest shorter and longer side of a box, full-resolution pixels.
    pub min_short_px: u32,
    pub min_long_px: u32,
    /// Longest side of a box, full-resolution pixels (a next-row apple is 14–21 px across;
    /// longer boxes are mostly two apples or an apple and wood).
    pub max_long_px: u32,
    /// The box's red channel must reach this somewhere…
    pub min_red: u8,
    /// …and have at least this standard deviation.
    pub min_red_std: f64,
    /// Loose colour at full resolution: minimum `r − b` (with `r − g ≥ 0`), for clusters.
    pub loose_rb_min: i32,
    /// Single apples: the minimum `r − b` of each loose mask whose component's extent is
    /// averaged into the box.
    pub single_rb_mins: [i32; 3],
    /// Confidence of the boxes found.
    pub confidence: f32,
    /// Boxes found overlapping more than this (IoU) are one apple.
    pub nms_iou: f32,
}

impl Default for NextRowParams {
    fn default() -> Self {
        NextRowParams {
            min_area: 11,
            min_side: 4,
            single_max: 10,
            split_max: 20,
            max_aspect: 2.8,
            min_fill: 0.4,
            max_cover: 0.4,
            cover_ellipse: 0.9,
            max_near: 0.4,
            near_m: 3.0,
            margin_px: 3,
            min_pixels: 9,
            peak_min_px: 4.0,
            peak_sep_px: 8.0,
            region_min_px: 30,
            region_radius_scale: 1.4,
            region_margin_px: 4.0,
            min_short_px: 10,
            min_long_px: 13,
            max_long_px: 27,
            min_red: 80,
            min_red_std: 12.0,
            loose_rb_min: 30,
            single_rb_mins: [20, 30, 40],
            confidence: 0.5,
            nms_iou: 0.5,
        }
    }
}

/// Reusable buffers.
#[derive(Debug, Default)]
pub struct Scratch {
    cover: Vec<u8>,
    labels: Vec<u32>,
    parent: Vec<u32>,
    win: Vec<u8>,
    wlabels: Vec<u32>,
    wparent: Vec<u32>,
    dist: Vec<f32>,
    edge: Vec<(u16, u16)>,
}

/// A candidate: its extent on the reduced grid (cells), its label in the grid's labelling, and
/// the grid's geometry.
#[derive(Debug, Clone, Copy)]
struct Cand {
    x: usize,
    y: usize,
    w: usize,
    h: usize,
    label: u32,
    /// Grid width (cells) and factor (pixels a cell).
    gw: usize,
    f: usize,
}

impl Cand {
    /// Its cells at full resolution, grown by `margin` pixels and clipped to the image.
    fn window(&self, margin: usize, img: &RgbImage) -> Win {
        Win {
            x0: (self.f * self.x).saturating_sub(margin),
            y0: (self.f * self.y).saturating_sub(margin),
            x1: (self.f * (self.x + self.w) + margin).min(img.width as usize),
            y1: (self.f * (self.y + self.h) + margin).min(img.height as usize),
        }
    }

    /// Whether the full-resolution pixel `(x, y)` of `win` lies in one of its cells.
    fn holds(&self, (x, y): (usize, usize), win: Win, labels: &[u32]) -> bool {
        let (cx, cy) = ((win.x0 + x) / self.f, (win.y0 + y) / self.f);
        cx < self.gw && labels.get(cy * self.gw + cx) == Some(&self.label)
    }
}

/// A window of the full-resolution image: `[x0, x1) × [y0, y1)`.
#[derive(Debug, Clone, Copy)]
struct Win {
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
}

impl Win {
    fn w(&self) -> usize {
        self.x1 - self.x0
    }
    fn h(&self) -> usize {
        self.y1 - self.y0
    }
}

/// The next row's apples in one frame (see the module docs): new boxes, none of them among
/// `dets`. `colour` holds the strict colour rule; `img` is the frame the grid was made from;
/// `strict_labels` is the detector's labelling of `g.strict` when it has one (else the strict
/// mask is labelled here).
pub fn next_row(
    dets: &[Detection],
    g: &Grid<'_>,
    img: &RgbImage,
    colour: &ColorParams,
    strict_labels: Option<(&[u32], &[Comp])>,
    p: &NextRowParams,
    s: &mut Scratch,
) -> Vec<Detection> {
    let (w, h) = (g.w, g.h);
    let f = g.factor.max(1) as usize;
    let (iw, ih) = (img.width as usize, img.height as usize);
    // The cell sizes below are for the default grid of 2 × 2 pixels.
    if f != 2
        || w == 0
        || h == 0
        || g.strict.len() < w * h
        || g.z.len() < w * h
        || img.data.len() < iw * ih * 3
        || w * f > iw
        || h * f > ih
    {
        return Vec::new();
    }
    cover(dets, g, p.cover_ellipse, &mut s.cover);
    // Labels of our own are read while the rest of the scratch is reused.
    let mut own_labels = std::mem::take(&mut s.labels);
    let own_comps;
    let (labels, comps): (&[u32], &[Comp]) = match strict_labels {
        Some((l, c)) if l.len() == w * h => (l, c),
        _ => {
            own_comps = components(g.strict, w, h, &mut own_labels, &mut s.parent);
            (&own_labels, &own_comps)
        }
    };
    let mut out = Vec::new();
    for (k, c) in comps.iter().enumerate() {
        let label = k as u32 + 1;
        let (cw, ch) = (c.x1 - c.x0 + 1, c.y1 - c.y0 + 1);
        let long = cw.max(ch);
        if c.area < p.min_area || long < p.min_side || long > p.split_max {
            continue;
        }
        let single = long <= p.single_max;
        if single
            && (long as f64 > p.max_aspect * cw.min(ch) as f64
                || (c.area as f64) < p.min_fill * (cw * ch) as f64)
        {
            continue;
        }
        let (mut covered, mut near) = (0u32, 0u32);
        for y in c.y0 as usize..=c.y1 as usize {
            for x in c.x0 as usize..=c.x1 as usize {
                let i = y * w + x;
                if labels[i] == label {
                    covered += s.cover[i] as u32;
                    let z = g.z[i];
                    near += (z > 0.0 && z < p.near_m) as u32;
                }
            }
        }
        let area = c.area as f64;
        if covered as f64 > p.max_cover * area || near as f64 > p.max_near * area {
            continue;
        }
        let cand = Cand {
            x: c.x0 as usize,
            y: c.y0 as usize,
            w: cw as usize,
            h: ch as usize,
            label,
            gw: w,
            f,
        };
        let boxes = if single {
            single::single_apple(cand, labels, img, colour, p, s)
                .into_iter()
                .collect()
        } else {
            cluster::cluster(cand, labels, img, colour, p, s)
        };
        for b in boxes {
            if plausible(b, img, p) {
                out.push(Detection {
                    x0: b.x0 as f32,
                    y0: b.y0 as f32,
                    x1: b.x1 as f32,
                    y1: b.y1 as f32,
                    confidence: p.confidence,
                    class_id: 0,
                });
            }
        }
    }
    s.labels = own_labels;
    // Two strict pieces of one loose component give the same box.
    super::nms(out, p.nms_iou, false)
}

/// The cells of the reduced grid inside the ellipse inscribed in a box of `dets`, scaled by
/// `scale`, as 1s in `cover`.
fn cover(dets: &[Detection], g: &Grid<'_>, scale: f64, cover: &mut Vec<u8>) {
    let (w, h) = (g.w, g.h);
    let f = g.factor.max(1) as f64;
    cover.clear();
    cover.resize(w * h, 0);
    for d in dets {
        let (x0, y0, x1, y1) = (d.x0 as f64, d.y0 as f64, d.x1 as f64, d.y1 as f64);
        if !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite()) {
            continue;
        }
        let cell = |v: f64, hi: usize| v.clamp(0.0, hi as f64) as usize;
        let (cx0, cy0) = (cell((x0 / f).floor(), w), cell((y0 / f).floor(), h));
        let (cx1, cy1) = (cell((x1 / f).ceil(), w), cell((y1 / f).ceil(), h));
        let (cx, cy) = ((x0 + x1) / (2.0 * f), (y0 + y1) / (2.0 * f));
        let ax = ((x1 - x0) / (2.0 * f) * scale).max(0.5);
        let ay = ((y1 - y0) / (2.0 * f) * scale).max(0.5);
        for y in cy0..cy1 {
            let dy = (y as f64 + 0.5 - cy) / ay;
            for x in cx0..cx1 {
                let dx = (x as f64 + 0.5 - cx) / ax;
                if dx * dx + dy * dy <= 1.0 {
                    cover[y * w + x] = 1;
                }
            }
        }
    }
}

/// The window's loose colour mask (1 = strict, or `r − g ≥ 0` and `r − b ≥ rb_min`),
/// unclosed, into `s.win`.
fn loose_window(win: Win, img: &RgbImage, colour: &ColorParams, rb_min: i32, s: &mut Scratch) {
    let (ww, wh) = (win.w(), win.h());
    let stride = img.width as usize * 3;
    s.win.clear();
    s.win.resize(ww * wh, 0);
    for y in 0..wh {
        let row = &img.data[(win.y0 + y) * stride + win.x0 * 3..(win.y0 + y) * stride + win.x1 * 3];
        for (m, px) in s.win[y * ww..(y + 1) * ww]
            .iter_mut()
            .zip(row.chunks_exact(3))
        {
            let (r, g, b) = (px[0] as i32, px[1] as i32, px[2] as i32);
            *m = (colour.is_apple(r, g, b) || (r - g >= 0 && r - b >= rb_min)) as u8;
        }
    }
}

/// Step 4: the box's size and its red channel.
fn plausible(b: Win, img: &RgbImage, p: &NextRowParams) -> bool {
    let (bw, bh) = (b.w() as u32, b.h() as u32);
    if bw.min(bh) < p.min_short_px || bw.max(bh) < p.min_long_px || bw.max(bh) > p.max_long_px {
        return false;
    }
    let stride = img.width as usize * 3;
    let (mut max, mut sum, mut sum2, mut n) = (0u8, 0f64, 0f64, 0f64);
    for y in b.y0..b.y1 {
        for px in img.data[y * stride + b.x0 * 3..y * stride + b.x1 * 3].chunks_exact(3) {
            let r = px[0];
            max = max.max(r);
            sum += r as f64;
            sum2 += r as f64 * r as f64;
            n += 1.0;
        }
    }
    if n == 0.0 || max < p.min_red {
        return false;
    }
    let mean = sum / n;
    let var = (sum2 / n - mean * mean).max(0.0);
    var.sqrt() >= p.min_red_std
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::color::{self, ColorParams};

    const W: u32 = 320;
    const H: u32 = 240;

    /// A green image with shaded red discs `(cx, cy, r)` in full-resolution pixels.
    fn image(discs: &[(f64, f64, f64)]) -> RgbImage {
        let mut data = Vec::with_capacity((W * H * 3) as usize);
        for y in 0..H {
            for x in 0..W {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let inside = discs.iter().find_map(|&(cx, cy, r)| {
                    let d = ((px - cx).powi(2) + (py - cy).powi(2)).sqrt();
                    (d <= r).then_some(d / r)
                });
                let rgb = match inside {
                    // Lit in the middle, darker at the rim.
                    Some(t) => [(200.0 - 90.0 * t) as u8, 40, 40],
                    None => [60, 120, 50],
                };
                data.extend_from_slice(&rgb);
            }
        }
        RgbImage {
            width: W,
            height: H,
            data,
        }
    }

    /// The detector's closed strict mask of `img` (factor 2).
    fn strict_mask(img: &RgbImage) -> Vec<u8> {
        let p = ColorParams {
            loose_rb_min: Some(40),
            ..ColorParams::default()
        };
        let mut s = color::Scratch::default();
        color::detect(img, &p, &mut s);
        s.mask.clone()
    }

    /// The grid of a `W × H` image at factor 2.
    fn grid<'a>(strict: &'a [u8], loose: &'a [u8], z: &'a [f32]) -> Grid<'a> {
        Grid {
            w: (W / 2) as usize,
            h: (H / 2) as usize,
            factor: 2,
            width: W,
            height: H,
            strict,
            loose,
            z,
        }
    }

    /// Boxes found in `img` with the registered depth `z` (metres per reduced cell) and the
    /// detections `dets`.
    fn run(img: &RgbImage, z: &[f32], dets: &[Detection]) -> Vec<Detection> {
        run_params(img, z, dets, &NextRowParams::default())
    }

    /// [`run`] with the pass's constants `p`.
    fn run_params(
        img: &RgbImage,
        z: &[f32],
        dets: &[Detection],
        p: &NextRowParams,
    ) -> Vec<Detection> {
        let mask = strict_mask(img);
        let g = grid(&mask, &mask, z);
        let mut s = Scratch::default();
        next_row(dets, &g, img, &ColorParams::default(), None, p, &mut s)
    }

    fn no_depth() -> Vec<f32> {
        vec![0.0; (W / 2 * H / 2) as usize]
    }

    fn iou_disc(d: &Detection, (cx, cy, r): (f64, f64, f64)) -> f32 {
        let b = [cx - r, cy - r, cx + r, cy + r].map(|v| v as f32);
        crate::vision::iou([d.x0, d.y0, d.x1, d.y1], b)
    }

    #[test]
    fn a_small_apple_without_depth_is_found_with_a_tight_box() {
        let disc = (100.0, 80.0, 8.5);
        let found = run(&image(&[disc]), &no_depth(), &[]);
        assert_eq!(found.len(), 1, "{found:?}");
        assert!(iou_disc(&found[0], disc) > 0.8, "{found:?}");
        assert_eq!(found[0].confidence, 0.5);
    }

    #[test]
    fn a_red_piece_at_front_row_depth_is_not_a_next_row_apple() {
        let disc = (100.0, 80.0, 8.5);
        let mut z = no_depth();
        for y in 30..50 {
            for x in 40..60 {
                z[y * (W / 2) as usize + x] = 1.0;
            }
        }
        assert!(run(&image(&[disc]), &z, &[]).is_empty());
    }

    #[test]
    fn an_apple_inside_a_detection_is_not_found_again() {
        let disc = (100.0, 80.0, 8.5);
        let det = Detection {
            x0: 90.0,
            y0: 70.0,
            x1: 110.0,
            y1: 90.0,
            confidence: 0.9,
            class_id: 0,
        };
        assert!(run(&image(&[disc]), &no_depth(), &[det]).is_empty());
        // A box elsewhere does not hide it.
        let elsewhere = Detection {
            x0: 200.0,
            x1: 260.0,
            ..det
        };
        assert_eq!(run(&image(&[disc]), &no_depth(), &[elsewhere]).len(), 1);
    }

    #[test]
    fn two_touching_apples_are_split_into_two_boxes() {
        let (a, b) = ((150.0, 120.0, 8.5), (165.0, 121.0, 8.5));
        let mut found = run(&image(&[a, b]), &no_depth(), &[]);
        assert_eq!(found.len(), 2, "{found:?}");
        found.sort_by(|p, q| p.x0.total_cmp(&q.x0));
        assert!(iou_disc(&found[0], a) > 0.6, "{found:?}");
        assert!(iou_disc(&found[1], b) > 0.6, "{found:?}");
    }

    /// The green image with an apple-sized square of one colour.
    fn flat_patch(rgb: [u8; 3]) -> RgbImage {
        let mut img = image(&[]);
        for y in 70..88 {
            for x in 90..108 {
                let i = ((y * W + x) * 3) as usize;
                img.data[i..i + 3].copy_from_slice(&rgb);
            }
        }
        img
    }

    #[test]
    fn flat_dull_red_bark_and_large_red_regions_are_not_apples() {
        // Dull red-brown: passes the strict rule, fails the red checks.
        assert!(run(&flat_patch([100, 40, 40]), &no_depth(), &[]).is_empty());
        // A red disc far larger than a next-row apple.
        assert!(run(&image(&[(160.0, 120.0, 40.0)]), &no_depth(), &[]).is_empty());
    }

    #[test]
    fn bad_inputs_do_not_panic_and_odd_grids_give_no_boxes() {
        let img = image(&[(100.0, 80.0, 8.5)]);
        let mask = strict_mask(&img);
        let z = no_depth();
        let mut s = Scratch::default();
        let (cp, p) = (ColorParams::default(), NextRowParams::default());
        // Boxes that are not finite or lie outside the image hide nothing: the apple is found.
        let odd = [
            Detection {
                x0: f32::NAN,
                y0: 0.0,
                x1: f32::INFINITY,
                y1: 1e30,
                confidence: 0.9,
                class_id: 0,
            },
            Detection {
                x0: -500.0,
                y0: -500.0,
                x1: -400.0,
                y1: 9e9,
                confidence: 0.9,
                class_id: 0,
            },
        ];
        let g = grid(&mask, &mask, &z);
        assert_eq!(next_row(&odd, &g, &img, &cp, None, &p, &mut s).len(), 1);
        // A grid larger than the image, short masks, an empty grid.
        let big = Grid { w: 400, ..g };
        assert!(next_row(&[], &big, &img, &cp, None, &p, &mut s).is_empty());
        let short = Grid {
            strict: &mask[..10],
            ..g
        };
        assert!(next_row(&[], &short, &img, &cp, None, &p, &mut s).is_empty());
        let empty = Grid { w: 0, h: 0, ..g };
        assert!(next_row(&[], &empty, &img, &cp, None, &p, &mut s).is_empty());
        // Another grid factor: the pass is tuned for 2 × 2 cells and finds nothing.
        let coarse = Grid {
            w: (W / 4) as usize,
            h: (H / 4) as usize,
            factor: 4,
            ..g
        };
        assert!(next_row(&[], &coarse, &img, &cp, None, &p, &mut s).is_empty());
    }

    #[test]
    fn the_detectors_labelling_gives_the_same_boxes_as_labelling_anew() {
        let img = image(&[(100.0, 80.0, 8.5), (150.0, 120.0, 8.5), (165.0, 121.0, 8.5)]);
        let cp = ColorParams {
            loose_rb_min: Some(40),
            ..ColorParams::default()
        };
        let mut cs = color::Scratch::default();
        color::detect(&img, &cp, &mut cs);
        let z = no_depth();
        let g = grid(&cs.mask, &cs.loose, &z);
        let p = NextRowParams::default();
        let mut s = Scratch::default();
        let reused = next_row(&[], &g, &img, &cp, cs.mask_labels(), &p, &mut s);
        let anew = next_row(&[], &g, &img, &cp, None, &p, &mut s);
        assert_eq!(reused.len(), 3, "{reused:?}");
        assert_eq!(reused, anew);
    }

    #[test]
    fn an_apple_cut_by_the_image_edge_is_found_inside_the_image() {
        let disc = (3.0, 100.0, 8.5);
        let found = run(&image(&[disc]), &no_depth(), &[]);
        assert_eq!(found.len(), 1, "{found:?}");
        let d = found[0];
        assert!(
            d.x0 == 0.0 && d.x1 <= 13.0 && d.y0 >= 90.0 && d.y1 <= 110.0,
            "{d:?}"
        );
    }

    /// Boxes found in `img` without depth or detections, with the pass's constants `p`.
    fn run_with(img: &RgbImage, p: &NextRowParams) -> Vec<Detection> {
        run_params(img, &no_depth(), &[], p)
    }

    #[test]
    fn a_thin_red_piece_beside_an_apple_stays_out_of_its_box() {
        // An apple and a 3 px sliver of red (another apple seen through the leaves, too thin
        // for a peak of its own) running 15 px on from its rim: one candidate, a cluster.
        let disc = (150.0, 120.0, 8.5);
        let mut img = image(&[disc]);
        for y in 119..122u32 {
            for x in 158..174u32 {
                let i = ((y * W + x) * 3) as usize;
                img.data[i..i + 3].copy_from_slice(&[170, 40, 40]);
            }
        }
        let p = NextRowParams::default();
        let found = run_with(&img, &p);
        assert_eq!(found.len(), 1, "{found:?}");
        let d = found[0];
        // The box stops within 1.4 radii + 4 px of the apple's centre, not at the sliver's end.
        assert!(d.x0 >= 141.0 && d.x1 <= 166.0, "{d:?}");
        assert!(iou_disc(&d, disc) > 0.6, "{d:?}");
        // Without the limit the region takes the whole sliver and its box is too long.
        let loose = NextRowParams {
            region_radius_scale: f32::INFINITY,
            ..p
        };
        assert!(run_with(&img, &loose).is_empty());
    }

    #[test]
    fn a_soft_edged_apple_gets_the_mean_box_of_its_three_loose_masks() {
        // A small apple whose rim fades over 6 px into dull bark (the JPEG's chroma blur,
        // exaggerated): each loose threshold puts the edge elsewhere on the ramp.
        let (cx, cy, r, ramp) = (100.0, 80.0, 4.0, 6.0);
        let mut data = Vec::with_capacity((W * H * 3) as usize);
        for y in 0..H {
            for x in 0..W {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let d = ((px - cx).powi(2) + (py - cy).powi(2)).sqrt();
                let rgb = if d <= r {
                    [200.0 - 90.0 * d / r, 40.0, 40.0]
                } else {
                    let u = ((d - r) / ramp).min(1.0);
                    [110.0 - 40.0 * u, 40.0 + 20.0 * u, 40.0 + 15.0 * u]
                };
                data.extend(rgb.map(|v| v as u8));
            }
        }
        let img = RgbImage {
            width: W,
            height: H,
            data,
        };
        let p = NextRowParams::default();
        let one = |rb: i32| {
            let found = run_with(
                &img,
                &NextRowParams {
                    single_rb_mins: [rb; 3],
                    ..p
                },
            );
            assert_eq!(found.len(), 1, "r - b >= {rb}: {found:?}");
            found[0]
        };
        let (wide, mid, tight) = (one(20), one(30), one(40));
        assert!(
            wide.x1 - wide.x0 > tight.x1 - tight.x0,
            "{wide:?} {tight:?}"
        );
        let found = run_with(&img, &p);
        assert_eq!(found.len(), 1, "{found:?}");
        let mean = |a: f32, b: f32, c: f32| ((a + b + c) / 3.0).round();
        let d = found[0];
        assert_eq!(d.x0, mean(wide.x0, mid.x0, tight.x0), "{d:?}");
        assert_eq!(d.y0, mean(wide.y0, mid.y0, tight.y0), "{d:?}");
        assert_eq!(d.x1, mean(wide.x1, mid.x1, tight.x1), "{d:?}");
        assert_eq!(d.y1, mean(wide.y1, mid.y1, tight.y1), "{d:?}");
    }

    #[test]
    fn a_bright_but_flat_red_patch_is_not_an_apple() {
        // Bright enough for `min_red`, but without the shading of a sphere.
        assert!(run(&flat_patch([180, 40, 40]), &no_depth(), &[]).is_empty());
    }
}
