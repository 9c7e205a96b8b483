//! The learner's costs (issue: active learning). Target for one round of protocol B (fit on 800
//! labelled, `predict_proba` on a 24,000 pool, entropy, top 50): ≤ 8 ms on the 2-core machine.
//!
//! Group `round`, the round's parts measured apart and together (the loop itself lives elsewhere):
//! - `fit 800`: 100 trees (scikit-learn defaults) on 800 rows × 9 features.
//! - `predict_proba 24000`: the pool's class probabilities, from a [`Prepared`] pool (built once
//!   per pool, not per round; its cost is `prepare pool 24000 (once)`).
//! - `entropy + top 50`: scoring and the seeded pick.
//! - `whole round`: the three in a row.
//!
//! Data: by default a synthetic set as hard as the real candidates (about 29 % test error at 800
//! rows, trees of about 270 nodes; the real features give 28 % and 260): 9 features shaped like
//! the candidates' (an arm-frame point, its norm and angles, depth noise, box area, local
//! density), labelled by a reach-like rule with 25 % label noise. With
//! `REACHFLOW_BENCH_FEATURES=path.csv` (a header, 9 feature columns, then the 0/1 label, like
//! `orchard_features.csv`), the rows of that file instead, shuffled with a fixed seed: the first
//! 800 train, the next 24,000 are the pool.
//!
//! Group `filter`, the paper's filter model (fitted on 150 labels: initial 50 and 100 queries) as
//! a filter in front of IK scores it: a frame's 14 candidates at a time, on one thread.
//! - `score 14`: `predict_proba`, which scores a frame's few rows QuickScorer's way when every
//!   tree has at most 64 leaves (on the calling thread).
//! - `score 14 (row by row)`: the plain walk, one row and one node at a time (the reference).
//!
//! With `REACHFLOW_BENCH_MODEL=model.json` the group scores that saved model (9 features) instead
//! of fitting one.
//!
//! Criterion reports candidates a second (14 an iteration); a candidate's cost is its inverse.
//!
//! `cargo bench --bench active_learning -- round` (or `-- filter`).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use reachflow::learn::forest::{Dataset, Forest, ForestConfig, Prepared};
use reachflow::learn::rng::Rng;
use reachflow::learn::strategy::{Strategy, select};

const FEATURES: usize = 9;
const TRAIN: usize = 800;
const POOL: usize = 24_000;

/// Synthetic candidates: `n` rows of 9 features and a noisy reachable label.
fn synthetic(n: usize, seed: u64) -> (Vec<f64>, Vec<u32>) {
    let mut r = Rng::new(seed, 1);
    let mut x = Vec::with_capacity(n * FEATURES);
    let mut y = Vec::with_capacity(n);
    for _ in 0..n {
        let (px, py, pz) = (
            r.unit() * 1.6 - 0.5,
            r.unit() * 1.2 - 0.4,
            0.9 + r.unit() * 1.0,
        );
        let norm = (px * px + py * py + pz * pz).sqrt();
        let sigma_z = 2e-6 + 1e-5 * r.unit() * pz;
        let bbox_area = 0.002 + 0.004 * r.unit() / pz;
        let d_local = 0.9 + 0.1 * r.unit();
        x.extend([
            px,
            py,
            pz,
            norm,
            px.atan2(pz),
            (-py).atan2((px * px + pz * pz).sqrt()),
            sigma_z,
            bbox_area,
            d_local,
        ]);
        let reach = norm < 1.9 && px > -0.35 && py < 0.65 && d_local > 0.92;
        y.push((reach ^ (r.unit() < 0.25)) as u32);
    }
    (x, y)
}

/// The rows of a features CSV, shuffled with a fixed seed.
fn from_csv(path: &str) -> (Vec<f64>, Vec<u32>) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let mut rows: Vec<(Vec<f64>, u32)> = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        let parse = || -> Option<(Vec<f64>, u32)> {
            if cells.len() != FEATURES + 1 {
                return None;
            }
            let x = cells[..FEATURES]
                .iter()
                .map(|c| c.parse().ok())
                .collect::<Option<Vec<f64>>>()?;
            Some((x, cells[FEATURES].parse().ok()?))
        };
        let row = parse().unwrap_or_else(|| {
            panic!(
                "{path}:{}: expected {FEATURES} numbers and a 0/1 label",
                i + 1
            )
        });
        rows.push(row);
    }
    let mut r = Rng::new(0, 12345);
    for i in (1..rows.len()).rev() {
        rows.swap(i, r.below(i + 1));
    }
    let y = rows.iter().map(|r| r.1).collect();
    (rows.into_iter().flat_map(|r| r.0).collect(), y)
}

fn bench(c: &mut Criterion) {
    let ((x, y), (pool, _), source) = match std::env::var("REACHFLOW_BENCH_FEATURES") {
        Ok(path) => {
            let (x, y) = from_csv(&path);
            let n = y.len();
            assert!(n > TRAIN, "{path}: {n} rows; more than {TRAIN} are needed");
            let end = (TRAIN + POOL).min(n);
            let train = (x[..TRAIN * FEATURES].to_vec(), y[..TRAIN].to_vec());
            let pool = (x[TRAIN * FEATURES..end * FEATURES].to_vec(), Vec::new());
            (train, pool, path)
        }
        Err(_) => (
            synthetic(TRAIN, 7),
            synthetic(POOL, 8),
            "synthetic".to_string(),
        ),
    };
    let pool_rows = pool.len() / FEATURES;
    eprintln!(
        "round: data {source}, {} training rows, {pool_rows} pool rows, {} rayon threads",
        y.len(),
        rayon::current_num_threads()
    );
    let cfg = ForestConfig::default();
    let set = Dataset {
        x: &x,
        n_features: FEATURES,
        y: &y,
    };
    let prepared = Prepared::new(&pool, FEATURES).expect("prepare the pool");
    let mut g = c.benchmark_group("round");
    g.bench_function(format!("prepare pool {pool_rows} (once)"), |b| {
        b.iter(|| Prepared::new(&pool, FEATURES).expect("prepare").n_rows())
    });
    g.bench_function(format!("fit {TRAIN}"), |b| {
        b.iter(|| Forest::fit(set, 2, &cfg).expect("fit"))
    });
    let f = Forest::fit(set, 2, &cfg).expect("fit");
    g.bench_function(format!("predict_proba {pool_rows}"), |b| {
        b.iter(|| f.predict_proba_prepared(&prepared).expect("predict").len())
    });
    let proba = f.predict_proba_prepared(&prepared).expect("predict");
    g.bench_function("entropy + top 50", |b| {
        b.iter(|| {
            let s = Strategy::Entropy.scores(&proba, 2);
            select(&s, 50, &mut Rng::new(1, 0))
        })
    });
    g.bench_function("whole round", |b| {
        b.iter(|| {
            let f = Forest::fit(set, 2, &cfg).expect("fit");
            let proba = f.predict_proba_prepared(&prepared).expect("predict");
            let s = Strategy::Entropy.scores(&proba, 2);
            select(&s, 50, &mut Rng::new(1, 0))
        })
    });
    g.finish();

    // The filter: 150 labels, a frame's candidates at a time, one thread.
    const LABELS: usize = 150;
    const FRAME: usize = 14;
    let small = Dataset {
        x: &x[..LABELS * FEATURES],
        n_features: FEATURES,
        y: &y[..LABELS],
    };
    // REACHFLOW_BENCH_MODEL=model.json scores a saved model instead (for example a run's
    // `_models/filter_eval.json`, the model `filter_eval` times).
    let model = match std::env::var("REACHFLOW_BENCH_MODEL") {
        Ok(path) => {
            let m = Forest::load(std::path::Path::new(&path)).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(
                m.n_features(),
                FEATURES,
                "{path}: a model of {FEATURES} features"
            );
            eprintln!("filter: model {path}");
            m
        }
        Err(_) => Forest::fit(small, 2, &cfg).expect("fit"),
    };
    let frames: Vec<&[f64]> = pool.chunks_exact(FRAME * FEATURES).take(200).collect();
    // Frame-sized batches use no thread pool: they run on the calling thread.
    let mut g = c.benchmark_group("filter");
    g.throughput(Throughput::Elements(FRAME as u64));
    let mut i = 0;
    g.bench_function(format!("score {FRAME}"), |b| {
        b.iter(|| {
            i = (i + 1) % frames.len();
            model.predict_proba(frames[i]).expect("predict").len()
        })
    });
    g.bench_function(format!("score {FRAME} (row by row)"), |b| {
        b.iter(|| {
            i = (i + 1) % frames.len();
            model
                .predict_proba_row_by_row(frames[i])
                .expect("predict")
                .len()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
