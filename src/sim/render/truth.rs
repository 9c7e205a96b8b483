//! Ground truth: the apples in the colour camera's view, their boxes and visible fractions.

use super::{Cam, Kind, Renderer};
use crate::io::ground_truth::GtApple;
use crate::sim::scene::{Scene, sub};

impl Renderer {
    /// The apples in view. Boxes are in pixel-edge coordinates, as the detectors' (a box over
    /// pixels 10..=19 has x0 = 10, x1 = 20): the projection's coordinates (a pixel's centre at
    /// integer coordinates, as the intrinsics' cx, cy) plus half a pixel.
    pub(super) fn ground_truth(&self, scene: &Scene, cam: &Cam) -> Vec<GtApple> {
        let k = cam.k;
        let (wm, hm) = (f64::from(k.width), f64::from(k.height));
        let mut out = Vec::new();
        for (ri, r) in self.refs.iter().enumerate() {
            if r.kind != Kind::Apple {
                continue;
            }
            let ap = &scene.apples[r.idx as usize];
            let c = sub(ap.centre, cam.pos);
            // A non-finite centre (a non-finite station step) projects nowhere.
            if !c.iter().all(|v| v.is_finite()) {
                continue;
            }
            let Some((u, v)) = k.project(c) else { continue };
            // Apples cut by the image edge are in the truth when any of their pixels shows.
            if !k.contains(u, v) && self.vis[ri + 1][0] == 0 {
                continue;
            }
            // Tangent lines from the optical centre in the xz and yz planes.
            let ext = |a: f64, z: f64, f: f64, pc: f64| -> Option<(f64, f64)> {
                let rho = (a * a + z * z).sqrt();
                if rho <= ap.radius {
                    return None;
                }
                let th = a.atan2(z);
                let al = (ap.radius / rho).asin();
                let lim = std::f64::consts::FRAC_PI_2 - 1e-9;
                let lo = (th - al).max(-lim);
                let hi = (th + al).min(lim);
                Some((f * lo.tan() + pc + 0.5, f * hi.tan() + pc + 0.5))
            };
            let (Some((u0, u1)), Some((v0, v1))) =
                (ext(c[0], c[2], k.fx, k.cx), ext(c[1], c[2], k.fy, k.cy))
            else {
                continue;
            };
            let bbox = [
                u0.clamp(0.0, wm),
                v0.clamp(0.0, hm),
                u1.clamp(0.0, wm),
                v1.clamp(0.0, hm),
            ];
            let v = self.vis[ri + 1];
            let full = self.full[ri].max(v[0]);
            let visible_fraction = if full == 0 {
                0.0
            } else {
                (f64::from(v[0]) / f64::from(full)).clamp(0.0, 1.0)
            };
            let visible_bbox = (v[0] > 0).then(|| {
                [
                    // Half-resolution pixel i covers full-resolution pixels 2i and 2i + 1.
                    (2.0 * f64::from(v[1])).clamp(0.0, wm),
                    (2.0 * f64::from(v[3])).clamp(0.0, hm),
                    (2.0 * f64::from(v[2]) + 2.0).clamp(0.0, wm),
                    (2.0 * f64::from(v[4]) + 2.0).clamp(0.0, hm),
                ]
            });
            out.push(GtApple {
                id: ap.id,
                centre: c,
                radius: ap.radius,
                visible_fraction,
                bbox,
                visible_bbox,
                next_row: ap.next_row,
            });
        }
        out.sort_by_key(|a| a.id);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::super::render_frame;
    use super::super::tests::scene;
    use crate::sim::scene::COLOR_INTRINSICS;

    #[test]
    fn boxes_inside_image_and_contain_centre_or_show_at_the_edge() {
        let k = COLOR_INTRINSICS;
        for session in 0..3 {
            let s = scene(session);
            for f in [0u32, 7, 19] {
                let fr = render_frame(&s, f);
                assert!(!fr.apples.is_empty());
                for a in &fr.apples {
                    // Pixel-centre coordinates to pixel edges, the boxes' convention.
                    let (u, v) = k.project(a.centre).unwrap();
                    let uv = [u + 0.5, v + 0.5];
                    let [x0, y0, x1, y1] = a.bbox;
                    assert!(0.0 <= x0 && x0 <= x1 && x1 <= 1920.0, "{a:?}");
                    assert!(0.0 <= y0 && y0 <= y1 && y1 <= 1080.0, "{a:?}");
                    let centre_in =
                        (0.0..=1920.0).contains(&uv[0]) && (0.0..=1080.0).contains(&uv[1]);
                    if centre_in {
                        assert!(
                            x0 <= uv[0] && uv[0] <= x1 && y0 <= uv[1] && uv[1] <= y1,
                            "{a:?}"
                        );
                    } else {
                        // Cut by the image edge: in the truth because some of it shows.
                        assert!(
                            a.visible_bbox.is_some() && a.visible_fraction > 0.0,
                            "{a:?}"
                        );
                        assert!(
                            x0 == 0.0 || y0 == 0.0 || x1 == 1920.0 || y1 == 1080.0,
                            "{a:?}"
                        );
                    }
                    assert!((0.0..=1.0).contains(&a.visible_fraction));
                    match a.visible_bbox {
                        Some([vx0, vy0, vx1, vy1]) => {
                            assert!(a.visible_fraction > 0.0);
                            assert!(vx0 >= x0 - 1.0 && vx1 <= x1 + 1.0, "{a:?}");
                            assert!(vy0 >= y0 - 1.0 && vy1 <= y1 + 1.0, "{a:?}");
                        }
                        None => assert_eq!(a.visible_fraction, 0.0),
                    }
                }
            }
        }
    }
}
