//! The two inner loops of growing a tree (see [`super::grow`]) in AVX2, for CPUs without
//! AVX-512 (many AMD CPUs have AVX2 only): the two-class
//! split search over one feature's sorted list, and the stable partition of a list between a
//! node's children. No crate offers these loops over the forest's list layout, so they are
//! written here, after [`super::grow_avx512`], whose exactness argument they share:
//! - The split search scores 8 positions a block, as two halves of 4 `f64` lanes. Bootstrap
//!   weights are whole numbers, so the prefix weights (32-bit integer lanes), the Gini proxy
//!   `num / den` and its cross-multiplied comparisons are exact in `f64` while the node's weight
//!   is at most [`EXACT_WEIGHT`]; each lane keeps its first best, and the lanes' bests reduce to
//!   the first best of the whole list, as the sequential scan finds it.
//! - The partition has no compress instruction in AVX2: each block of 8 rows is permuted by a
//!   table entry chosen by its mask of rows going left (left rows first, in order), so it is
//!   stable; the last, partial block is done row by row.

#![cfg(target_arch = "x86_64")]

use std::arch::x86_64::*;

use super::grow_avx512::{EXACT_WEIGHT, Split};

/// For each 8-bit mask, the positions of its set bits in order, then those of its clear bits,
/// as 3-bit fields of 4 bits each (lane `j` in bits `4j..4j + 3`): the permutation that moves
/// the set lanes to the front, stably.
const COMPRESS: [u32; 256] = {
    let mut t = [0u32; 256];
    let mut m = 0;
    while m < 256 {
        let (mut packed, mut k) = (0u32, 0);
        let mut j = 0;
        while j < 8 {
            if m >> j & 1 == 1 {
                packed |= (j as u32) << (4 * k);
                k += 1;
            }
            j += 1;
        }
        j = 0;
        while j < 8 {
            if m >> j & 1 == 0 {
                packed |= (j as u32) << (4 * k);
                k += 1;
            }
            j += 1;
        }
        t[m] = packed;
        m += 1;
    }
    t
};

/// The permutation of [`COMPRESS`] for `mask`, as 8 lane indices.
#[inline(always)]
unsafe fn compress_index(mask: u32) -> __m256i {
    // SAFETY: AVX2 is enabled in every caller; `mask` is below 256.
    unsafe {
        let packed = _mm256_set1_epi32(*COMPRESS.get_unchecked(mask as usize) as i32);
        _mm256_and_si256(
            _mm256_srlv_epi32(packed, _mm256_setr_epi32(0, 4, 8, 12, 16, 20, 24, 28)),
            _mm256_set1_epi32(7),
        )
    }
}

/// The mask (bit `j` for lane `j`) of the rows of `ids` whose byte in `flags` is not 0.
#[inline(always)]
unsafe fn flagged(ids: __m256i, flags: &[u8]) -> u32 {
    // SAFETY: AVX2 is enabled in every caller, which guarantees that every id indexes `flags`
    // with 3 readable bytes after it.
    unsafe {
        let g = _mm256_i32gather_epi32::<1>(flags.as_ptr() as *const i32, ids);
        let clear = _mm256_cmpeq_epi32(
            _mm256_and_si256(g, _mm256_set1_epi32(0xFF)),
            _mm256_setzero_si256(),
        );
        !(_mm256_movemask_ps(_mm256_castsi256_ps(clear)) as u32) & 0xFF
    }
}

/// The first best two-class split of `list` that beats `incoming` (num, den) strictly, if any:
/// [`super::grow_avx512::scan_binary`] for AVX2, with the same arguments and result.
///
/// # Safety
/// The CPU must have AVX2; every row of `list` must index `wy` and `xv`; the node's weight `pw`
/// must be at most [`EXACT_WEIGHT`].
#[inline(never)]
#[target_feature(enable = "avx2,popcnt")]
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
    // SAFETY: the caller guarantees AVX2; every load and gather is masked to the list's
    // length, and gathered indices are rows of the list.
    unsafe {
        let (vpw, vp1) = (_mm256_set1_pd(pw), _mm256_set1_pd(p1));
        let vth = _mm256_set1_pd(threshold);
        // Positions p with both sides of at least `min_leaf` rows (lo ≥ 1, so hi < len).
        let lo = min_leaf.max(1);
        let hi = len.saturating_sub(lo);
        let (vlo, vhi) = (_mm256_set1_pd(lo as f64), _mm256_set1_pd(hi as f64));
        let zero = _mm256_setzero_pd();
        let izero = _mm_setzero_si128();
        let steps = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let lanes_lo = _mm256_setr_pd(1.0, 2.0, 3.0, 4.0);
        let lanes_hi = _mm256_setr_pd(5.0, 6.0, 7.0, 8.0);
        // Lane bests of the low and high halves: (num, den, p, lw, l1).
        let init = [
            _mm256_set1_pd(incoming.0),
            _mm256_set1_pd(incoming.1),
            zero,
            zero,
            zero,
        ];
        let (mut ba, mut bb) = (init, init);
        // Running weights (whole numbers, in 32-bit lanes): every lane holds the total so far.
        let (mut cw, mut c1) = (izero, izero);
        // Lane 7: the value of the last row of the previous block (the first row's, at first).
        let mut prev_v = _mm256_set1_ps(xv[list[0] as usize]);
        let rotate = _mm256_setr_epi32(7, 0, 1, 2, 3, 4, 5, 6);
        let ptr = list.as_ptr();
        // Inclusive prefix sums of 4 lanes (macros, not closures, so that the intrinsics are
        // compiled with this function's features).
        macro_rules! prefix {
            ($v:expr) => {{
                let v = $v;
                let v = _mm_add_epi32(v, _mm_slli_si128::<4>(v));
                _mm_add_epi32(v, _mm_slli_si128::<8>(v))
            }};
        }
        // One half of a block: lanes are positions `base + 1 ..= base + 4`, with left weights
        // `lw`, `l1`, values `cur` and the previous rows' values `pre`; bests into `b`.
        macro_rules! half {
            ($b:ident, $p:expr, $lw:expr, $l1:expr, $cur:expr, $pre:expr $(,)?) => {{
                let b = &mut $b;
                let (p, lw, l1, cur, pre) = ($p, $lw, $l1, $cur, $pre);
                let valid = _mm256_and_pd(
                    _mm256_and_pd(
                        _mm256_cmp_pd::<_CMP_GE_OQ>(p, vlo),
                        _mm256_cmp_pd::<_CMP_LE_OQ>(p, vhi),
                    ),
                    _mm256_cmp_pd::<_CMP_GT_OQ>(cur, _mm256_add_pd(pre, vth)),
                );
                let wr = _mm256_sub_pd(vpw, lw);
                let l0 = _mm256_sub_pd(lw, l1);
                let r1 = _mm256_sub_pd(vp1, l1);
                let r0 = _mm256_sub_pd(wr, r1);
                let sl = _mm256_add_pd(_mm256_mul_pd(l0, l0), _mm256_mul_pd(l1, l1));
                let sr = _mm256_add_pd(_mm256_mul_pd(r0, r0), _mm256_mul_pd(r1, r1));
                let num = _mm256_add_pd(_mm256_mul_pd(sl, wr), _mm256_mul_pd(sr, lw));
                let den = _mm256_mul_pd(lw, wr);
                let better = _mm256_and_pd(
                    valid,
                    _mm256_cmp_pd::<_CMP_GT_OQ>(_mm256_mul_pd(num, b[1]), _mm256_mul_pd(b[0], den)),
                );
                b[0] = _mm256_blendv_pd(b[0], num, better);
                b[1] = _mm256_blendv_pd(b[1], den, better);
                b[2] = _mm256_blendv_pd(b[2], p, better);
                b[3] = _mm256_blendv_pd(b[3], lw, better);
                b[4] = _mm256_blendv_pd(b[4], l1, better);
            }};
        }
        // Block k scores positions p = 8k + 1 ..= 8k + 8: rows q = p - 1 on the left end.
        let mut q0 = 0usize;
        while q0 + 1 < len {
            let n = (len - 1 - q0).min(8);
            let m = _mm256_cmpgt_epi32(_mm256_set1_epi32(n as i32), steps);
            let prev_ids = _mm256_maskload_epi32(ptr.add(q0) as *const i32, m);
            let cur_ids = _mm256_maskload_epi32(ptr.add(q0 + 1) as *const i32, m);
            let g =
                _mm256_mask_i32gather_epi32::<4>(_mm256_setzero_si256(), wy.as_ptr(), prev_ids, m);
            let w = _mm256_srai_epi32::<1>(g);
            let odd = _mm256_sub_epi32(
                _mm256_setzero_si256(),
                _mm256_and_si256(g, _mm256_set1_epi32(1)),
            );
            let w1 = _mm256_and_si256(w, odd);
            let (w_lo, w_hi) = (_mm256_castsi256_si128(w), _mm256_extracti128_si256::<1>(w));
            let (v_lo, v_hi) = (
                _mm256_castsi256_si128(w1),
                _mm256_extracti128_si256::<1>(w1),
            );
            let pw_lo = _mm_add_epi32(prefix!(w_lo), cw);
            let pw_hi = _mm_add_epi32(prefix!(w_hi), _mm_shuffle_epi32::<0xFF>(pw_lo));
            let p1_lo = _mm_add_epi32(prefix!(v_lo), c1);
            let p1_hi = _mm_add_epi32(prefix!(v_hi), _mm_shuffle_epi32::<0xFF>(p1_lo));
            cw = _mm_shuffle_epi32::<0xFF>(pw_hi);
            c1 = _mm_shuffle_epi32::<0xFF>(p1_hi);
            let cur = _mm256_mask_i32gather_ps::<4>(
                _mm256_setzero_ps(),
                xv.as_ptr(),
                cur_ids,
                _mm256_castsi256_ps(m),
            );
            let pre = _mm256_blend_ps::<1>(
                _mm256_permutevar8x32_ps(cur, rotate),
                _mm256_permutevar8x32_ps(prev_v, _mm256_set1_epi32(7)),
            );
            prev_v = cur;
            let base = _mm256_set1_pd(q0 as f64);
            half!(
                ba,
                _mm256_add_pd(lanes_lo, base),
                _mm256_cvtepi32_pd(pw_lo),
                _mm256_cvtepi32_pd(p1_lo),
                _mm256_cvtps_pd(_mm256_castps256_ps128(cur)),
                _mm256_cvtps_pd(_mm256_castps256_ps128(pre)),
            );
            half!(
                bb,
                _mm256_add_pd(lanes_hi, base),
                _mm256_cvtepi32_pd(pw_hi),
                _mm256_cvtepi32_pd(p1_hi),
                _mm256_cvtps_pd(_mm256_extractf128_ps::<1>(cur)),
                _mm256_cvtps_pd(_mm256_extractf128_ps::<1>(pre)),
            );
            q0 += 8;
        }
        // The lanes' bests: the largest fraction, ties to the first position. The quotients
        // order fractions exactly here: two different ones differ by at least 16 / w⁴, more
        // than the rounding of values at most w (w ≤ 2048).
        let lanes = |b: &[__m256d; 5]| {
            let mut o = [[0.0f64; 4]; 5];
            for (k, v) in b.iter().enumerate() {
                _mm256_storeu_pd(o[k].as_mut_ptr(), *v);
            }
            o
        };
        let (a, b) = (lanes(&ba), lanes(&bb));
        let mut best: Option<(f64, Split)> = None;
        for [num, den, p, lw, l1] in [&a, &b] {
            let lanes = num.iter().zip(den).zip(p).zip(lw).zip(l1);
            for ((((&num, &den), &p), &lw), &l1) in lanes {
                if p <= 0.0 {
                    continue;
                }
                let q = num / den;
                let s = Split {
                    num,
                    den,
                    p: p as usize,
                    lw,
                    l1,
                };
                if best.is_none_or(|(bq, bs)| q > bq || (q == bq && s.p < bs.p)) {
                    best = Some((q, s));
                }
            }
        }
        best.map(|(_, s)| s)
    }
}

/// Split `list` stably: the rows with `goes_left[row] != 0` first (there are `split` of them),
/// then the rest, through `scratch` (at least `list.len() + 8` long). Only the sides asked for
/// in `need` (left, right) are written; the other part of `list` is left unspecified.
///
/// # Safety
/// The CPU must have AVX2; every row of `list` must index `goes_left`, which must have 3
/// readable bytes after its last row.
#[inline(never)]
#[target_feature(enable = "avx2,popcnt")]
pub(super) unsafe fn partition(
    list: &mut [u32],
    goes_left: &[u8],
    scratch: &mut [u32],
    split: usize,
    need: (bool, bool),
) {
    let len = list.len();
    debug_assert!(scratch.len() >= len + 8);
    // SAFETY: the caller guarantees AVX2 and the slack of `goes_left`; full blocks only are
    // loaded (the rest is done row by row); left rows are stored in place at positions
    // l..l + 8 ≤ p + 8, all read already; right rows at positions below `len + 8` of `scratch`.
    unsafe {
        let ptr = list.as_mut_ptr();
        let sp = scratch.as_mut_ptr();
        let (mut l, mut r) = (0usize, 0usize);
        let mut p = 0usize;
        while p + 8 <= len {
            let ids = _mm256_loadu_si256(ptr.add(p) as *const __m256i);
            let left = flagged(ids, goes_left);
            let right = !left & 0xFF;
            if need.0 {
                let v = _mm256_permutevar8x32_epi32(ids, compress_index(left));
                _mm256_storeu_si256(ptr.add(l) as *mut __m256i, v);
            }
            if need.1 {
                let v = _mm256_permutevar8x32_epi32(ids, compress_index(right));
                _mm256_storeu_si256(sp.add(r) as *mut __m256i, v);
            }
            l += left.count_ones() as usize;
            r += right.count_ones() as usize;
            p += 8;
        }
        while p < len {
            let i = *ptr.add(p);
            let go = (*goes_left.get_unchecked(i as usize) != 0) as usize;
            *ptr.add(l) = i;
            *sp.add(r) = i;
            l += go;
            r += 1 - go;
            p += 1;
        }
        debug_assert_eq!(l, split);
        if need.1 {
            std::ptr::copy_nonoverlapping(sp, ptr.add(split), len - split);
        }
    }
}

/// Copy the rows of `src` with `keep[row] != 0` to the front of `dst`, in order; `dst` must hold
/// them and 8 more slots (written with garbage). Returns how many were kept.
///
/// # Safety
/// The CPU must have AVX2; every row of `src` must index `keep`, which must have 3 readable
/// bytes after its last row.
#[inline(never)]
#[target_feature(enable = "avx2,popcnt")]
pub(super) unsafe fn compact(src: &[u32], keep: &[u8], dst: &mut [u32]) -> usize {
    let len = src.len();
    // SAFETY: as stated; full blocks are loaded from `src`, stores stay within the kept rows
    // + 8 of `dst` (checked in debug builds).
    unsafe {
        let mut k = 0usize;
        let mut p = 0usize;
        while p + 8 <= len {
            let ids = _mm256_loadu_si256(src.as_ptr().add(p) as *const __m256i);
            let kept = flagged(ids, keep);
            debug_assert!(k + 8 <= dst.len());
            let v = _mm256_permutevar8x32_epi32(ids, compress_index(kept));
            _mm256_storeu_si256(dst.as_mut_ptr().add(k) as *mut __m256i, v);
            k += kept.count_ones() as usize;
            p += 8;
        }
        for &i in &src[p..] {
            dst[k] = i;
            k += (keep[i as usize] != 0) as usize;
        }
        k
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::rng::Rng;

    fn has_avx2() -> bool {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("popcnt")
    }

    #[test]
    fn every_table_entry_moves_its_set_lanes_to_the_front_in_order() {
        for (m, &packed) in COMPRESS.iter().enumerate() {
            let order: Vec<usize> = (0..8).map(|j| (packed >> (4 * j) & 7) as usize).collect();
            let set: Vec<usize> = (0..8).filter(|j| m >> j & 1 == 1).collect();
            let clear: Vec<usize> = (0..8).filter(|j| m >> j & 1 == 0).collect();
            assert_eq!(order, [set, clear].concat(), "mask {m:08b}");
        }
    }

    #[test]
    fn partition_and_compact_are_stable_at_every_length() {
        if !has_avx2() {
            return;
        }
        let mut r = Rng::new(5, 0);
        for len in 0..70usize {
            for _ in 0..8 {
                let n = len + 5;
                let mut list: Vec<u32> = (0..n as u32).collect();
                for i in (1..n).rev() {
                    list.swap(i, r.below(i + 1));
                }
                list.truncate(len);
                let mut flags: Vec<u8> = (0..n).map(|_| (r.unit() < 0.4) as u8).collect();
                flags.extend([0; 3]);
                let left: Vec<u32> = list
                    .iter()
                    .copied()
                    .filter(|&i| flags[i as usize] != 0)
                    .collect();
                let right: Vec<u32> = list
                    .iter()
                    .copied()
                    .filter(|&i| flags[i as usize] == 0)
                    .collect();
                for need in [(true, true), (true, false), (false, true)] {
                    let mut got = list.clone();
                    let mut scratch = vec![0u32; len + 8];
                    // SAFETY: AVX2 is present; rows index `flags`, which has 3 bytes of slack.
                    unsafe { partition(&mut got, &flags, &mut scratch, left.len(), need) };
                    if need.0 {
                        assert_eq!(got[..left.len()], left[..], "length {len}, {need:?}");
                    }
                    if need.1 {
                        assert_eq!(got[left.len()..], right[..], "length {len}, {need:?}");
                    }
                }
                let mut dst = vec![0u32; len + 8];
                // SAFETY: as above; `dst` has 8 slots of slack.
                let k = unsafe { compact(&list, &flags, &mut dst) };
                assert_eq!(dst[..k], left[..], "length {len}");
            }
        }
    }
}
