//! Depth: the depth camera's image from its own viewpoint, with the sensor's noise, flying
//! pixels, dropouts and valid range.

use super::noise::{Xs, gauss48};
use super::{Cam, Kind, Renderer};
use crate::sim::scene::{self, DEPTH_MAX_M, DEPTH_MIN_M, Scene, dot, normalize, scale, sub};

impl Renderer {
    pub(super) fn depth(&mut self, scene: &Scene, cam: &Cam, frame: u32) -> Vec<u16> {
        let (w, h) = (cam.w(), cam.h());
        let lt = &scene.light;
        let l = lt.sun_dir;
        let sun = lt.sun_strength;
        let base_p = 0.005 + 0.055 * ((sun - 0.3) / 0.7).clamp(0.0, 1.0);
        let gy = scene.ground_y_m - cam.pos[1];
        // Pass 1: clean depth and dropout flags.
        for j in 0..h {
            let mut rng = Xs::new(&[
                scene.seed,
                u64::from(scene.session),
                u64::from(frame),
                0xDE_9701,
                j as u64,
            ]);
            let y = cam.y_of(j);
            for i in 0..w {
                let p = j * w + i;
                let x = cam.x_of(i);
                let d = [x, y, 1.0];
                let dn = (x * x + y * y + 1.0).sqrt();
                let id = self.did[p] as usize;
                let (z, cosv, lit) = if id == 0 {
                    if y > 0.0 {
                        let z = gy / y;
                        (z, y / dn, sun * 0.5 * l[1].abs())
                    } else {
                        (0.0, 1.0, 0.0)
                    }
                } else {
                    let z = 1.0 / f64::from(self.dw[p]);
                    let pt = scale(d, z);
                    let r = self.refs[id - 1];
                    let (nrm, sv) = match r.kind {
                        Kind::Leaf => {
                            let lf = &scene.leaves[r.idx as usize];
                            let n = if dot(lf.normal, d) > 0.0 {
                                scale(lf.normal, -1.0)
                            } else {
                                lf.normal
                            };
                            (n, f64::from(lf.sun_vis))
                        }
                        Kind::Apple => {
                            let ap = &scene.apples[r.idx as usize];
                            let c = sub(ap.centre, cam.pos);
                            (scale(sub(pt, c), 1.0 / ap.radius), f64::from(ap.sun_vis))
                        }
                        Kind::Cyl => {
                            let cy = &scene.cylinders[r.idx as usize];
                            let p0 = sub(cy.p0, cam.pos);
                            let ax = normalize(sub(cy.p1, cy.p0));
                            let q = sub(pt, p0);
                            let rad = sub(q, scale(ax, dot(q, ax)));
                            (normalize(rad), f64::from(cy.sun_vis))
                        }
                    };
                    let cosv = (-dot(nrm, d) / dn).clamp(0.0, 1.0);
                    (z, cosv, sun * sv * dot(nrm, l).max(0.0))
                };
                self.dz[p] = z as f32;
                let mut pd = base_p * (0.35 + 2.2 * lit);
                if cosv < 0.3 {
                    pd += 0.5 * (1.0 - cosv / 0.3).powi(2);
                }
                self.ddrop[p] = u8::from(f64::from(rng.unit()) < pd);
            }
        }
        // Pass 2: flying pixels, noise, range.
        let mut out = vec![0u16; w * h];
        for j in 0..h {
            let mut rng = Xs::new(&[
                scene.seed,
                u64::from(scene.session),
                u64::from(frame),
                0xDE_9702,
                j as u64,
            ]);
            for i in 0..w {
                let p = j * w + i;
                let r1 = rng.next();
                let r2 = rng.next();
                let z0 = self.dz[p];
                if z0 <= 0.0 || self.ddrop[p] != 0 {
                    continue;
                }
                let mut z = z0;
                if (r1 >> 58) < 4 {
                    // 4/64 ≈ 6 % of edge pixels fly.
                    let mut best = 0.0f32;
                    let mut zn = z0;
                    let nb = [
                        (i > 0).then(|| p - 1),
                        (i + 1 < w).then(|| p + 1),
                        (j > 0).then(|| p - w),
                        (j + 1 < h).then(|| p + w),
                    ];
                    for q in nb.into_iter().flatten() {
                        let zq = self.dz[q];
                        if zq > 0.0 && (zq - z0).abs() > best {
                            best = (zq - z0).abs();
                            zn = zq;
                        }
                    }
                    if best > 0.05 {
                        let t = 0.15 + 0.7 * (r2 & 0xFFFF) as f32 / 65535.0;
                        z = z0 + (zn - z0) * t;
                    }
                }
                let zf = f64::from(z);
                let zn = zf + scene::depth_sigma_m(zf) * f64::from(gauss48(r1));
                if (DEPTH_MIN_M..=DEPTH_MAX_M).contains(&zn) {
                    out[p] = (zn * 1000.0).round() as u16;
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::super::render_frame;
    use super::super::tests::scene;
    use crate::sim::scene::{DEPTH_INTRINSICS, DEPTH_OFFSET_M, depth_sigma_m};

    #[test]
    fn depth_reads_apple_surfaces() {
        let k = DEPTH_INTRINSICS;
        let (mut good, mut total) = (0, 0);
        for session in 0..4 {
            let s = scene(session);
            for f in (0..40).step_by(8) {
                let fr = render_frame(&s, f);
                // The next row is beyond the depth range: front-row apples only.
                for a in fr
                    .apples
                    .iter()
                    .filter(|a| a.visible_fraction >= 0.9 && !a.next_row)
                {
                    let c = a.centre;
                    let front = [
                        c[0] - DEPTH_OFFSET_M[0],
                        c[1] - DEPTH_OFFSET_M[1],
                        c[2] - a.radius - DEPTH_OFFSET_M[2],
                    ];
                    let Some((u, v)) = k.project(front) else {
                        continue;
                    };
                    let (u, v) = (u.round(), v.round());
                    if u < 0.0 || v < 0.0 || u > 511.0 || v > 423.0 {
                        continue;
                    }
                    total += 1;
                    let d = fr.depth_mm[v as usize * 512 + u as usize];
                    let z = front[2];
                    let tol = 4.0 * depth_sigma_m(z) + 0.005;
                    if d != 0 && (f64::from(d) / 1000.0 - z).abs() <= tol {
                        good += 1;
                    }
                }
            }
        }
        eprintln!("depth at apple fronts: {good}/{total}");
        assert!(total >= 20, "{total}");
        assert!(good as f64 >= 0.8 * total as f64, "{good}/{total}");
    }

    #[test]
    fn invalid_depth_share_overcast_and_sunny() {
        let mut seen = [false, false];
        for session in 0..40 {
            let s = scene(session);
            let sun = s.light.sun_strength;
            let kind = if sun < 0.45 {
                0
            } else if sun > 0.85 {
                1
            } else {
                continue;
            };
            if seen[kind] {
                continue;
            }
            seen[kind] = true;
            let mut inv = 0usize;
            let frames = 5;
            for f in 0..frames {
                let fr = render_frame(&s, f * 5);
                inv += fr.depth_mm.iter().filter(|&&d| d == 0).count();
            }
            let share = inv as f64 / (frames as f64 * 512.0 * 424.0);
            eprintln!(
                "session {session}: sun {sun:.2}, invalid depth {:.1} %",
                share * 100.0
            );
            // Dropouts plus the gaps where only the next row (beyond 4.5 m) is seen.
            assert!((0.01..=0.40).contains(&share), "{share}");
        }
        assert!(seen[0] && seen[1]);
    }
}
