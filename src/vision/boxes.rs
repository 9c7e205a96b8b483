//! Detection boxes: the unit every detector returns, overlap (IoU) and non-maximum suppression.
//!
//! Boxes are in colour-image pixels, `x0 ≤ x1`, `y0 ≤ y1`, with pixel edges as coordinates (a
//! box covering pixels 10..=19 has `x0 = 10.0`, `x1 = 20.0`), the same convention as the
//! simulator's ground-truth boxes.

/// One detected object.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// Left edge, colour pixels.
    pub x0: f32,
    /// Top edge, colour pixels.
    pub y0: f32,
    /// Right edge, colour pixels.
    pub x1: f32,
    /// Bottom edge, colour pixels.
    pub y1: f32,
    /// Confidence in [0, 1].
    pub confidence: f32,
    /// Class index of the detector's model (0 for the colour detector's "apple").
    pub class_id: u32,
}

impl Detection {
    /// Box area in square pixels (0 for an empty or inverted box).
    pub fn area(&self) -> f32 {
        (self.x1 - self.x0).max(0.0) * (self.y1 - self.y0).max(0.0)
    }

    /// The box centre (u, v).
    pub fn centre(&self) -> (f32, f32) {
        ((self.x0 + self.x1) * 0.5, (self.y0 + self.y1) * 0.5)
    }
}

/// Intersection over union of two boxes given as `[x0, y0, x1, y1]`; 0 when either is empty.
pub fn iou(a: [f32; 4], b: [f32; 4]) -> f32 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let area = |r: [f32; 4]| (r[2] - r[0]).max(0.0) * (r[3] - r[1]).max(0.0);
    let union = area(a) + area(b) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

impl Detection {
    /// The box as `[x0, y0, x1, y1]`.
    pub fn rect(&self) -> [f32; 4] {
        [self.x0, self.y0, self.x1, self.y1]
    }
}

/// Greedy non-maximum suppression: highest confidence first; a box is dropped when its IoU with
/// a kept box of the same class (or of any class when `class_wise` is false) exceeds
/// `iou_threshold`. Ties in confidence keep the earlier box, so the result is deterministic.
pub fn nms(mut dets: Vec<Detection>, iou_threshold: f32, class_wise: bool) -> Vec<Detection> {
    // Stable sort: equal confidences keep input order. NaN confidences sort last.
    dets.sort_by(|a, b| {
        b.confidence
            .partial_cmp(&a.confidence)
            .unwrap_or_else(|| a.confidence.is_nan().cmp(&b.confidence.is_nan()))
    });
    let mut kept: Vec<Detection> = Vec::with_capacity(dets.len());
    for d in dets {
        if d.confidence.is_nan() {
            continue;
        }
        let clash = kept.iter().any(|k| {
            (!class_wise || k.class_id == d.class_id) && iou(k.rect(), d.rect()) > iou_threshold
        });
        if !clash {
            kept.push(d);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(x0: f32, y0: f32, x1: f32, y1: f32, c: f32, class_id: u32) -> Detection {
        Detection {
            x0,
            y0,
            x1,
            y1,
            confidence: c,
            class_id,
        }
    }

    #[test]
    fn iou_of_known_boxes() {
        assert_eq!(iou([0.0, 0.0, 10.0, 10.0], [0.0, 0.0, 10.0, 10.0]), 1.0);
        assert_eq!(iou([0.0, 0.0, 10.0, 10.0], [10.0, 0.0, 20.0, 10.0]), 0.0);
        // Half overlap: inter 50, union 150.
        let v = iou([0.0, 0.0, 10.0, 10.0], [5.0, 0.0, 15.0, 10.0]);
        assert!((v - 1.0 / 3.0).abs() < 1e-6, "{v}");
        assert_eq!(iou([0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]), 0.0);
    }

    #[test]
    fn nms_keeps_the_best_of_each_cluster_per_class() {
        let d = vec![
            det(0.0, 0.0, 10.0, 10.0, 0.6, 0),
            det(1.0, 0.0, 11.0, 10.0, 0.9, 0),
            det(1.0, 0.0, 11.0, 10.0, 0.8, 1),
            det(50.0, 50.0, 60.0, 60.0, 0.3, 0),
            det(0.0, 0.0, 10.0, 10.0, f32::NAN, 0),
        ];
        let k = nms(d.clone(), 0.5, true);
        let c: Vec<f32> = k.iter().map(|d| d.confidence).collect();
        assert_eq!(c, vec![0.9, 0.8, 0.3]);
        let k = nms(d, 0.5, false);
        let c: Vec<f32> = k.iter().map(|d| d.confidence).collect();
        assert_eq!(c, vec![0.9, 0.3]);
    }
}
