//! The two inner loops of growing a tree (see [`super::grow`]) in AVX-512: the two-class split
//! search over one feature's sorted list, and the stable partition of a list between a node's
//! children. No crate offers these loops over the forest's list layout, so they are written here.
//!
//! Both give exactly the results of the scalar loops in `grow.rs`, which stay the reference
//! (and the path on other CPUs):
//! - The split search scores 8 positions at a time. Bootstrap weights are whole numbers, so the
//!   prefix weights, the Gini proxy `num / den` and the cross-multiplied comparisons are exact in
//!   `f64` as long as the node's weight is at most [`EXACT_WEIGHT`]: then the order of the sums
//!   cannot change a bit, each lane keeps its first best, and the lanes' bests reduce to the
//!   first best of the whole list, as the sequential scan finds it.
//! - The partition moves 16 rows at a time by masked compression; it is stable by construction.

#![cfg(target_arch = "x86_64")]

use std::arch::x86_64::*;

/// Nodes of at most this much bootstrap weight are searched here: `num ≤ w · den` and
/// `den ≤ (w / 2)²`, so every cross product is below `w⁵ / 16` = 2.3e15 < 2⁵³ and exact.
pub(super) const EXACT_WEIGHT: f64 = 2048.0;

/// Lists shorter than this are searched by the scalar loop (setting up the lanes costs more).
pub(super) const SHORT: usize = 8;

/// The winner of a split search: `num / den`, the position (rows `[0, p)` go left) and the
/// (total, class 1) weights going left.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Split {
    pub num: f64,
    pub den: f64,
    pub p: usize,
    pub lw: f64,
    pub l1: f64,
}

/// The first best two-class split of `list` (rows in the feature's order) that beats `incoming`
/// (num, den) strictly, if any: the lane version of `Grow::scan_binary`.
///
/// `wy[row]` is the row's bootstrap weight times 2, plus 1 if it is of class 1; `xv[row]` its
/// value. Every row of the list has a weight of at least 1 (lists hold the sampled rows only),
/// so both sides of every split have some weight. A split between positions `p - 1` and `p`
/// counts when both sides keep `min_leaf` rows and the two values are more than `threshold`
/// apart.
///
/// # Safety
/// The CPU must have AVX-512 F, DQ and VL; every row of `list` must index `wy` and `xv`; the
/// node's weight `pw` must be at most [`EXACT_WEIGHT`].
#[inline(never)]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,popcnt")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn scan_binary(
    list: &[u32],
    wy: &[i32],
    xv: &[f32],
    (pw, p1): (f64, f64),
    min_leaf: usize,
    threshold: f64,
    incoming: (f64, f64),
) -> Option<Split> {
    let len = list.len();
    debug_assert!(len >= 2 && pw <= EXACT_WEIGHT);
    // SAFETY: the caller guarantees the CPU features; every load and gather is masked to the
    // list's length, and gathered indices are rows of the list.
    unsafe {
        let (vpw, vp1) = (_mm512_set1_pd(pw), _mm512_set1_pd(p1));
        let vth = _mm512_set1_pd(threshold);
        // Positions p with both sides of at least `min_leaf` rows: [lo, hi].
        let (lo, hi) = (min_leaf.max(1), len.saturating_sub(min_leaf.max(1)));
        let zero = _mm512_setzero_pd();
        let ones = _mm256_set1_epi32(1);
        let lanes = _mm512_set_pd(8.0, 7.0, 6.0, 5.0, 4.0, 3.0, 2.0, 1.0);
        // Two sets of lane bests (even and odd blocks), so that consecutive blocks do not
        // wait on each other's comparisons: (num, den, p, lw, l1).
        let init = [
            _mm512_set1_pd(incoming.0),
            _mm512_set1_pd(incoming.1),
            zero,
            zero,
            zero,
        ];
        let (mut ba, mut bb) = (init, init);
        // Running weights (whole numbers, in 32-bit lanes): every lane holds the total so far.
        let (mut cw, mut c1) = (_mm256_setzero_si256(), _mm256_setzero_si256());
        let izero = _mm256_setzero_si256();
        let last = _mm256_set1_epi32(7);
        // Lane 7: the value of the last row of the previous block (the first row's, at first).
        let mut prev_v = _mm512_set1_pd(xv[list[0] as usize] as f64);
        let ptr = list.as_ptr();
        // Block k scores positions p = 8k + 1 ..= 8k + 8: rows q = p - 1 on the left end.
        let mut q0 = 0usize;
        // One block of 8 positions, its bests into `$b`.
        macro_rules! block {
            ($b:ident) => {{
                let n = (len - 1 - q0).min(8);
                let m = (0xFFu16 >> (8 - n)) as u8;
                let prev_ids = _mm256_maskz_loadu_epi32(m, ptr.add(q0) as *const i32);
                let cur_ids = _mm256_maskz_loadu_epi32(m, ptr.add(q0 + 1) as *const i32);
                let g = _mm256_mmask_i32gather_epi32::<4>(izero, m, prev_ids, wy.as_ptr());
                let w = _mm256_srai_epi32::<1>(g);
                let w1 = _mm256_maskz_mov_epi32(_mm256_test_epi32_mask(g, ones), w);
                // Inclusive prefix sums within the block, then the carry.
                let mut pw_ = _mm256_add_epi32(w, _mm256_alignr_epi32::<7>(w, izero));
                pw_ = _mm256_add_epi32(pw_, _mm256_alignr_epi32::<6>(pw_, izero));
                pw_ = _mm256_add_epi32(pw_, _mm256_alignr_epi32::<4>(pw_, izero));
                let mut p1_ = _mm256_add_epi32(w1, _mm256_alignr_epi32::<7>(w1, izero));
                p1_ = _mm256_add_epi32(p1_, _mm256_alignr_epi32::<6>(p1_, izero));
                p1_ = _mm256_add_epi32(p1_, _mm256_alignr_epi32::<4>(p1_, izero));
                let lw = _mm512_cvtepi32_pd(_mm256_add_epi32(pw_, cw));
                let l1 = _mm512_cvtepi32_pd(_mm256_add_epi32(p1_, c1));
                cw = _mm256_add_epi32(cw, _mm256_permutexvar_epi32(last, pw_));
                c1 = _mm256_add_epi32(c1, _mm256_permutexvar_epi32(last, p1_));
                let cur_v = _mm512_cvtps_pd(_mm256_mmask_i32gather_ps::<4>(
                    _mm256_setzero_ps(),
                    m,
                    cur_ids,
                    xv.as_ptr(),
                ));
                let pre_v = _mm512_castsi512_pd(_mm512_alignr_epi64::<7>(
                    _mm512_castpd_si512(cur_v),
                    _mm512_castpd_si512(prev_v),
                ));
                prev_v = cur_v;
                let p = _mm512_add_pd(lanes, _mm512_set1_pd(q0 as f64));
                let wr = _mm512_sub_pd(vpw, lw);
                // Lane j is position q0 + 1 + j. Every row of a list has some weight, so
                // both sides of every position do too.
                let first = q0 + 1;
                let from = lo.saturating_sub(first).min(8);
                let to = (hi + 1).saturating_sub(first).min(8);
                let window = ((0xFFu16 << from) & (0xFFu16 >> (8 - to))) as u8;
                let valid =
                    m & window & _mm512_cmp_pd_mask::<_CMP_GT_OQ>(cur_v, _mm512_add_pd(pre_v, vth));
                let l0 = _mm512_sub_pd(lw, l1);
                let r1 = _mm512_sub_pd(vp1, l1);
                let r0 = _mm512_sub_pd(wr, r1);
                let sl = _mm512_add_pd(_mm512_mul_pd(l0, l0), _mm512_mul_pd(l1, l1));
                let sr = _mm512_add_pd(_mm512_mul_pd(r0, r0), _mm512_mul_pd(r1, r1));
                let num = _mm512_add_pd(_mm512_mul_pd(sl, wr), _mm512_mul_pd(sr, lw));
                let den = _mm512_mul_pd(lw, wr);
                let better = valid
                    & _mm512_cmp_pd_mask::<_CMP_GT_OQ>(
                        _mm512_mul_pd(num, $b[1]),
                        _mm512_mul_pd($b[0], den),
                    );
                $b[0] = _mm512_mask_mov_pd($b[0], better, num);
                $b[1] = _mm512_mask_mov_pd($b[1], better, den);
                $b[2] = _mm512_mask_mov_pd($b[2], better, p);
                $b[3] = _mm512_mask_mov_pd($b[3], better, lw);
                $b[4] = _mm512_mask_mov_pd($b[4], better, l1);
                q0 += 8;
            }};
        }
        while q0 + 1 < len {
            block!(ba);
            if q0 + 1 < len {
                block!(bb);
            }
        }
        // Merge the odd blocks' bests into the even ones' (per lane; the final reduction
        // below orders by fraction, then position).
        let (a, b) = (ba, bb);
        let qa = _mm512_div_pd(a[0], a[1]);
        let qb = _mm512_div_pd(b[0], b[1]);
        let fa = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(a[2], zero);
        let fb = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(b[2], zero);
        // b wins a lane when only it has a candidate, or a larger one, or an equal one earlier.
        let take_b = fb
            & (!fa
                | _mm512_cmp_pd_mask::<_CMP_GT_OQ>(qb, qa)
                | (_mm512_cmp_pd_mask::<_CMP_EQ_OQ>(qb, qa)
                    & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(b[2], a[2])));
        let pick = |x: __m512d, y: __m512d| _mm512_mask_mov_pd(x, take_b, y);
        let (bnum, bden, bp, blw, bl1) = (
            pick(a[0], b[0]),
            pick(a[1], b[1]),
            pick(a[2], b[2]),
            pick(a[3], b[3]),
            pick(a[4], b[4]),
        );
        // The lanes' bests: the largest fraction, ties to the first position. The quotients
        // order fractions exactly here: two different ones differ by at least 16 / w⁴, more
        // than the rounding of values at most w (w ≤ 2048).
        let found = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(bp, zero);
        if found == 0 {
            return None;
        }
        let q = _mm512_div_pd(bnum, bden);
        let top = _mm512_mask_reduce_max_pd(found, q);
        let at = _mm512_mask_cmp_pd_mask::<_CMP_EQ_OQ>(found, q, _mm512_set1_pd(top));
        let p = _mm512_mask_reduce_min_pd(at, bp);
        let j = _mm512_mask_cmp_pd_mask::<_CMP_EQ_OQ>(at, bp, _mm512_set1_pd(p)).trailing_zeros();
        let lane = |v: __m512d| {
            let mut o = [0.0f64; 8];
            _mm512_storeu_pd(o.as_mut_ptr(), v);
            o[j as usize]
        };
        Some(Split {
            num: lane(bnum),
            den: lane(bden),
            p: p as usize,
            lw: lane(blw),
            l1: lane(bl1),
        })
    }
}

/// Split `list` stably: the rows with `goes_left[row] != 0` first (there are `split` of them),
/// then the rest, through `scratch` (at least `list.len() + 16` long). Only the sides asked for
/// in `need` (left, right) are written; the other part of `list` is left unspecified.
///
/// # Safety
/// The CPU must have AVX-512 F and VL; every row of `list` must index `goes_left`, which must
/// have 3 readable bytes after its last row.
#[inline(never)]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,popcnt")]
pub(super) unsafe fn partition(
    list: &mut [u32],
    goes_left: &[u8],
    scratch: &mut [u32],
    split: usize,
    need: (bool, bool),
) {
    let len = list.len();
    debug_assert!(scratch.len() >= len + 16);
    // SAFETY: the caller guarantees the CPU features and the slack of `goes_left`; loads are
    // masked to the list; stores write at most 16 lanes at positions below `len + 16` of
    // `scratch`, or (left rows, in place) at positions already read.
    unsafe {
        let ptr = list.as_mut_ptr();
        let sp = scratch.as_mut_ptr();
        let byte = _mm512_set1_epi32(0xFF);
        let (mut l, mut r) = (0usize, 0usize);
        let mut p = 0usize;
        while p < len {
            let n = (len - p).min(16);
            let m = (0xFFFFu32 >> (16 - n)) as u16;
            let ids = _mm512_maskz_loadu_epi32(m, ptr.add(p) as *const i32);
            let g = _mm512_mask_i32gather_epi32::<1>(
                _mm512_setzero_si512(),
                m,
                ids,
                goes_left.as_ptr() as *const i32,
            );
            let left = _mm512_test_epi32_mask(g, byte) & m;
            let right = !left & m;
            if need.0 {
                // In place: the store covers positions l..l + 16 ≤ p + 16, all read already,
                // and stops at the end of the list.
                let room = (len - l).min(16);
                _mm512_mask_storeu_epi32(
                    ptr.add(l) as *mut i32,
                    (0xFFFFu32 >> (16 - room)) as u16,
                    _mm512_maskz_compress_epi32(left, ids),
                );
            }
            if need.1 {
                _mm512_storeu_si512(
                    sp.add(r) as *mut __m512i,
                    _mm512_maskz_compress_epi32(right, ids),
                );
            }
            l += left.count_ones() as usize;
            r += right.count_ones() as usize;
            p += 16;
        }
        debug_assert_eq!(l, split);
        if need.1 {
            std::ptr::copy_nonoverlapping(sp, ptr.add(split), len - split);
        }
    }
}

/// Copy the rows of `src` with `keep[row] != 0` to the front of `dst`, in order; `dst` must hold
/// them and 16 more slots (written with garbage).
///
/// # Safety
/// The CPU must have AVX-512 F and VL; every row of `src` must index `keep`, which must have 3
/// readable bytes after its last row.
#[inline(never)]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,popcnt")]
pub(super) unsafe fn compact(src: &[u32], keep: &[u8], dst: &mut [u32]) -> usize {
    let len = src.len();
    // SAFETY: as stated; loads are masked to `src`, stores stay within the kept rows + 16.
    unsafe {
        let byte = _mm512_set1_epi32(0xFF);
        let mut k = 0usize;
        let mut p = 0usize;
        while p < len {
            let n = (len - p).min(16);
            let m = (0xFFFFu32 >> (16 - n)) as u16;
            let ids = _mm512_maskz_loadu_epi32(m, src.as_ptr().add(p) as *const i32);
            let g = _mm512_mask_i32gather_epi32::<1>(
                _mm512_setzero_si512(),
                m,
                ids,
                keep.as_ptr() as *const i32,
            );
            let kept = _mm512_test_epi32_mask(g, byte) & m;
            debug_assert!(k + 16 <= dst.len());
            _mm512_storeu_si512(
                dst.as_mut_ptr().add(k) as *mut __m512i,
                _mm512_maskz_compress_epi32(kept, ids),
            );
            k += kept.count_ones() as usize;
            p += 16;
        }
        k
    }
}
