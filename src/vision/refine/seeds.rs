//! Step 4 of the refinement (see [`super`]): new boxes for the loose-mask components no box
//! covers, when they are disc-like at a front-row depth.

use super::circle::{Patch, disc_box, fit_circle};
use super::{Grid, RefineParams, Scratch, median};
use crate::vision::Detection;
use crate::vision::mask::{Comp, components, keep_label, open};

/// Add boxes for apple-coloured components no box covers (the refinement's module docs, step 4).
pub(super) fn seeds(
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
    open(&mut s.cover, &mut s.tmp, w, h);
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
    keep_label(&mut s.win, &s.labels2, k as u32 + 1);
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
