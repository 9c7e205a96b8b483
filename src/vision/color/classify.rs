//! Step 1 of the colour detector (see [`super`]): each `factor × factor` block of the colour
//! image averaged and classified, one reduced row at a time, into the scratch's strict mask,
//! redness, brightness and, when asked for, loose mask. Compiled for the baseline and for AVX2,
//! chosen at run time; both give the same bits.

use super::{ColorParams, Scratch};
use crate::image::RgbImage;

/// Step 1 (downsample and classify) for the whole frame, one reduced row at a time: the row's
/// block means first ([`block_means`]), then the colour rules over them ([`classify_row`]).
///
/// Two passes instead of one per-pixel loop: the rules then run over plain `i32` rows with no
/// branches and no bounds checks, which the compiler turns into vector code (the one-pass loop
/// was the detector's largest cost, about 27 cycles a reduced pixel).
pub(super) fn classify(img: &RgbImage, p: &ColorParams, f: u32, w: u32, h: u32, s: &mut Scratch) {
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

/// The colour rules (the detector's module docs, step 1) over one row of block means `(r, g, b)`: the strict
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::mask::{morph, morph_any};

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
}
