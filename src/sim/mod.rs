//! Recording sessions into ROS 2 MCAP files, as a Kinect v2 harvester would.
//!
//! [`write_session`] records one session from a [`SessionSpec`]: colour and depth images at a
//! fixed rate (with optional stamp jitter and dropped messages), both CameraInfo messages, the
//! arm extrinsic on /tf_static and a `session` metadata record. The images come from
//! [`pattern`], a deterministic synthetic scene (a wall with round red targets at ~1.2 m); the
//! same seed gives byte-identical files. Tests, benches and the `generate:` option of the `mcap`
//! source all record through here.

pub mod config;
pub mod pattern;
pub mod render;
pub mod scene;

/// Bumped whenever the simulator's output changes for the same seed and config, so that data
/// recorded by `generate:` with an older simulator is recorded again.
pub const SIMULATOR_VERSION: u32 = 6;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use rayon::prelude::*;

use crate::image::{self, RgbImage};
use crate::io::cdr::Endianness;
use crate::io::folders::{Calibration, camera_info};
use crate::io::ground_truth::{GtApple, GtFrame};
use crate::io::ros2::{CompressedImage, Header, Image, MsgType, TfMessage, Time, TransformStamped};
use crate::io::ros2_writer::{Ros2Writer, Ros2WriterOptions};

/// Colour intrinsics of the Kinect v2 (docs/design.md §3.3): fx, fy, cx, cy.
pub const RGB_K: [f64; 4] = [1081.37, 1081.37, 959.5, 539.5];
/// Depth intrinsics of the Kinect v2: fx, fy, cx, cy.
pub const DEPTH_K: [f64; 4] = [365.5, 365.5, 257.0, 205.0];
/// Arm base → colour optical frame translation (m), rotation identity (paper).
pub const ARM_T: [f64; 3] = [0.76, 0.44, 0.485];

/// What the cameras look at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneKind {
    /// The orchard ([`scene`], [`render`]): Kinect v2 sizes only, with ground truth.
    Orchard,
    /// A cheap synthetic pattern ([`pattern`]) at any size, without ground truth (tests).
    Pattern,
}

/// How colour is recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RgbEncoding {
    /// CompressedImage `bgr8; jpeg compressed bgr8` (the Kinect bridge default).
    Jpeg,
    /// CompressedImage `bgr8; png compressed bgr8`.
    Png,
    /// Raw Image `bgr8`.
    RawBgr8,
    /// Raw Image `rgb8`.
    RawRgb8,
}

/// How depth is recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DepthEncoding {
    /// Image `16UC1`, millimetres.
    Mm16,
    /// Image `32FC1`, metres.
    M32,
    /// CompressedImage `16UC1; png compressed`.
    Png16,
}

/// One session to record.
#[derive(Debug, Clone)]
pub struct SessionSpec {
    /// Session name (metadata record `session`).
    pub name: String,
    /// Number of colour frames.
    pub frames: u32,
    /// Seed of the scene.
    pub seed: u64,
    /// Colour size (Kinect v2: 1920×1080).
    pub rgb_size: (u32, u32),
    /// Depth size (Kinect v2: 512×424).
    pub depth_size: (u32, u32),
    /// Colour encoding.
    pub rgb_encoding: RgbEncoding,
    /// Depth encoding.
    pub depth_encoding: DepthEncoding,
    /// JPEG quality.
    pub jpeg_quality: u8,
    /// Frame period in ms.
    pub period_ms: f64,
    /// Depth stamps are offset from colour by up to ± this (ms, deterministic per frame).
    pub depth_jitter_ms: f64,
    /// Frames whose depth message is not written.
    pub drop_depth: Vec<u32>,
    /// Frames whose colour message is not written.
    pub drop_rgb: Vec<u32>,
    /// Topics: colour, depth.
    pub topics: (String, String),
    /// MCAP writer options.
    pub writer: Ros2WriterOptions,
    /// Session start (ns since the epoch).
    pub start_ns: i64,
    /// What is rendered.
    pub scene: SceneKind,
    /// Session number within its set (varies the row, light and camera path).
    pub session: u32,
    /// The orchard configuration the row is planted from (recorded in the `session` metadata
    /// record).
    pub orchard: config::OrchardConfig,
}

impl SessionSpec {
    /// A Kinect v2 session (1080p JPEG colour, 512×424 16UC1 depth, 15 Hz) named `name`.
    pub fn kinect(name: &str, frames: u32, seed: u64) -> Self {
        Self {
            name: name.to_string(),
            frames,
            seed,
            rgb_size: (1920, 1080),
            depth_size: (512, 424),
            rgb_encoding: RgbEncoding::Jpeg,
            depth_encoding: DepthEncoding::Mm16,
            jpeg_quality: 70,
            period_ms: 1000.0 / 15.0,
            depth_jitter_ms: 3.0,
            drop_depth: Vec::new(),
            drop_rgb: Vec::new(),
            topics: (
                "/kinect2/hd/image_color/compressed".into(),
                "/kinect2/sd/image_depth".into(),
            ),
            writer: Ros2WriterOptions::default(),
            start_ns: 1_700_000_000_000_000_000 + (seed as i64 % 1000) * 1_000_000_000,
            scene: SceneKind::Orchard,
            session: 0,
            orchard: config::OrchardConfig::standard(),
        }
    }
}

/// Deterministic jitter in [-1, 1] for frame `i`.
fn unit_noise(seed: u64, i: u64) -> f64 {
    let mut x = seed ^ i.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    x ^= x >> 30;
    x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x ^= x >> 27;
    x = x.wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^= x >> 31;
    (x >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
}

struct Encoded {
    rgb: Vec<u8>,
    rgb_type: MsgType,
    depth: Vec<u8>,
    depth_type: MsgType,
}

/// One rendered frame before encoding.
struct Rendered {
    rgb: RgbImage,
    mm: Vec<u16>,
    apples: Option<Vec<GtApple>>,
}

fn render_one(spec: &SessionSpec, orchard: Option<&scene::Scene>, k: u32) -> Rendered {
    match orchard {
        Some(sc) => {
            let f = render::render_frame(sc, k);
            Rendered {
                rgb: RgbImage {
                    width: f.rgb.width,
                    height: f.rgb.height,
                    data: f.rgb.data,
                },
                mm: f.depth_mm,
                apples: Some(f.apples),
            }
        }
        None => {
            let (rgb, mm) = pattern::render(spec.seed, k, spec.rgb_size, spec.depth_size);
            Rendered {
                rgb,
                mm,
                apples: None,
            }
        }
    }
}

/// The orchard row a session drives along, long enough for its frames.
fn orchard_for(spec: &SessionSpec) -> Result<Option<scene::Scene>, String> {
    match spec.scene {
        SceneKind::Pattern => Ok(None),
        SceneKind::Orchard => {
            if spec.rgb_size != (scene::COLOR_WIDTH, scene::COLOR_HEIGHT)
                || spec.depth_size != (scene::DEPTH_WIDTH, scene::DEPTH_HEIGHT)
            {
                return Err(format!(
                    "the orchard renders Kinect v2 sizes only ({}x{} colour, {}x{} depth)",
                    scene::COLOR_WIDTH,
                    scene::COLOR_HEIGHT,
                    scene::DEPTH_WIDTH,
                    scene::DEPTH_HEIGHT
                ));
            }
            let row = (f64::from(spec.frames) * spec.orchard.station_step_m + 3.0)
                .min(scene::MAX_ROW_LENGTH_M);
            Ok(Some(scene::session_scene(
                spec.orchard.scene_seed(spec.seed),
                spec.session,
                row,
                &spec.orchard,
            )))
        }
    }
}

fn encode_frame(
    spec: &SessionSpec,
    r: &Rendered,
    stamp: Time,
    dstamp: Time,
    e: Endianness,
) -> Result<Encoded, String> {
    let (rgb, mm) = (&r.rgb, &r.mm);
    let rgb_header = Header {
        stamp,
        frame_id: "kinect2_rgb_optical_frame".into(),
    };
    let depth_header = Header {
        stamp: dstamp,
        frame_id: "kinect2_ir_optical_frame".into(),
    };
    let (rgb_bytes, rgb_type) = match spec.rgb_encoding {
        RgbEncoding::Jpeg | RgbEncoding::Png => {
            let (data, format) = if spec.rgb_encoding == RgbEncoding::Jpeg {
                (
                    image::encode_jpeg(rgb, spec.jpeg_quality).map_err(|e| e.to_string())?,
                    "bgr8; jpeg compressed bgr8",
                )
            } else {
                (encode_png_rgb(rgb)?, "bgr8; png compressed bgr8")
            };
            let msg = CompressedImage {
                header: rgb_header,
                format: format.into(),
                data: &data,
            };
            (msg.encode(e), MsgType::CompressedImage)
        }
        RgbEncoding::RawBgr8 | RgbEncoding::RawRgb8 => {
            let bgr = spec.rgb_encoding == RgbEncoding::RawBgr8;
            let data: Vec<u8> = if bgr {
                rgb.data
                    .chunks_exact(3)
                    .flat_map(|p| [p[2], p[1], p[0]])
                    .collect()
            } else {
                rgb.data.clone()
            };
            let msg = Image {
                header: rgb_header,
                height: rgb.height,
                width: rgb.width,
                encoding: if bgr { "bgr8" } else { "rgb8" }.into(),
                is_bigendian: 0,
                step: rgb.width * 3,
                data: &data,
            };
            (msg.encode(e), MsgType::Image)
        }
    };
    let (w, h) = spec.depth_size;
    let big = e == Endianness::Big;
    let (depth_bytes, depth_type) = match spec.depth_encoding {
        DepthEncoding::Mm16 => {
            let data: Vec<u8> = mm
                .iter()
                .flat_map(|v| {
                    if big {
                        v.to_be_bytes()
                    } else {
                        v.to_le_bytes()
                    }
                })
                .collect();
            let msg = Image {
                header: depth_header,
                height: h,
                width: w,
                encoding: "16UC1".into(),
                is_bigendian: big as u8,
                step: w * 2,
                data: &data,
            };
            (msg.encode(e), MsgType::Image)
        }
        DepthEncoding::M32 => {
            let data: Vec<u8> = mm
                .iter()
                .map(|&v| if v == 0 { f32::NAN } else { v as f32 / 1000.0 })
                .flat_map(|v| {
                    if big {
                        v.to_be_bytes()
                    } else {
                        v.to_le_bytes()
                    }
                })
                .collect();
            let msg = Image {
                header: depth_header,
                height: h,
                width: w,
                encoding: "32FC1".into(),
                is_bigendian: big as u8,
                step: w * 4,
                data: &data,
            };
            (msg.encode(e), MsgType::Image)
        }
        DepthEncoding::Png16 => {
            let data = image::encode_depth_png(w, h, mm).map_err(|e| e.to_string())?;
            let msg = CompressedImage {
                header: depth_header,
                format: "16UC1; png compressed".into(),
                data: &data,
            };
            (msg.encode(e), MsgType::CompressedImage)
        }
    };
    Ok(Encoded {
        rgb: rgb_bytes,
        rgb_type,
        depth: depth_bytes,
        depth_type,
    })
}

fn encode_png_rgb(img: &RgbImage) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, img.width, img.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().map_err(|e| e.to_string())?;
        w.write_image_data(&img.data).map_err(|e| e.to_string())?;
    }
    Ok(out)
}

/// Record `spec` into `path`. `progress` is called with the number of frames written.
pub fn write_session(
    path: &Path,
    spec: &SessionSpec,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<(), String> {
    let file = File::create(path).map_err(|e| format!("cannot create {}: {e}", path.display()))?;
    let mut w =
        Ros2Writer::new(BufWriter::new(file), spec.writer.clone()).map_err(|e| e.to_string())?;
    let e = w.endianness();
    let mut meta = BTreeMap::new();
    meta.insert("name".to_string(), spec.name.clone());
    if spec.scene == SceneKind::Orchard {
        meta.insert("config".to_string(), spec.orchard.name.clone());
        meta.insert("config_json".to_string(), spec.orchard.to_json());
    }
    w.write_metadata("session", meta)
        .map_err(|e| e.to_string())?;
    let tf = w
        .add_ros_channel("/tf_static", MsgType::TfMessage)
        .map_err(|e| e.to_string())?;
    let rgb_info = w
        .add_ros_channel("/kinect2/hd/camera_info", MsgType::CameraInfo)
        .map_err(|e| e.to_string())?;
    let depth_info = w
        .add_ros_channel("/kinect2/sd/camera_info", MsgType::CameraInfo)
        .map_err(|e| e.to_string())?;
    let rgb_type = match spec.rgb_encoding {
        RgbEncoding::Jpeg | RgbEncoding::Png => MsgType::CompressedImage,
        _ => MsgType::Image,
    };
    let depth_type = match spec.depth_encoding {
        DepthEncoding::Png16 => MsgType::CompressedImage,
        _ => MsgType::Image,
    };
    let rgb_ch = w
        .add_ros_channel(&spec.topics.0, rgb_type)
        .map_err(|e| e.to_string())?;
    let depth_ch = w
        .add_ros_channel(&spec.topics.1, depth_type)
        .map_err(|e| e.to_string())?;

    let t0 = Time::from_ns(spec.start_ns);
    let depth_tf = TransformStamped::translation(
        t0,
        "kinect2_rgb_optical_frame",
        "kinect2_ir_optical_frame",
        scene::DEPTH_OFFSET_M,
    );
    let tfm = TfMessage {
        transforms: vec![
            TransformStamped::translation(t0, "arm_base", "kinect2_rgb_optical_frame", ARM_T),
            depth_tf,
        ],
    };
    let t0u = spec.start_ns.max(0) as u64;
    w.write(tf, t0u, t0u, &tfm.encode(e))
        .map_err(|e| e.to_string())?;
    let ci = camera_info(
        t0,
        "kinect2_rgb_optical_frame",
        &Calibration::pinhole(spec.rgb_size, RGB_K),
    );
    w.write(rgb_info, t0u, t0u, &ci.encode(e))
        .map_err(|e| e.to_string())?;
    let di = camera_info(
        t0,
        "kinect2_ir_optical_frame",
        &Calibration::pinhole(spec.depth_size, DEPTH_K),
    );
    w.write(depth_info, t0u, t0u, &di.encode(e))
        .map_err(|e| e.to_string())?;

    let orchard = orchard_for(spec)?;
    let gt_ch = match orchard {
        Some(_) => Some(
            w.add_json_channel(
                crate::io::ground_truth::TOPIC,
                "reachflow/GroundTruthApples",
            )
            .map_err(|e| e.to_string())?,
        ),
        None => None,
    };
    // Render and encode in parallel batches; write in order.
    let batch = (rayon::current_num_threads() * 2).max(2) as u32;
    let mut i = 0u32;
    while i < spec.frames {
        let end = (i + batch).min(spec.frames);
        type Done = (u32, i64, i64, Encoded, Option<Vec<u8>>);
        let encoded: Vec<Result<Done, String>> = (i..end)
            .into_par_iter()
            .map(|k| {
                let ts = spec.start_ns + 1_000_000 + (k as f64 * spec.period_ms * 1e6) as i64;
                let jitter = unit_noise(spec.seed, k as u64) * spec.depth_jitter_ms;
                let ds = ts + (jitter * 1e6) as i64;
                let r = render_one(spec, orchard.as_ref(), k);
                let enc = encode_frame(spec, &r, Time::from_ns(ts), Time::from_ns(ds), e)?;
                let gt = match r.apples {
                    Some(apples) => Some(
                        serde_json::to_vec(&GtFrame {
                            frame: k,
                            stamp_ns: ts,
                            apples,
                        })
                        .map_err(|e| e.to_string())?,
                    ),
                    None => None,
                };
                Ok((k, ts, ds, enc, gt))
            })
            .collect();
        for r in encoded {
            let (k, ts, ds, enc, gt) = r?;
            debug_assert_eq!(enc.rgb_type, rgb_type);
            debug_assert_eq!(enc.depth_type, depth_type);
            let (tsu, dsu) = (ts.max(0) as u64, ds.max(0) as u64);
            // Log order follows arrival: whichever stamp is earlier is written first.
            let mut msgs = Vec::new();
            if !spec.drop_rgb.contains(&k) {
                msgs.push((tsu, rgb_ch, enc.rgb));
            }
            if !spec.drop_depth.contains(&k) {
                msgs.push((dsu, depth_ch, enc.depth));
            }
            if let (Some(ch), Some(g)) = (gt_ch, gt) {
                msgs.push((tsu, ch, g));
            }
            msgs.sort_by_key(|m| (m.0, m.1));
            for (t, ch, data) in msgs {
                w.write(ch, t, t, &data).map_err(|e| e.to_string())?;
            }
            progress(1);
        }
        i = end;
    }
    let out = w.finish().map_err(|e| e.to_string())?;
    out.into_inner()
        .map_err(|e| format!("cannot flush {}: {}", path.display(), e.error()))?
        .sync_all()
        .map_err(|e| format!("cannot flush {}: {e}", path.display()))?;
    Ok(())
}

/// `total` frames split over `sessions` as evenly as possible (earlier sessions get the extra).
pub fn split_frames(total: u32, sessions: u32) -> Vec<u32> {
    let sessions = sessions.max(1);
    (0..sessions)
        .map(|s| total / sessions + u32::from(s < total % sessions))
        .collect()
}

/// The built-in data: one Kinect v2 session of orchard configuration `orchard` per entry of
/// `frames` (its frame count) into `out_dir`, named as [`session_file_name`] says. Returns the
/// files.
pub fn record_sessions(
    out_dir: &Path,
    orchard: &config::OrchardConfig,
    frames: &[u32],
    seed: u64,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<Vec<PathBuf>, String> {
    std::fs::create_dir_all(out_dir)
        .map_err(|e| format!("cannot create {}: {e}", out_dir.display()))?;
    let mut out = Vec::new();
    for (s, &frames) in frames.iter().enumerate() {
        out.push(record_session(out_dir, orchard, s, frames, seed, progress)?);
    }
    Ok(out)
}

/// Bytes a recorded built-in frame takes on disk, for estimates before recording: measured
/// 2026-12-24 at 442 KB (`data/quickstart`, 53,088,383 B for 120 frames) and 443 KB
/// (`data/orchard`, 1,115,894,860 B for 2,519 frames), with 4 % to spare.
pub const RECORDED_BYTES_PER_FRAME: u64 = 460_000;

/// The name of session `s` of configuration `orchard` in a set [`record_sessions`] makes:
/// `session-<nn>` for the standard orchard, `<config>-<nn>` for any other.
pub fn session_name(orchard: &config::OrchardConfig, s: usize) -> String {
    if orchard.is_standard() {
        format!("session-{s:02}")
    } else {
        format!("{}-{s:02}", orchard.name)
    }
}

/// The file name [`record_sessions`] gives session `s` of `orchard`: its name and `.mcap`.
pub fn session_file_name(orchard: &config::OrchardConfig, s: usize) -> String {
    format!("{}.mcap", session_name(orchard, s))
}

/// Record session `s` of configuration `orchard` of a set [`record_sessions`] makes (its content
/// depends only on `orchard`, `s`, `frames`, `seed` and [`SIMULATOR_VERSION`], not on the set's
/// size) into `out_dir`, through a temporary file. Returns its path.
pub fn record_session(
    out_dir: &Path,
    orchard: &config::OrchardConfig,
    s: usize,
    frames: u32,
    seed: u64,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<PathBuf, String> {
    std::fs::create_dir_all(out_dir)
        .map_err(|e| format!("cannot create {}: {e}", out_dir.display()))?;
    let name = session_name(orchard, s);
    let path = out_dir.join(session_file_name(orchard, s));
    let tmp = out_dir.join(format!(".{name}.mcap.tmp"));
    let mut spec = SessionSpec::kinect(&name, frames, seed);
    spec.session = s as u32;
    spec.start_ns += s as i64 * 3_600_000_000_000;
    spec.orchard = orchard.clone();
    write_session(&tmp, &spec, progress)?;
    std::fs::rename(&tmp, &path)
        .map_err(|e| format!("cannot rename into {}: {e}", path.display()))?;
    Ok(path)
}

/// The image-folder layout of a session set (docs/design.md §3.2), as the simulator writes it.
pub const FOLDER_RGB_PATTERN: &str = "{session}/rgb_{frame}.bmp";
/// Depth files of the folder layout.
pub const FOLDER_DEPTH_PATTERN: &str = "{session}/depth_{frame}.png";

/// Write sessions in the Kinect image-folder layout instead of MCAP: `calibration/rgb.yaml`,
/// `calibration/depth.yaml` and one date-stamped folder per session with `rgb_<frame>.bmp` and
/// `depth_<frame>.png` (16-bit mm). `base` gives sizes and scene; names and seeds are set per
/// session as [`record_sessions`] does. Returns the session folders.
pub fn write_folders(
    out_dir: &Path,
    base: &SessionSpec,
    frames: &[u32],
    seed: u64,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<Vec<PathBuf>, String> {
    use crate::io::folders::write_calibration;
    let cal_dir = out_dir.join("calibration");
    std::fs::create_dir_all(&cal_dir)
        .map_err(|e| format!("cannot create {}: {e}", cal_dir.display()))?;
    write_calibration(
        &cal_dir.join("rgb.yaml"),
        "kinect2_rgb",
        &Calibration::pinhole(base.rgb_size, RGB_K),
    )?;
    write_calibration(
        &cal_dir.join("depth.yaml"),
        "kinect2_ir",
        &Calibration::pinhole(base.depth_size, DEPTH_K),
    )?;
    let mut out = Vec::new();
    for (s, &n) in frames.iter().enumerate() {
        let dir = out_dir.join(format!("2025-09-{:02}_session-{s:02}", 10 + s % 20));
        std::fs::create_dir_all(&dir)
            .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        let mut spec = base.clone();
        spec.seed = seed;
        spec.session = s as u32;
        spec.frames = n;
        let orchard = orchard_for(&spec)?;
        let results: Vec<Result<(), String>> = (0..n)
            .into_par_iter()
            .map(|k| {
                let Rendered { rgb, mm, .. } = render_one(&spec, orchard.as_ref(), k);
                crate::io::folders::write_bmp(&dir.join(format!("rgb_{k:06}.bmp")), &rgb)?;
                let png = image::encode_depth_png(spec.depth_size.0, spec.depth_size.1, &mm)
                    .map_err(|e| e.to_string())?;
                let p = dir.join(format!("depth_{k:06}.png"));
                std::fs::write(&p, png)
                    .map_err(|e| format!("cannot write {}: {e}", p.display()))?;
                progress(1);
                Ok(())
            })
            .collect();
        results.into_iter().collect::<Result<Vec<()>, String>>()?;
        out.push(dir);
    }
    Ok(out)
}
