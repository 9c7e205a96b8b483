//! Step 1 of a model call (see [`super`]): the frame letterboxed into the model's square input,
//! and the [`Letterbox`] that maps model pixels back to frame pixels.

use crate::image::RgbImage;

/// The value padded pixels get in the model input: Ultralytics' grey 114, scaled to 0..1.
pub const PAD_VALUE: f32 = 114.0 / 255.0;

/// Where a frame went in the model input: model px = frame px × `scale` + pad.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Letterbox {
    /// Model pixels per frame pixel, `min(S / width, S / height)`.
    pub scale: f32,
    /// Columns of padding left of the image, model pixels.
    pub pad_x: f32,
    /// Rows of padding above the image, model pixels.
    pub pad_y: f32,
}

impl Letterbox {
    /// A model-pixel point in frame pixels (not clipped to the frame).
    pub fn to_frame(&self, x: f32, y: f32) -> (f32, f32) {
        ((x - self.pad_x) / self.scale, (y - self.pad_y) / self.scale)
    }

    /// A frame-pixel point in model pixels.
    pub fn to_model(&self, x: f32, y: f32) -> (f32, f32) {
        (x * self.scale + self.pad_x, y * self.scale + self.pad_y)
    }
}

/// One output sample of a 1-D bilinear resize: the two source offsets and the weight of the
/// second. Half-pixel centres, edges clamped (OpenCV's `INTER_LINEAR`).
fn taps(dst: usize, src: usize, stride: usize) -> Vec<(usize, usize, f32)> {
    let ratio = src as f32 / dst as f32;
    (0..dst)
        .map(|d| {
            let s = ((d as f32 + 0.5) * ratio - 0.5).max(0.0);
            let i0 = (s as usize).min(src - 1);
            let i1 = (i0 + 1).min(src - 1);
            let f = if i1 == i0 { 0.0 } else { s - i0 as f32 };
            (i0 * stride, i1 * stride, f)
        })
        .collect()
}

/// Letterboxes a frame into an `S × S` model input, as Ultralytics does.
///
/// `scale = min(S / width, S / height)`; the image is resized bilinearly to
/// `round(width × scale) × round(height × scale)` and placed at `((S − new) / 2)` on each axis
/// (rounded down when the padding is odd, the extra row or column going to the bottom or
/// right, as Ultralytics places it); the rest is [`PAD_VALUE`]. The result is CHW, RGB in
/// 0..1. An empty image, or one whose `data` is shorter than `width × height × 3`, gives an
/// all-padding input ([`YoloModel::detect`](super::YoloModel::detect) rejects such images first).
pub fn letterbox(img: &RgbImage, size: u32) -> (Vec<f32>, Letterbox) {
    let s = size as usize;
    let plane = s * s;
    let mut out = vec![PAD_VALUE; 3 * plane];
    let (w, h) = (img.width as usize, img.height as usize);
    let identity = Letterbox {
        scale: 1.0,
        pad_x: 0.0,
        pad_y: 0.0,
    };
    if s == 0 || w == 0 || h == 0 || img.data.len() < w * h * 3 {
        return (out, identity);
    }
    let scale = f64::min(s as f64 / w as f64, s as f64 / h as f64);
    let nw = ((w as f64 * scale).round() as usize).clamp(1, s);
    let nh = ((h as f64 * scale).round() as usize).clamp(1, s);
    let (left, top) = ((s - nw) / 2, (s - nh) / 2);

    let cols = taps(nw, w, 3);
    let rows = taps(nh, h, w * 3);
    let (r_plane, rest) = out.split_at_mut(plane);
    let (g_plane, b_plane) = rest.split_at_mut(plane);
    let norm = 1.0 / 255.0;
    for (dy, &(o0, o1, fy)) in rows.iter().enumerate() {
        let row0 = &img.data[o0..o0 + w * 3];
        let row1 = &img.data[o1..o1 + w * 3];
        let base = (top + dy) * s + left;
        let r_out = &mut r_plane[base..base + nw];
        let g_out = &mut g_plane[base..base + nw];
        let b_out = &mut b_plane[base..base + nw];
        for (i, &(a, b, fx)) in cols.iter().enumerate() {
            let sample = |c: usize| {
                let t0 = row0[a + c] as f32;
                let t = t0 + (row0[b + c] as f32 - t0) * fx;
                let u0 = row1[a + c] as f32;
                let u = u0 + (row1[b + c] as f32 - u0) * fx;
                (t + (u - t) * fy) * norm
            };
            r_out[i] = sample(0);
            g_out[i] = sample(1);
            b_out[i] = sample(2);
        }
    }
    let lb = Letterbox {
        scale: scale as f32,
        pad_x: left as f32,
        pad_y: top as f32,
    };
    (out, lb)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::onnx::tests::solid;

    fn at(chw: &[f32], size: u32, c: usize, y: usize, x: usize) -> f32 {
        let s = size as usize;
        chw[c * s * s + y * s + x]
    }

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() < 1e-6
    }

    #[test]
    fn letterbox_1080p_into_640() {
        let mut img = solid(1920, 1080, [0, 0, 0]);
        // Destination column 100 samples source column 3·100 + 1 exactly (ratio 3, half-pixel
        // centres); the same for rows.
        let (sx, sy) = (301usize, 601usize);
        let i = (sy * 1920 + sx) * 3;
        img.data[i..i + 3].copy_from_slice(&[200, 100, 50]);
        let (chw, lb) = letterbox(&img, 640);
        assert_eq!(chw.len(), 3 * 640 * 640);
        assert!((lb.scale - 1.0 / 3.0).abs() < 1e-7, "{}", lb.scale);
        assert_eq!(lb.pad_x, 0.0);
        assert_eq!(lb.pad_y, (640.0 - 360.0) / 2.0);
        // Padding above and below the 360 image rows, in every channel.
        for c in 0..3 {
            for y in [0, 139, 500, 639] {
                assert_eq!(at(&chw, 640, c, y, 320), PAD_VALUE, "c{c} y{y}");
            }
            assert_eq!(at(&chw, 640, c, 140, 320), 0.0);
            assert_eq!(at(&chw, 640, c, 499, 320), 0.0);
        }
        let (dx, dy) = (100, 200 + 140);
        assert!(close(at(&chw, 640, 0, dy, dx), 200.0 / 255.0));
        assert!(close(at(&chw, 640, 1, dy, dx), 100.0 / 255.0));
        assert!(close(at(&chw, 640, 2, dy, dx), 50.0 / 255.0));
        assert_eq!(at(&chw, 640, 0, dy, dx + 1), 0.0);
        assert_eq!(at(&chw, 640, 0, dy - 1, dx), 0.0);
        // The mapping agrees with where the pixel landed (pixel centres).
        let (mx, my) = lb.to_model(sx as f32 + 0.5, sy as f32 + 0.5);
        assert!((mx - (dx as f32 + 0.5)).abs() < 1e-3 && (my - (dy as f32 + 0.5)).abs() < 1e-3);
        let (fx, fy) = lb.to_frame(mx, my);
        assert!((fx - 301.5).abs() < 1e-3 && (fy - 601.5).abs() < 1e-3);
    }

    #[test]
    fn letterbox_taller_than_wide_pads_left_and_right() {
        let img = solid(480, 640, [255, 128, 0]);
        let (chw, lb) = letterbox(&img, 320);
        assert_eq!(lb.scale, 0.5);
        assert_eq!((lb.pad_x, lb.pad_y), (40.0, 0.0));
        for y in [0, 160, 319] {
            assert_eq!(at(&chw, 320, 0, y, 39), PAD_VALUE);
            assert_eq!(at(&chw, 320, 2, y, 280), PAD_VALUE);
            assert!(close(at(&chw, 320, 0, y, 40), 1.0));
            assert!(close(at(&chw, 320, 1, y, 279), 128.0 / 255.0));
            assert_eq!(at(&chw, 320, 2, y, 150), 0.0);
        }
    }

    #[test]
    fn letterbox_odd_padding_goes_to_the_bottom() {
        // 100×36 into 64: scale 0.64, 64×23 image, 41 rows of padding: 20 above, 21 below.
        let (chw, lb) = letterbox(&solid(100, 36, [255, 255, 255]), 64);
        assert_eq!((lb.pad_x, lb.pad_y), (0.0, 20.0));
        assert_eq!(at(&chw, 64, 0, 19, 10), PAD_VALUE);
        assert!(close(at(&chw, 64, 0, 20, 10), 1.0));
        assert!(close(at(&chw, 64, 0, 42, 10), 1.0));
        assert_eq!(at(&chw, 64, 0, 43, 10), PAD_VALUE);
    }

    #[test]
    fn letterbox_of_a_malformed_image_is_all_padding() {
        let img = RgbImage {
            width: 10,
            height: 10,
            data: vec![0; 5],
        };
        let (chw, _) = letterbox(&img, 8);
        assert!(chw.iter().all(|&v| v == PAD_VALUE));
        let (chw, _) = letterbox(&solid(0, 0, [0; 3]), 8);
        assert_eq!(chw.len(), 3 * 64);
    }

    #[test]
    fn letterbox_upscales_a_small_image_bilinearly() {
        // 2×1 black|white into 4: scale 2, 4×2 image at rows 1..3; half-pixel centres give
        // source x = -0.25, 0.25, 0.75, 1.25 → 0, 0.25, 0.75, 1 (edges clamped).
        let img = RgbImage {
            width: 2,
            height: 1,
            data: vec![0, 0, 0, 255, 255, 255],
        };
        let (chw, lb) = letterbox(&img, 4);
        assert_eq!((lb.scale, lb.pad_x, lb.pad_y), (2.0, 0.0, 1.0));
        for (x, want) in [0.0, 63.75, 191.25, 255.0].into_iter().enumerate() {
            assert!(close(at(&chw, 4, 0, 1, x), want / 255.0), "x{x}");
            assert!(close(at(&chw, 4, 0, 2, x), want / 255.0), "x{x}");
        }
        assert_eq!(at(&chw, 4, 0, 0, 0), PAD_VALUE);
        assert_eq!(at(&chw, 4, 0, 3, 0), PAD_VALUE);
    }
}
