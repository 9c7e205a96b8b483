//! Binary masks on the colour detector's reduced grid, and their labellings: the operations the
//! detector ([`super::color`]), its depth refinement ([`super::refine`]) and the next-row pass
//! ([`super::next_row`]) share.
//!
//! A mask is a row-major `w × h` slice of bytes, 1 on the mask and 0 off it. The 3×3
//! morphology ([`morph`], and [`close`] and [`open`] built on it) looks only at the cells
//! inside the image: outside counts as background for a dilation and as foreground for an
//! erosion. [`components`] labels a mask 8-connected ([`Comp`]: each component's extent and
//! area); [`most_voted`] and [`keep_label`] pick one component of a labelling. [`chamfer`] is
//! the 3-4 distance transform, and [`cut_edges`] cuts a mask where a channel has a strong edge.
//!
//! The working buffers (`tmp`, `labels`, `parent`) are the caller's, so that a pass run frame
//! after frame reuses them. [`morph`] is compiled for the baseline and for AVX2 and picks one at
//! run time; both give the same bits.

/// 3×3 closing: dilation then erosion, each separable (rows, then columns). Outside the image
/// counts as foreground for the erosion ([`morph`]), so the closing keeps every mask cell, those
/// at the image edge too.
pub(super) fn close(mask: &mut [u8], tmp: &mut Vec<u8>, w: usize, h: usize) {
    tmp.clear();
    tmp.resize(w * h, 0);
    morph(mask, tmp, w, h, true);
    morph(mask, tmp, w, h, false);
}

/// 3×3 opening: erosion then dilation, each separable; specks and slivers go. Outside the image
/// counts as foreground for the erosion ([`morph`]), so nothing erodes from the image edge.
pub(super) fn open(mask: &mut [u8], tmp: &mut Vec<u8>, w: usize, h: usize) {
    tmp.clear();
    tmp.resize(w * h, 0);
    morph(mask, tmp, w, h, false);
    morph(mask, tmp, w, h, true);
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
pub(super) fn morph_any(mask: &mut [u8], tmp: &mut [u8], w: usize, h: usize, dilate: bool) {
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

/// A component's extent in reduced pixels (inclusive) and its pixel count.
#[derive(Debug, Clone, Copy)]
pub struct Comp {
    pub x0: u32,
    pub y0: u32,
    pub x1: u32,
    pub y1: u32,
    pub area: u32,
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

/// The component of a labelling that holds most of some cells, given `votes[l]`, the number of
/// those cells with label `l` (`votes[0]`, the background's, does not count): its label and its
/// votes, the lowest label of equals; `(0, 0)` when no component has a vote.
pub(super) fn most_voted(votes: &[u32]) -> (u32, u32) {
    let best = votes
        .iter()
        .enumerate()
        .skip(1)
        .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0)));
    match best {
        Some((label, &n)) if n > 0 => (label as u32, n),
        _ => (0, 0),
    }
}

/// One component of a labelling as a mask: 1 where `labels` (a labelling of `mask`'s grid) is
/// `label`, 0 elsewhere.
pub(super) fn keep_label(mask: &mut [u8], labels: &[u32], label: u32) {
    for (m, &l) in mask.iter_mut().zip(labels) {
        *m = (l == label) as u8;
    }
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

/// Chamfer weights (3-4): distances are in thirds of a pixel.
pub(super) const D1: u16 = 3;
const D2: u16 = 4;

/// The 3-4 chamfer distance transform of a `w × h` grid, in place: `dist` holds 0 on the
/// background and at most `u16::MAX / 2` on the mask; each mask cell then holds its distance to
/// the nearest background cell in thirds of a pixel ([`D1`] a step along a row or column, 4
/// diagonally), one forward and one backward pass. The outermost rows and columns are not
/// updated: the mask must have a frame of background.
pub(super) fn chamfer(dist: &mut [u16], w: usize, h: usize) {
    if w < 3 || h < 3 || dist.len() < w * h {
        return;
    }
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let i = y * w + x;
            if dist[i] == 0 {
                continue;
            }
            let v = dist[i]
                .min(dist[i - 1] + D1)
                .min(dist[i - w] + D1)
                .min(dist[i - w - 1] + D2)
                .min(dist[i - w + 1] + D2);
            dist[i] = v;
        }
    }
    for y in (1..h - 1).rev() {
        for x in (1..w - 1).rev() {
            let i = y * w + x;
            if dist[i] == 0 {
                continue;
            }
            let v = dist[i]
                .min(dist[i + 1] + D1)
                .min(dist[i + w] + D1)
                .min(dist[i + w + 1] + D2)
                .min(dist[i + w - 1] + D2);
            dist[i] = v;
        }
    }
}

/// Remove mask pixels on strong edges of the redness (r − g) channel (Sobel magnitude / 8 ≥ `edge_max`):
/// the rim of a front apple against one behind it, which colour alone cannot separate.
pub(super) fn cut_edges(mask: &mut [u8], red: &[u8], w: usize, h: usize, edge_max: f32) {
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

#[cfg(test)]
mod tests {
    use super::*;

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
    fn the_component_with_most_votes_is_kept_alone() {
        // The most votes win, the lowest label of equals; the background's votes never count.
        assert_eq!(most_voted(&[9, 0, 3, 1, 3]), (2, 3));
        assert_eq!(most_voted(&[9, 0, 0]), (0, 0));
        assert_eq!(most_voted(&[]), (0, 0));
        // Two components of a 4 × 3 mask; cells (0, 0), (3, 1) and (2, 2) vote.
        #[rustfmt::skip]
        let mut mask = vec![
            1, 1, 0, 0,
            0, 0, 0, 1,
            0, 0, 1, 1,
        ];
        let (mut labels, mut parent) = (Vec::new(), Vec::new());
        let comps = components(&mask, 4, 3, &mut labels, &mut parent);
        let mut votes = vec![0; comps.len() + 1];
        for i in [0, 7, 10] {
            votes[labels[i] as usize] += 1;
        }
        assert_eq!(most_voted(&votes), (2, 2));
        keep_label(&mut mask, &labels, 2);
        assert_eq!(mask, [0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 1, 1]);
    }

    #[test]
    fn the_chamfer_transform_is_the_3_4_distance_to_the_nearest_background_cell() {
        let mut r = crate::learn::rng::Rng::new(14, 0);
        for (w, h, gaps) in [(3, 3, 1), (3, 3, 2), (9, 4, 4), (23, 17, 12), (40, 31, 40)] {
            // A frame of background around a mask with about one background cell in `gaps`.
            let mask: Vec<bool> = (0..w * h)
                .map(|i| {
                    let (x, y) = (i % w, i / w);
                    x > 0 && y > 0 && x + 1 < w && y + 1 < h && r.below(gaps) > 0
                })
                .collect();
            let mut dist: Vec<u16> = mask
                .iter()
                .map(|&m| if m { u16::MAX / 2 } else { 0 })
                .collect();
            chamfer(&mut dist, w, h);
            for (i, &m) in mask.iter().enumerate() {
                let (x, y) = ((i % w) as i64, (i / w) as i64);
                let want = if !m {
                    0
                } else {
                    (0..w * h)
                        .filter(|&j| !mask[j])
                        .map(|j| {
                            let (dx, dy) = ((x - (j % w) as i64).abs(), (y - (j / w) as i64).abs());
                            4 * dx.min(dy) + 3 * (dx.max(dy) - dx.min(dy))
                        })
                        .min()
                        .unwrap_or(0)
                };
                assert_eq!(dist[i] as i64, want, "{w}×{h} at ({x}, {y})");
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
