//! The labelling oracle (issue: arm and IK oracle). Budget: analytic oracle with the corridor
//! check ≥ 100,000 labels/s on the 2-core machine; the numeric oracle's cost per call, reachable
//! and unreachable targets apart.
//!
//! Workload: 30 rendered orchard frames (the built-in simulator, seed 2026); the targets are the
//! front-row ground-truth apples at least 25 % visible, as front points in the arm frame (paper
//! t), the depth images are the frames' own. Benchmarks:
//! - `analytic/solve`: the IK call alone.
//! - `analytic+corridor/labels`: IK, fruit check and depth-point corridor query per target, the
//!   frame's grid built beforehand (the per-label cost).
//! - `corridor/grid build`: building one frame's obstacle grid from its depth image.
//! - `label/frames`: everything per frame (grid + every label), single thread and across both
//!   cores with rayon (as the label stage runs partitions).
//! - `numeric/reachable`, `numeric/unreachable`: one numeric call (16 seeds × ≤ 100 iterations).
//!
//! `cargo bench --bench label`.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rayon::prelude::*;
use reachflow::arm::Oracle;
use reachflow::arm::analytic::Pprrr;
use reachflow::arm::corridor::{CorridorConfig, ObstacleGrid};
use reachflow::arm::margin::MarginConfig;
use reachflow::arm::numeric::{Dls, NumericConfig};
use reachflow::geometry::Pose;
use reachflow::image::DepthImage;
use reachflow::sim::render::render_frame;
use reachflow::sim::scene::{DEPTH_INTRINSICS, DEPTH_OFFSET_M, session_scene};
use reachflow::stages::label::{Collision, LabelOracle, OracleKind, label_one, obstacle_grid};

const ARM_T: [f64; 3] = [0.76, 0.44, 0.485];

struct Work {
    depth: DepthImage,
    targets: Vec<[f64; 3]>,
}

fn workload() -> Vec<Work> {
    let scene = session_scene(
        2026,
        0,
        6.0,
        &reachflow::sim::config::OrchardConfig::standard(),
    );
    (0..30)
        .map(|f| {
            let fr = render_frame(&scene, f * 2);
            let depth = DepthImage {
                width: 512,
                height: 424,
                m: fr.depth_mm.iter().map(|&d| d as f32 / 1000.0).collect(),
            };
            let targets = fr
                .apples
                .iter()
                // What becomes a candidate: front-row apples at least a quarter visible.
                .filter(|a| a.visible_fraction >= 0.25 && !a.next_row)
                .map(|a| {
                    let c = a.centre;
                    [c[0] + ARM_T[0], c[1] + ARM_T[1], c[2] - a.radius + ARM_T[2]]
                })
                .collect();
            Work { depth, targets }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let urdf = concat!(env!("CARGO_MANIFEST_DIR"), "/data/arms/orchard_pprrr.urdf");
    let load = |collision| {
        LabelOracle::load(
            urdf,
            OracleKind::Analytic,
            &NumericConfig::default(),
            collision,
            &MarginConfig::default(),
        )
        .expect("arm")
    };
    let oracle = load(Collision::Corridor);
    let margin = load(Collision::Margin);
    let work = workload();
    let k = DEPTH_INTRINSICS;
    let arm_from_depth = Pose::from_translation([
        ARM_T[0] + DEPTH_OFFSET_M[0],
        ARM_T[1] + DEPTH_OFFSET_M[1],
        ARM_T[2] + DEPTH_OFFSET_M[2],
    ]);
    let cc = CorridorConfig::default();
    let n_targets: usize = work.iter().map(|w| w.targets.len()).sum();
    eprintln!("workload: {} frames, {n_targets} targets", work.len());
    let grids: Vec<ObstacleGrid> = work
        .iter()
        .map(|w| obstacle_grid(&w.depth, &arm_from_depth, &k, &w.targets, &cc, 1))
        .collect();

    let mut g = c.benchmark_group("analytic");
    g.throughput(Throughput::Elements(n_targets as u64));
    g.bench_function("solve", |b| {
        b.iter(|| {
            let mut ok = 0usize;
            for w in &work {
                for t in &w.targets {
                    ok += oracle.limits().solve(*t).is_ok() as usize;
                }
            }
            ok
        })
    });
    // The paper's oracle: within the margins, with the untimed diagnosis of failures.
    g.bench_function("margin verdict", |b| {
        b.iter(|| {
            let mut ok = 0usize;
            for w in &work {
                for t in &w.targets {
                    ok += matches!(
                        margin.solve_timed(*t).0,
                        reachflow::stages::label::Verdict::Reachable(_)
                    ) as usize;
                }
            }
            ok
        })
    });
    g.finish();

    let mut g = c.benchmark_group("analytic+corridor");
    g.throughput(Throughput::Elements(n_targets as u64));
    g.bench_function("labels", |b| {
        b.iter(|| {
            let mut reachable = 0usize;
            for (w, grid) in work.iter().zip(&grids) {
                for me in 0..w.targets.len() {
                    let r = label_one(&oracle, &cc, grid, &w.targets, me, 1);
                    reachable += (r.0 == reachflow::arm::Reason::Reachable) as usize;
                }
            }
            reachable
        })
    });
    g.finish();

    let mut g = c.benchmark_group("corridor");
    g.throughput(Throughput::Elements(work.len() as u64));
    g.bench_function("grid build", |b| {
        b.iter(|| {
            work.iter()
                .map(|w| obstacle_grid(&w.depth, &arm_from_depth, &k, &w.targets, &cc, 1).len())
                .sum::<usize>()
        })
    });
    g.finish();

    let frame = |w: &Work| {
        let grid = obstacle_grid(&w.depth, &arm_from_depth, &k, &w.targets, &cc, 1);
        (0..w.targets.len())
            .filter(|&me| {
                label_one(&oracle, &cc, &grid, &w.targets, me, 1).0
                    == reachflow::arm::Reason::Reachable
            })
            .count()
    };
    let mut g = c.benchmark_group("label");
    g.throughput(Throughput::Elements(n_targets as u64));
    g.bench_function("frames, 1 thread", |b| {
        b.iter(|| work.iter().map(frame).sum::<usize>())
    });
    g.bench_function("frames, rayon", |b| {
        b.iter(|| work.par_iter().map(frame).sum::<usize>())
    });
    g.finish();

    // Numeric: reachable and unreachable targets apart (by the analytic verdict).
    let chain = oracle.limits().chain().clone();
    let numeric = Dls::new(chain.clone(), &NumericConfig::default());
    let analytic = Pprrr::new(chain).expect("family");
    let all: Vec<[f64; 3]> = work
        .iter()
        .flat_map(|w| w.targets.iter().copied())
        .collect();
    let (reach, unreach): (Vec<[f64; 3]>, Vec<[f64; 3]>) =
        all.iter().partition(|t| analytic.solve(**t).is_ok());
    eprintln!(
        "numeric: {} reachable, {} unreachable targets",
        reach.len(),
        unreach.len()
    );
    let mut g = c.benchmark_group("numeric");
    g.sample_size(10);
    for (name, set) in [("reachable", &reach), ("unreachable", &unreach)] {
        let set: Vec<[f64; 3]> = set.iter().take(200).copied().collect();
        g.throughput(Throughput::Elements(set.len() as u64));
        g.bench_function(name, |b| {
            b.iter(|| set.iter().filter(|t| numeric.solve(**t).is_ok()).count())
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
