//! Replay of a 300-frame Kinect v2 bag (1080p JPEG colour + 512×424 16UC1 depth, zstd chunks)
//! into the frames tables: index the file, build the tables, write them as Parquet.
//! Budget (issue: pipeline engine): ≥ 500 frames/s on the 2-core machine.
//!
//! `cargo bench --bench replay`. The bag is recorded once into target/bench-data/.

use std::path::PathBuf;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use reachflow::io::mcap_reader::{self, ReadOptions};
use reachflow::io::mcap_scan::Mode;
use reachflow::sim::{SessionSpec, write_session};
use reachflow::stages::mcap::{Topics, batches, outputs};
use reachflow::store::parquet::TableWriter;

const FRAMES: u32 = 300;

fn bag() -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/bench-data");
    std::fs::create_dir_all(&dir).expect("bench data dir");
    let path = dir.join("replay-300.mcap");
    if !path.exists() {
        eprintln!("recording {} ...", path.display());
        let spec = SessionSpec::kinect("replay", FRAMES, 42);
        let tmp = dir.join("replay-300.mcap.tmp");
        write_session(&tmp, &spec, &|_| {}).expect("record bench bag");
        std::fs::rename(&tmp, &path).expect("rename");
    }
    path
}

fn replay(c: &mut Criterion) {
    let path = bag();
    let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    eprintln!("bag: {} ({:.1} MB)", path.display(), bytes as f64 / 1e6);
    let opts = ReadOptions {
        topics: Topics::default(),
        mode: Mode::Fail,
        sync_tolerance_ms: 20.0,
    };
    let out = tempfile::tempdir().expect("out dir");
    let decls = outputs("frames");
    let mut g = c.benchmark_group("replay");
    g.throughput(Throughput::Elements(u64::from(FRAMES)));
    g.sample_size(20);
    g.bench_function("frames_table_300", |b| {
        b.iter(|| {
            let idx = mcap_reader::index_file(&path, &opts).expect("index");
            assert_eq!(idx.frames.len(), FRAMES as usize);
            let tables = batches(&decls, std::slice::from_ref(&idx)).expect("batches");
            for (d, t) in decls.iter().zip(tables) {
                let mut w = TableWriter::create(out.path(), d).expect("writer");
                w.write(&t).expect("write");
                w.finish().expect("finish");
            }
        })
    });
    g.finish();
}

criterion_group!(benches, replay);
criterion_main!(benches);
