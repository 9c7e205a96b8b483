//! A deterministic synthetic RGB-D scene: a green wall ~1.2 m away with round red targets that
//! drift sideways from frame to frame (the platform moving along the row), a sky band with no
//! depth, and sparse depth dropouts. Cheap to render, so recording is bounded by JPEG encoding.

use crate::image::RgbImage;

struct Target {
    /// Centre in normalised image coordinates at frame 0.
    u: f64,
    v: f64,
    /// Radius as a fraction of image height.
    r: f64,
}

fn targets(seed: u64) -> Vec<Target> {
    let mut x = seed.wrapping_add(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..24)
        .map(|_| Target {
            u: next() * 2.0,
            v: 0.2 + next() * 0.7,
            r: 0.03 + next() * 0.02,
        })
        .collect()
}

/// Render frame `frame`: colour RGB8 of `rgb_size` and depth in mm of `depth_size` (0 = invalid).
pub fn render(
    seed: u64,
    frame: u32,
    rgb_size: (u32, u32),
    depth_size: (u32, u32),
) -> (RgbImage, Vec<u16>) {
    let ts = targets(seed);
    let shift = frame as f64 * 0.01;
    let hit = |u: f64, v: f64, aspect: f64| -> Option<f64> {
        for t in &ts {
            let tu = (t.u - shift).rem_euclid(2.0) - 0.25;
            let du = (u - tu) * aspect;
            let dv = v - t.v;
            let d2 = du * du + dv * dv;
            if d2 < t.r * t.r {
                return Some(1.0 - d2 / (t.r * t.r));
            }
        }
        None
    };
    let (w, h) = rgb_size;
    let aspect = w as f64 / h.max(1) as f64;
    let mut data = vec![0u8; w as usize * h as usize * 3];
    for (y, row) in data.chunks_exact_mut(w as usize * 3).enumerate() {
        let v = y as f64 / h.max(1) as f64;
        for (x, px) in row.chunks_exact_mut(3).enumerate() {
            let u = x as f64 / w.max(1) as f64;
            let c = if v < 0.1 {
                [150, 190, 235]
            } else if let Some(s) = hit(u, v, aspect) {
                let l = 0.55 + 0.45 * s;
                [(200.0 * l) as u8, (40.0 * l) as u8, (35.0 * l) as u8]
            } else {
                let n = ((x * 7 + y * 13 + frame as usize * 3) % 23) as u8;
                [40 + n, 95 + n * 2, 35 + n]
            };
            px.copy_from_slice(&c);
        }
    }
    let (dw, dh) = depth_size;
    let daspect = dw as f64 / dh.max(1) as f64;
    let mut mm = vec![0u16; dw as usize * dh as usize];
    for (y, row) in mm.chunks_exact_mut(dw as usize).enumerate() {
        let v = y as f64 / dh.max(1) as f64;
        for (x, d) in row.iter_mut().enumerate() {
            let u = x as f64 / dw.max(1) as f64;
            let dropout = (x * 31 + y * 17 + frame as usize * 7).is_multiple_of(97);
            *d = if v < 0.1 || dropout {
                0
            } else {
                let base = 1200.0 + 60.0 * (u - 0.5);
                match hit(u, v, daspect) {
                    Some(s) => (base - 40.0 * s.sqrt()) as u16,
                    None => base as u16,
                }
            };
        }
    }
    (
        RgbImage {
            width: w,
            height: h,
            data,
        },
        mm,
    )
}
