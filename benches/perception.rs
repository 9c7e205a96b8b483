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

fn perception(c: &mut Criterion) {
    let bags = bag_dir();
    let opts = RunOptions {
        force: true,
        progress: ProgressMode::Quiet,
        cluster: None,
    };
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
