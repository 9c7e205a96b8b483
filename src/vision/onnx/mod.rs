//! The `onnx` detector: YOLOv8/YOLO11-format ONNX models run with tract (pure Rust, CPU).
//!
//! A [`YoloModel`] is loaded once (parsed, shape-checked, optimised into a tract plan) and is
//! then shared read-only: [`YoloModel::detect`] takes `&self` and each call runs its own tract
//! state, so frame stages call it from several rayon threads at once.
//!
//! One call is three steps, each public so it can be tested and reused on its own:
//!
//! 1. [`letterbox`](fn@letterbox): the frame is resized (bilinear, aspect kept) into the
//!    model's `S × S` input and centred on grey (114/255) padding, as Ultralytics' `LetterBox`
//!    does; the [`Letterbox`] it returns says how model pixels map back to frame pixels.
//! 2. [`YoloModel::run`]: tract runs the model on that `[1, 3, S, S]` tensor and returns the raw
//!    `[4 + C, N]` output.
//! 3. [`decode`](fn@decode): per anchor the best allowed class, the confidence threshold, the
//!    map back to frame pixels, class-wise NMS and the cap on the number of detections.
//!
//! The expected model layout is that of `yolo export model=yolov8n.pt format=onnx imgsz=640`:
//! input `[1, 3, S, S]` `f32` (RGB, 0..1), one output `[1, 4 + C, N]` `f32` whose rows are
//! `cx, cy, w, h` in model pixels followed by one score row per class (no objectness), one
//! column per anchor. Any class count is accepted: COCO's 80 (apple is class 47) or a
//! single-class apple model.

mod decode;
mod letterbox;

use std::path::{Path, PathBuf};
use std::sync::Arc;

use thiserror::Error;
use tract_onnx::prelude::*;

use crate::image::RgbImage;
use crate::vision::boxes::Detection;

pub use decode::decode;
pub use letterbox::{Letterbox, PAD_VALUE, letterbox};

/// How to fix a model whose layout is not the expected one.
const EXPORT_FIX: &str = "export a YOLOv8/YOLO11 detection model with \
    `yolo export model=yolov8n.pt format=onnx imgsz=640 opset=12` \
    (without dynamic=True, half=True or nms=True)";

/// What [`YoloModel::detect`] keeps of the model's raw output.
#[derive(Debug, Clone, PartialEq)]
pub struct YoloOptions {
    /// Class ids to keep (COCO apple is 47); empty keeps every class.
    pub classes: Vec<u32>,
    /// Lowest confidence kept, in [0, 1]; a detection with exactly this confidence is kept.
    pub min_confidence: f32,
    /// IoU above which the weaker of two same-class boxes is suppressed, in [0, 1].
    pub nms_iou: f32,
    /// At most this many detections per image, the most confident first.
    pub max_detections: usize,
}

impl Default for YoloOptions {
    /// Ultralytics' `predict` defaults: every class, confidence 0.25, IoU 0.7, 300 detections.
    fn default() -> Self {
        YoloOptions {
            classes: Vec::new(),
            min_confidence: 0.25,
            nms_iou: 0.7,
            max_detections: 300,
        }
    }
}

/// Why a model could not be loaded or run. Each message names the model file, what was wrong
/// and how to fix it.
#[derive(Debug, Error)]
pub enum OnnxError {
    /// The model file could not be read.
    #[error("cannot read ONNX model {}: {source}; check the detect stage's `model` path", path.display())]
    Read {
        /// The model file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not an ONNX model tract can parse.
    #[error("{} is not a readable ONNX model: {reason}; {EXPORT_FIX}", path.display())]
    Parse {
        /// The model file.
        path: PathBuf,
        /// tract's error chain.
        reason: String,
    },
    /// The model's inputs or outputs are not laid out as a YOLOv8/YOLO11 detection export.
    #[error("{} is not a YOLOv8/YOLO11 detection model: {what}; {EXPORT_FIX}", path.display())]
    Layout {
        /// The model file.
        path: PathBuf,
        /// What was expected and the shape found.
        what: String,
    },
    /// tract parsed the model but cannot type, optimise or plan it (an unsupported operator).
    #[error("tract cannot prepare {} for inference: {reason}; {EXPORT_FIX}", path.display())]
    Unsupported {
        /// The model file.
        path: PathBuf,
        /// tract's error chain.
        reason: String,
    },
    /// The detect options do not fit this model.
    #[error("options for {}: {what}", path.display())]
    Options {
        /// The model file.
        path: PathBuf,
        /// What is wrong and what would work.
        what: String,
    },
    /// The image or input tensor handed to the model is malformed.
    #[error("bad input for {}: {what}", path.display())]
    Input {
        /// The model file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
    /// tract failed while running the model.
    #[error("running {} failed: {reason}", path.display())]
    Inference {
        /// The model file.
        path: PathBuf,
        /// tract's error chain.
        reason: String,
    },
}

/// A loaded YOLO detection model: an optimised tract plan, shared read-only between threads.
#[derive(Debug, Clone)]
pub struct YoloModel {
    plan: Arc<TypedSimplePlan>,
    path: PathBuf,
    size: u32,
    classes: usize,
    anchors: usize,
}

/// A shape as `[1, 3, 640, 640]`, symbolic dimensions by name.
fn shape_text(fact: &TypedFact) -> String {
    let dims: Vec<String> = fact.shape.iter().map(|d| d.to_string()).collect();
    format!("[{}]", dims.join(", "))
}

impl YoloModel {
    /// Loads and checks a model: one `f32` input `[1, 3, S, S]` and one `f32` output
    /// `[1, 4 + C, N]` with `C ≥ 1`, all dimensions fixed.
    pub fn load(path: &Path) -> Result<YoloModel, OnnxError> {
        let owned = || path.to_path_buf();
        // tract's own "file not found" names no file; check first for a clear error.
        std::fs::metadata(path).map_err(|source| OnnxError::Read {
            path: owned(),
            source,
        })?;
        let model = tract_onnx::onnx()
            .model_for_path(path)
            .map_err(|e| OnnxError::Parse {
                path: owned(),
                reason: format!("{e:#}"),
            })?;
        let typed = model.into_typed().map_err(|e| OnnxError::Unsupported {
            path: owned(),
            reason: format!("{e:#}"),
        })?;
        let layout = |what: String| OnnxError::Layout {
            path: owned(),
            what,
        };
        let tract_err = |e: TractError| layout(format!("{e:#}"));

        let n_in = typed.input_outlets().map_err(tract_err)?.len();
        let n_out = typed.output_outlets().map_err(tract_err)?.len();
        if n_in != 1 || n_out != 1 {
            return Err(layout(format!(
                "it has {n_in} inputs and {n_out} outputs; a detection export has one of each \
                 (segmentation and pose models are not supported)"
            )));
        }

        let input = typed.input_fact(0).map_err(tract_err)?;
        let size = match input.shape.as_concrete() {
            Some(&[1, 3, h, w]) if h == w && h > 0 && input.datum_type == DatumType::F32 => {
                u32::try_from(h).map_err(|_| layout(format!("input size {h} is too large")))?
            }
            _ => {
                return Err(layout(format!(
                    "input has shape {} of {:?}; expected [1, 3, S, S] of F32",
                    shape_text(input),
                    input.datum_type
                )));
            }
        };

        let output = typed.output_fact(0).map_err(tract_err)?;
        let (classes, anchors) = match output.shape.as_concrete() {
            Some(&[1, rows, n]) if rows > 4 && n > 0 && output.datum_type == DatumType::F32 => {
                (rows - 4, n)
            }
            _ => {
                return Err(layout(format!(
                    "output has shape {} of {:?}; expected [1, 4 + C, N] of F32 \
                     (rows cx, cy, w, h, then one score per class; one column per anchor)",
                    shape_text(output),
                    output.datum_type
                )));
            }
        };

        let plan = typed
            .into_optimized()
            .and_then(|m| m.into_runnable())
            .map_err(|e| OnnxError::Unsupported {
                path: owned(),
                reason: format!("{e:#}"),
            })?;
        Ok(YoloModel {
            plan,
            path: path.to_path_buf(),
            size,
            classes,
            anchors,
        })
    }

    /// The model's input side `S` in pixels (640 for a default export).
    pub fn input_size(&self) -> u32 {
        self.size
    }

    /// The number of classes `C` (80 for COCO, 1 for a single-class model).
    pub fn classes(&self) -> usize {
        self.classes
    }

    /// The number of anchors `N` (8400 for a 640 YOLOv8 export).
    pub fn anchors(&self) -> usize {
        self.anchors
    }

    /// The file the model was loaded from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Checks options against the model without running it: every requested class exists and
    /// the thresholds are in [0, 1]. [`detect`](Self::detect) calls this; a stage can call it
    /// once when it is built.
    pub fn check_options(&self, opts: &YoloOptions) -> Result<(), OnnxError> {
        let bad = |what: String| OnnxError::Options {
            path: self.path.clone(),
            what,
        };
        if let Some(&c) = opts.classes.iter().find(|&&c| c as usize >= self.classes) {
            let hint = if self.classes == 1 {
                "; this is a single-class model: use `classes: [0]` or leave `classes` empty"
            } else {
                ""
            };
            let n = self.classes;
            let plural = if n == 1 { "" } else { "es" };
            return Err(bad(format!(
                "class {c} requested but the model has {n} class{plural} (ids 0..={}){hint}",
                n - 1
            )));
        }
        for (name, v) in [
            ("min_confidence", opts.min_confidence),
            ("nms_iou", opts.nms_iou),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(bad(format!("{name} is {v}; it must be in [0, 1]")));
            }
        }
        Ok(())
    }

    /// Runs the model on a letterboxed input (`3 × S × S` values, CHW, as
    /// [`letterbox`](fn@letterbox) makes) and returns the raw output, `(4 + C) × N` values laid
    /// out `[4 + C, N]`.
    pub fn run(&self, input: Vec<f32>) -> Result<Vec<f32>, OnnxError> {
        let s = self.size as usize;
        if input.len() != 3 * s * s {
            return Err(OnnxError::Input {
                path: self.path.clone(),
                what: format!("input has {} values; expected 3 × {s} × {s}", input.len()),
            });
        }
        let failed = |e: TractError| OnnxError::Inference {
            path: self.path.clone(),
            reason: format!("{e:#}"),
        };
        let tensor = tract_ndarray::Array4::from_shape_vec((1, 3, s, s), input)
            .map_err(|e| failed(e.into()))?
            .into_tensor();
        let outputs = self.plan.run(tvec!(tensor.into())).map_err(failed)?;
        let out = outputs.first().ok_or_else(|| OnnxError::Inference {
            path: self.path.clone(),
            reason: "the model returned no output".into(),
        })?;
        let expected = [1, 4 + self.classes, self.anchors];
        if out.shape() != expected {
            return Err(OnnxError::Inference {
                path: self.path.clone(),
                reason: format!("output has shape {:?}; expected {expected:?}", out.shape()),
            });
        }
        let view = out.to_plain_array_view::<f32>().map_err(failed)?;
        Ok(view.iter().copied().collect())
    }

    /// Detects objects in one frame; boxes are in frame pixels, most confident first.
    pub fn detect(&self, img: &RgbImage, opts: &YoloOptions) -> Result<Vec<Detection>, OnnxError> {
        self.check_options(opts)?;
        let want = img.width as u64 * img.height as u64 * 3;
        if img.width == 0 || img.height == 0 || img.data.len() as u64 != want {
            return Err(OnnxError::Input {
                path: self.path.clone(),
                what: format!(
                    "image {}×{} has {} bytes; expected {want} (packed RGB8, non-empty)",
                    img.width,
                    img.height,
                    img.data.len()
                ),
            });
        }
        let (input, lb) = letterbox(img, self.size);
        let output = self.run(input)?;
        Ok(decode(
            &output,
            self.classes,
            self.anchors,
            &lb,
            img.width,
            img.height,
            opts,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/onnx")
            .join(name)
    }

    pub(super) fn solid(w: u32, h: u32, rgb: [u8; 3]) -> RgbImage {
        RgbImage {
            width: w,
            height: h,
            data: rgb.repeat((w * h) as usize),
        }
    }

    pub(super) fn opts(classes: &[u32], min_confidence: f32) -> YoloOptions {
        YoloOptions {
            classes: classes.to_vec(),
            min_confidence,
            nms_iou: 0.45,
            max_detections: 100,
        }
    }

    /// Detections as (class, confidence rounded to 1e-4, box) for exact comparison.
    pub(super) fn summary(dets: &[Detection]) -> Vec<(u32, f32, [f32; 4])> {
        dets.iter()
            .map(|d| {
                let c = (d.confidence * 1e4).round() / 1e4;
                (d.class_id, c, d.rect())
            })
            .collect()
    }

    // ---- fixture models (tests/fixtures/onnx/make_models.py) ----

    /// Mean of a channel over a 128×64 frame letterboxed into 64: half image, half padding.
    fn half_padded(value: f32) -> f32 {
        0.5 * value + 0.5 * PAD_VALUE
    }

    #[test]
    fn fixture_models_load_with_their_layout() {
        let apple = YoloModel::load(&fixture("apple_1class.onnx")).unwrap();
        assert_eq!(
            (apple.input_size(), apple.classes(), apple.anchors()),
            (64, 1, 5)
        );
        let coco = YoloModel::load(&fixture("coco80.onnx")).unwrap();
        assert_eq!(
            (coco.input_size(), coco.classes(), coco.anchors()),
            (64, 80, 6)
        );
    }

    #[test]
    fn the_letterboxed_pixels_reach_the_model() {
        let m = YoloModel::load(&fixture("apple_1class.onnx")).unwrap();
        let (input, _) = letterbox(&solid(128, 64, [255, 0, 0]), 64);
        let out = m.run(input).unwrap();
        assert_eq!(out.len(), 5 * 5);
        // Row 4 (the score row): a0 = mean red of the input, a4 = mean red of its top 16 rows
        // (all padding for a wide frame); the rest are the model's constants.
        let scores = &out[4 * 5..];
        assert!((scores[0] - half_padded(1.0)).abs() < 1e-5, "{scores:?}");
        assert!((scores[4] - PAD_VALUE).abs() < 1e-5, "{scores:?}");
        assert_eq!(&scores[1..4], &[0.6, 0.3, 0.9]);
        assert_eq!(&out[..5], &[32.0, 34.0, 10.0, 60.0, 32.0]);
        assert!(m.run(vec![0.0; 10]).is_err());
    }

    #[test]
    fn single_class_model_detects_exact_boxes() {
        let m = YoloModel::load(&fixture("apple_1class.onnx")).unwrap();
        let o = opts(&[], 0.5);
        // Red 128×64: scale 0.5, pad_y 16. a3 (0.9) is clipped at x = 128; a0 (mean red 0.72)
        // suppresses a1 (0.6); a2 (0.3) and a4 (padding grey 0.45) are under 0.5.
        let red = m.detect(&solid(128, 64, [255, 0, 0]), &o).unwrap();
        assert_eq!(
            summary(&red),
            vec![
                (0, 0.9, [104.0, 16.0, 128.0, 48.0]),
                (0, 0.7235, [48.0, 16.0, 80.0, 48.0]),
            ]
        );
        // Black: a0 falls to 0.22, so a1 survives instead.
        let black = m.detect(&solid(128, 64, [0, 0, 0]), &o).unwrap();
        assert_eq!(
            summary(&black),
            vec![
                (0, 0.9, [104.0, 16.0, 128.0, 48.0]),
                (0, 0.6, [52.0, 16.0, 84.0, 48.0]),
            ]
        );
        // Tall 64×128, top half red: scale 0.5, pad_x 16. The top 16 input rows now hold
        // image (a4 = 0.72); the mean red is 0.47, so a1 wins over a0; a3 lies wholly right
        // of the 64-px frame and is dropped.
        let mut tall = solid(64, 128, [0, 0, 0]);
        for px in tall.data[..64 * 64 * 3].chunks_exact_mut(3) {
            px[0] = 255;
        }
        let d = m.detect(&tall, &o).unwrap();
        assert_eq!(
            summary(&d),
            vec![
                (0, 0.7235, [24.0, 8.0, 40.0, 24.0]),
                (0, 0.6, [20.0, 48.0, 52.0, 80.0]),
            ]
        );
        // classes: [0] is the same as every class here.
        assert_eq!(m.detect(&tall, &opts(&[0], 0.5)).unwrap(), d);
    }

    #[test]
    fn coco_model_keeps_apples_and_class_wise_nms() {
        let m = YoloModel::load(&fixture("coco80.onnx")).unwrap();
        let red = solid(128, 64, [255, 0, 0]);
        let black = solid(128, 64, [0, 0, 0]);
        let apple = m.detect(&red, &opts(&[47], 0.5)).unwrap();
        assert_eq!(
            summary(&apple),
            vec![
                (47, 0.7235, [48.0, 16.0, 80.0, 48.0]),
                (47, 0.52, [12.0, 40.0, 28.0, 56.0]),
            ]
        );
        // Every class: the person on top of the apple stays (another class), the second apple
        // on it does not; the weak banana (0.45) is under the threshold.
        let all = m.detect(&red, &opts(&[], 0.5)).unwrap();
        assert_eq!(
            summary(&all),
            vec![
                (2, 0.95, [92.0, 8.0, 108.0, 24.0]),
                (0, 0.8, [52.0, 16.0, 84.0, 48.0]),
                (47, 0.7235, [48.0, 16.0, 80.0, 48.0]),
                (47, 0.52, [12.0, 40.0, 28.0, 56.0]),
            ]
        );
        // Black: a0's apple score is 0.22, so the second apple survives; with every class a0
        // is an orange (0.55), overlapping the apple but of another class.
        let apple = m.detect(&black, &opts(&[47], 0.5)).unwrap();
        assert_eq!(
            summary(&apple),
            vec![
                (47, 0.65, [52.0, 16.0, 84.0, 48.0]),
                (47, 0.52, [12.0, 40.0, 28.0, 56.0]),
            ]
        );
        let classes: Vec<u32> = m
            .detect(&black, &opts(&[], 0.5))
            .unwrap()
            .iter()
            .map(|d| d.class_id)
            .collect();
        assert_eq!(classes, vec![2, 0, 47, 49, 47]);
        let mut few = opts(&[], 0.5);
        few.max_detections = 2;
        let top2 = m.detect(&red, &few).unwrap();
        assert_eq!(summary(&top2), summary(&all)[..2].to_vec());
    }

    #[test]
    fn detect_is_shared_between_threads() {
        use rayon::prelude::*;
        fn send_sync<T: Send + Sync>() {}
        send_sync::<YoloModel>();
        let m = YoloModel::load(&fixture("coco80.onnx")).unwrap();
        let imgs: Vec<RgbImage> = (0..16)
            .map(|i| solid(128, 64, [if i % 2 == 0 { 255 } else { 0 }, 0, 0]))
            .collect();
        let o = opts(&[47], 0.5);
        let got: Vec<Vec<Detection>> = imgs
            .par_iter()
            .map(|img| m.detect(img, &o).unwrap())
            .collect();
        for (i, d) in got.iter().enumerate() {
            let want = if i % 2 == 0 { 0.7235 } else { 0.65 };
            assert_eq!(summary(d)[0].1, want, "image {i}");
        }
    }

    #[test]
    fn detect_rejects_bad_options_and_images() {
        let m = YoloModel::load(&fixture("apple_1class.onnx")).unwrap();
        let img = solid(32, 32, [0, 0, 0]);
        let e = m.detect(&img, &opts(&[47], 0.5)).unwrap_err().to_string();
        assert!(e.contains("apple_1class.onnx"), "{e}");
        assert!(e.contains("class 47") && e.contains("classes: [0]"), "{e}");
        let e = m.detect(&img, &opts(&[], 1.5)).unwrap_err().to_string();
        assert!(e.contains("min_confidence is 1.5"), "{e}");
        let mut o = opts(&[], 0.5);
        o.nms_iou = f32::NAN;
        assert!(
            m.detect(&img, &o)
                .unwrap_err()
                .to_string()
                .contains("nms_iou")
        );
        let short = RgbImage {
            width: 32,
            height: 32,
            data: vec![0; 10],
        };
        let e = m.detect(&short, &opts(&[], 0.5)).unwrap_err().to_string();
        assert!(e.contains("32×32 has 10 bytes"), "{e}");
        assert!(matches!(
            m.detect(&solid(0, 0, [0; 3]), &opts(&[], 0.5)),
            Err(OnnxError::Input { .. })
        ));
    }

    #[test]
    fn wrong_output_shape_is_a_clear_error() {
        let e = YoloModel::load(&fixture("bad_output.onnx")).unwrap_err();
        assert!(matches!(e, OnnxError::Layout { .. }), "{e:?}");
        let e = e.to_string();
        assert!(e.contains("bad_output.onnx"), "{e}");
        assert!(e.contains("output has shape [1, 25]"), "{e}");
        assert!(
            e.contains("[1, 4 + C, N]") && e.contains("yolo export"),
            "{e}"
        );
    }

    #[test]
    fn non_square_input_is_a_clear_error() {
        let e = YoloModel::load(&fixture("bad_input.onnx"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("bad_input.onnx"), "{e}");
        assert!(e.contains("input has shape [1, 3, 64, 48]"), "{e}");
    }

    #[test]
    fn missing_and_non_onnx_files_are_clear_errors() {
        let missing = fixture("no_such_model.onnx");
        let e = YoloModel::load(&missing).unwrap_err();
        assert!(matches!(e, OnnxError::Read { .. }), "{e:?}");
        assert!(e.to_string().contains("no_such_model.onnx"), "{e}");

        let dir = tempfile::tempdir().unwrap();
        let text = dir.path().join("notes.onnx");
        std::fs::write(&text, "this is not a protobuf, just some text\n").unwrap();
        let e = YoloModel::load(&text).unwrap_err();
        assert!(matches!(e, OnnxError::Parse { .. }), "{e:?}");
        assert!(e.to_string().contains("notes.onnx"), "{e}");

        let e = YoloModel::load(dir.path()).unwrap_err();
        assert!(
            e.to_string().contains(&dir.path().display().to_string()),
            "{e}"
        );
    }
}
