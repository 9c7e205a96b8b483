//! Seeded random streams and the shared colour-noise field.

use std::sync::OnceLock;

use crate::sim::scene::{COLOR_INTRINSICS, hash_words};

/// xorshift64* stream.
pub(super) struct Xs(u64);

impl Xs {
    pub(super) fn new(words: &[u64]) -> Self {
        Self(hash_words(words) | 1)
    }
    #[inline(always)]
    pub(super) fn next(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    /// Uniform in [0, 1).
    #[inline(always)]
    pub(super) fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
    }
}

/// Approximately standard normal from 48 random bits (Irwin–Hall of three 16-bit uniforms).
#[inline(always)]
pub(super) fn gauss48(h: u64) -> f32 {
    let s = (h & 0xFFFF) + ((h >> 16) & 0xFFFF) + ((h >> 32) & 0xFFFF);
    (s as f32 - 98302.5) * (1.0 / 37837.0)
}

/// Rows of the shared noise field.
pub(super) const NOISE_ROWS: usize = 1080;
/// Random start offset range within a noise row.
pub(super) const NOISE_SLACK: usize = 1024;
/// Length of one noise row (one colour row of samples plus slack).
pub(super) const NOISE_STRIDE: usize = 3 * COLOR_INTRINSICS.width as usize + NOISE_SLACK;
/// Noise field units per standard deviation.
pub(super) const NOISE_UNIT: f32 = 24.0;

/// A fixed field of standard normal samples (× [`NOISE_UNIT`], as i8) shared by all renderers.
/// Each frame reads every colour row from a row and offset drawn from (seed, session, frame,
/// row), so noise differs between frames and is a pure function of them.
pub(super) fn noise_field() -> &'static [i8] {
    static FIELD: OnceLock<Vec<i8>> = OnceLock::new();
    FIELD.get_or_init(|| {
        let mut rng = Xs::new(&[0x004E_015E, 0x000F_1E1D]);
        (0..NOISE_ROWS * NOISE_STRIDE + 3 * COLOR_INTRINSICS.width as usize)
            .map(|_| {
                let h = rng.next();
                (gauss48(h) * NOISE_UNIT) as i8
            })
            .collect()
    })
}
