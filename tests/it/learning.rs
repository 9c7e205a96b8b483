//! Active learning end to end: a short recorded orchard session through perception and labels,
//! then the `active_learning` and `filter_eval` experiments at a small scale, checked with SQL
//! (the oracle's bookkeeping, the pairing, the protocols' sets, the statistics' invariants), and
//! the saved model applied by a `filter` stage.

use crate::common::{cli, pipeline, sql_csv, tmp};
use reachflow::sim::{SessionSpec, write_session};

const STAGES: &str = "stages:
  - {id: detections, kind: detect, inputs: [frames]}
  - {id: candidates, kind: depth, inputs: [detections]}
  - {id: points, kind: project, inputs: [candidates]}
  - {id: features, kind: featurize, inputs: [points]}
  - {id: labels, kind: label, inputs: [points], urdf: URDF}
  - {id: labels_corridor, kind: label, inputs: [points], urdf: URDF, collision: corridor}
";

const EXPERIMENTS: &str = "experiments:
  - id: al
    kind: active_learning
    inputs: [features, labels]
    repetitions: 4
    labelled: 60
    test_fraction: 0.25
    heldout: 20
    trees: 20
    committee: {members: 3, trees: 5}
    protocol_a: {initial_sizes: [4, 8], budgets: [5, 10], heldout_every: 5}
    protocol_b: {pool: null, batch: 5, rounds: 2}
  - id: filter_eval
    kind: filter_eval
    inputs: [features, labels]
    repetitions: 3
    labelled: 60
    test_fraction: 0.25
    heldout: 20
    trees: 20
    initial: 4
    queries: 10
    cost_sample: 10
    urdf: URDF
  - id: al_corridor
    kind: active_learning
    inputs: [features, labels_corridor]
    repetitions: 2
    labelled: 60
    test_fraction: 0.25
    heldout: 20
    trees: 20
    strategies: [random, entropy]
    protocols: [A]
    protocol_a: {initial_sizes: [4, 8], budgets: [5, 10], heldout_every: 5}
";

fn one(csv: &str) -> Vec<String> {
    csv.lines()
        .nth(1)
        .unwrap_or_default()
        .split(',')
        .map(str::to_string)
        .collect()
}

#[test]
fn active_learning_experiments_keep_their_books_and_the_filter_applies_the_model() {
    let d = tmp();
    std::fs::create_dir_all(d.path().join("bags")).unwrap();
    let spec = SessionSpec::kinect("orchard-al", 10, 2027);
    write_session(&d.path().join("bags/orchard-al.mcap"), &spec, &|_| {}).unwrap();
    let urdf = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("data/arms/orchard_pprrr.urdf")
        .display()
        .to_string();
    let stages = STAGES.replace("URDF", &urdf);
    let p = pipeline(
        d.path(),
        "",
        &format!("{stages}{}", EXPERIMENTS.replace("URDF", &urdf)),
    );
    let o = cli(
        d.path(),
        &["run", &p.display().to_string(), "--progress", "quiet"],
    );
    assert_eq!(o.code, 0, "{}\n{}", o.stdout, o.stderr);
    let run = d.path().join("run");
    let n: usize = one(&sql_csv(&run, "SELECT count(*) FROM features"))[0]
        .parse()
        .unwrap();
    assert!(
        n >= 80,
        "only {n} candidates; the test needs labelled 60 + heldout 20"
    );

    // Splits: per repetition 45 train, 15 test, 20 held out, the rest is B's pool; no candidate
    // in two sets; train_order numbers train 0..45.
    let c = one(&sql_csv(
        &run,
        "SELECT count(DISTINCT rep), \
           sum(CASE WHEN role = 'train' THEN 1 ELSE 0 END) / 4, \
           sum(CASE WHEN role = 'test' THEN 1 ELSE 0 END) / 4, \
           sum(CASE WHEN role = 'heldout' THEN 1 ELSE 0 END) / 4, \
           sum(CASE WHEN role = 'pool' THEN 1 ELSE 0 END) / 4, \
           count(*) - count(DISTINCT (rep, candidate_id)), \
           (SELECT count(DISTINCT train_order) FROM al_splits WHERE role = 'train' AND rep = 1), \
           max(train_order) FROM al_splits",
    ));
    assert_eq!(
        c,
        [
            "4",
            "45",
            "15",
            "20",
            &(n - 80).to_string(),
            "0",
            "45",
            "44"
        ],
        "splits"
    );

    // Every loop: the oracle was asked once per label (initial set included), never twice about
    // one candidate, and only about its pool; protocol A has one point per query plus the final
    // fit, B one per round.
    let c = one(&sql_csv(
        &run,
        "WITH loops AS (SELECT protocol, rep, strategy, init_size, count(*) AS points, \
            max(oracle_calls) AS calls, max(queries) AS q, max(labelled) AS l \
            FROM al_curves GROUP BY protocol, rep, strategy, init_size) \
         SELECT count(*), \
           sum(CASE WHEN protocol = 'A' AND points = 11 AND q = 10 AND calls = init_size + 10 \
                    THEN 1 ELSE 0 END), \
           sum(CASE WHEN protocol = 'B' AND points = 3 AND q = 10 AND calls = 55 AND l = 55 \
                    THEN 1 ELSE 0 END) FROM loops",
    ));
    assert_eq!(c, ["60", "40", "20"], "loops");
    let c = one(&sql_csv(
        &run,
        "SELECT count(*), count(DISTINCT (q.protocol, q.rep, q.strategy, q.init_size, q.candidate_id)), \
           sum(CASE WHEN s.role = 'pool' OR (s.role = 'train' AND s.train_order >= q.init_size) \
                    THEN 0 ELSE 1 END), \
           sum(CASE WHEN q.protocol = 'B' AND s.role <> 'pool' THEN 1 ELSE 0 END), \
           sum(CASE WHEN q.reachable = l.reachable THEN 0 ELSE 1 END) \
         FROM al_queries q JOIN al_splits s ON q.rep = s.rep AND q.candidate_id = s.candidate_id \
         JOIN labels l ON l.candidate_id = q.candidate_id",
    ));
    assert_eq!(c, ["600", "600", "0", "0", "0"], "queries");

    // For a binary label the three uncertainty scores rank alike, so with the same seed they ask
    // the same candidates in the same order.
    let c = one(&sql_csv(
        &run,
        "SELECT count(*) FROM al_queries e JOIN al_queries m ON e.protocol = m.protocol \
           AND e.rep = m.rep AND e.init_size = m.init_size AND e.round = m.round \
           AND e.rank = m.rank AND e.candidate_id = m.candidate_id \
         WHERE e.strategy = 'entropy' AND m.strategy IN ('margin', 'uncertainty')",
    ));
    assert_eq!(c, ["240"], "entropy, margin and uncertainty disagree");

    // Summary: A has 5 strategies × 2 initial sizes × 2 budgets, B 5; intervals contain their
    // means; only random lacks a test; Holm never lowers a p-value.
    let c = one(&sql_csv(
        &run,
        "SELECT count(*), sum(CASE WHEN protocol = 'A' THEN 1 ELSE 0 END), min(n_seeds), \
           sum(CASE WHEN accuracy_ci_lo <= accuracy_mean AND accuracy_mean <= accuracy_ci_hi \
                    AND aulc_mean BETWEEN 0 AND 1 THEN 1 ELSE 0 END), \
           sum(CASE WHEN (strategy = 'random') = (wilcoxon_p IS NULL) THEN 1 ELSE 0 END), \
           sum(CASE WHEN strategy <> 'random' AND holm_p >= wilcoxon_p AND holm_p <= 1 \
                    THEN 1 ELSE 0 END), \
           sum(CASE WHEN protocol = 'A' AND queries_mean = budget THEN 1 ELSE 0 END) \
         FROM al_summary",
    ));
    assert_eq!(c, ["25", "20", "4", "25", "25", "20", "20"], "summary");

    // The summary's accuracy is the curves' accuracy at the budget.
    let c = one(&sql_csv(
        &run,
        "SELECT max(abs(s.accuracy_mean - c.m)) < 1e-12 FROM al_summary s JOIN \
           (SELECT protocol, strategy, init_size, queries, avg(accuracy) AS m FROM al_curves \
            GROUP BY protocol, strategy, init_size, queries) c \
         ON s.protocol = c.protocol AND s.strategy = c.strategy AND s.init_size = c.init_size \
           AND s.budget = c.queries",
    ));
    assert_eq!(c, ["true"]);

    // The paper's claims, one row each: entropy = uncertainty on a binary label is not
    // testable; every tested claim has a Holm p no lower than its own; the filtered share and
    // the majority baseline are percentages.
    let c = sql_csv(
        &run,
        "SELECT claim, verdict, n_seeds, \
           CASE WHEN wilcoxon_p IS NULL THEN 'none' \
                WHEN holm_p >= wilcoxon_p AND holm_p <= 1 THEN 'ok' ELSE 'bad' END, \
           ours_mean BETWEEN 0 AND 100 OR claim LIKE '%vs%' OR claim LIKE 'c_%' \
         FROM al_claims ORDER BY claim",
    );
    let claims: Vec<Vec<&str>> = c.lines().skip(1).map(|l| l.split(',').collect()).collect();
    let names: Vec<&str> = claims.iter().map(|r| r[0]).collect();
    assert_eq!(
        names,
        [
            "a_active_vs_random",
            "b_entropy_vs_qbc",
            "b_entropy_vs_uncertainty",
            "c_convergence",
            "d_filtered_share",
            "e_accuracy_level",
            "majority_baseline"
        ],
        "{c}"
    );
    for r in &claims {
        assert_eq!(r[2], "4", "{c}");
        assert_ne!(r[3], "bad", "{c}");
        assert_eq!(r[4], "true", "{c}");
        assert!(
            ["holds", "does not hold", "not testable", "reference"].contains(&r[1]),
            "{c}"
        );
    }
    assert_eq!(claims[2][1], "not testable", "{c}");
    assert_eq!(claims[6][1], "reference", "{c}");

    // A shipped query file over this run, as CSV.
    let shipped = |name: &str| {
        let q = format!("{}/queries/{name}", env!("CARGO_MANIFEST_DIR"));
        let run = run.display().to_string();
        let t = cli(
            d.path(),
            &["sql", "--run", &run, "--format", "csv", "-f", &q],
        );
        assert_eq!(t.code, 0, "{name}: {}", t.stderr);
        t
    };
    // queries/claims.sql lays both oracles' claims side by side; the corridor experiment ran
    // two strategies only, so the comparisons with QBC and uncertainty are absent there.
    let t = shipped("claims.sql");
    assert!(
        t.stdout
            .starts_with("oracle,claim,paper,ours,ci_lo,ci_hi,holm_p,verdict")
    );
    let rows: Vec<&str> = t.stdout.lines().skip(1).collect();
    let of = |o: &str| rows.iter().filter(|r| r.starts_with(o)).count();
    assert_eq!(
        (of("labels (margin),"), of("labels_corridor,")),
        (7, 5),
        "{}",
        t.stdout
    );

    // The paper's Table 1 layout: one row per initial size and budget, a cell per strategy.
    let t = shipped("table1.sql");
    let lines: Vec<&str> = t.stdout.lines().collect();
    assert_eq!(
        lines[0],
        "initial,queries,seeds,random,uncertainty,margin,entropy,qbc"
    );
    assert_eq!(lines.len(), 5, "{}", t.stdout);
    assert!(
        lines[1].starts_with("4,5,4,") && lines[1].contains(" ± "),
        "{}",
        t.stdout
    );

    // The filter evaluation: two oracles × two rules, shares in [0, 1], a sweep whose rejected
    // share grows with the threshold, and the model file.
    let c = one(&sql_csv(
        &run,
        "SELECT count(*) AS c0, sum(CASE WHEN rejected_frac_mean BETWEEN 0 AND 1 \
           AND recall_mean BETWEEN 0 AND 1 AND oracle_us_reachable > 0 \
           AND classifier_us_per_candidate > 0 THEN 1 ELSE 0 END) AS c1, \
           (SELECT count(*) FROM filter_eval_sweep) AS c2, \
           (SELECT max(rejected_frac) FROM filter_eval_sweep WHERE threshold = 0) AS c3 \
         FROM filter_eval",
    ));
    assert_eq!(c, ["4", "4", "101", "0.0"], "filter_eval");
    let c = one(&sql_csv(
        &run,
        "SELECT count(*) FROM filter_eval_sweep a JOIN filter_eval_sweep b \
           ON b.threshold > a.threshold WHERE b.rejected_frac < a.rejected_frac",
    ));
    assert_eq!(c, ["0"], "the sweep's rejected share is not monotone");
    let model = run.join("_models/filter_eval.json");
    assert!(model.is_file(), "no model at {}", model.display());

    // The report draws the learning curves: every strategy per protocol and initial size, and
    // entropy against random for protocol A.
    let rep = cli(d.path(), &["report", &run.display().to_string()]);
    assert_eq!(rep.code, 0, "{}", rep.stderr);
    for name in [
        "al_A_init4_strategies",
        "al_A_init8_strategies",
        "al_A_init4_entropy_vs_random",
        "al_B_init45_strategies",
        "al_B_init45_strategies_heldout",
    ] {
        for ext in ["png", "svg"] {
            let f = run.join("report").join(format!("{name}.{ext}"));
            assert!(
                f.is_file(),
                "{} missing; stdout: {}",
                f.display(),
                rep.stdout
            );
        }
    }
    let svg = std::fs::read_to_string(run.join("report/al_A_init4_strategies.svg")).unwrap();
    assert!(
        svg.contains("entropy = margin = uncertainty (n = 4)") && svg.contains("random (n = 4)"),
        "the three binary uncertainty strategies should share one line"
    );

    // Everything is cached on a second run.
    let again = cli(
        d.path(),
        &["run", &p.display().to_string(), "--progress", "quiet"],
    );
    assert_eq!(again.code, 0, "{}", again.stderr);
    assert!(!again.stdout.contains(" ran "), "{}", again.stdout);

    // The filter stage applies the saved model to every candidate.
    let with_filter = format!(
        "{stages}  - id: filtered\n    kind: filter\n    inputs: [features]\n    model: {}\n    threshold: 0.5\n",
        model.display()
    );
    let p2 = pipeline(d.path(), "", &with_filter);
    let o = cli(
        d.path(),
        &["run", &p2.display().to_string(), "--progress", "quiet"],
    );
    assert_eq!(o.code, 0, "{}\n{}", o.stdout, o.stderr);
    let c = one(&sql_csv(
        &run,
        "SELECT count(*) = (SELECT count(*) FROM features), \
           sum(CASE WHEN p_reachable BETWEEN 0 AND 1 THEN 1 ELSE 0 END) = count(*), \
           sum(CASE WHEN keep = (p_reachable >= 0.5) THEN 1 ELSE 0 END) = count(*) \
         FROM filtered",
    ));
    assert_eq!(c, ["true", "true", "true"], "filter");
}

#[test]
fn protocol_c_adapts_between_orchard_configurations_and_tests_the_claim() {
    use reachflow::sim::config::OrchardConfig;
    let d = tmp();
    let bags = d.path().join("bags");
    // Two configurations, one short session each, recorded as `generate:` records them.
    for (name, frames) in [("young_narrow", 14), ("tall_dense", 8)] {
        let c = OrchardConfig::named(name).unwrap();
        reachflow::sim::record_session(&bags, &c, 0, frames, 2027, &|_| {}).unwrap();
    }
    let urdf = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("data/arms/orchard_pprrr.urdf")
        .display()
        .to_string();
    let stages = STAGES.replace("URDF", &urdf);
    let experiment = "experiments:
  - id: al
    kind: active_learning
    inputs: [features, labels, frames_sessions]
    protocols: [C]
    strategies: [random, entropy]
    repetitions: 3
    labelled: 40
    test_fraction: 0.25
    heldout: 10
    trees: 10
    protocol_c:
      configs: [young_narrow, tall_dense]
      cold_initial: 4
      budgets: [10, 20]
      batch: 5
      heldout_every: 5
";
    let p = pipeline(d.path(), "", &format!("{stages}{experiment}"));
    let o = cli(
        d.path(),
        &["run", &p.display().to_string(), "--progress", "quiet"],
    );
    assert_eq!(o.code, 0, "{}\n{}", o.stdout, o.stderr);
    let run = d.path().join("run");
    // The sessions table says which configuration each session was recorded in.
    let c = sql_csv(
        &run,
        "SELECT session, config FROM frames_sessions ORDER BY session",
    );
    assert_eq!(
        c.lines().skip(1).collect::<Vec<_>>(),
        ["tall_dense-00,tall_dense", "young_narrow-00,young_narrow"],
        "{c}"
    );
    // 3 seeds × 2 pairs × 2 starts × 2 strategies = 24 loops of 20 target queries each; a warm
    // loop starts from the source's 30 train labels, a cold one from 4 target labels.
    let c = one(&sql_csv(
        &run,
        "WITH loops AS (SELECT rep, source, target, start, strategy, min(labelled) AS l0, \
            max(queries) AS q FROM al_curves WHERE protocol = 'C' \
            GROUP BY rep, source, target, start, strategy) \
         SELECT count(*), \
           sum(CASE WHEN start = 'warm' AND l0 = 30 AND q = 20 THEN 1 ELSE 0 END), \
           sum(CASE WHEN start = 'cold' AND l0 = 4 AND q = 20 THEN 1 ELSE 0 END), \
           count(DISTINCT source || '>' || target) FROM loops",
    ));
    assert_eq!(c, ["24", "12", "12", "2"], "loops");
    // Every query of a loop is a target candidate: its session is of the target configuration.
    let c = one(&sql_csv(
        &run,
        "SELECT count(*), sum(CASE WHEN s.config = q.target THEN 1 ELSE 0 END) \
         FROM al_queries q JOIN labels l ON q.candidate_id = l.candidate_id \
         JOIN frames_sessions s ON l.session = s.session WHERE q.protocol = 'C'",
    ));
    assert_eq!(c[0], c[1], "queries on the target only: {c:?}");
    assert_eq!(c[0], "480");
    // The summary: a cell per (pair, start, strategy, budget), with the reference and the target
    // labels to reach it (cold starts count their 4 initial labels).
    let c = one(&sql_csv(
        &run,
        "SELECT count(*), min(n_seeds), \
           sum(CASE WHEN reference_heldout_accuracy_mean BETWEEN 0 AND 1 THEN 1 ELSE 0 END), \
           sum(CASE WHEN labels_to_reference_mean >= CASE WHEN start = 'cold' THEN 4 ELSE 0 END \
                    AND labels_to_reference_mean <= budget + 4 THEN 1 ELSE 0 END), \
           sum(CASE WHEN strategy = 'entropy' AND wilcoxon_p IS NOT NULL THEN 1 ELSE 0 END) \
         FROM al_summary WHERE protocol = 'C'",
    ));
    assert_eq!(c, ["16", "3", "16", "16", "8"], "summary");
    // The claims table tests the adaptation claim: warm against cold for both strategies,
    // entropy against random for both starts.
    let c = one(&sql_csv(
        &run,
        "SELECT count(*), min(n_seeds), count(holm_p) FROM al_claims WHERE claim = 'adaptation'",
    ));
    assert_eq!(&c[..2], ["4", "3"], "claims {c:?}");
    // The shipped query lays the summary out: a row per pair, start and strategy.
    let q = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("queries/adaptation.sql");
    let out = cli(
        d.path(),
        &[
            "sql",
            "--run",
            &run.display().to_string(),
            "--format",
            "csv",
            "-f",
            &q.display().to_string(),
        ],
    );
    assert_eq!(out.code, 0, "{}", out.stderr);
    assert_eq!(out.stdout.lines().count(), 1 + 8, "{}", out.stdout);
}
