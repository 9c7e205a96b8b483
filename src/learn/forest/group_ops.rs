//! The steps of the pool walk that work on a group's 64 rows at once: which rows go left at a
//! node (`f32` values against a threshold, or ranks against a cut), adding a leaf's value to
//! the rows of a mask, and counting a vote for them.
//!
//! [`GroupOps`] has three builds that give the same bits: [`Portable`]; [`Avx512`], two 32-lane
//! comparisons straight into mask registers and eight 8-lane masked adds per leaf; and
//! [`Avx2`], four 16-lane comparisons packed into a byte mask and sixteen 4-lane adds per leaf.
//! A vector build's steps may only be called from code compiled with its CPU features.

use super::prepared::{GROUP, Mask};

/// Which of a group's `values` are `<= threshold` (NaN is not), one bit each.
#[inline(always)]
fn mask_le(values: &[f32; GROUP], threshold: f32) -> Mask {
    let mut m: Mask = 0;
    for (j, &v) in values.iter().enumerate() {
        m |= ((v <= threshold) as Mask) << j;
    }
    m
}

/// The two group-wide steps of prediction: which rows of a group go left, and adding a leaf's value
/// to the rows of a mask. Implementations give the same bits.
pub(super) trait GroupOps {
    fn mask_le(values: &[f32; GROUP], threshold: f32) -> Mask;
    /// Which of a group's ranks are below `cut`, one bit each.
    fn mask_lt(ranks: &[u16; GROUP], cut: u16) -> Mask;
    fn add_masked(out: &mut [f64; GROUP], m: Mask, v: f64);
    /// One more vote for the rows of `m`.
    fn count_masked(votes: &mut [u16; GROUP], m: Mask);
}

/// Plain Rust, vectorised by the compiler.
pub(super) struct Portable;

impl GroupOps for Portable {
    #[inline(always)]
    fn mask_le(values: &[f32; GROUP], threshold: f32) -> Mask {
        mask_le(values, threshold)
    }

    #[inline(always)]
    fn mask_lt(ranks: &[u16; GROUP], cut: u16) -> Mask {
        let mut m: Mask = 0;
        for (j, &r) in ranks.iter().enumerate() {
            m |= ((r < cut) as Mask) << j;
        }
        m
    }

    #[inline(always)]
    fn add_masked(out: &mut [f64; GROUP], m: Mask, v: f64) {
        for (j, o) in out.iter_mut().enumerate() {
            *o += if (m >> j) & 1 == 1 { v } else { 0.0 };
        }
    }

    #[inline(always)]
    fn count_masked(votes: &mut [u16; GROUP], m: Mask) {
        for (j, o) in votes.iter_mut().enumerate() {
            *o += ((m >> j) & 1) as u16;
        }
    }
}

/// AVX-512: 16- or 32-lane comparisons into mask registers, 8-lane masked adds. Skipping a
/// row instead of adding 0.0 gives the same bits: sums start at +0.0 and only grow.
#[cfg(target_arch = "x86_64")]
pub(super) struct Avx512;

#[cfg(target_arch = "x86_64")]
impl GroupOps for Avx512 {
    #[inline(always)]
    fn mask_le(values: &[f32; GROUP], threshold: f32) -> Mask {
        use std::arch::x86_64::*;
        // SAFETY: only called from `add_to_avx512`, which requires AVX-512 F/BW/VL; the loads
        // read 4 × 16 values of a 64-value array.
        unsafe {
            let t = _mm512_set1_ps(threshold);
            let mut m: Mask = 0;
            for c in 0..GROUP / 16 {
                let v = _mm512_loadu_ps(values.as_ptr().add(16 * c));
                m |= (_mm512_cmp_ps_mask::<_CMP_LE_OQ>(v, t) as Mask) << (16 * c);
            }
            m
        }
    }

    #[inline(always)]
    fn mask_lt(ranks: &[u16; GROUP], cut: u16) -> Mask {
        use std::arch::x86_64::*;
        // SAFETY: as above (BW for 16-bit lanes); two loads of 32 ranks of a 64-rank array.
        unsafe {
            let c = _mm512_set1_epi16(cut as i16);
            let a = _mm512_loadu_si512(ranks.as_ptr() as *const __m512i);
            let b = _mm512_loadu_si512(ranks.as_ptr().add(32) as *const __m512i);
            (_mm512_cmplt_epu16_mask(a, c) as Mask) | (_mm512_cmplt_epu16_mask(b, c) as Mask) << 32
        }
    }

    #[inline(always)]
    fn add_masked(out: &mut [f64; GROUP], m: Mask, v: f64) {
        use std::arch::x86_64::*;
        // SAFETY: as above; the loads and stores cover 8 × 8 values of a 64-value array.
        unsafe {
            let v = _mm512_set1_pd(v);
            for c in 0..GROUP / 8 {
                let p = out.as_mut_ptr().add(8 * c);
                let o = _mm512_loadu_pd(p);
                let s = _mm512_mask_add_pd(o, (m >> (8 * c)) as u8, o, v);
                _mm512_storeu_pd(p, s);
            }
        }
    }

    #[inline(always)]
    fn count_masked(votes: &mut [u16; GROUP], m: Mask) {
        use std::arch::x86_64::*;
        // SAFETY: as above (BW for 16-bit lanes); two loads and stores of 32 of the 64 counts.
        unsafe {
            for c in 0..GROUP / 32 {
                let p = votes.as_mut_ptr().add(32 * c) as *mut __m512i;
                let o = _mm512_loadu_si512(p as *const __m512i);
                let k = (m >> (32 * c)) as u32;
                _mm512_storeu_si512(p, _mm512_mask_add_epi16(o, k, o, _mm512_set1_epi16(1)));
            }
        }
    }
}

/// AVX2: 8- or 16-lane comparisons packed into a byte mask, 4-lane adds of the leaf value or
/// 0.0 (the portable loop adds 0.0 too, so the bits are the same). The compiler's own
/// vectorisation of the portable bit loops widens every lane to 64 bits, and was 4× slower.
#[cfg(target_arch = "x86_64")]
pub(super) struct Avx2;

#[cfg(target_arch = "x86_64")]
impl GroupOps for Avx2 {
    #[inline(always)]
    fn mask_le(values: &[f32; GROUP], threshold: f32) -> Mask {
        use std::arch::x86_64::*;
        // SAFETY: only called from `add_to_avx2`, which requires AVX2; the loads read 8 × 8
        // values of a 64-value array.
        unsafe {
            let t = _mm256_set1_ps(threshold);
            let mut m: Mask = 0;
            for c in 0..GROUP / 8 {
                let v = _mm256_loadu_ps(values.as_ptr().add(8 * c));
                let le = _mm256_cmp_ps::<_CMP_LE_OQ>(v, t);
                m |= (_mm256_movemask_ps(le) as u8 as Mask) << (8 * c);
            }
            m
        }
    }

    #[inline(always)]
    fn mask_lt(ranks: &[u16; GROUP], cut: u16) -> Mask {
        use std::arch::x86_64::*;
        // SAFETY: as above; four loads of 16 ranks of a 64-rank array.
        unsafe {
            // Unsigned order through the signed comparison: flip the top bit of both sides.
            let flip = _mm256_set1_epi16(i16::MIN);
            let c = _mm256_set1_epi16((cut ^ 0x8000) as i16);
            // (A macro, not a closure, so that it is compiled with the caller's features.)
            macro_rules! lt {
                ($k:expr) => {{
                    let r = _mm256_loadu_si256(ranks.as_ptr().add(16 * $k) as *const __m256i);
                    _mm256_cmpgt_epi16(c, _mm256_xor_si256(r, flip))
                }};
            }
            let mut m: Mask = 0;
            for h in 0..2 {
                // Packing interleaves the 128-bit halves; the permutation restores row order.
                let packed = _mm256_packs_epi16(lt!(2 * h), lt!(2 * h + 1));
                let ordered = _mm256_permute4x64_epi64::<0b11_01_10_00>(packed);
                m |= (_mm256_movemask_epi8(ordered) as u32 as Mask) << (32 * h);
            }
            m
        }
    }

    #[inline(always)]
    fn add_masked(out: &mut [f64; GROUP], m: Mask, v: f64) {
        use std::arch::x86_64::*;
        // SAFETY: as above; the loads and stores cover 16 × 4 values of a 64-value array.
        unsafe {
            let v = _mm256_set1_pd(v);
            let bits = _mm256_setr_epi64x(1, 2, 4, 8);
            for c in 0..GROUP / 4 {
                let p = out.as_mut_ptr().add(4 * c);
                let sel = _mm256_and_si256(_mm256_set1_epi64x((m >> (4 * c)) as i64), bits);
                let on = _mm256_castsi256_pd(_mm256_cmpeq_epi64(sel, bits));
                _mm256_storeu_pd(p, _mm256_add_pd(_mm256_loadu_pd(p), _mm256_and_pd(on, v)));
            }
        }
    }

    #[inline(always)]
    fn count_masked(votes: &mut [u16; GROUP], m: Mask) {
        use std::arch::x86_64::*;
        // SAFETY: as above; four loads and stores of 16 of the 64 counts.
        unsafe {
            let bits = _mm256_setr_epi16(
                1,
                2,
                4,
                8,
                16,
                32,
                64,
                128,
                256,
                512,
                1024,
                2048,
                4096,
                8192,
                16384,
                i16::MIN,
            );
            for c in 0..GROUP / 16 {
                let p = votes.as_mut_ptr().add(16 * c) as *mut __m256i;
                let sel = _mm256_and_si256(_mm256_set1_epi16((m >> (16 * c)) as u16 as i16), bits);
                // -1 in the lanes of the mask: subtracting it adds the vote.
                let on = _mm256_cmpeq_epi16(sel, bits);
                _mm256_storeu_si256(p, _mm256_sub_epi16(_mm256_loadu_si256(p), on));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::rng::Rng;

    #[test]
    fn the_vector_group_steps_give_the_portable_bits() {
        // Every vector build of the four group steps against the portable one, on values with
        // ties at the threshold, NaN, ±0.0 and ranks at both ends of the 16-bit range.
        let mut r = Rng::new(31, 0);
        for round in 0..300 {
            let values: [f32; GROUP] = std::array::from_fn(|j| match (round + j) % 13 {
                0 => f32::NAN,
                1 => 0.5,
                2 => -0.0,
                _ => r.unit() as f32,
            });
            let ranks: [u16; GROUP] = std::array::from_fn(|j| match (round + j) % 11 {
                0 => 0,
                1 => u16::MAX,
                2 => 0x8000,
                _ => r.below(65_536) as u16,
            });
            let cut = [0, 1, 0x7FFF, 0x8000, 0x8001, u16::MAX][round % 6];
            let m = (r.unit() * u64::MAX as f64) as Mask ^ (round as Mask).rotate_left(37);
            let threshold = [0.5, -0.0, 0.0, 0.25, f32::NAN][round % 5];
            let v = [0.25, 1.0 / 3.0, 0.0][round % 3];
            let start: [f64; GROUP] = std::array::from_fn(|j| (j % 4) as f64 * 0.125);
            let votes0: [u16; GROUP] = std::array::from_fn(|j| (j * 7) as u16);
            let portable = (
                Portable::mask_le(&values, threshold),
                Portable::mask_lt(&ranks, cut),
                {
                    let mut o = start;
                    Portable::add_masked(&mut o, m, v);
                    o.map(f64::to_bits)
                },
                {
                    let mut o = votes0;
                    Portable::count_masked(&mut o, m);
                    o
                },
            );
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                fn avx2(
                    (values, threshold, ranks, cut, m, v): (
                        &[f32; GROUP],
                        f32,
                        &[u16; GROUP],
                        u16,
                        Mask,
                        f64,
                    ),
                    (mut o, mut votes): ([f64; GROUP], [u16; GROUP]),
                ) -> (Mask, Mask, [u64; GROUP], [u16; GROUP]) {
                    Avx2::add_masked(&mut o, m, v);
                    Avx2::count_masked(&mut votes, m);
                    (
                        Avx2::mask_le(values, threshold),
                        Avx2::mask_lt(ranks, cut),
                        o.map(f64::to_bits),
                        votes,
                    )
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    let args = (&values, threshold, &ranks, cut, m, v);
                    // SAFETY: the CPU has reported AVX2.
                    let got = unsafe { avx2(args, (start, votes0)) };
                    assert_eq!(portable, got, "AVX2, round {round}");
                }
            }
        }
    }
}
