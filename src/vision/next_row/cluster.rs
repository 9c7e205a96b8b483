//! Step 3 of the next-row pass (see [`super`]): a cluster's candidate split among the peaks of
//! its exact distance transform, one box per region.

use super::{Cand, NextRowParams, Scratch, Win, loose_window};
use crate::image::RgbImage;
use crate::vision::color::ColorParams;

/// Step 3: the boxes of the apples of a cluster's candidate.
pub(super) fn cluster(
    cand: Cand,
    labels: &[u32],
    img: &RgbImage,
    colour: &ColorParams,
    p: &NextRowParams,
    s: &mut Scratch,
) -> Vec<Win> {
    let win = cand.window(2, img);
    loose_window(win, img, colour, p.loose_rb_min, s);
    let (ww, wh) = (win.w(), win.h());
    for y in 0..wh {
        for x in 0..ww {
            if !cand.holds((x, y), win, labels) {
                s.win[y * ww + x] = 0;
            }
        }
    }
    distance(&s.win, ww, wh, &mut s.dist, &mut s.edge);
    // Peaks: local maxima over (2·⌊sep/2⌋ + 1)² pixels of at least peak_min_px.
    let r = (p.peak_sep_px / 2.0).max(0.0) as isize;
    let mut peaks: Vec<(f32, usize, usize)> = Vec::new();
    for y in 0..wh {
        for x in 0..ww {
            let d = s.dist[y * ww + x];
            if d < p.peak_min_px {
                continue;
            }
            let mut top = true;
            'n: for dy in -r..=r {
                for dx in -r..=r {
                    let (nx, ny) = (x as isize + dx, y as isize + dy);
                    if nx >= 0
                        && ny >= 0
                        && (nx as usize) < ww
                        && (ny as usize) < wh
                        && s.dist[ny as usize * ww + nx as usize] > d
                    {
                        top = false;
                        break 'n;
                    }
                }
            }
            if top {
                peaks.push((d, x, y));
            }
        }
    }
    // The largest first (raster order among equals), then greedy suppression.
    peaks.sort_by(|a, b| b.0.total_cmp(&a.0));
    let sep2 = p.peak_sep_px * p.peak_sep_px;
    let mut keep: Vec<(f32, usize, usize)> = Vec::new();
    for q in peaks {
        let far = keep.iter().all(|k| {
            let (dx, dy) = (q.1 as f32 - k.1 as f32, q.2 as f32 - k.2 as f32);
            dx * dx + dy * dy >= sep2
        });
        if far {
            keep.push(q);
        }
    }
    if keep.is_empty() {
        return Vec::new();
    }
    // Each pixel to the peak whose disc it is deepest in, when it is near enough to it.
    let reach = |q: &(f32, usize, usize)| {
        let r = p.region_radius_scale * q.0 + p.region_margin_px;
        r * r
    };
    let mut ext = vec![(usize::MAX, usize::MAX, 0usize, 0usize, 0usize); keep.len()];
    for y in 0..wh {
        for x in 0..ww {
            if s.win[y * ww + x] == 0 {
                continue;
            }
            let mut best = (f32::INFINITY, 0usize, 0f32);
            for (k, q) in keep.iter().enumerate() {
                let (dx, dy) = (x as f32 - q.1 as f32, y as f32 - q.2 as f32);
                let d2 = dx * dx + dy * dy;
                let v = d2 - q.0 * q.0;
                if v < best.0 {
                    best = (v, k, d2);
                }
            }
            if best.2 > reach(&keep[best.1]) {
                continue;
            }
            let e = &mut ext[best.1];
            *e = (e.0.min(x), e.1.min(y), e.2.max(x), e.3.max(y), e.4 + 1);
        }
    }
    ext.into_iter()
        .filter(|e| e.4 >= p.region_min_px.max(1))
        .map(|e| Win {
            x0: win.x0 + e.0,
            y0: win.y0 + e.1,
            x1: win.x0 + e.2 + 1,
            y1: win.y0 + e.3 + 1,
        })
        .collect()
}

/// Exact Euclidean distance of every mask pixel to the nearest background pixel (0 on the
/// background; outside the window counts as background), into `dist`. By brute force over the
/// background pixels that touch the mask: windows are a few hundred pixels, and this runs for a
/// few clusters a frame.
fn distance(mask: &[u8], w: usize, h: usize, dist: &mut Vec<f32>, edge: &mut Vec<(u16, u16)>) {
    dist.clear();
    dist.resize(w * h, 0.0);
    edge.clear();
    let at = |x: isize, y: isize| {
        x >= 0
            && y >= 0
            && (x as usize) < w
            && (y as usize) < h
            && mask[y as usize * w + x as usize] != 0
    };
    // Background pixels next to the mask, the window's outside included (as coordinates + 1).
    for y in -1..=h as isize {
        for x in -1..=w as isize {
            if at(x, y) {
                continue;
            }
            let touches = (-1..=1).any(|dy| (-1..=1).any(|dx| at(x + dx, y + dy)));
            if touches {
                edge.push(((x + 1) as u16, (y + 1) as u16));
            }
        }
    }
    for y in 0..h {
        for x in 0..w {
            if mask[y * w + x] == 0 {
                continue;
            }
            let (px, py) = (x as i32 + 1, y as i32 + 1);
            let d2 = edge
                .iter()
                .map(|&(ex, ey)| {
                    let (dx, dy) = (px - ex as i32, py - ey as i32);
                    dx * dx + dy * dy
                })
                .min()
                .unwrap_or(0);
            dist[y * w + x] = (d2 as f32).sqrt();
        }
    }
}
