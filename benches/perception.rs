//! Perception replay: a 120-frame orchard bag (1080p JPEG colour + 512×424 16UC1 depth) through
//! `detect` (colour detector) → `depth` (registered) → `project` → `featurize`, JPEG and depth
//! decoding, MCAP reading and Parquet writing included — the whole `reachflow run` of those
//! stages. Budget (issue: perception stages): ≥ 100 frames/s on the 2-core machine.
//!
//! Three variants: the default detector (with `depth_refine`, which registers every depth image
//! into the colour grid to refine the boxes, and `next_row`, which looks for the next row's small
//! apples at full resolution), the refinement without `next_row`, and the colour boxes alone
//! (`depth_refine: false`), so that each pass's cost is a ratio within one run.
//!
//! Before the criterion groups it prints one line measured in the same run (issue 26's target is
//! its ratio, never an absolute rate, since the host changes):
//!
//! `perception: pass X ms/frame CPU, zune-jpeg decode Y ms/frame, ratio R`
//!
//! X is the process's CPU time over a whole default-detector run (every thread, the median of 5
//! runs) over the 120 frames; Y is zune-jpeg decoding the same 120 colour JPEGs to RGB on one
//! thread (the median of 5 passes), a frame.
//!
//! `cargo bench --bench perception`. The bag is recorded once into target/bench-data/.

use std::path::PathBuf;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use reachflow::runner::{self, ProgressMode, RunOptions};
use reachflow::sim::{SessionSpec, write_session};

const FRAMES: u32 = 120;

fn bag_dir() -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/bench-data/perception");
    std::fs::create_dir_all(&dir).expect("bench data dir");
    let path = dir.join("orchard-120.mcap");
    if !path.exists() {
        eprintln!("recording {} ...", path.display());
        let spec = SessionSpec::kinect("orchard-120", FRAMES, 2026);
        let tmp = dir.join("orchard-120.mcap.tmp");
        write_session(&tmp, &spec, &|_| {}).expect("record bench bag");
        std::fs::rename(&tmp, &path).expect("rename");
    }
    dir
}

/// The pipeline of the four stages over the bench bag, with the detector's `color:` options.
fn pipeline(
    dir: &std::path::Path,
    bags: &std::path::Path,
    color: &str,
) -> reachflow::config::Pipeline {
    let file = dir.join("perception.yaml");
    let stages = [
        "stages:",
        "  - id: detections",
        "    kind: detect",
        "    inputs: [frames]",
        color,
        "  - id: candidates",
        "    kind: depth",
        "    inputs: [detections]",
        "  - id: points",
        "    kind: project",
        "    inputs: [candidates]",
        "  - id: features",
        "    kind: featurize",
        "    inputs: [points]",
    ]
    .join("\n");
    let text = format!(
        "name: bench\nrun_dir: {run}\nsources:\n  - id: frames\n    kind: mcap\n    paths: [\"{bags}/*.mcap\"]\n{stages}\n",
        run = dir.join("run").display(),
        bags = bags.display()
    );
    std::fs::write(&file, text).expect("pipeline");
    reachflow::config::load(&file).expect("pipeline loads")
}

/// The colour JPEGs of the bench bag, in recording order.
fn jpegs(bags: &std::path::Path) -> Vec<Vec<u8>> {
    let bytes = std::fs::read(bags.join("orchard-120.mcap")).expect("read the bench bag");
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(&bytes).expect("bench bag is MCAP") {
        let m = m.expect("bench bag message");
        if m.channel.topic.ends_with("image_color/compressed") {
            let img = reachflow::io::ros2::CompressedImage::decode(&m.data).expect("CDR");
            out.push(img.data.to_vec());
        }
    }
    assert_eq!(out.len(), FRAMES as usize, "colour frames in the bench bag");
    out
}

/// Milliseconds a frame for zune-jpeg to decode `jpegs` to RGB on this thread: the median of 5
/// passes over all of them.
fn decode_ms_per_frame(jpegs: &[Vec<u8>]) -> f64 {
    use zune_jpeg::zune_core::bytestream::ZCursor;
    use zune_jpeg::zune_core::colorspace::ColorSpace;
    use zune_jpeg::zune_core::options::DecoderOptions;
    let opts = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB);
    let mut out = Vec::new();
    let mut passes: Vec<f64> = (0..5)
        .map(|_| {
            let t = std::time::Instant::now();
            for j in jpegs {
                let mut dec = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(j), opts);
                dec.decode_headers().expect("bench JPEG headers");
                out.resize(dec.output_buffer_size().expect("size"), 0);
                dec.decode_into(&mut out).expect("bench JPEG decodes");
            }
            t.elapsed().as_secs_f64() * 1e3 / jpegs.len() as f64
        })
        .collect();
    passes.sort_by(f64::total_cmp);
    passes[2]
}

/// CPU milliseconds a frame of a whole run of `p` (every thread): the median of 5 runs.
fn pass_cpu_ms_per_frame(p: &reachflow::config::Pipeline, opts: &RunOptions) -> Option<f64> {
    let mut runs = Vec::new();
    for _ in 0..5 {
        let before = runner::process_cpu_time()?;
        runner::run(p, opts.clone()).expect("run");
        let cpu = runner::process_cpu_time()?.saturating_sub(before);
        runs.push(cpu.as_secs_f64() * 1e3 / f64::from(FRAMES));
    }
    runs.sort_by(f64::total_cmp);
    Some(runs[2])
}

fn perception(c: &mut Criterion) {
    let bags = bag_dir();
    let opts = RunOptions {
        force: true,
        progress: ProgressMode::Quiet,
        cluster: None,
    };
    {
        let out = tempfile::tempdir().expect("out dir");
        let p = pipeline(out.path(), &bags, "    color: {depth_refine: true}");
        let decode = decode_ms_per_frame(&jpegs(&bags));
        match pass_cpu_ms_per_frame(&p, &opts) {
            Some(pass) => println!(
                "perception: pass {pass:.2} ms/frame CPU, zune-jpeg decode {decode:.2} ms/frame, \
                 ratio {:.2}",
                pass / decode
            ),
            None => println!(
                "perception: no process CPU clock here; zune-jpeg decode {decode:.2} ms/frame"
            ),
        }
    }
    let mut g = c.benchmark_group("perception");
    g.throughput(Throughput::Elements(u64::from(FRAMES)));
    g.sample_size(10);
    for (name, color) in [
        (
            "detect_depth_project_featurize_120",
            "    color: {depth_refine: true}",
        ),
        (
            "without_next_row_120",
            "    color: {depth_refine: true, next_row: false}",
        ),
        (
            "without_depth_refine_120",
            "    color: {depth_refine: false}",
        ),
    ] {
        let out = tempfile::tempdir().expect("out dir");
        let p = pipeline(out.path(), &bags, color);
        g.bench_function(name, |b| {
            b.iter(|| {
                let s = runner::run(&p, opts.clone()).expect("run");
                assert_eq!(s.outcomes.len(), 5);
            })
        });
    }
    g.finish();
}

criterion_group!(benches, perception);
criterion_main!(benches);
