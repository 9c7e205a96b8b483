//! Step 3 of a model call (see [`super`]): the model's raw output decoded into frame-pixel
//! detections.

use super::{Letterbox, YoloOptions};
use crate::vision::boxes::{Detection, nms};

/// Decodes a raw YOLOv8/YOLO11 output into frame-pixel detections.
///
/// `output` is `[4 + classes, n]` row-major: `cx, cy, w, h` in model pixels, then one score
/// row per class. Per anchor the best class among `opts.classes` (all when empty) gives the
/// confidence (unlike Ultralytics, which takes the best of all classes and then filters, so an
/// apple scored just under an orange is still an apple here); anchors below
/// `opts.min_confidence` go; boxes are mapped back through `lb` and clipped to the
/// `frame_w × frame_h` frame, and those left empty (wholly in the padding) go; then class-wise
/// NMS at `opts.nms_iou` and the `opts.max_detections` most confident. NaN scores never pass.
/// An `output` shorter than `(4 + classes) × n` decodes to nothing.
pub fn decode(
    output: &[f32],
    classes: usize,
    n: usize,
    lb: &Letterbox,
    frame_w: u32,
    frame_h: u32,
    opts: &YoloOptions,
) -> Vec<Detection> {
    let Some(len) = (4 + classes).checked_mul(n) else {
        return Vec::new();
    };
    if classes == 0 || n == 0 || output.len() < len {
        return Vec::new();
    }
    let mut best = vec![f32::NEG_INFINITY; n];
    let mut best_class = vec![0u32; n];
    let mut consider = |c: usize| {
        let row = &output[(4 + c) * n..(5 + c) * n];
        for ((b, bc), &score) in best.iter_mut().zip(best_class.iter_mut()).zip(row) {
            if score > *b {
                *b = score;
                *bc = c as u32;
            }
        }
    };
    if opts.classes.is_empty() {
        (0..classes).for_each(&mut consider);
    } else {
        opts.classes
            .iter()
            .map(|&c| c as usize)
            .filter(|&c| c < classes)
            .for_each(&mut consider);
    }

    let (fw, fh) = (frame_w as f32, frame_h as f32);
    let mut dets = Vec::new();
    for (a, (&confidence, &class_id)) in best.iter().zip(&best_class).enumerate() {
        // False when either side is NaN.
        let passes = confidence >= opts.min_confidence;
        if !passes {
            continue;
        }
        let (cx, cy, w, h) = (
            output[a],
            output[n + a],
            output[2 * n + a],
            output[3 * n + a],
        );
        let (x0, y0) = lb.to_frame(cx - w * 0.5, cy - h * 0.5);
        let (x1, y1) = lb.to_frame(cx + w * 0.5, cy + h * 0.5);
        let d = Detection {
            x0: x0.clamp(0.0, fw),
            y0: y0.clamp(0.0, fh),
            x1: x1.clamp(0.0, fw),
            y1: y1.clamp(0.0, fh),
            confidence,
            class_id,
        };
        // Also drops NaN coordinates.
        if d.x1 > d.x0 && d.y1 > d.y0 {
            dets.push(d);
        }
    }
    let mut kept = nms(dets, opts.nms_iou, true);
    kept.truncate(opts.max_detections);
    kept
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::onnx::tests::{opts, summary};

    /// One anchor of a hand-made output: cx, cy, w, h, [(class, score)].
    type Anchor<'a> = (f32, f32, f32, f32, &'a [(usize, f32)]);

    /// A `[4 + classes, n]` output from anchors.
    fn table(classes: usize, anchors: &[Anchor]) -> Vec<f32> {
        let n = anchors.len();
        let mut out = vec![0.0; (4 + classes) * n];
        for (a, &(cx, cy, w, h, scores)) in anchors.iter().enumerate() {
            for (r, v) in [cx, cy, w, h].into_iter().enumerate() {
                out[r * n + a] = v;
            }
            for &(c, s) in scores {
                out[(4 + c) * n + a] = s;
            }
        }
        out
    }

    const IDENTITY: Letterbox = Letterbox {
        scale: 1.0,
        pad_x: 0.0,
        pad_y: 0.0,
    };

    #[test]
    fn decode_maps_boxes_back_through_the_letterbox() {
        // 1920×1080 into 640: scale 1/3, pad_y 140.
        let lb = Letterbox {
            scale: 1.0 / 3.0,
            pad_x: 0.0,
            pad_y: 140.0,
        };
        let out = table(1, &[(320.0, 320.0, 60.0, 30.0, &[(0, 0.9)])]);
        let d = decode(&out, 1, 1, &lb, 1920, 1080, &opts(&[], 0.5));
        assert_eq!(d.len(), 1);
        // Model box [290, 305, 350, 335] → frame x 870..1050, y (305-140)·3 = 495..585.
        let r = d[0].rect();
        let want = [870.0, 495.0, 1050.0, 585.0];
        for (g, w) in r.iter().zip(want) {
            assert!((g - w).abs() < 1e-3, "{r:?} vs {want:?}");
        }
        assert_eq!((d[0].class_id, d[0].confidence), (0, 0.9));
    }

    #[test]
    fn decode_takes_the_best_allowed_class_and_thresholds() {
        let out = table(
            3,
            &[
                (10.0, 10.0, 4.0, 4.0, &[(0, 0.9), (2, 0.6)]),
                (50.0, 50.0, 4.0, 4.0, &[(1, 0.49)]),
                (80.0, 80.0, 4.0, 4.0, &[(1, 0.5)]),
            ],
        );
        let all = decode(&out, 3, 3, &IDENTITY, 100, 100, &opts(&[], 0.5));
        assert_eq!(
            summary(&all),
            vec![
                (0, 0.9, [8.0, 8.0, 12.0, 12.0]),
                (1, 0.5, [78.0, 78.0, 82.0, 82.0]),
            ]
        );
        // Only class 2: the first anchor's best allowed class is 2 at 0.6.
        let two = decode(&out, 3, 3, &IDENTITY, 100, 100, &opts(&[2], 0.5));
        assert_eq!(summary(&two), vec![(2, 0.6, [8.0, 8.0, 12.0, 12.0])]);
        // Out-of-range classes match nothing.
        assert!(decode(&out, 3, 3, &IDENTITY, 100, 100, &opts(&[7], 0.0)).is_empty());
    }

    #[test]
    fn decode_nms_is_class_wise() {
        let out = table(
            2,
            &[
                (20.0, 20.0, 10.0, 10.0, &[(0, 0.7)]),
                (21.0, 20.0, 10.0, 10.0, &[(1, 0.8)]),
                (22.0, 20.0, 10.0, 10.0, &[(0, 0.9)]),
            ],
        );
        let d = decode(&out, 2, 3, &IDENTITY, 100, 100, &opts(&[], 0.5));
        // Different classes overlapping: both kept; same class: the best (0.9) kept.
        assert_eq!(
            summary(&d),
            vec![
                (0, 0.9, [17.0, 15.0, 27.0, 25.0]),
                (1, 0.8, [16.0, 15.0, 26.0, 25.0]),
            ]
        );
    }

    #[test]
    fn decode_clips_to_the_frame_caps_the_count_and_skips_nan() {
        let out = table(
            1,
            &[
                (95.0, 5.0, 20.0, 20.0, &[(0, 0.6)]), // crosses the top-right corner
                (50.0, 50.0, 4.0, 4.0, &[(0, 0.9)]),  // inside
                (150.0, 50.0, 4.0, 4.0, &[(0, 0.95)]), // wholly outside: dropped
                (30.0, 30.0, 4.0, 4.0, &[(0, f32::NAN)]),
                (70.0, 70.0, 4.0, 4.0, &[(0, 0.7)]),
                (2.0, 78.0, 10.0, 10.0, &[(0, 0.65)]), // crosses the bottom-left corner
            ],
        );
        let mut o = opts(&[], 0.5);
        let d = decode(&out, 1, 6, &IDENTITY, 100, 80, &o);
        assert_eq!(
            summary(&d),
            vec![
                (0, 0.9, [48.0, 48.0, 52.0, 52.0]),
                (0, 0.7, [68.0, 68.0, 72.0, 72.0]),
                (0, 0.65, [0.0, 73.0, 7.0, 80.0]),
                (0, 0.6, [85.0, 0.0, 100.0, 15.0]),
            ]
        );
        o.max_detections = 2;
        let d = decode(&out, 1, 6, &IDENTITY, 100, 80, &o);
        assert_eq!(
            summary(&d).iter().map(|s| s.1).collect::<Vec<_>>(),
            [0.9, 0.7]
        );
        o.max_detections = 0;
        assert!(decode(&out, 1, 6, &IDENTITY, 100, 80, &o).is_empty());
    }

    #[test]
    fn decode_of_a_short_buffer_is_empty() {
        let out = table(1, &[(50.0, 50.0, 4.0, 4.0, &[(0, 0.9)])]);
        assert!(decode(&out[..4], 1, 1, &IDENTITY, 100, 100, &opts(&[], 0.1)).is_empty());
        assert!(decode(&out, 1, usize::MAX, &IDENTITY, 100, 100, &opts(&[], 0.1)).is_empty());
        assert_eq!(
            decode(&out, 1, 1, &IDENTITY, 100, 100, &opts(&[], 0.1)).len(),
            1
        );
    }
}
