//! Hashing and seeded draws: every object of a scene is drawn from a splitmix64 hash of (seed,
//! session, object kind, object index).

/// The splitmix64 finaliser.
pub fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// A hash of a sequence of words (order matters).
pub fn hash_words(words: &[u64]) -> u64 {
    let mut h = 0x243F_6A88_85A3_08D3u64;
    for &w in words {
        h = splitmix64(h ^ w);
    }
    h
}

/// Maps a hash to [0, 1).
pub fn unit_from_hash(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Stream of draws from one seed (splitmix64 sequence).
#[derive(Debug, Clone)]
pub(crate) struct Draw(u64);

impl Draw {
    pub(crate) fn new(words: &[u64]) -> Self {
        Self(hash_words(words))
    }
    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        splitmix64(self.0)
    }
    /// Uniform in [0, 1).
    pub(crate) fn unit(&mut self) -> f64 {
        unit_from_hash(self.next_u64())
    }
    /// Uniform in [a, b).
    pub(crate) fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.unit()
    }
    /// Approximately standard normal (Irwin–Hall of 4 uniforms, rescaled).
    pub(crate) fn normal(&mut self) -> f64 {
        let h = self.next_u64();
        let s: u64 = (0..4).map(|k| (h >> (16 * k)) & 0xFFFF).sum();
        (s as f64 / 65535.0 - 2.0) * (3.0f64).sqrt()
    }
    /// Whether a draw falls below `p`.
    pub(crate) fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }
}

// Object kinds in the hash (keep stable: they define the scene).
pub(super) const K_SESSION: u64 = 1;
pub(super) const K_TREE: u64 = 2;
pub(super) const K_POST: u64 = 3;
pub(super) const K_WOBBLE: u64 = 4;
pub(super) const K_FIELD: u64 = 5;
pub(super) const K_GROUND: u64 = 6;
pub(super) const K_APPLE_ID: u64 = 7;
pub(super) const K_ROW: u64 = 8;
