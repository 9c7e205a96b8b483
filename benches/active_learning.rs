//! The learner's costs (issue: active learning). Target for one round of protocol B (fit on 800
//! labelled, `predict_proba` on a 24,000 pool, entropy, top 50): ≤ 8 ms on the 2-core machine.
//! The round's three parts, measured apart (the loop itself is not built yet):
//! - `forest/fit 800`: 100 trees (scikit-learn defaults) on 800 rows × 9 features.
//! - `forest/predict_proba 24000`: the pool's class probabilities.
//! - `forest/entropy + top 50 of 24000`: scoring and the seeded pick.
//!
//! Data: 9 features shaped like the candidates' (an arm-frame point, its norm and angles, two
//! noise-like columns), labelled by a reach-like rule with 5 % label noise.
//!
//! `cargo bench --bench active_learning`.

use criterion::{Criterion, criterion_group, criterion_main};
use reachflow::learn::forest::{Dataset, Forest, ForestConfig};
use reachflow::learn::rng::Rng;
use reachflow::learn::strategy::{Strategy, select};

fn data(n: usize, seed: u64) -> (Vec<f64>, Vec<u32>) {
    let mut r = Rng::new(seed, 1);
    let mut x = Vec::with_capacity(n * 9);
    let mut y = Vec::with_capacity(n);
    for _ in 0..n {
        let (px, py, pz) = (
            r.unit() * 2.0 - 0.3,
            r.unit() * 1.2 - 0.2,
            1.2 + r.unit() * 0.7,
        );
        let norm = (px * px + py * py + pz * pz).sqrt();
        x.extend([
            px,
            py,
            pz,
            norm,
            px.atan2(pz),
            (-py).atan2((px * px + pz * pz).sqrt()),
            r.unit() * 1e-4,
            r.unit() * 0.003,
            r.unit(),
        ]);
        let reach = (0.0..=1.5).contains(&px) && pz < 1.8 && x[x.len() - 1] > 0.3;
        y.push((reach ^ (r.unit() < 0.05)) as u32);
    }
    (x, y)
}

fn bench(c: &mut Criterion) {
    let (x, y) = data(800, 7);
    let (pool, _) = data(24_000, 8);
    let cfg = ForestConfig::default();
    let set = Dataset {
        x: &x,
        n_features: 9,
        y: &y,
    };
    let mut g = c.benchmark_group("forest");
    g.bench_function("fit 800", |b| {
        b.iter(|| Forest::fit(set, 2, &cfg).expect("fit"))
    });
    let f = Forest::fit(set, 2, &cfg).expect("fit");
    g.bench_function("predict_proba 24000", |b| {
        b.iter(|| f.predict_proba(&pool).expect("predict").len())
    });
    let proba = f.predict_proba(&pool).expect("predict");
    g.bench_function("entropy + top 50 of 24000", |b| {
        b.iter(|| {
            let s = Strategy::Entropy.scores(&proba, 2);
            select(&s, 50, &mut Rng::new(1, 0))
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
