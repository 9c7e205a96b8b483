//! Steps 4 and 5 of the colour detector (see [`super`]): one component split into apples at the
//! peaks of the chamfer distance transform of its bright core, and each apple's pixels, box and
//! confidence from a marker-controlled watershed.

use super::{ColorParams, Scratch};
use crate::vision::Detection;
use crate::vision::mask::{Comp, D1, chamfer};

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

pub(super) fn split(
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
    chamfer(dist, bw, bh);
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
