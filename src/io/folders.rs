//! Kinect image folders (docs/design.md §3.2, the paper's own layout): date-stamped session folders
//! of colour BMP (1920×1080) and depth PNG (512×424, 16-bit mm) pairs, plus camera-calibration
//! YAML files (ROS `camera_calibration` or OpenCV `FileStorage` format).
//!
//! Files are selected by path patterns with `{session}` and `{frame}` captures, e.g.
//! `data/kinect/{session}/rgb_{frame}.bmp`; colour and depth pair by equal captures. Such a
//! folder is recorded into ROS 2 MCAP ([`import`]) — lossless: raw `bgr8` colour, `16UC1` depth,
//! both CameraInfo, /tf_static — so every later stage reads one format. The `folders` source
//! does this into its run directory; `reachflow import` does it into a folder of your choice.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use regex::Regex;

use super::ros2::{CameraInfo, Header, Image, MsgType, TfMessage, Time, TransformStamped};
use super::ros2_writer::{Ros2Writer, Ros2WriterOptions};
use crate::image::{DepthImage, RgbImage};

/// Pinhole calibration of one camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// Image width; 0 when the file gives none (import then takes the images' size).
    pub width: u32,
    /// Image height; 0 when the file gives none.
    pub height: u32,
    /// K, row-major 3×3.
    pub k: [f64; 9],
    /// Distortion (plumb_bob: k1 k2 p1 p2 k3).
    pub d: [f64; 5],
}

impl Calibration {
    /// A distortion-free pinhole camera of `size` with `[fx, fy, cx, cy]`.
    pub fn pinhole(size: (u32, u32), fx_fy_cx_cy: [f64; 4]) -> Self {
        let [fx, fy, cx, cy] = fx_fy_cx_cy;
        Self {
            width: size.0,
            height: size.1,
            k: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
            d: [0.0; 5],
        }
    }
}

/// Read a ROS (`camera_matrix: {data: [...]}`, `image_width`) or OpenCV FileStorage
/// (`%YAML:1.0`, `cameraMatrix: !!opencv-matrix`) calibration file.
pub fn read_calibration(path: &Path) -> Result<Calibration, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    // OpenCV writes a YAML 1.0 directive and `!!opencv-matrix` tags; both carry no data.
    let cleaned: String = text
        .lines()
        .filter(|l| !l.trim_start().starts_with("%YAML"))
        .map(|l| l.replace("!!opencv-matrix", ""))
        .collect::<Vec<_>>()
        .join("\n");
    let node = crate::yaml::parse(&cleaned).map_err(|errs| {
        let first = errs.first().map(|e| e.to_string()).unwrap_or_default();
        format!("{}: not a calibration YAML: {first}", path.display())
    })?;
    let (v, _) = crate::yaml::to_json(&node);
    let get = |keys: &[&str]| keys.iter().find_map(|k| v.get(*k));
    let matrix = get(&["camera_matrix", "cameraMatrix", "K"])
        .and_then(|m| m.get("data").or(Some(m)))
        .and_then(|d| d.as_array())
        .ok_or_else(|| {
            format!(
                "{}: no `camera_matrix.data` (ROS) or `cameraMatrix` (OpenCV)",
                path.display()
            )
        })?;
    let nums: Vec<f64> = matrix
        .iter()
        .filter_map(|x| x.as_f64())
        .filter(|x| x.is_finite())
        .collect();
    if nums.len() != matrix.len() {
        return Err(format!(
            "{}: {} of the camera matrix's {} entries are not finite numbers",
            path.display(),
            matrix.len() - nums.len(),
            matrix.len()
        ));
    }
    let k: [f64; 9] = nums.as_slice().try_into().map_err(|_| {
        format!(
            "{}: the camera matrix has {} numbers, 9 needed",
            path.display(),
            nums.len()
        )
    })?;
    if !(k[0] > 0.0 && k[4] > 0.0) {
        return Err(format!(
            "{}: the camera matrix's focal lengths (fx {}, fy {}) must be positive",
            path.display(),
            k[0],
            k[4]
        ));
    }
    let mut d = [0.0; 5];
    if let Some(arr) = get(&["distortion_coefficients", "distortionCoefficients", "D"])
        .and_then(|m| m.get("data").or(Some(m)))
        .and_then(|x| x.as_array())
    {
        for (slot, x) in d.iter_mut().zip(arr.iter().filter_map(|x| x.as_f64())) {
            *slot = x;
        }
    }
    // A size that is given must be a positive whole number; one left out (OpenCV files give
    // none) is 0 here, and import takes the images' own size.
    let dim = |keys: &[&str]| match get(keys) {
        None => Ok(0),
        Some(x) => x
            .as_u64()
            .and_then(|x| u32::try_from(x).ok())
            .filter(|&x| x > 0)
            .ok_or_else(|| {
                format!(
                    "{}: `{}` is {x}; an image size is a positive whole number",
                    path.display(),
                    keys[0]
                )
            }),
    };
    let width = dim(&["image_width", "width"])?;
    let height = dim(&["image_height", "height"])?;
    Ok(Calibration {
        width,
        height,
        k,
        d,
    })
}

/// Write a calibration in the ROS `camera_calibration` YAML format.
pub fn write_calibration(path: &Path, name: &str, c: &Calibration) -> Result<(), String> {
    let k =
        c.k.iter()
            .map(|x| x.to_string())
            .collect::<Vec<_>>()
            .join(", ");
    let d =
        c.d.iter()
            .map(|x| x.to_string())
            .collect::<Vec<_>>()
            .join(", ");
    let text = format!(
        "image_width: {}\nimage_height: {}\ncamera_name: {name}\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [{k}]\n\
distortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [{d}]\n\
rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n\
projection_matrix:\n  rows: 3\n  cols: 4\n  data: [{}, 0, {}, 0, 0, {}, {}, 0, 0, 0, 1, 0]\n",
        c.width, c.height, c.k[0], c.k[2], c.k[4], c.k[5]
    );
    std::fs::write(path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// A `{session}`/`{frame}` path pattern.
#[derive(Debug, Clone)]
pub struct Pattern {
    text: String,
    re: Regex,
}

impl Pattern {
    /// Compile `text`; it must contain `{session}` and `{frame}` once each, and no other
    /// `{name}` (a brace not around a name is taken as it is).
    pub fn new(text: &str) -> Result<Self, String> {
        let names = Regex::new(r"\{([A-Za-z_][A-Za-z0-9_]*)\}").map_err(|e| e.to_string())?;
        let mut seen: Vec<&str> = Vec::new();
        for c in names.captures_iter(text) {
            let name = c.get(1).map_or("", |m| m.as_str());
            if name != "session" && name != "frame" {
                return Err(format!(
                    "pattern `{text}` has `{{{name}}}`: the captures are `{{session}}` and \
                     `{{frame}}` only"
                ));
            }
            if seen.contains(&name) {
                return Err(format!(
                    "pattern `{text}` has `{{{name}}}` twice: `{{session}}` and `{{frame}}` go in \
                     once each"
                ));
            }
            seen.push(name);
        }
        if !text.contains("{session}") || !text.contains("{frame}") {
            return Err(format!(
                "pattern `{text}` needs both `{{session}}` and `{{frame}}`"
            ));
        }
        let mut re = String::from("^");
        let mut rest = text;
        while let Some(i) = rest.find('{') {
            re.push_str(&regex::escape(&rest[..i]));
            let after = &rest[i..];
            if let Some(r) = after.strip_prefix("{session}") {
                re.push_str("(?P<session>[^/\\\\]+)");
                rest = r;
            } else if let Some(r) = after.strip_prefix("{frame}") {
                re.push_str("(?P<frame>[0-9]+)");
                rest = r;
            } else {
                re.push_str(&regex::escape("{"));
                rest = &after[1..];
            }
        }
        re.push_str(&regex::escape(rest));
        re.push('$');
        let re = Regex::new(&re).map_err(|e| format!("pattern `{text}`: {e}"))?;
        Ok(Self {
            text: text.to_string(),
            re,
        })
    }

    /// Every file matching, as (session, frame number, path).
    pub fn files(&self) -> Result<Vec<(String, u64, PathBuf)>, String> {
        let glob_pat = self.text.replace("{session}", "*").replace("{frame}", "*");
        let mut out = Vec::new();
        for p in glob::glob(&glob_pat).map_err(|e| format!("pattern `{}`: {e}", self.text))? {
            let p = p.map_err(|e| format!("cannot list `{}`: {e}", self.text))?;
            let s = p.to_string_lossy().replace('\\', "/");
            if let Some(c) = self.re.captures(&s) {
                let session = c
                    .name("session")
                    .map(|m| m.as_str().to_string())
                    .unwrap_or_default();
                if let Some(digits) = c.name("frame").map(|m| m.as_str()) {
                    let frame = digits.parse::<u64>().map_err(|_| {
                        format!(
                            "{}: frame number {digits} is too large (at most {})",
                            p.display(),
                            u64::MAX
                        )
                    })?;
                    out.push((session, frame, p));
                }
            }
        }
        out.sort();
        Ok(out)
    }
}

/// What to import.
#[derive(Debug, Clone)]
pub struct FolderSpec {
    /// Colour files, e.g. `kinect/{session}/rgb_{frame}.bmp`.
    pub rgb: String,
    /// Depth files, e.g. `kinect/{session}/depth_{frame}.png`.
    pub depth: String,
    /// Colour calibration YAML.
    pub rgb_calibration: PathBuf,
    /// Depth calibration YAML.
    pub depth_calibration: PathBuf,
    /// Time between frames, ms (folders carry no stamps).
    pub frame_period_ms: f64,
    /// `arm_base` → colour optical frame translation, metres (rotation identity).
    pub arm_translation_m: [f64; 3],
}

/// One session found in a folder layout.
#[derive(Debug, Clone)]
pub struct FolderSession {
    /// Session name (the `{session}` capture).
    pub name: String,
    /// Frame number → (colour file, depth file); a missing partner is `None`.
    pub frames: BTreeMap<u64, (Option<PathBuf>, Option<PathBuf>)>,
}

/// List the sessions of a layout.
pub fn sessions(spec: &FolderSpec) -> Result<Vec<FolderSession>, String> {
    let mut by: BTreeMap<String, FolderSession> = BTreeMap::new();
    for (is_rgb, pat) in [(true, &spec.rgb), (false, &spec.depth)] {
        for (s, f, p) in Pattern::new(pat)?.files()? {
            let e = by.entry(s.clone()).or_insert_with(|| FolderSession {
                name: s,
                frames: BTreeMap::new(),
            });
            let slot = e.frames.entry(f).or_default();
            let place = if is_rgb { &mut slot.0 } else { &mut slot.1 };
            if let Some(earlier) = place.as_ref() {
                // `rgb_1.bmp` and `rgb_01.bmp`: one would silently replace the other.
                return Err(format!(
                    "{} and {} are both frame {f} of session `{}`: keep one of them",
                    earlier.display(),
                    p.display(),
                    e.name
                ));
            }
            *place = Some(p);
        }
    }
    Ok(by.into_values().collect())
}

/// Read a colour BMP (or anything the `image` crate's BMP decoder takes) as RGB8.
pub fn read_bmp(path: &Path) -> Result<RgbImage, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let img = image::load_from_memory_with_format(&bytes, image::ImageFormat::Bmp)
        .map_err(|e| format!("{}: not a readable BMP: {e}", path.display()))?
        .to_rgb8();
    Ok(RgbImage {
        width: img.width(),
        height: img.height(),
        data: img.into_raw(),
    })
}

/// Write RGB8 as a 24-bit BMP.
pub fn write_bmp(path: &Path, img: &RgbImage) -> Result<(), String> {
    let buf = image::RgbImage::from_raw(img.width, img.height, img.data.clone())
        .ok_or_else(|| "image buffer does not match its size".to_string())?;
    buf.save_with_format(path, image::ImageFormat::Bmp)
        .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// Read a 16-bit greyscale depth PNG (mm).
pub fn read_depth_png(path: &Path) -> Result<DepthImage, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    crate::image::decode_depth_compressed("16UC1; png", &bytes)
        .map_err(|e| format!("{}: {e}", path.display()))
}

/// A plumb_bob CameraInfo message for calibration `c` (R = I, P = [K | 0]).
pub fn camera_info(stamp: Time, frame: &str, c: &Calibration) -> CameraInfo {
    let k = c.k;
    CameraInfo {
        header: Header {
            stamp,
            frame_id: frame.into(),
        },
        height: c.height,
        width: c.width,
        distortion_model: "plumb_bob".into(),
        d: c.d.to_vec(),
        k,
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            k[0], 0.0, k[2], 0.0, 0.0, k[4], k[5], 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
        ..CameraInfo::default()
    }
}

/// Record every session of `spec` into `out_dir/<session>.mcap`. Frames whose partner file is
/// missing are left out (and counted in the returned list as unpaired). Returns
/// (file, frames, unpaired) per session.
pub fn import(
    spec: &FolderSpec,
    out_dir: &Path,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<Vec<(PathBuf, u64, u64)>, String> {
    let rgb_cal = read_calibration(&spec.rgb_calibration)?;
    let depth_cal = read_calibration(&spec.depth_calibration)?;
    let list = sessions(spec)?;
    if list.is_empty() {
        return Err(format!(
            "no files match `{}` or `{}` (relative to the working directory)",
            spec.rgb, spec.depth
        ));
    }
    let paired = |s: &FolderSession| {
        s.frames
            .values()
            .filter(|(r, d)| r.is_some() && d.is_some())
            .count()
    };
    if list.iter().all(|s| paired(s) == 0) {
        let count = |rgb: bool| -> usize {
            list.iter()
                .flat_map(|s| s.frames.values())
                .filter(|(r, d)| if rgb { r.is_some() } else { d.is_some() })
                .count()
        };
        return Err(format!(
            "no frame has both a colour and a depth file: `{}` matches {} files and `{}` {}, \
             paired by equal `{{session}}` and `{{frame}}` captures; check that both patterns \
             capture the same session and frame names",
            spec.rgb,
            count(true),
            spec.depth,
            count(false)
        ));
    }
    // Frames are stamped at `frame × frame_period_ms`; a number that would overflow the stamp
    // (past the year 2262) is refused, not wrapped.
    let t_max = (i64::MAX - 2_000_000_000) as f64;
    for s in &list {
        if let Some((&k, (r, d))) = s.frames.iter().next_back()
            && (k as f64 * spec.frame_period_ms * 1e6 >= t_max || spec.frame_period_ms.is_nan())
        {
            let file = r.as_ref().or(d.as_ref()).map(|p| p.display().to_string());
            return Err(format!(
                "{}: frame {k} of session `{}` would be stamped past the year 2262 at {} ms a \
                 frame; number frames from 0 (or give a smaller --frame-period-ms)",
                file.unwrap_or_default(),
                s.name,
                spec.frame_period_ms
            ));
        }
    }
    // Two sessions whose names clean up alike ("a b" and "a_b") would be written into one file,
    // the second replacing the first: refuse before writing anything.
    let mut names: BTreeMap<String, &str> = BTreeMap::new();
    for s in &list {
        let name = crate::table::safe_partition_value(&s.name);
        if let Some(earlier) = names.insert(name.clone(), &s.name) {
            return Err(format!(
                "sessions `{earlier}` and `{}` would both be written to {}: rename one of their \
                 folders (session names keep only letters, digits, `-`, `_` and `.`)",
                s.name,
                out_dir.join(format!("{name}.mcap")).display()
            ));
        }
    }
    std::fs::create_dir_all(out_dir)
        .map_err(|e| format!("cannot create {}: {e}", out_dir.display()))?;
    let mut out = Vec::new();
    for s in list {
        let name = crate::table::safe_partition_value(&s.name);
        let path = out_dir.join(format!("{name}.mcap"));
        let tmp = out_dir.join(format!(".{name}.mcap.tmp"));
        let (frames, unpaired) =
            import_session(spec, &s, &name, &rgb_cal, &depth_cal, &tmp, progress)?;
        std::fs::rename(&tmp, &path)
            .map_err(|e| format!("cannot rename into {}: {e}", path.display()))?;
        out.push((path, frames, unpaired));
    }
    Ok(out)
}

fn import_session(
    spec: &FolderSpec,
    s: &FolderSession,
    name: &str,
    rgb_cal: &Calibration,
    depth_cal: &Calibration,
    path: &Path,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<(u64, u64), String> {
    let e = |x: mcap::McapError| format!("{}: {x}", path.display());
    let file = File::create(path).map_err(|x| format!("cannot create {}: {x}", path.display()))?;
    let mut w = Ros2Writer::new(BufWriter::new(file), Ros2WriterOptions::default()).map_err(e)?;
    let mut meta = BTreeMap::new();
    meta.insert("name".to_string(), name.to_string());
    w.write_metadata("session", meta).map_err(e)?;
    let tf = w
        .add_ros_channel("/tf_static", MsgType::TfMessage)
        .map_err(e)?;
    let ri = w
        .add_ros_channel("/kinect2/hd/camera_info", MsgType::CameraInfo)
        .map_err(e)?;
    let di = w
        .add_ros_channel("/kinect2/sd/camera_info", MsgType::CameraInfo)
        .map_err(e)?;
    let rc = w
        .add_ros_channel("/kinect2/hd/image_color", MsgType::Image)
        .map_err(e)?;
    let dc = w
        .add_ros_channel("/kinect2/sd/image_depth", MsgType::Image)
        .map_err(e)?;
    let end = w.endianness();
    let t0_ns: i64 = 1_000_000_000;
    let t0 = Time::from_ns(t0_ns);
    let tfm = TfMessage {
        transforms: vec![TransformStamped::translation(
            t0,
            "arm_base",
            "kinect2_rgb_optical_frame",
            spec.arm_translation_m,
        )],
    };
    let t0u = t0_ns as u64;
    w.write(tf, t0u, t0u, &tfm.encode(end)).map_err(e)?;
    // A calibration without an image size gets the size of the session's first pair.
    let (mut rgb_cal, mut depth_cal) = (*rgb_cal, *depth_cal);
    if let Some((rgb, depth)) = s
        .frames
        .values()
        .find_map(|(r, d)| r.as_ref().zip(d.as_ref()))
    {
        if rgb_cal.width == 0 || rgb_cal.height == 0 {
            let c = read_bmp(rgb)?;
            (rgb_cal.width, rgb_cal.height) = (c.width, c.height);
        }
        if depth_cal.width == 0 || depth_cal.height == 0 {
            let d = read_depth_png(depth)?;
            (depth_cal.width, depth_cal.height) = (d.width, d.height);
        }
    }
    w.write(
        ri,
        t0u,
        t0u,
        &camera_info(t0, "kinect2_rgb_optical_frame", &rgb_cal).encode(end),
    )
    .map_err(e)?;
    w.write(
        di,
        t0u,
        t0u,
        &camera_info(t0, "kinect2_ir_optical_frame", &depth_cal).encode(end),
    )
    .map_err(e)?;
    let (mut frames, mut unpaired) = (0u64, 0u64);
    for (&k, (rgb, depth)) in &s.frames {
        let stamp_ns = t0_ns + 1_000_000 + (k as f64 * spec.frame_period_ms * 1e6) as i64;
        let stamp = Time::from_ns(stamp_ns);
        let su = stamp_ns as u64;
        let (Some(rgb), Some(depth)) = (rgb, depth) else {
            unpaired += 1;
            continue;
        };
        let c = read_bmp(rgb)?;
        let bgr: Vec<u8> = c
            .data
            .chunks_exact(3)
            .flat_map(|p| [p[2], p[1], p[0]])
            .collect();
        let cm = Image {
            header: Header {
                stamp,
                frame_id: "kinect2_rgb_optical_frame".into(),
            },
            height: c.height,
            width: c.width,
            encoding: "bgr8".into(),
            is_bigendian: 0,
            step: c.width * 3,
            data: &bgr,
        };
        w.write(rc, su, su, &cm.encode(end)).map_err(e)?;
        let d = read_depth_png(depth)?;
        let mm: Vec<u8> =
            d.m.iter()
                .flat_map(|&m| ((m * 1000.0).round().clamp(0.0, 65535.0) as u16).to_le_bytes())
                .collect();
        let dm = Image {
            header: Header {
                stamp,
                frame_id: "kinect2_ir_optical_frame".into(),
            },
            height: d.height,
            width: d.width,
            encoding: "16UC1".into(),
            is_bigendian: 0,
            step: d.width * 2,
            data: &mm,
        };
        w.write(dc, su, su, &dm.encode(end)).map_err(e)?;
        frames += 1;
        progress(1);
    }
    let out = w.finish().map_err(e)?;
    out.into_inner()
        .map_err(|x| format!("cannot flush {}: {}", path.display(), x.error()))?
        .sync_all()
        .map_err(|x| format!("cannot flush {}: {x}", path.display()))?;
    Ok((frames, unpaired))
}
