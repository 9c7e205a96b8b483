//! Colour: shading the colour camera's id buffer, the background (ground, sky, far rows), the
//! 2× upsampling, vignetting and sensor noise.

use super::noise::{NOISE_ROWS, NOISE_SLACK, NOISE_STRIDE, NOISE_UNIT, noise_field};
use super::{Cam, Kind, Renderer, Rgb8};
use crate::sim::scene::{
    self, CylinderKind, GROUND_TEX, GROUND_TEXEL_M, Scene, V3, add, dot, hash_words, normalize,
    scale, sub,
};

/// `x.floor()` for f32 without a libm call; saturates.
#[inline(always)]
fn ffloor32(x: f32) -> f32 {
    let t = x as i32 as f32;
    if t > x { t - 1.0 } else { t }
}

/// Distance of the plane standing in for the rows beyond the next one (m; out of depth range).
const FAR_ROW_Z_M: f64 = 6.8;

/// Per-reference colour shading data (colour camera).
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Shade {
    /// Leaf: colours of the two halves; apple: base, blush; cylinder: albedo × light terms.
    c0: [f32; 3],
    c1: [f32; 3],
    /// Apple: blush direction; cylinder: unit axis; leaf: plane normal.
    v2: [f32; 3],
    /// Scalars: apple 1/r, blush amount, sun visibility; cylinder 1/r, sun visibility.
    s: [f32; 4],
    /// Apple: Blinn half vector; leaf: midrib line coefficients.
    h: [f32; 3],
    /// Apple: centre; cylinder: p0 (camera-relative, f32).
    p: [f32; 3],
}

pub(super) const LUT_N: usize = 16384;
/// Linear value mapped to the LUT's last entry.
pub(super) const LUT_MAX: f32 = 1.6;

#[inline(always)]
fn dot3(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn f3(v: V3) -> [f32; 3] {
    [v[0] as f32, v[1] as f32, v[2] as f32]
}

#[inline(always)]
fn pow_n(x: f32, n: u32) -> f32 {
    let mut r = x.max(0.0);
    let mut k = 1;
    while k < n {
        r *= r;
        k *= 2;
    }
    r
}

impl Renderer {
    fn prepare_shading(&mut self, scene: &Scene, cam: &Cam) {
        let lt = &scene.light;
        let l = lt.sun_dir;
        let lf = f3(l);
        let sun = lt.sun_strength as f32;
        let amb = lt.ambient as f32;
        self.shade.clear();
        self.shade.push(Shade::default()); // id 0 = background
        for r in &self.refs {
            let mut s = Shade::default();
            match r.kind {
                Kind::Leaf => {
                    let lf_ = &scene.leaves[r.idx as usize];
                    let c = sub(lf_.centre, cam.pos);
                    let mut nrm = lf_.normal;
                    if dot(nrm, c) > 0.0 {
                        nrm = scale(nrm, -1.0);
                    }
                    let view = normalize(scale(c, -1.0));
                    let hv = normalize(add(view, l));
                    let sv = lf_.sun_vis;
                    let light = |nn: V3| -> [f32; 3] {
                        let ndl = dot(nn, l) as f32;
                        let amb_t = amb * (0.62 - 0.38 * nn[1] as f32) * (0.45 + 0.55 * sv);
                        let direct = sun * sv * ndl.max(0.0);
                        let trans = sun * sv * 0.3 * (-ndl).max(0.0);
                        let spec = sun * sv * 0.10 * pow_n(dot(nn, hv) as f32, 16)
                            + amb * 0.025 * (1.0 - (-nn[2] as f32).max(0.0));
                        let a = lf_.albedo;
                        let tint = [1.1, 1.3, 0.55];
                        [0, 1, 2].map(|i| a[i] * (amb_t + direct + trans * tint[i]) + spec)
                    };
                    let v = lf_.axis_v;
                    s.s[3] = -1.0;
                    s.c0 = light(normalize(add(nrm, scale(v, 0.3))));
                    s.c1 = light(normalize(sub(nrm, scale(v, 0.3))));
                    // Side of the midrib: sign of (L2·d)(n·d) with d = (x, y, 1).
                    let nc = dot(lf_.normal, c);
                    s.h = f3(sub(scale(v, nc), scale(lf_.normal, dot(c, v))));
                    s.v2 = f3(lf_.normal);
                }
                Kind::Apple => {
                    let ap = &scene.apples[r.idx as usize];
                    let c = sub(ap.centre, cam.pos);
                    let view = normalize(scale(c, -1.0));
                    s.c0 = ap.base;
                    s.c1 = ap.blush;
                    s.p = f3(c);
                    s.v2 = f3(ap.blush_dir);
                    s.s = [(1.0 / ap.radius) as f32, ap.blush_amount, ap.sun_vis, 0.0];
                    s.h = f3(normalize(add(view, l)));
                }
                Kind::Cyl => {
                    let cy = &scene.cylinders[r.idx as usize];
                    let p0 = sub(cy.p0, cam.pos);
                    let ax = normalize(sub(cy.p1, cy.p0));
                    s.c0 = cy.albedo;
                    s.p = f3(p0);
                    s.v2 = f3(ax);
                    s.s = [
                        (1.0 / cy.radius) as f32,
                        cy.sun_vis,
                        if cy.kind == CylinderKind::Wire {
                            1.0
                        } else {
                            0.0
                        },
                        match cy.kind {
                            CylinderKind::Post => 0.0,
                            _ => 1.0,
                        },
                    ];
                }
            }
            self.shade.push(s);
        }
        let _ = lf;
    }

    pub(super) fn shade_colour(&mut self, scene: &Scene, cam: &Cam, frame: u32) -> Rgb8 {
        self.prepare_shading(scene, cam);
        let (w, h) = (cam.w(), cam.h());
        let lt = &scene.light;
        let lf = f3(lt.sun_dir);
        let sun = lt.sun_strength as f32;
        let amb = lt.ambient as f32;
        // Auto exposure on the canopy (mid-grey leaves), plus the session's offset.
        let exposure =
            (2f64.powf(lt.exposure_ev) * 1.9 / (lt.ambient * 0.8 + 0.5 * lt.sun_strength)) as f32;
        // Sky per row: horizon haze to zenith blue; overcast is grey-white. Bright: clips.
        let overcast = ((1.0 - lt.sun_strength) / 0.7).clamp(0.0, 1.0) as f32;
        for (j, s) in self.sky_row.iter_mut().enumerate() {
            let y = cam.y_of(j);
            let el = (-y / (1.0 + y * y).sqrt()).max(0.0) as f32;
            let t = el.powf(0.6);
            let clear_h = [0.85, 0.92, 1.05];
            let clear_z = [0.32, 0.5, 0.95];
            let grey = [0.95, 0.97, 1.0];
            let k = 0.55 + 0.45 * sun + 0.6 * amb;
            *s = [0, 1, 2].map(|i| {
                let clear = clear_h[i] + (clear_z[i] - clear_h[i]) * t;
                (clear + (grey[i] - clear) * overcast) * k
            });
        }
        let gy = (scene.ground_y_m - cam.pos[1]) as f32;
        let far_t = (FAR_ROW_Z_M - cam.pos[2]) as f32;
        let (cx0, cy0) = (cam.pos[0] as f32, cam.pos[1] as f32);
        let far_top = (scene.ground_y_m - 2.3) as f32;
        let far_k = (0.5 / GROUND_TEXEL_M) as f32;
        let far_dark = scene::srgb([28.0, 42.0, 22.0]);
        let far_lit = scene::srgb([70.0, 96.0, 40.0]);
        let far_light = amb * 0.9 + sun * 0.35;
        let soil = scene::srgb([112.0, 95.0, 74.0]);
        let grass = scene::srgb([62.0, 96.0, 36.0]);
        let ground_light = amb * 0.9 + sun * 0.55 * (lt.sun_dir[1] as f32).abs();
        let lut: &[f32; LUT_N] = &self.lut;
        let tex = &scene.ground_tex;
        let vis = &mut self.vis;
        let refs = &self.refs;
        let xs = &self.xs;
        let inv_texel = (1.0 / GROUND_TEXEL_M) as f32;
        let cxf = (cam.pos[0] / GROUND_TEXEL_M) as f32;
        let czf = (cam.pos[2] / GROUND_TEXEL_M) as f32;
        let lut_scale = (LUT_N - 1) as f32 / LUT_MAX * exposure;
        // Linear radiance → DN before vignetting (vignetting is applied in DN, which is exact
        // for a pure power law and close with the shoulder).
        let tone = |v: f32| lut[((v * lut_scale) as usize).min(LUT_N - 1)];
        // Leaves are flat: both halves' DN once per leaf.
        for s in self.shade.iter_mut().skip(1) {
            if s.s[3] < 0.0 {
                s.c0 = s.c0.map(tone);
                s.c1 = s.c1.map(tone);
            }
        }
        let shade = &self.shade;
        let noise = noise_field();
        for j in 0..h {
            let y = cam.y_of(j) as f32;
            let sky_lin = self.sky_row[j];
            let sky = [tone(sky_lin[0]), tone(sky_lin[1]), tone(sky_lin[2])];
            let row = j * w;
            let ids = &self.cid[row..row + w];
            let wsr = &self.cw[row..row + w];
            for (i, ((o, &idu), &wv)) in self.dn_half[row * 3..(row + w) * 3]
                .chunks_exact_mut(3)
                .zip(ids.iter())
                .zip(wsr.iter())
                .enumerate()
            {
                let id = idu as usize;
                let x = xs[i];
                if id == 0 {
                    let tex_at = |gx: f32, gz: f32| -> f32 {
                        let (fx0, fz0) = (ffloor32(gx), ffloor32(gz));
                        let (tx, tz) = (gx - fx0, gz - fz0);
                        let m = GROUND_TEX - 1;
                        let ix = (fx0 as i64 as usize) & m;
                        let iz = (fz0 as i64 as usize) & m;
                        let ix1 = (ix + 1) & m;
                        let iz1 = (iz + 1) & m;
                        let at = |a: usize, b: usize| {
                            tex[(b * GROUND_TEX + a) & (GROUND_TEX * GROUND_TEX - 1)]
                        };
                        let v0 = at(ix, iz) + (at(ix1, iz) - at(ix, iz)) * tx;
                        let v1 = at(ix, iz1) + (at(ix1, iz1) - at(ix, iz1)) * tx;
                        v0 + (v1 - v0) * tz
                    };
                    // Rows further away: a mottled canopy band on a plane at FAR_ROW_Z.
                    let yf = y * far_t + cy0;
                    if yf > far_top && (y <= 0.0 || far_t * y < gy) {
                        let v = tex_at((cx0 + far_t * x) * far_k, yf * far_k);
                        let edge = far_top + 0.35 * v;
                        if v > 0.36 && yf > edge {
                            let k = (v - 0.36) * 1.6;
                            for c in 0..3 {
                                let base =
                                    (far_dark[c] + (far_lit[c] - far_dark[c]) * k) * far_light;
                                o[c] = tone(base + (sky_lin[c] * 0.6 - base) * 0.3);
                            }
                            continue;
                        }
                    }
                    if y > 0.0 {
                        // Ground plane, bilinear texture lookup.
                        let t = gy / y;
                        let v = tex_at(cxf + t * x * inv_texel, czf + t * inv_texel);
                        let g = ((v - 0.3) * 4.0).clamp(0.0, 1.0);
                        let bright = (0.7 + 0.6 * v) * ground_light;
                        let haze = (t * (1.0 / 30.0)).min(0.5);
                        for c in 0..3 {
                            let base = (soil[c] + (grass[c] - soil[c]) * g) * bright;
                            o[c] = tone(base + (sky_lin[c] * 0.5 - base) * haze);
                        }
                    } else {
                        o.copy_from_slice(&sky);
                    }
                    continue;
                }
                let s = &shade[id];
                match refs[id - 1].kind {
                    Kind::Leaf => {
                        let a = s.h;
                        let b = s.v2;
                        let side = (a[0] * x + a[1] * y + a[2]) * (b[0] * x + b[1] * y + b[2]);
                        o.copy_from_slice(if side >= 0.0 { &s.c0 } else { &s.c1 });
                    }
                    Kind::Apple => {
                        let v = &mut vis[id];
                        v[0] += 1;
                        v[1] = v[1].min(i as u32);
                        v[2] = v[2].max(i as u32);
                        v[3] = v[3].min(j as u32);
                        v[4] = v[4].max(j as u32);
                        let inv_w = 1.0 / wv;
                        let c = s.p;
                        let ir = s.s[0];
                        let n = [
                            (x * inv_w - c[0]) * ir,
                            (y * inv_w - c[1]) * ir,
                            (inv_w - c[2]) * ir,
                        ];
                        let sv = s.s[2];
                        let ndl = dot3(n, lf);
                        let direct = sun * sv * ((ndl + 0.08) * (1.0 / 1.08)).max(0.0);
                        let ambt = amb * (0.6 - 0.4 * n[1]) * (0.5 + 0.5 * sv);
                        // Blush and meridian streaks.
                        let bd = dot3(n, s.v2);
                        let lon = n[0] / ((n[0] * n[0] + n[2] * n[2]).sqrt() + 0.05);
                        let f = lon * 9.0;
                        let streak = ((f - ffloor32(f)) - 0.5).abs() * 0.5 - 0.125;
                        let bl = ((bd - (1.0 - 2.0 * s.s[1])) * 1.4 + streak).clamp(0.0, 1.0);
                        let cav = if -n[1] > 0.94 { 0.55 } else { 1.0 };
                        let e = (direct + ambt) * cav;
                        let spec = sun * sv * 0.45 * pow_n(dot3(n, s.h), 32)
                            + amb * 0.06 * pow_n(-n[2], 4);
                        for (k, ok) in o.iter_mut().enumerate() {
                            *ok = tone((s.c0[k] + (s.c1[k] - s.c0[k]) * bl) * e + spec);
                        }
                    }
                    Kind::Cyl => {
                        let inv_w = 1.0 / wv;
                        let p0 = s.p;
                        let ax = s.v2;
                        let pt = [x * inv_w - p0[0], y * inv_w - p0[1], inv_w - p0[2]];
                        let along = dot3(pt, ax);
                        let ir = s.s[0];
                        let ny = (pt[1] - along * ax[1]) * ir;
                        let nx = (pt[0] - along * ax[0]) * ir;
                        let nz = (pt[2] - along * ax[2]) * ir;
                        let sv = s.s[1];
                        let ndl = nx * lf[0] + ny * lf[1] + nz * lf[2];
                        let direct = sun * sv * ndl.max(0.0);
                        let ambt = amb * (0.6 - 0.4 * ny) * (0.45 + 0.55 * sv);
                        // Bark rings / wood grain: a cheap hash of the axial position.
                        let cell = (along * 40.0 * s.s[3]) as i32 as u32;
                        let hb = (cell ^ id as u32).wrapping_mul(0x9E37_79B1);
                        let grain = 0.85 + 0.3 * ((hb >> 8) as f32 * (1.0 / (1u32 << 24) as f32));
                        let spec = s.s[2] * sun * sv * 0.5 * pow_n(ndl.max(0.0), 8);
                        let e = (direct + ambt) * grain;
                        for (ok, &a) in o.iter_mut().zip(s.c0.iter()) {
                            *ok = tone(a * e + spec);
                        }
                    }
                }
            }
        }
        // Bilinear 2× upsampling, then vignetting and sensor noise (σ grows in the shadows).
        let (fw, fh) = (2 * w, 2 * h);
        let mut data = vec![0u8; fw * fh * 3];
        let (n3h, n3) = (3 * w, 3 * fw);
        for jf in 0..fh {
            let m = jf / 2;
            let (a, b, wa) = if jf % 2 == 0 {
                (m.saturating_sub(1), m, 0.25f32)
            } else {
                (m, (m + 1).min(h - 1), 0.75f32)
            };
            let ra = &self.dn_half[a * n3h..(a + 1) * n3h];
            let rb = &self.dn_half[b * n3h..(b + 1) * n3h];
            let tmp = &mut self.tmp_row[..n3h];
            for ((t, &x), &y) in tmp.iter_mut().zip(ra).zip(rb) {
                *t = x * wa + y * (1.0 - wa);
            }
            let dn_row = &mut self.dn_row[..n3];
            for i in [0, w - 1] {
                let (il, ir) = (i.saturating_sub(1), (i + 1).min(w - 1));
                for c in 0..3 {
                    let mid = tmp[3 * i + c];
                    dn_row[6 * i + c] = 0.25 * tmp[3 * il + c] + 0.75 * mid;
                    dn_row[6 * i + 3 + c] = 0.75 * mid + 0.25 * tmp[3 * ir + c];
                }
            }
            for (o, w9) in dn_row[6..n3 - 6]
                .chunks_exact_mut(6)
                .zip(tmp.windows(9).step_by(3))
            {
                for c in 0..3 {
                    let (l, m, r) = (w9[c], w9[3 + c], w9[6 + c]);
                    o[c] = 0.25 * l + 0.75 * m;
                    o[3 + c] = 0.75 * m + 0.25 * r;
                }
            }
            let hr = hash_words(&[
                scene.seed,
                u64::from(scene.session),
                u64::from(frame),
                0xC0_10E7,
                jf as u64,
            ]);
            let src = (hr % NOISE_ROWS as u64) as usize * NOISE_STRIDE
                + ((hr >> 32) % NOISE_SLACK as u64) as usize;
            let row_vig = self.vig_y[jf];
            let out = &mut data[jf * n3..(jf + 1) * n3];
            let (d, nz, vg) = (&dn_row[..n3], &noise[src..src + n3], &self.vig_x3[..n3]);
            for k in 0..n3 {
                let dark = 1.0 - d[k] * (1.0 / 255.0);
                let sigma = (1.6 + 2.6 * dark * dark) * (1.0 / NOISE_UNIT);
                let v = d[k] * vg[k] * row_vig + f32::from(nz[k]) * sigma;
                // Round to nearest via the 1.5·2²³ trick: the low mantissa byte is the DN.
                out[k] = (v.clamp(0.0, 255.0) + 12_582_912.0).to_bits() as u8;
            }
        }
        Rgb8 {
            width: fw as u32,
            height: fh as u32,
            data,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::scene;
    use super::super::{COLOR_HALF, Renderer};
    use super::*;

    #[test]
    fn visible_apples_are_apple_coloured_and_counts_in_range() {
        let mut r = Renderer::new();
        let (mut ok, mut tested) = (0, 0);
        let (mut counted, mut frames, mut occluded) = (0usize, 0usize, 0usize);
        let mut next = 0usize;
        for session in 0..4 {
            let s = scene(session);
            for f in 0..5u32 {
                let fr = r.render(&s, f * 6);
                frames += 1;
                counted += fr
                    .apples
                    .iter()
                    .filter(|a| a.visible_fraction >= 0.5)
                    .count();
                occluded += fr
                    .apples
                    .iter()
                    .filter(|a| a.visible_fraction > 0.0 && a.visible_fraction < 0.7)
                    .count();
                for a in fr.apples.iter().filter(|a| a.next_row) {
                    assert!((4.4..=5.5).contains(&a.centre[2]), "{a:?}");
                    next += 1;
                }
                // Colour of each visible apple's pixels, from the id buffer.
                for (k, rf) in r.refs.iter().enumerate() {
                    if rf.kind != Kind::Apple || r.vis[k + 1][0] < 40 {
                        continue;
                    }
                    let id = k as u32 + 1;
                    let (mut good, mut n) = (0, 0);
                    let hw = COLOR_HALF.width as usize;
                    for (p, &pid) in r.cid.iter().enumerate() {
                        if pid == id {
                            // The full-resolution pixel at this half-resolution pixel.
                            let (i, j) = (p % hw, p / hw);
                            let q = 2 * j * 1920 + 2 * i + 1920 + 1;
                            let px = &fr.rgb.data[q * 3..q * 3 + 3];
                            let (rr, g, b) = (f64::from(px[0]), f64::from(px[1]), f64::from(px[2]));
                            n += 1;
                            if rr > 0.9 * g && rr > 1.4 * b {
                                good += 1;
                            }
                        }
                    }
                    tested += 1;
                    if good as f64 >= 0.7 * n as f64 {
                        ok += 1;
                    }
                }
            }
        }
        let mean = counted as f64 / frames as f64;
        eprintln!(
            "apple-coloured {ok}/{tested}; mean visible (≥ 0.5) per frame {mean:.1}; \
             partly occluded {occluded}; next-row GT {next}"
        );
        assert!(ok as f64 >= 0.9 * tested as f64, "{ok}/{tested}");
        // Thinned fruit on the fruiting face, the wall 1.0–1.5 m away (its view wider the
        // farther it is): about 35–50 a frame.
        assert!((20.0..=60.0).contains(&mean), "{mean}");
        assert!(occluded > 10);
        assert!(next > 0);
    }
}
