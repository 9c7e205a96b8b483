# Adaptation to a new orchard configuration (protocol C): the abstract's "label-efficient
# adaptation to new orchard configurations", which the paper's experiments do not show.
# Three orchard configurations a grower would tell apart (docs in `reachflow::sim::config`) are
# recorded on first use into data/adaptation/; for every ordered (source, target) pair a forest
# trained on the source's labels is adapted to the target by active learning with the target's
# oracle (warm start), against a cold start from 10 target labels, random sampling, and a
# forest trained on all of the target's train labels (the reference).
# Run it with:  reachflow run pipelines/adaptation.yaml
# Tables: al_curves, al_queries, al_summary (protocol = 'C', source, target, start,
# labels_to_reference_*), al_claims (claim = 'adaptation'); queries/adaptation.sql lays the
# summary out as labels to the reference per pair, strategy and start.
name: adaptation
run_dir: runs/adaptation
sources:
  - id: frames
    kind: mcap
    paths: [data/adaptation/*.mcap]
    sync_tolerance_ms: 20
    generate:
      configs: [young_narrow, tall_dense, varying_distance]
      sessions: 2
      frames_per_session: 120
      seed: 2026
      out_dir: data/adaptation
stages:
  - id: detections
    kind: detect
    inputs: [frames]
    detector: color
    min_confidence: 0.5
  - id: candidates
    kind: depth
    inputs: [detections]
    mapping: registered
  - id: points
    kind: project
    inputs: [candidates]
    arm_transform: fixed
    translation_m: [0.76, 0.44, 0.485]
  - id: features
    kind: featurize
    inputs: [points]
  # The paper's oracle, as in orchard.yaml.
  - id: labels
    kind: label
    inputs: [points]
    oracle: analytic
    collision: margin
    margin:
      joint_margin_deg: 5
      travel_margin_m: 0.02
      wrist_clearance_m: 0.10
experiments:
  - id: al
    kind: active_learning
    inputs: [features, labels, frames_sessions]
    protocols: [C]
    strategies: [random, entropy]
    repetitions: 30
    labelled: 1000
    heldout: 1000
    protocol_c:
      configs: [young_narrow, tall_dense, varying_distance]
      cold_initial: 10
      budgets: [50, 100, 200]
      batch: 10
      heldout_every: 10
      within_points: 1.0
report:
  enabled: true
