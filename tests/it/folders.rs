//! Kinect image folders: the layout the simulator writes, `reachflow import`, the `folders`
//! source, and calibration files in both formats.

use reachflow::io::folders::{self, FolderSpec};
use reachflow::io::mcap_reader::{self, ReadOptions};
use reachflow::io::mcap_scan::Mode;
use reachflow::sim::{self, pattern};
use reachflow::stages::mcap::Topics;

use crate::common::{cli, small_spec, sql_csv, tmp};

fn spec_for(dir: &std::path::Path) -> FolderSpec {
    FolderSpec {
        rgb: format!("{}/{}", dir.display(), sim::FOLDER_RGB_PATTERN),
        depth: format!("{}/{}", dir.display(), sim::FOLDER_DEPTH_PATTERN),
        rgb_calibration: dir.join("calibration/rgb.yaml"),
        depth_calibration: dir.join("calibration/depth.yaml"),
        frame_period_ms: 100.0,
        arm_translation_m: sim::ARM_T,
    }
}

#[test]
fn folders_import_losslessly_and_pair_by_frame_number() {
    let dir = tmp();
    let base = small_spec("base", 0);
    let sessions = sim::write_folders(dir.path(), &base, &[3, 2], 4, &|_| {}).unwrap();
    assert_eq!(sessions.len(), 2);
    assert!(sessions[0].join("rgb_000000.bmp").is_file());
    assert!(sessions[0].join("depth_000002.png").is_file());
    // A depth file gone: that frame is left out and counted.
    std::fs::remove_file(sessions[0].join("depth_000001.png")).unwrap();
    let out = dir.path().join("mcap");
    let done = folders::import(&spec_for(dir.path()), &out, &|_| {}).unwrap();
    assert_eq!(done.len(), 2);
    assert_eq!((done[0].1, done[0].2), (2, 1));
    assert_eq!((done[1].1, done[1].2), (2, 0));

    let opts = ReadOptions {
        topics: Topics::default(),
        mode: Mode::Fail,
        sync_tolerance_ms: 1.0,
    };
    let idx = mcap_reader::index_file(&done[0].0, &opts).unwrap();
    assert_eq!(idx.frames.len(), 2);
    assert_eq!(idx.rgb_info.unwrap().fx, sim::RGB_K[0]);
    assert_eq!(idx.depth_info.unwrap().cx, sim::DEPTH_K[2]);
    assert_eq!(idx.tf.unwrap().t, sim::ARM_T);
    // Frame 2 of the folder is frame 1 of the session: lossless colour and depth.
    let mut checked = 0;
    mcap_reader::stream_frames(&idx, Mode::Fail, &mut |raw| {
        let f = reachflow::io::frame::decode(
            "s".into(),
            &raw,
            reachflow::io::frame::Needs {
                rgb: true,
                depth: true,
                gt: false,
            },
        )
        .map_err(|e| e.to_string())?;
        let folder_frame = [0, 2][raw.frame as usize];
        let (rgb, mm) = pattern::render(4, folder_frame, base.rgb_size, base.depth_size);
        assert_eq!(f.rgb.unwrap().data, rgb.data);
        let got: Vec<u16> = f
            .depth
            .unwrap()
            .m
            .iter()
            .map(|v| (v * 1000.0).round() as u16)
            .collect();
        assert_eq!(got, mm);
        checked += 1;
        Ok(())
    })
    .unwrap();
    assert_eq!(checked, 2);
}

#[test]
fn import_command_and_folders_source() {
    let dir = tmp();
    let data = dir.path().join("kinect");
    sim::write_folders(&data, &small_spec("base", 0), &[4], 9, &|_| {}).unwrap();
    let s = spec_for(&data);
    let out = cli(
        dir.path(),
        &[
            "import",
            "--rgb",
            &s.rgb,
            "--depth",
            &s.depth,
            "--rgb-calibration",
            s.rgb_calibration.to_str().unwrap(),
            "--depth-calibration",
            s.depth_calibration.to_str().unwrap(),
            "--out",
            dir.path().join("bags").to_str().unwrap(),
        ],
    );
    assert_eq!(out.code, 0, "{out:?}");
    assert!(
        out.stdout.contains("2025-09-10_session-00.mcap: 4 frames"),
        "{}",
        out.stdout
    );

    let pipeline = format!(
        "name: folders\nrun_dir: {run}\nsources:\n  - id: frames\n    kind: folders\n    rgb: \"{rgb}\"\n    depth: \"{depth}\"\n    rgb_calibration: \"{rc}\"\n    depth_calibration: \"{dc}\"\n    frame_period_ms: 50\nstages:\n  - id: quality\n    kind: frame_quality\n    inputs: [frames]\n",
        run = dir.path().join("run").display(),
        rgb = s.rgb,
        depth = s.depth,
        rc = s.rgb_calibration.display(),
        dc = s.depth_calibration.display(),
    );
    let p = dir.path().join("folders.yaml");
    std::fs::write(&p, pipeline).unwrap();
    let out = cli(
        dir.path(),
        &["run", p.to_str().unwrap(), "--progress", "quiet"],
    );
    assert_eq!(out.code, 0, "{out:?}");
    let run = dir.path().join("run");
    assert_eq!(
        sql_csv(
            &run,
            "SELECT session, count(*) AS n, max(rgb_width) AS w, min(depth_encoding) AS enc FROM frames GROUP BY session"
        ),
        "session,n,w,enc\n2025-09-10_session-00,4,64,16UC1\n"
    );
    assert_eq!(
        sql_csv(
            &run,
            "SELECT count(*) AS n FROM quality WHERE depth_valid_frac > 0.5"
        ),
        "n\n4\n"
    );
    let again = cli(
        dir.path(),
        &["run", p.to_str().unwrap(), "--progress", "quiet"],
    );
    assert_eq!(again.code, 0);
    assert!(
        !again.stdout.contains(" ran in "),
        "unchanged folders are not re-imported: {}",
        again.stdout
    );
}

#[test]
fn calibration_reads_ros_and_opencv_files() {
    let dir = tmp();
    let ros = dir.path().join("ros.yaml");
    let c = folders::Calibration {
        width: 1920,
        height: 1080,
        k: [1081.37, 0.0, 959.5, 0.0, 1081.37, 539.5, 0.0, 0.0, 1.0],
        d: [0.1, -0.2, 0.0, 0.0, 0.05],
    };
    folders::write_calibration(&ros, "kinect2_rgb", &c).unwrap();
    assert_eq!(folders::read_calibration(&ros).unwrap(), c);
    let cv = dir.path().join("calib_color.yaml");
    std::fs::write(
        &cv,
        "%YAML:1.0\ncameraMatrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1.0590e+03, 0., 9.5e+02, 0.,\n       1.0590e+03, 5.3e+02, 0., 0., 1. ]\ndistortionCoefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ 0.05, -0.1, 0., 0., 0.02 ]\n",
    )
    .unwrap();
    let got = folders::read_calibration(&cv).unwrap();
    assert_eq!(got.k[0], 1059.0);
    assert_eq!(got.k[5], 530.0);
    assert_eq!(got.d[4], 0.02);
    assert_eq!(
        (got.width, got.height),
        (0, 0),
        "no size in the file: import takes the images' size"
    );
    let bad = dir.path().join("bad.yaml");
    std::fs::write(&bad, "image_width: 3\n").unwrap();
    let e = folders::read_calibration(&bad).unwrap_err();
    assert!(e.contains("bad.yaml") && e.contains("camera_matrix"), "{e}");
    // Calibration that cannot place a pixel is refused, naming the file and the value.
    let k = "camera_matrix:\n  data: [1081.37, 0, 959.5, 0, 1081.37, 539.5, 0, 0, 1]\n";
    for (text, says) in [
        (k.replace("[1081.37, 0,", "[0, 0,"), "focal lengths (fx 0"),
        (
            k.replace("959.5", ".nan"),
            "1 of the camera matrix's 9 entries",
        ),
        (format!("image_width: -1920\n{k}"), "`image_width` is -1920"),
        (format!("image_height: 0\n{k}"), "`image_height` is 0"),
    ] {
        std::fs::write(&bad, text).unwrap();
        let e = folders::read_calibration(&bad).unwrap_err();
        assert!(e.contains("bad.yaml") && e.contains(says), "{says}: {e}");
    }
}

#[test]
fn sessions_whose_names_clean_up_alike_are_refused_before_anything_is_written() {
    let dir = tmp();
    let sessions =
        sim::write_folders(dir.path(), &small_spec("base", 0), &[2, 1], 4, &|_| {}).unwrap();
    let parent = sessions[0].parent().unwrap();
    std::fs::rename(&sessions[0], parent.join("a b")).unwrap();
    std::fs::rename(&sessions[1], parent.join("a_b")).unwrap();
    let out = dir.path().join("mcap");
    let e = folders::import(&spec_for(dir.path()), &out, &|_| {}).unwrap_err();
    assert!(
        e.contains("`a b`") && e.contains("`a_b`") && e.contains("a_b.mcap"),
        "{e}"
    );
    assert!(!out.join("a_b.mcap").exists(), "nothing is written");
}

#[test]
fn a_calibration_without_a_size_gets_the_images_size() {
    let dir = tmp();
    let base = small_spec("base", 0);
    sim::write_folders(dir.path(), &base, &[2], 4, &|_| {}).unwrap();
    let s = spec_for(dir.path());
    for cal in [&s.rgb_calibration, &s.depth_calibration] {
        let text = std::fs::read_to_string(cal).unwrap();
        let kept: Vec<&str> = text
            .lines()
            .filter(|l| !l.starts_with("image_width") && !l.starts_with("image_height"))
            .collect();
        std::fs::write(cal, kept.join("\n")).unwrap();
    }
    let done = folders::import(&s, &dir.path().join("mcap"), &|_| {}).unwrap();
    let opts = ReadOptions {
        topics: Topics::default(),
        mode: Mode::Fail,
        sync_tolerance_ms: 1.0,
    };
    let idx = mcap_reader::index_file(&done[0].0, &opts).unwrap();
    let (rgb, depth) = (idx.rgb_info.unwrap(), idx.depth_info.unwrap());
    assert_eq!((rgb.width, rgb.height), base.rgb_size);
    assert_eq!((depth.width, depth.height), base.depth_size);
}

#[test]
fn patterns_with_an_unknown_or_repeated_capture_are_refused_by_name() {
    let dir = tmp();
    sim::write_folders(dir.path(), &small_spec("base", 0), &[2], 4, &|_| {}).unwrap();
    let out = dir.path().join("mcap");
    for (rgb, says) in [
        (
            "{session}/rgb_{x}.bmp",
            "has `{x}`: the captures are `{session}` and `{frame}` only",
        ),
        ("{session}/rgb_{frame}_{frame}.bmp", "has `{frame}` twice"),
    ] {
        let mut s = spec_for(dir.path());
        s.rgb = format!("{}/{rgb}", dir.path().display());
        let e = folders::import(&s, &out, &|_| {}).unwrap_err();
        assert!(e.contains(says), "{rgb}: {e}");
        assert!(
            !e.contains("regex") && !e.contains("duplicate capture"),
            "{e}"
        );
    }
    assert!(!out.exists(), "nothing is written");
}

#[test]
fn frame_numbers_that_collide_or_overflow_are_refused_not_dropped() {
    let dir = tmp();
    let sessions =
        sim::write_folders(dir.path(), &small_spec("base", 0), &[2], 4, &|_| {}).unwrap();
    let s0 = &sessions[0];
    let first = |prefix: &str| {
        std::fs::read_dir(s0)
            .unwrap()
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with(prefix))
            .min()
            .unwrap()
    };
    let out = dir.path().join("mcap");
    // `rgb_01.bmp` beside `rgb_1.bmp`: the same frame twice.
    let rgb = first("rgb_");
    let name = rgb.file_name().unwrap().to_string_lossy().into_owned();
    let twin = s0.join(name.replace("rgb_", "rgb_0"));
    std::fs::copy(&rgb, &twin).unwrap();
    let e = folders::import(&spec_for(dir.path()), &out, &|_| {}).unwrap_err();
    assert!(e.contains("are both frame") && e.contains(&name), "{e}");
    std::fs::remove_file(&twin).unwrap();
    // A number past u64, and one whose stamp would overflow.
    let huge = s0.join("rgb_99999999999999999999999.bmp");
    std::fs::copy(&rgb, &huge).unwrap();
    let e = folders::import(&spec_for(dir.path()), &out, &|_| {}).unwrap_err();
    assert!(
        e.contains("rgb_99999999999999999999999.bmp") && e.contains("too large"),
        "{e}"
    );
    std::fs::remove_file(&huge).unwrap();
    let depth = first("depth_");
    std::fs::copy(&rgb, s0.join("rgb_9000000000000.bmp")).unwrap();
    std::fs::copy(&depth, s0.join("depth_9000000000000.png")).unwrap();
    let e = folders::import(&spec_for(dir.path()), &out, &|_| {}).unwrap_err();
    assert!(
        e.contains("frame 9000000000000") && e.contains("2262"),
        "{e}"
    );
    assert!(!out.exists(), "nothing is written");
}

#[test]
fn an_import_that_pairs_no_frame_fails_instead_of_writing_empty_sessions() {
    let dir = tmp();
    sim::write_folders(dir.path(), &small_spec("base", 0), &[2], 4, &|_| {}).unwrap();
    // A typo in the depth pattern: the colour files match, no depth file does.
    let mut s = spec_for(dir.path());
    s.depth = format!("{}/{{session}}/dpth_{{frame}}.png", dir.path().display());
    let out = dir.path().join("mcap");
    let e = folders::import(&s, &out, &|_| {}).unwrap_err();
    assert!(
        e.contains("no frame has both a colour and a depth file"),
        "{e}"
    );
    let o = cli(
        dir.path(),
        &[
            "import",
            "--rgb",
            &s.rgb,
            "--depth",
            &s.depth,
            "--rgb-calibration",
            s.rgb_calibration.to_str().unwrap(),
            "--depth-calibration",
            s.depth_calibration.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert_ne!(o.code, 0, "{o:?}");
    assert!(o.stderr.contains("no frame has both"), "{}", o.stderr);
}
