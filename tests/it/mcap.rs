//! The MCAP source: encodings, bags from other writers, pairing, and damaged files.

use std::path::Path;

use reachflow::io::frame::{self, Needs};
use reachflow::io::mcap_reader::{self, ReadError, ReadOptions, SessionIndex};
use reachflow::io::mcap_scan::Mode;
use reachflow::sim::{DepthEncoding, RgbEncoding, SessionSpec, pattern};
use reachflow::stages::mcap::Topics;

use crate::common::{cli, pipeline, small_spec, tmp, write_bag};

fn opts(mode: Mode) -> ReadOptions {
    ReadOptions {
        topics: Topics::default(),
        mode,
        sync_tolerance_ms: 20.0,
    }
}

/// Decode every frame of a session (pass 2) and check the images against the scene.
fn check_frames(idx: &SessionIndex, spec: &SessionSpec, exact_rgb: bool) {
    let mut seen = Vec::new();
    mcap_reader::stream_frames(idx, Mode::Fail, &mut |raw| {
        let f = frame::decode(
            "s".into(),
            &raw,
            Needs {
                rgb: true,
                depth: true,
                gt: true,
            },
        )
        .map_err(|e| e.to_string())?;
        let (rgb, mm) = pattern::render(spec.seed, raw.frame, spec.rgb_size, spec.depth_size);
        let c = f.rgb.as_ref().ok_or("no rgb")?;
        let d = f.depth.as_ref().ok_or("no depth")?;
        assert_eq!((c.width, c.height), spec.rgb_size);
        assert_eq!((d.width, d.height), spec.depth_size);
        if exact_rgb {
            assert_eq!(c.data, rgb.data, "frame {}: colour differs", raw.frame);
        } else {
            let err: f64 = c
                .data
                .iter()
                .zip(&rgb.data)
                .map(|(a, b)| (*a as f64 - *b as f64).abs())
                .sum::<f64>()
                / c.data.len() as f64;
            assert!(err < 16.0, "frame {}: JPEG colour error {err}", raw.frame);
        }
        for (got, want) in d.m.iter().zip(&mm) {
            assert!(
                (got - *want as f32 / 1000.0).abs() < 1e-6,
                "depth {got} vs {want} mm"
            );
        }
        seen.push(raw.frame);
        Ok(())
    })
    .expect("stream frames");
    seen.sort_unstable();
    assert_eq!(seen, (0..idx.frames.len() as u32).collect::<Vec<_>>());
}

#[test]
fn every_colour_and_depth_encoding_reads_back_exactly() {
    let dir = tmp();
    for (k, rgb) in [
        RgbEncoding::Jpeg,
        RgbEncoding::Png,
        RgbEncoding::RawBgr8,
        RgbEncoding::RawRgb8,
    ]
    .into_iter()
    .enumerate()
    {
        for (j, depth) in [
            DepthEncoding::Mm16,
            DepthEncoding::M32,
            DepthEncoding::Png16,
        ]
        .into_iter()
        .enumerate()
        {
            let mut spec = small_spec(&format!("enc{k}{j}"), 3);
            spec.rgb_encoding = rgb;
            spec.depth_encoding = depth;
            if rgb == RgbEncoding::RawBgr8 || rgb == RgbEncoding::RawRgb8 {
                spec.topics.0 = "/kinect2/hd/image_color".into();
            }
            if depth == DepthEncoding::Png16 {
                spec.topics.1 = "/kinect2/sd/image_depth/compressed".into();
            }
            let path = write_bag(dir.path(), &spec);
            let idx = mcap_reader::index_file(&path, &opts(Mode::Fail)).expect("index");
            assert_eq!(idx.frames.len(), 3, "{rgb:?}/{depth:?}");
            assert_eq!(idx.rgb[0].width, Some(64));
            assert_eq!(idx.rgb[0].height, Some(48));
            assert_eq!(idx.depth[0].width, Some(32));
            let rgb_enc = &idx.rgb[0].encoding;
            match rgb {
                RgbEncoding::Jpeg => assert!(rgb_enc.contains("jpeg")),
                RgbEncoding::Png => assert!(rgb_enc.contains("png")),
                RgbEncoding::RawBgr8 => assert_eq!(rgb_enc, "bgr8"),
                RgbEncoding::RawRgb8 => assert_eq!(rgb_enc, "rgb8"),
            }
            let depth_enc = &idx.depth[0].encoding;
            match depth {
                DepthEncoding::Mm16 => assert_eq!(depth_enc, "16UC1"),
                DepthEncoding::M32 => assert_eq!(depth_enc, "32FC1"),
                DepthEncoding::Png16 => assert_eq!(depth_enc, "16UC1; png compressed"),
            }
            check_frames(&idx, &spec, rgb != RgbEncoding::Jpeg);
            let info = idx.rgb_info.expect("rgb camera info");
            assert_eq!((info.fx, info.cx, info.cy), (1081.37, 959.5, 539.5));
            let tf = idx.tf.expect("tf_static");
            assert_eq!(tf.t, [0.76, 0.44, 0.485]);
            assert_eq!(tf.q, [0.0, 0.0, 0.0, 1.0]);
        }
    }
}

#[test]
fn bags_from_other_writers_read_the_same() {
    use reachflow::io::cdr::Endianness;
    let dir = tmp();
    let base = small_spec("base", 4);
    let reference =
        mcap_reader::index_file(&write_bag(dir.path(), &base), &opts(Mode::Fail)).unwrap();
    type Change = Box<dyn Fn(&mut SessionSpec)>;
    let variants: Vec<(&str, Change)> = vec![
        (
            "big_endian",
            Box::new(|s| s.writer.endianness = Endianness::Big),
        ),
        (
            "short_names",
            Box::new(|s| s.writer.short_schema_names = true),
        ),
        (
            "no_metadata",
            Box::new(|s| s.writer.channel_metadata = false),
        ),
        ("no_summary", Box::new(|s| s.writer.summary = false)),
        ("unchunked", Box::new(|s| s.writer.chunked = false)),
        (
            "lz4",
            Box::new(|s| s.writer.compression = Some(mcap::Compression::Lz4)),
        ),
        ("uncompressed", Box::new(|s| s.writer.compression = None)),
        (
            "small_chunks",
            Box::new(|s| {
                s.writer.chunk_size = Some(2048);
                s.writer.summary = false;
            }),
        ),
    ];
    for (name, change) in variants {
        let mut spec = base.clone();
        spec.name = name.into();
        change(&mut spec);
        let path = write_bag(dir.path(), &spec);
        let idx = mcap_reader::index_file(&path, &opts(Mode::Fail))
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(idx.session, name, "session from the metadata record");
        assert_eq!(idx.frames, reference.frames, "{name}: same pairing");
        let stamps: Vec<i64> = idx.rgb.iter().map(|m| m.stamp_ns).collect();
        let want: Vec<i64> = reference.rgb.iter().map(|m| m.stamp_ns).collect();
        assert_eq!(stamps, want, "{name}: same stamps");
        assert_eq!(idx.tf, reference.tf);
        check_frames(&idx, &spec, false);
    }
}

#[test]
fn pairing_tolerates_jitter_and_counts_a_missing_partner() {
    let dir = tmp();
    let mut spec = small_spec("jitter", 10);
    spec.depth_jitter_ms = 8.0;
    spec.drop_depth = vec![3, 7];
    spec.drop_rgb = vec![5];
    let idx = mcap_reader::index_file(&write_bag(dir.path(), &spec), &opts(Mode::Fail)).unwrap();
    assert_eq!(idx.rgb.len(), 9);
    assert_eq!(idx.depth.len(), 8);
    assert_eq!(
        idx.frames.len(),
        7,
        "10 frames minus 2 without depth minus 1 without colour"
    );
    for f in &idx.frames {
        assert!(f.dt_ms.abs() <= 8.0 + 1e-6, "dt {}", f.dt_ms);
    }
    let mut roles: Vec<&str> = idx.unpaired.iter().map(|u| u.role.name()).collect();
    roles.sort_unstable();
    assert_eq!(roles, vec!["depth", "rgb", "rgb"]);
    // Each unpaired message knows how far the nearest partner was (one period away, ~66 ms).
    for u in &idx.unpaired {
        let d = u.nearest_dt_ms.expect("a partner exists").abs();
        assert!(d > 20.0 && d < 80.0, "nearest {d}");
    }

    // Jitter beyond the tolerance leaves messages unpaired instead of mis-pairing them.
    let mut spec = small_spec("wide", 20);
    spec.depth_jitter_ms = 30.0;
    let idx = mcap_reader::index_file(&write_bag(dir.path(), &spec), &opts(Mode::Fail)).unwrap();
    assert!(
        idx.frames.len() < 20 && !idx.frames.is_empty(),
        "{} paired",
        idx.frames.len()
    );
    assert_eq!(idx.frames.len() * 2 + idx.unpaired.len(), 40);
    for f in &idx.frames {
        assert!(f.dt_ms.abs() <= 20.0);
    }
}

/// A bag with many small chunks, so damage hits one chunk and spares the others.
fn chunky_bag(dir: &Path, name: &str, frames: u32) -> (std::path::PathBuf, SessionSpec) {
    let mut spec = small_spec(name, frames);
    spec.rgb_encoding = RgbEncoding::RawBgr8;
    spec.topics.0 = "/kinect2/hd/image_color".into();
    spec.writer.chunk_size = Some(4096);
    (write_bag(dir, &spec), spec)
}

fn flip(path: &Path, at: usize) {
    let mut b = std::fs::read(path).unwrap();
    b[at] ^= 0x5A;
    std::fs::write(path, b).unwrap();
}

fn truncate(path: &Path, len: usize) {
    let b = std::fs::read(path).unwrap();
    std::fs::write(path, &b[..len]).unwrap();
}

#[test]
fn truncated_file_fails_with_offset_or_recovers_the_intact_part() {
    let dir = tmp();
    let (path, _) = chunky_bag(dir.path(), "cut", 12);
    let full = std::fs::metadata(&path).unwrap().len() as usize;
    truncate(&path, full * 6 / 10);
    match mcap_reader::index_file(&path, &opts(Mode::Fail)) {
        Err(ReadError::Corrupt { offset, what, .. }) => {
            assert!(
                offset > 0 && (offset as usize) <= full * 6 / 10,
                "offset {offset}"
            );
            assert!(what.contains("truncated"), "{what}");
        }
        other => panic!("expected a corrupt error, got {other:?}"),
    }
    let idx = mcap_reader::index_file(&path, &opts(Mode::Recover)).expect("recover");
    assert!(
        idx.frames.len() >= 4 && idx.frames.len() < 12,
        "{} frames kept",
        idx.frames.len()
    );
    assert!(idx.report.lost_bytes() > 0);
    // The kept frames decode.
    let mut n = 0;
    mcap_reader::stream_frames(&idx, Mode::Recover, &mut |raw| {
        frame::decode(
            "s".into(),
            &raw,
            Needs {
                rgb: true,
                depth: true,
                gt: true,
            },
        )
        .map_err(|e| e.to_string())?;
        n += 1;
        Ok(())
    })
    .unwrap();
    assert_eq!(n, idx.frames.len());
}

#[test]
fn bit_flip_in_a_chunk_is_caught_by_its_crc() {
    let dir = tmp();
    let (path, _) = chunky_bag(dir.path(), "flip", 12);
    let full = std::fs::metadata(&path).unwrap().len() as usize;
    let intact = mcap_reader::index_file(&path, &opts(Mode::Fail)).unwrap();
    flip(&path, full / 2);
    let err =
        mcap_reader::index_file(&path, &opts(Mode::Fail)).expect_err("damage must be noticed");
    let msg = err.to_string();
    assert!(
        msg.contains("corrupt at byte") && msg.contains("flip.mcap"),
        "{msg}"
    );
    let idx = mcap_reader::index_file(&path, &opts(Mode::Recover)).expect("recover");
    assert!(idx.report.lost_chunks >= 1, "{:?}", idx.report);
    assert!(!idx.frames.is_empty() && idx.frames.len() < intact.frames.len());
}

#[test]
fn damaged_bytes_anywhere_never_panic() {
    let dir = tmp();
    let mut spec = small_spec("fuzz", 3);
    spec.writer.chunk_size = Some(3000);
    let chunked = write_bag(dir.path(), &spec);
    spec.name = "fuzz_flat".into();
    spec.writer.chunked = false;
    let flat = write_bag(dir.path(), &spec);
    for src in [chunked, flat] {
        let good = std::fs::read(&src).unwrap();
        let target = dir.path().join("mutant.mcap");
        let mut x = 0x2545_F491_4F6C_DD1Du64;
        for round in 0..150 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let mut b = good.clone();
            if round % 3 == 0 {
                b.truncate((x as usize) % b.len());
            } else {
                for k in 0..(1 + round % 4) {
                    let at = (x as usize).wrapping_add(k * 7919) % b.len();
                    b[at] = b[at].wrapping_add(1 + (x >> 32) as u8 % 255);
                }
            }
            std::fs::write(&target, &b).unwrap();
            for mode in [Mode::Fail, Mode::Recover] {
                if let Ok(idx) = mcap_reader::index_file(&target, &opts(mode)) {
                    let _ = mcap_reader::stream_frames(&idx, mode, &mut |raw| {
                        let _ = frame::decode(
                            "s".into(),
                            &raw,
                            Needs {
                                rgb: true,
                                depth: true,
                                gt: true,
                            },
                        );
                        Ok(())
                    });
                }
            }
        }
    }
}

#[test]
fn run_fails_on_a_corrupt_bag_without_partial_tables_and_recovers_with_exit_3() {
    let dir = tmp();
    let bags = dir.path().join("bags");
    std::fs::create_dir_all(&bags).unwrap();
    let (path, _) = chunky_bag(&bags, "damaged", 12);
    write_bag(&bags, &small_spec("healthy", 5));
    let full = std::fs::metadata(&path).unwrap().len() as usize;
    flip(&path, full / 2);

    let p = pipeline(
        dir.path(),
        "",
        "stages:\n  - id: quality\n    kind: frame_quality\n    inputs: [frames]\n",
    );
    let out = cli(
        dir.path(),
        &["run", p.to_str().unwrap(), "--progress", "quiet"],
    );
    assert_eq!(out.code, 1, "{out:?}");
    assert!(
        out.stderr.contains("damaged.mcap") && out.stderr.contains("corrupt at byte"),
        "{}",
        out.stderr
    );
    let run = dir.path().join("run");
    for t in ["frames", "frames_sessions", "frames_unpaired", "quality"] {
        assert!(!run.join(t).exists(), "no partial table {t}");
    }
    let leftovers: Vec<_> = std::fs::read_dir(&run)
        .unwrap()
        .flatten()
        .map(|e| e.file_name())
        .collect();
    assert!(leftovers.iter().all(|n| n != ".tmp"), "{leftovers:?}");

    let p = pipeline(
        dir.path(),
        "    on_corrupt: recover\n",
        "stages:\n  - id: quality\n    kind: frame_quality\n    inputs: [frames]\n",
    );
    let out = cli(
        dir.path(),
        &["run", p.to_str().unwrap(), "--progress", "quiet"],
    );
    assert_eq!(out.code, 3, "{out:?}");
    assert!(
        out.stderr.contains("lost input") && out.stderr.contains("damaged.mcap"),
        "{}",
        out.stderr
    );
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("manifest.json")).unwrap()).unwrap();
    let lost = &manifest["stages"]["frames"]["lost"];
    assert!(
        lost["bytes"].as_u64().unwrap() > 0 && lost["chunks"].as_u64().unwrap() >= 1,
        "{lost}"
    );
    let sessions = crate::common::sql_csv(
        &run,
        "SELECT session, frames, lost_chunks FROM frames_sessions ORDER BY session",
    );
    let lines: Vec<&str> = sessions.lines().collect();
    assert_eq!(lines[0], "session,frames,lost_chunks");
    assert!(
        lines[1].starts_with("damaged,") && !lines[1].ends_with(",0"),
        "{sessions}"
    );
    assert_eq!(lines[2], "healthy,5,0");
    // A cached re-run still reports the loss.
    let again = cli(
        dir.path(),
        &["run", p.to_str().unwrap(), "--progress", "quiet"],
    );
    assert_eq!(again.code, 3);
    assert!(again.stdout.contains("skipped"));

    // inspect says what is wrong and where.
    let out = cli(dir.path(), &["inspect", path.to_str().unwrap()]);
    assert_eq!(out.code, 3, "{out:?}");
    assert!(
        out.stdout.contains("damage:")
            && out.stdout.contains("chunk(s) unreadable")
            && out.stdout.contains("  byte "),
        "{}",
        out.stdout
    );
}

#[test]
fn inspect_lists_topics_counts_schemas_and_time_range() {
    let dir = tmp();
    let path = write_bag(dir.path(), &small_spec("look", 4));
    let out = cli(dir.path(), &["inspect", path.to_str().unwrap()]);
    assert_eq!(out.code, 0, "{out:?}");
    for want in [
        "session:  look",
        "messages: 11",
        "/kinect2/hd/image_color/compressed",
        "sensor_msgs/msg/CompressedImage",
        "/tf_static",
        "tf2_msgs/msg/TFMessage",
        "damage:   none",
    ] {
        assert!(
            out.stdout.contains(want),
            "missing {want:?} in\n{}",
            out.stdout
        );
    }
    let not_mcap = dir.path().join("notes.mcap");
    std::fs::write(&not_mcap, "hello").unwrap();
    let out = cli(dir.path(), &["inspect", not_mcap.to_str().unwrap()]);
    assert_eq!(out.code, 1);
    assert!(out.stderr.contains("not an MCAP file"), "{}", out.stderr);
}

#[test]
fn wrong_schema_on_a_role_topic_is_a_clear_error() {
    let dir = tmp();
    let mut spec = small_spec("mixup", 2);
    // Depth written where colour is expected, under the colour topic name: types still fit,
    // so instead swap the calibration topic to carry an image.
    spec.topics.0 = "/kinect2/hd/camera_info".into();
    let path = write_bag(dir.path(), &spec);
    let err = mcap_reader::index_file(&path, &opts(Mode::Fail)).expect_err("schema mismatch");
    let msg = err.to_string();
    assert!(
        msg.contains("/kinect2/hd/camera_info") && msg.contains("CameraInfo"),
        "{msg}"
    );
}

#[test]
fn a_missing_depth_topic_names_what_the_file_has() {
    let dir = tmp();
    let bags = dir.path().join("bags");
    std::fs::create_dir_all(&bags).unwrap();
    write_bag(&bags, &small_spec("only", 2));
    let p = pipeline(
        dir.path(),
        "    topics:\n      depth: [/camera/depth]\n",
        "",
    );
    let out = cli(
        dir.path(),
        &["run", p.to_str().unwrap(), "--progress", "quiet"],
    );
    assert_eq!(out.code, 1, "{out:?}");
    assert!(
        out.stderr.contains("no depth messages on /camera/depth")
            && out.stderr.contains("/kinect2/sd/image_depth"),
        "{}",
        out.stderr
    );
}

/// A bag (messages outside chunks, so nothing checks their bytes) whose colour message of
/// frame `bad` is not a JPEG any more: its start-of-image marker is overwritten.
fn bag_with_a_broken_jpeg(dir: &Path, frames: u32, bad: usize) -> std::path::PathBuf {
    let mut spec = small_spec("broken", frames);
    spec.writer.chunked = false;
    let path = write_bag(dir, &spec);
    let mut bytes = std::fs::read(&path).unwrap();
    let starts: Vec<usize> = bytes
        .windows(3)
        .enumerate()
        .filter(|(_, w)| *w == [0xFF, 0xD8, 0xFF])
        .map(|(i, _)| i)
        .collect();
    assert_eq!(starts.len(), frames as usize, "one JPEG per frame");
    bytes[starts[bad]..starts[bad] + 3].copy_from_slice(b"bad");
    std::fs::write(&path, bytes).unwrap();
    path
}

#[test]
fn a_frame_that_does_not_decode_stops_the_run_or_is_skipped_with_recover() {
    // 40 frames: the broken one (30) is several partitions into the pass, so the stages have
    // written rows before it and the reading thread has read beyond it.
    let dir = tmp();
    let bags = dir.path().join("bags");
    std::fs::create_dir_all(&bags).unwrap();
    bag_with_a_broken_jpeg(&bags, 40, 30);
    let stages = "stages:\n  - id: quality\n    kind: frame_quality\n    inputs: [frames]\n    color_stats: true\n";
    let p = pipeline(dir.path(), "", stages);
    let out = cli(
        dir.path(),
        &["run", p.to_str().unwrap(), "--progress", "quiet"],
    );
    assert_eq!(out.code, 1, "{out:?}");
    assert!(
        out.stderr.contains("broken.mcap")
            && out.stderr.contains("JPEG")
            && out.stderr.contains("on_corrupt: recover"),
        "{}",
        out.stderr
    );
    assert!(!dir.path().join("run/quality").exists(), "no partial table");

    let p = pipeline(dir.path(), "    on_corrupt: recover\n", stages);
    let out = cli(
        dir.path(),
        &["run", p.to_str().unwrap(), "--progress", "quiet"],
    );
    assert_eq!(out.code, 3, "{out:?}");
    assert!(out.stderr.contains("lost input"), "{}", out.stderr);
    let rows = crate::common::sql_csv(
        &dir.path().join("run"),
        "SELECT count(*) AS n, sum(CASE WHEN frame = 30 THEN 1 ELSE 0 END) AS bad FROM quality",
    );
    assert_eq!(rows.lines().nth(1), Some("39,0"), "{rows}");
}

/// A walk of a whole file ([`reachflow::io::mcap_scan::walk`] or its parallel twin).
type Walk = fn(
    &[u8],
    Mode,
    &mut dyn FnMut(reachflow::io::mcap_scan::Event<'_>) -> Result<(), String>,
)
    -> Result<reachflow::io::mcap_scan::WalkReport, reachflow::io::mcap_scan::WalkError>;

/// Everything a walk hands out and reports, to compare two walks of one file.
fn walk_record(buf: &[u8], mode: Mode, walk: Walk) -> (Vec<String>, String) {
    use reachflow::io::mcap_scan::Event;
    let mut seen = Vec::new();
    let mut visit = |ev: Event<'_>| -> Result<(), String> {
        seen.push(match ev {
            Event::Message(m) => format!(
                "{} {} {} {} {} {}",
                m.ordinal,
                m.offset,
                m.channel.topic,
                m.log_time,
                m.data.len(),
                blake3::hash(m.data)
            ),
            Event::Metadata {
                name,
                entries,
                offset,
            } => format!("{offset} {name} {entries:?}"),
        });
        Ok(())
    };
    let outcome = format!("{:?}", walk(buf, mode, &mut visit));
    (seen, outcome)
}

#[test]
fn the_parallel_walk_hands_out_and_reports_what_the_plain_walk_does() {
    use reachflow::io::mcap_scan::{walk, walk_parallel};
    let dir = tmp();
    let (path, _) = chunky_bag(dir.path(), "ahead", 10);
    let good = std::fs::read(&path).unwrap();
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    for round in 0..40 {
        let mut b = good.clone();
        if round > 0 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            if round % 4 == 0 {
                b.truncate((x as usize) % b.len());
            } else {
                let at = (x as usize) % b.len();
                b[at] = b[at].wrapping_add(1 + (x >> 40) as u8 % 255);
            }
        }
        for mode in [Mode::Fail, Mode::Recover] {
            let plain = walk_record(&b, mode, walk);
            let ahead = walk_record(&b, mode, walk_parallel);
            assert_eq!(plain, ahead, "round {round}, {mode:?}");
            if round == 0 {
                assert!(
                    plain.0.len() >= 20 && plain.1.starts_with("Ok"),
                    "{plain:?}"
                );
            }
        }
    }
}

#[test]
fn an_uncalibrated_camera_info_is_passed_over_not_taken_as_damage() {
    let dir = tmp();
    let mut spec = small_spec("calib", 3);
    spec.writer.chunked = false;
    let path = write_bag(dir.path(), &spec);
    // The colour CameraInfo's fx (K[0] and P[0]) set to 0: messages outside chunks, no CRC.
    let mut bytes = std::fs::read(&path).unwrap();
    let fx = reachflow::sim::RGB_K[0].to_le_bytes();
    let at: Vec<usize> = bytes
        .windows(8)
        .enumerate()
        .filter(|(_, w)| *w == fx)
        .map(|(i, _)| i)
        .collect();
    assert!(!at.is_empty());
    for i in at {
        bytes[i..i + 8].copy_from_slice(&0f64.to_le_bytes());
    }
    std::fs::write(&path, &bytes).unwrap();
    // No damage (drivers publish K all zero for an uncalibrated camera): passed over.
    let idx = mcap_reader::index_file(&path, &opts(Mode::Fail)).unwrap();
    assert_eq!(idx.frames.len(), 3);
    assert!(idx.rgb_info.is_none() && idx.depth_info.is_some());
    assert!(idx.report.damage.is_empty());
}

/// The top-level records of an MCAP file: (offset, opcode, body length), up to the footer.
fn top_records(bytes: &[u8]) -> Vec<(usize, u8, usize)> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 9 <= bytes.len() {
        let op = bytes[pos];
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        out.push((pos, op, len));
        if op == 0x02 {
            break;
        }
        pos += 9 + len;
    }
    out
}

#[test]
fn a_chunk_cut_by_one_byte_counts_as_one_unreadable_chunk() {
    let dir = tmp();
    let (path, spec) = chunky_bag(dir.path(), "cut", 12);
    let bytes = std::fs::read(&path).unwrap();
    let (at, _, len) = *top_records(&bytes)
        .iter()
        .rfind(|r| r.1 == 0x06)
        .expect("a chunk");
    truncate(&path, at + 9 + len - 1);

    let idx = mcap_reader::index_file(&path, &opts(Mode::Recover)).expect("recover");
    assert_eq!(idx.report.lost_chunks, 1, "{:?}", idx.report);
    assert_eq!(idx.frames.len(), 11, "the last frame was in the cut chunk");
    assert_eq!(idx.report.damage.len(), 1, "{:?}", idx.report.damage);
    let place = &idx.report.damage[0];
    assert_eq!(place.offset, at as u64);
    // The place says which messages went with the chunk: those logged in the span its header
    // gives, which holds the last frame.
    let last = spec.start_ns + 1_000_000 + (11.0 * spec.period_ms * 1e6) as i64;
    let secs = format!("{}.", last / 1_000_000_000);
    assert!(
        place.what.contains("truncated")
            && place.what.contains("logged")
            && place.what.contains(&secs),
        "{}",
        place.what
    );

    let out = cli(dir.path(), &["inspect", path.to_str().unwrap()]);
    assert_eq!(out.code, 3, "{out:?}");
    assert!(
        out.stdout.contains("1 chunk(s) unreadable"),
        "{}",
        out.stdout
    );
}

/// Overwrite with 0xFFFFFFFF the length of CDR strings `value` (with its NUL) in `bytes`,
/// so that the message holding it no longer decodes; `which` picks the occurrences (in file
/// order) to break. Returns how many occurrences there are.
fn break_cdr_string(bytes: &mut [u8], value: &str, which: &[usize]) -> usize {
    let mut s = ((value.len() + 1) as u32).to_le_bytes().to_vec();
    s.extend(value.as_bytes());
    s.push(0);
    let at: Vec<usize> = bytes
        .windows(s.len())
        .enumerate()
        .filter(|(_, w)| *w == s)
        .map(|(i, _)| i)
        .collect();
    for &k in which {
        bytes[at[k]..at[k] + 4].copy_from_slice(&[0xFF; 4]);
    }
    at.len()
}

#[test]
fn images_whose_cdr_does_not_decode_count_the_frames_they_cost() {
    let dir = tmp();
    let bags = dir.path().join("bags");
    std::fs::create_dir_all(&bags).unwrap();
    let mut spec = small_spec("garbled", 6);
    spec.rgb_encoding = RgbEncoding::RawBgr8;
    spec.topics.0 = "/kinect2/hd/image_color".into();
    spec.writer.chunked = false; // messages outside chunks: no CRC notices the change
    let path = write_bag(&bags, &spec);
    let mut bytes = std::fs::read(&path).unwrap();
    // Frame 1 loses its colour image, frame 3 both of its images: two frames, three messages.
    assert_eq!(break_cdr_string(&mut bytes, "bgr8", &[1, 3]), 6);
    assert_eq!(break_cdr_string(&mut bytes, "16UC1", &[3]), 6);
    std::fs::write(&path, &bytes).unwrap();

    let idx = mcap_reader::index_file(&path, &opts(Mode::Recover)).expect("recover");
    assert_eq!(idx.frames.len(), 4);
    assert_eq!(idx.lost_messages, 3);
    assert_eq!(idx.lost_frames, 2);

    let p = pipeline(dir.path(), "    on_corrupt: recover\n", "");
    let out = cli(
        dir.path(),
        &["run", p.to_str().unwrap(), "--progress", "quiet"],
    );
    assert_eq!(out.code, 3, "{out:?}");
    assert!(
        out.stderr.contains("3 messages, 2 frames"),
        "{}",
        out.stderr
    );
    let manifest: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("run/manifest.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(manifest["stages"]["frames"]["lost"]["frames"], 2);
}

#[test]
fn a_message_record_that_does_not_parse_inside_a_chunk_counts_as_one_record_not_bytes() {
    let dir = tmp();
    let bags = dir.path().join("bags");
    std::fs::create_dir_all(&bags).unwrap();
    let mut spec = small_spec("inner", 4);
    spec.writer.compression = None; // the chunk's records are the file's bytes
    let path = write_bag(&bags, &spec);
    let mut bytes = std::fs::read(&path).unwrap();
    // The first chunk's first message record, cut to 10 bytes (too short for a message
    // header); what it held stays behind as a user-defined record, which readers skip, so the
    // chunk's framing holds. The chunk's CRC is cleared (0: none), as if written without one.
    let (chunk, _, _) = *top_records(&bytes).iter().find(|r| r.1 == 0x06).unwrap();
    let body = chunk + 9;
    bytes[body + 24..body + 28].copy_from_slice(&[0; 4]);
    let records = body + 32 + 8; // times, sizes, CRC, "" compression, records' length
    let mut pos = records;
    while bytes[pos] != 0x05 {
        pos += 9 + u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
    }
    let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap());
    bytes[pos + 1..pos + 9].copy_from_slice(&10u64.to_le_bytes());
    bytes[pos + 19] = 0x80;
    bytes[pos + 20..pos + 28].copy_from_slice(&(len - 19).to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();

    let idx = mcap_reader::index_file(&path, &opts(Mode::Recover)).expect("recover");
    assert_eq!(idx.report.damage.len(), 1, "{:?}", idx.report.damage);
    let place = &idx.report.damage[0];
    assert_eq!(
        (place.offset, place.records, place.bytes),
        (chunk as u64, 1, 0)
    );
    assert_eq!(idx.lost().2, 1, "one message lost");

    let out = cli(dir.path(), &["inspect", path.to_str().unwrap()]);
    assert_eq!(out.code, 3, "{out:?}");
    assert!(
        out.stdout
            .contains("0 bytes, 1 record(s), 0 chunk(s) unreadable")
            && out.stdout.contains("does not parse")
            && out.stdout.contains("(1 record lost)"),
        "{}",
        out.stdout
    );
    let p = pipeline(dir.path(), "    on_corrupt: recover\n", "");
    let out = cli(
        dir.path(),
        &["run", p.to_str().unwrap(), "--progress", "quiet"],
    );
    assert_eq!(out.code, 3, "{out:?}");
    assert!(
        out.stderr
            .contains("lost input: 0 bytes, 0 chunks, 1 messages")
            && out.stderr.contains("(1 record)"),
        "{}",
        out.stderr
    );
}

#[test]
fn a_damaged_session_metadata_record_names_the_session_after_its_file_visibly() {
    let dir = tmp();
    let bags = dir.path().join("bags");
    std::fs::create_dir_all(&bags).unwrap();
    let made = write_bag(dir.path(), &small_spec("orchard_a", 2));
    let path = bags.join("recorded.mcap");
    std::fs::copy(&made, &path).unwrap();
    let good = std::fs::read(&path).unwrap();
    let intact = mcap_reader::index_file(&path, &opts(Mode::Fail)).unwrap();
    assert_eq!(intact.session, "orchard_a", "named by its metadata record");
    let (meta, _, _) = *top_records(&good).iter().find(|r| r.1 == 0x0C).unwrap();
    let body = meta + 9;
    assert_eq!(&good[body + 4..body + 11], b"session");
    let key = body + good[body..].windows(4).position(|w| w == b"name").unwrap();

    // The record's name length runs past it (it does not parse), or its `name` key has a
    // flipped bit (it parses, and names nothing).
    let mut cut = good.clone();
    cut[body..body + 4].copy_from_slice(&1000u32.to_le_bytes());
    let mut flipped = good.clone();
    flipped[key + 1] ^= 0x01;
    let warning = format!("byte {meta}: the session is named `recorded` after its file");
    for (how, bytes) in [("does not parse", cut), ("flipped key", flipped)] {
        std::fs::write(&path, &bytes).unwrap();
        let err = mcap_reader::index_file(&path, &opts(Mode::Fail)).expect_err(how);
        let msg = err.to_string();
        assert!(
            msg.contains("recorded.mcap") && msg.contains(&format!("corrupt at byte {meta}")),
            "{how}: {msg}"
        );
        let idx = mcap_reader::index_file(&path, &opts(Mode::Recover)).expect(how);
        assert_eq!(idx.session, "recorded", "{how}");

        let out = cli(dir.path(), &["inspect", path.to_str().unwrap()]);
        assert_eq!(out.code, 3, "{how}: {out:?}");
        assert!(
            out.stdout
                .contains("session:  recorded (from the file name)")
                && out.stdout.contains(&warning),
            "{how}: {}",
            out.stdout
        );
        let p = pipeline(dir.path(), "    on_corrupt: recover\n", "");
        let out = cli(
            dir.path(),
            &["run", p.to_str().unwrap(), "--progress", "quiet"],
        );
        assert_eq!(out.code, 3, "{how}: {out:?}");
        assert!(
            out.stderr.contains("recorded.mcap: ") && out.stderr.contains(&warning),
            "{how}: {}",
            out.stderr
        );
    }
}
