//! Step 2 of the next-row pass (see [`super`]): the box of a candidate that is one apple, from
//! its loose colour masks at full resolution.

use super::{Cand, NextRowParams, Scratch, Win, loose_window};
use crate::image::RgbImage;
use crate::vision::color::ColorParams;
use crate::vision::mask::{components, most_voted};

/// Step 2: the full-resolution box of a single apple's candidate, the mean (rounded) of the
/// boxes of its loose masks, or `None` when the loose component is too small in all of them.
pub(super) fn single_apple(
    cand: Cand,
    labels: &[u32],
    img: &RgbImage,
    colour: &ColorParams,
    p: &NextRowParams,
    s: &mut Scratch,
) -> Option<Win> {
    let (mut sum, mut n) = ([0usize; 4], 0usize);
    for &rb_min in &p.single_rb_mins {
        if let Some(b) = loose_box(cand, labels, img, colour, rb_min, p, s) {
            for (t, v) in sum.iter_mut().zip([b.x0, b.y0, b.x1, b.y1]) {
                *t += v;
            }
            n += 1;
        }
    }
    // Each side to the nearest pixel, halves up.
    let mean = |t: usize| (2 * t + n) / (2 * n).max(1);
    (n > 0).then(|| Win {
        x0: mean(sum[0]),
        y0: mean(sum[1]),
        x1: mean(sum[2]),
        y1: mean(sum[3]),
    })
}

/// The box of a single apple's candidate in the loose mask of minimum `r − b` `rb_min`: the
/// extent of the loose component holding most of the candidate's pixels, or `None` when that
/// component is too small.
fn loose_box(
    cand: Cand,
    labels: &[u32],
    img: &RgbImage,
    colour: &ColorParams,
    rb_min: i32,
    p: &NextRowParams,
    s: &mut Scratch,
) -> Option<Win> {
    let win = cand.window(p.margin_px, img);
    loose_window(win, img, colour, rb_min, s);
    let (ww, wh) = (win.w(), win.h());
    let comps = components(&s.win, ww, wh, &mut s.wlabels, &mut s.wparent);
    // The component holding most of the candidate's pixels (the first of equals).
    let mut votes = vec![0u32; comps.len() + 1];
    for y in 0..wh {
        for x in 0..ww {
            if cand.holds((x, y), win, labels) {
                votes[s.wlabels[y * ww + x] as usize] += 1;
            }
        }
    }
    let (best, n) = most_voted(&votes);
    let (f, x, y) = (cand.f, cand.x, cand.y);
    if n == 0 {
        // No loose pixel under the candidate (its cells were filled by the closing, or their
        // block means are apple-coloured while no single pixel is): its cells.
        return Some(Win {
            x0: f * x,
            y0: f * y,
            x1: f * (x + cand.w),
            y1: f * (y + cand.h),
        });
    }
    let c = &comps[best as usize - 1];
    (c.area >= p.min_pixels).then(|| Win {
        x0: win.x0 + c.x0 as usize,
        y0: win.y0 + c.y0 as usize,
        x1: win.x0 + c.x1 as usize + 1,
        y1: win.y0 + c.y1 as usize + 1,
    })
}
