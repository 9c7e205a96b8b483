//! Step 1 of the refinement (see [`super`]): the depth image registered into the colour
//! detector's reduced grid. Compiled for the baseline and for AVX2, chosen at run time; both
//! give the same bits.

use super::Scratch;
use crate::geometry::{Intrinsics, Pose};
use crate::image::DepthImage;

/// Move the depth image into the colour camera's reduced grid (`w × h` cells of `factor` px):
/// into `s.z`, metres along the colour camera's axis, 0 where no depth pixel landed.
pub fn register(
    depth: &DepthImage,
    depth_k: &Intrinsics,
    rgb_k: &Intrinsics,
    rgb_from_depth: &Pose,
    grid: (usize, usize, u32),
    s: &mut Scratch,
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: `register_avx2` only requires AVX2, which the CPU has just reported.
        return unsafe { register_avx2(depth, depth_k, rgb_k, rgb_from_depth, grid, s) };
    }
    register_any(depth, depth_k, rgb_k, rgb_from_depth, grid, s)
}

/// [`register_any`] compiled for AVX2: the landing points 8 pixels a step. The same bits: the
/// arithmetic is the same IEEE operations in the same order (Rust never fuses a multiply and an
/// add on its own, and FMA is not enabled).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn register_avx2(
    depth: &DepthImage,
    depth_k: &Intrinsics,
    rgb_k: &Intrinsics,
    rgb_from_depth: &Pose,
    grid: (usize, usize, u32),
    s: &mut Scratch,
) {
    register_any(depth, depth_k, rgb_k, rgb_from_depth, grid, s)
}

#[inline(always)]
fn register_any(
    depth: &DepthImage,
    depth_k: &Intrinsics,
    rgb_k: &Intrinsics,
    rgb_from_depth: &Pose,
    (w, h, factor): (usize, usize, u32),
    s: &mut Scratch,
) {
    s.z.clear();
    let (dw, dh) = (depth.width as usize, depth.height as usize);
    if depth.m.len() < dw * dh || depth_k.fx == 0.0 || depth_k.fy == 0.0 {
        s.z.resize(w * h, 0.0);
        return;
    }
    // q = R·(z·(rx, ry, 1)) + t = z·(rx·R₀ + ry·R₁ + R₂) + t: the ray's rotated direction is a
    // per-column term plus a per-row term, so a pixel costs a few multiply-adds, one division
    // and the splat (this runs on every depth pixel of every frame). `f32` is ample for pixel
    // coordinates.
    let r = rgb_from_depth.0.rotation.to_rotation_matrix();
    let r = r.matrix();
    let t = rgb_from_depth.0.translation.vector;
    let col = |j: usize| [r[(0, j)], r[(1, j)], r[(2, j)]];
    let (r0, r1, r2) = (col(0), col(1), col(2));
    let per_u: Vec<[f32; 3]> = (0..dw)
        .map(|u| {
            let rx = (u as f64 - depth_k.cx) / depth_k.fx;
            [
                (rx * r0[0]) as f32,
                (rx * r0[1]) as f32,
                (rx * r0[2]) as f32,
            ]
        })
        .collect();
    let f = factor.max(1) as f64;
    let (sx, sy) = ((rgb_k.fx / f) as f32, (rgb_k.fy / f) as f32);
    // Cell coordinate of the colour pixel centre, minus the half cell of the 2×2 splat.
    let (ox, oy) = ((rgb_k.cx / f - 0.5) as f32, (rgb_k.cy / f - 0.5) as f32);
    let (t0, t1, t2) = (t.x as f32, t.y as f32, t.z as f32);
    // The splat writes into a grid with one spare cell all round, so that the 2×2 cells of
    // any landing point inside (−1, w) × (−1, h) need no bounds checks.
    let pw = w + 2;
    s.padded.clear();
    s.padded.resize(pw * (h + 2), f32::INFINITY);
    // Per row: the landing points of all its pixels first (a loop without branches, which the
    // compiler vectorises), then the splat.
    let (mut cus, mut cvs, mut zs) = (vec![0f32; dw], vec![0f32; dw], vec![0f32; dw]);
    for v in 0..dh {
        let ry = (v as f64 - depth_k.cy) / depth_k.fy;
        let row = [
            (ry * r1[0] + r2[0]) as f32,
            (ry * r1[1] + r2[1]) as f32,
            (ry * r1[2] + r2[2]) as f32,
        ];
        let line = &depth.m[v * dw..(v + 1) * dw];
        for (((pu, &z), (cu, cv)), zq) in per_u
            .iter()
            .zip(line)
            .zip(cus.iter_mut().zip(cvs.iter_mut()))
            .zip(zs.iter_mut())
        {
            let q2 = z * (pu[2] + row[2]) + t2;
            let inv = 1.0 / q2;
            *cu = (z * (pu[0] + row[0]) + t0) * inv * sx + ox;
            *cv = (z * (pu[1] + row[1]) + t1) * inv * sy + oy;
            // Invalid depth (0, negative, NaN, infinite) or a point behind the camera: NaN,
            // which fails every test below.
            let ok = z > 0.0 && z < f32::INFINITY && q2 > 1e-6;
            *zq = if ok { q2 } else { f32::NAN };
        }
        for ((&cu, &cv), &q2) in cus.iter().zip(&cvs).zip(&zs) {
            if !(q2 > 0.0 && cu > -1.0 && cv > -1.0 && cu < w as f32 && cv < h as f32) {
                continue;
            }
            // floor() of values above −1, shifted by the spare cell: truncation.
            let (x, y) = ((cu + 1.0) as usize, (cv + 1.0) as usize);
            let at = y * pw + x;
            // Nearest wins, without branches: which point is nearer is as good as random, and
            // a mispredicted branch per cell cost more than the rest of the registration.
            for row in [at, at + pw] {
                if let Some(pair) = s.padded.get_mut(row..row + 2) {
                    for c in pair {
                        let v = *c;
                        *c = if q2 < v { q2 } else { v };
                    }
                }
            }
        }
    }
    for y in 0..h {
        let src = &s.padded[(y + 1) * pw + 1..(y + 1) * pw + 1 + w];
        s.z.extend(src.iter().map(|&p| if p.is_finite() { p } else { 0.0 }));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wall_registers_at_its_depth_and_missing_depth_stays_empty() {
        let k = Intrinsics {
            width: 64,
            height: 48,
            fx: 50.0,
            fy: 50.0,
            cx: 31.5,
            cy: 23.5,
        };
        let mut m = vec![2.0f32; 64 * 48];
        m[0] = f32::NAN;
        m[1] = 0.0;
        let img = DepthImage {
            width: 64,
            height: 48,
            m,
        };
        let mut s = Scratch::default();
        register(&img, &k, &k, &Pose::identity(), (32, 24, 2), &mut s);
        assert_eq!(s.z.len(), 32 * 24);
        let filled = s.z.iter().filter(|&&z| z > 0.0).count();
        assert!(filled >= 32 * 24 - 2, "{filled} cells with depth");
        assert!(s.z.iter().all(|&z| z == 0.0 || (z - 2.0).abs() < 1e-6));
        // An empty depth image registers to nothing.
        let empty = DepthImage {
            width: 64,
            height: 48,
            m: vec![0.0; 64 * 48],
        };
        register(&empty, &k, &k, &Pose::identity(), (32, 24, 2), &mut s);
        assert!(s.z.iter().all(|&z| z == 0.0));
    }

    #[test]
    fn the_dispatched_registration_gives_the_portable_bits() {
        // A tilted, shifted camera pair and a depth image with every kind of value (valid,
        // 0, NaN, infinite, negative, behind the camera after the move): `register` (AVX2 on
        // a CPU that has it) must fill the same cells with the same bits as `register_any`.
        let depth_k = Intrinsics {
            width: 61,
            height: 47,
            fx: 52.0,
            fy: 51.0,
            cx: 30.2,
            cy: 22.9,
        };
        let rgb_k = Intrinsics {
            width: 96,
            height: 70,
            fx: 70.0,
            fy: 70.5,
            cx: 47.3,
            cy: 34.6,
        };
        let half = 0.1f64.sin();
        let pose = Pose::from_tq([0.05, -0.02, 0.01], [0.0, half, 0.0, 0.1f64.cos()]).unwrap();
        let mut seed = 12345u32;
        let m: Vec<f32> = (0..61 * 47)
            .map(|_| {
                seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                match seed >> 28 {
                    0 => 0.0,
                    1 => f32::NAN,
                    2 => f32::INFINITY,
                    3 => -1.0,
                    4 => 1e-4,
                    _ => 0.5 + (seed >> 8) as f32 / (1u32 << 24) as f32 * 4.0,
                }
            })
            .collect();
        let img = DepthImage {
            width: 61,
            height: 47,
            m,
        };
        let (mut a, mut b) = (Scratch::default(), Scratch::default());
        register(&img, &depth_k, &rgb_k, &pose, (48, 35, 2), &mut a);
        register_any(&img, &depth_k, &rgb_k, &pose, (48, 35, 2), &mut b);
        let bits = |s: &Scratch| s.z.iter().map(|z| z.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a), bits(&b));
        assert!(a.z.iter().filter(|&&z| z > 0.0).count() > 500);
    }
}
