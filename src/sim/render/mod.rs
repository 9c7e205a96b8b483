//! Rendering a [`Scene`] as a Kinect v2 would see it: 1080p colour, 512×424 depth, ground truth.
//!
//! # Model
//! * **Visibility** is rasterised, not ray traced against everything: the primitives whose x
//!   range meets the view are gathered from the x-sorted scene lists; each one's silhouette is
//!   an exact conic in the image (sphere → cone, elliptic disc → ellipse, cylinder → strip), so
//!   every pixel row is filled over the span where the conic's quadratic form is ≤ 0, clipped to
//!   the projected bounding box. For each pixel of the span the pixel's ray is intersected with
//!   that one primitive and the nearest hit is kept in an inverse-depth buffer plus id buffer.
//!   Ground (plane y = ground) and sky are analytic and fill what no primitive covers.
//! * **Colour** (1920×1080, colour camera) is shaded once per pixel from (primitive, hit point,
//!   normal): Lambert sun × per-primitive sun visibility (the scene's shade field) + a hemispheric
//!   ambient term; leaves are two-toned about the midrib and transmit light when backlit; apples
//!   have a per-apple blush, streaks, a stem cavity and a Blinn–Phong highlight. Then exposure
//!   (per session, auto-exposed on the canopy), cos⁴-like vignetting, gamma 1/2.2 and sensor
//!   noise (≈ Gaussian, σ ≈ 1.6 DN in highlights to ≈ 4 DN in the deepest shade).
//! * **Depth** (512×424 u16 mm, depth camera at colour + [`DEPTH_OFFSET_M`]) is rasterised
//!   separately from its own viewpoint, so parallax and field of view differ from colour as on
//!   a real Kinect. Noise σ(z) = 1.5 mm + 1.5 mm·z²; valid 0.5–4.5 m, else 0; sky 0; flying
//!   pixels (6 % of the pixels next to a > 5 cm discontinuity take a value between foreground
//!   and background); dropouts with probability 0.5 % (overcast) … 6 % (full sun), scaled up on
//!   bright sunlit surfaces and raised steeply at grazing angles.
//! * **Ground truth**: every apple in front of the colour camera whose centre projects into the
//!   colour image or of which any pixel is visible (apples cut by the image edge count), with its visible fraction (visible / full silhouette pixels in the
//!   colour image), the full silhouette's tight analytic box and the visible pixels' box.
//!   Pixel coordinates follow the pinhole model (pixel centres at integers); boxes are clipped
//!   to `[0, W−1] × [0, H−1]`.
//!
//! Every random draw is seeded from (seed, session, frame, pixel row or object index) with a
//! splitmix64 hash, and rendering is single-threaded, so a frame is a pure function of
//! (scene, frame) whatever the caller's thread count.

mod depth;
mod noise;
mod raster;
mod shading;
mod truth;

use std::cell::RefCell;

use super::scene::{COLOR_INTRINSICS, DEPTH_INTRINSICS, DEPTH_OFFSET_M, Scene, V3, add};
use crate::geometry::Intrinsics;
use crate::io::ground_truth::GtApple;
use raster::raster;
use shading::{LUT_MAX, LUT_N, Shade};

/// An 8-bit RGB image, row-major, 3 bytes per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rgb8 {
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
    /// `width · height · 3` bytes, R G B.
    pub data: Vec<u8>,
}

/// One rendered frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Colour image, 1920×1080.
    pub rgb: Rgb8,
    /// Depth image, 512×424 row-major, millimetres, 0 = invalid.
    pub depth_mm: Vec<u16>,
    /// Ground truth of the apples in the colour image.
    pub apples: Vec<GtApple>,
    /// Colour camera x in the world frame (m).
    pub camera_x_m: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Leaf,
    Apple,
    Cyl,
}

#[derive(Debug, Clone, Copy)]
struct Ref {
    kind: Kind,
    idx: u32,
}

/// A camera: intrinsics and optical centre (world).
#[derive(Debug, Clone, Copy)]
struct Cam {
    k: Intrinsics,
    pos: V3,
}

impl Cam {
    fn w(&self) -> usize {
        self.k.width as usize
    }
    fn h(&self) -> usize {
        self.k.height as usize
    }
    /// Normalised ray (z = 1) of pixel column `i`.
    fn x_of(&self, i: usize) -> f64 {
        (i as f64 - self.k.cx) / self.k.fx
    }
    fn y_of(&self, j: usize) -> f64 {
        (j as f64 - self.k.cy) / self.k.fy
    }
}

/// The colour camera at half resolution (960×540, same field of view): visibility and shading
/// run at this size and the result is upsampled bilinearly (a soft, Kinect-like image) before
/// vignetting and noise are applied at full resolution.
const COLOR_HALF: Intrinsics = Intrinsics {
    width: COLOR_INTRINSICS.width / 2,
    height: COLOR_INTRINSICS.height / 2,
    fx: COLOR_INTRINSICS.fx / 2.0,
    fy: COLOR_INTRINSICS.fy / 2.0,
    cx: (COLOR_INTRINSICS.cx + 0.5) / 2.0 - 0.5,
    cy: (COLOR_INTRINSICS.cy + 0.5) / 2.0 - 0.5,
};

/// Reusable buffers for rendering frames (one per thread is plenty).
pub struct Renderer {
    refs: Vec<Ref>,
    cw: Vec<f32>,
    cid: Vec<u32>,
    dw: Vec<f32>,
    did: Vec<u32>,
    dz: Vec<f32>,
    ddrop: Vec<u8>,
    full: Vec<u32>,
    vis: Vec<[u32; 5]>,
    shade: Vec<Shade>,
    vig_y: Vec<f32>,
    sky_row: Vec<[f32; 3]>,
    lut: Box<[f32; LUT_N]>,
    xs: Vec<f32>,
    dn_half: Vec<f32>,
    tmp_row: Vec<f32>,
    vig_x3: Vec<f32>,
    dn_row: Vec<f32>,
}

impl Default for Renderer {
    fn default() -> Self {
        Self::new()
    }
}

impl Renderer {
    /// Allocates the buffers for Kinect v2 colour and depth images.
    pub fn new() -> Self {
        let (cw, ch) = (
            COLOR_INTRINSICS.width as usize,
            COLOR_INTRINSICS.height as usize,
        );
        let (hw, hh) = (COLOR_HALF.width as usize, COLOR_HALF.height as usize);
        let (dw, dh) = (
            DEPTH_INTRINSICS.width as usize,
            DEPTH_INTRINSICS.height as usize,
        );
        // Natural vignetting ≈ cos⁴ of the field angle, split into separable factors.
        let vig = |n: usize, c: f64, f: f64| -> Vec<f32> {
            (0..n)
                .map(|i| {
                    let t = (i as f64 - c) / f;
                    (1.0 / (1.0 + 0.55 * t * t)).powi(2).powf(1.0 / 2.2) as f32
                })
                .collect()
        };
        let lut: Vec<f32> = (0..LUT_N)
            .map(|i| {
                let lin = i as f64 / (LUT_N - 1) as f64 * f64::from(LUT_MAX);
                // Gamma 2.2 with a soft shoulder into the highlights.
                let toned = lin / (1.0 + 0.12 * lin) * 1.12;
                (255.0 * toned.min(1.0).powf(1.0 / 2.2)) as f32
            })
            .collect();
        Self {
            refs: Vec::new(),
            cw: vec![0.0; hw * hh],
            cid: vec![0; hw * hh],
            dn_half: vec![0.0; 3 * hw * hh],
            tmp_row: vec![0.0; 3 * hw],
            dw: vec![0.0; dw * dh],
            did: vec![0; dw * dh],
            dz: vec![0.0; dw * dh],
            ddrop: vec![0; dw * dh],
            full: Vec::new(),
            vis: Vec::new(),
            shade: Vec::new(),
            vig_y: vig(ch, COLOR_INTRINSICS.cy, COLOR_INTRINSICS.fx * 1.15),
            sky_row: vec![[0.0; 3]; hh],
            lut: lut.try_into().unwrap_or_else(|_| Box::new([0.0; LUT_N])),
            vig_x3: vig(cw, COLOR_INTRINSICS.cx, COLOR_INTRINSICS.fx * 1.15)
                .iter()
                .flat_map(|&v| [v, v, v])
                .collect(),
            dn_row: vec![0.0; 3 * cw],
            xs: (0..hw)
                .map(|i| ((i as f64 - COLOR_HALF.cx) / COLOR_HALF.fx) as f32)
                .collect(),
        }
    }

    /// Renders frame `frame` of `scene`.
    pub fn render(&mut self, scene: &Scene, frame: u32) -> Frame {
        let cpos = scene.camera_position(frame);
        let ccam = Cam {
            k: COLOR_HALF,
            pos: cpos,
        };
        let dcam = Cam {
            k: DEPTH_INTRINSICS,
            pos: add(cpos, DEPTH_OFFSET_M),
        };
        self.gather(scene, cpos[0]);
        let n = self.refs.len();
        self.full.clear();
        self.full.resize(n, 0);
        self.vis.clear();
        self.vis.resize(n + 1, [0, u32::MAX, 0, u32::MAX, 0]);
        self.cw.fill(0.0);
        self.cid.fill(0);
        raster(
            scene,
            &ccam,
            &self.refs,
            &mut self.cw,
            &mut self.cid,
            Some(&mut self.full),
        );
        let rgb = self.shade_colour(scene, &ccam, frame);
        let apples = self.ground_truth(
            scene,
            &Cam {
                k: COLOR_INTRINSICS,
                pos: cpos,
            },
        );
        self.dw.fill(0.0);
        self.did.fill(0);
        raster(scene, &dcam, &self.refs, &mut self.dw, &mut self.did, None);
        let depth_mm = self.depth(scene, &dcam, frame);
        Frame {
            rgb,
            depth_mm,
            apples,
            camera_x_m: cpos[0],
        }
    }
}

thread_local! {
    static RENDERER: RefCell<Option<Renderer>> = const { RefCell::new(None) };
}

/// Renders frame `frame` of `scene` (single-threaded; buffers are reused per thread).
pub fn render_frame(scene: &Scene, frame: u32) -> Frame {
    RENDERER.with(|r| {
        let mut r = r.borrow_mut();
        r.get_or_insert_with(Renderer::new).render(scene, frame)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scene::session_scene;

    /// The scene the renderer's tests draw (seed 42, a 12 m row).
    pub(super) fn scene(session: u32) -> Scene {
        session_scene(
            42,
            session,
            12.0,
            &crate::sim::config::OrchardConfig::standard(),
        )
    }

    #[test]
    fn deterministic_across_threads_and_frames_differ() {
        let s = scene(1);
        let a = render_frame(&s, 3);
        let b = Renderer::new().render(&s, 3);
        assert!(a == b, "two renders of one frame differ");
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        let par: Vec<Frame> = pool.install(|| {
            use rayon::prelude::*;
            (2..6u32)
                .into_par_iter()
                .map(|f| render_frame(&s, f))
                .collect()
        });
        assert!(par[1] == a, "parallel render differs");
        assert!(par[0].rgb.data != a.rgb.data);
        assert!(par[0].depth_mm != a.depth_mm);
        assert_eq!(a.rgb.data.len(), 1920 * 1080 * 3);
        assert_eq!(a.depth_mm.len(), 512 * 424);
    }

    #[test]
    fn odd_frames_do_not_panic() {
        let s = scene(2);
        for f in [u32::MAX, u32::MAX / 2, 1_000_000] {
            let fr = render_frame(&s, f);
            assert!(fr.apples.is_empty());
            assert_eq!(fr.depth_mm.len(), 512 * 424);
        }
        let mut s = session_scene(0, 0, 3.0, &crate::sim::config::OrchardConfig::standard());
        s.station_step_m = f64::NAN;
        s.wobble_m = f64::INFINITY;
        let _ = render_frame(&s, 5);
    }

    /// `WRITE_PREVIEW=1 cargo test --release preview -- --nocapture` writes colour frames and
    /// depth colour maps to /tmp/orchard-preview/.
    #[test]
    fn preview() {
        if std::env::var_os("WRITE_PREVIEW").is_none() {
            return;
        }
        let dir = std::path::Path::new("/tmp/orchard-preview");
        std::fs::create_dir_all(dir).unwrap();
        let write = |name: &str, w: u32, h: u32, data: &[u8]| {
            let f = std::fs::File::create(dir.join(name)).unwrap();
            let mut e = png::Encoder::new(std::io::BufWriter::new(f), w, h);
            e.set_color(png::ColorType::Rgb);
            e.set_depth(png::BitDepth::Eight);
            e.write_header().unwrap().write_image_data(data).unwrap();
        };
        for session in 0..4 {
            let s = scene(session);
            let fr = render_frame(&s, 10);
            eprintln!(
                "session {session}: sun {:.2} el {:.0}° az {:.0}°, wall {:.2} m, {} GT apples",
                s.light.sun_strength,
                s.light.sun_elevation_deg,
                s.light.sun_azimuth_deg,
                s.wall_z_m,
                fr.apples.len()
            );
            write(&format!("colour-{session}.png"), 1920, 1080, &fr.rgb.data);
            let mut dm = vec![0u8; 512 * 424 * 3];
            for (i, &d) in fr.depth_mm.iter().enumerate() {
                if d > 0 {
                    let t = ((f32::from(d) - 500.0) / 3500.0).clamp(0.0, 1.0);
                    dm[i * 3] = (255.0 * t) as u8;
                    dm[i * 3 + 1] = (255.0 * (1.0 - (2.0 * t - 1.0).abs())) as u8;
                    dm[i * 3 + 2] = (255.0 * (1.0 - t)) as u8;
                }
            }
            write(&format!("depth-{session}.png"), 512, 424, &dm);
        }
    }
}
