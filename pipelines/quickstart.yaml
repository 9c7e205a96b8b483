# The quickstart: two short built-in sessions, recorded on first use into data/quickstart/.
# Run it with:  reachflow run pipelines/quickstart.yaml
name: quickstart
run_dir: runs/quickstart
sources:
  - id: frames
    kind: mcap
    paths: [data/quickstart/*.mcap]
    sync_tolerance_ms: 20
    on_corrupt: fail
    generate:
      sessions: 2
      frames_per_session: 60
      seed: 7
      out_dir: data/quickstart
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
  # The IK oracle's verdict on every accepted candidate, and the arm's workspace with them.
  # The paper's oracle (a function of the point and the arm alone): joint limits, travel, and a
  # collision-avoidance margin (every joint 5° / 2 cm inside its limits, the wrist 0.10 m in
  # front of the shoulder).
  - id: labels
    kind: label
    inputs: [points]
    oracle: analytic
    collision: margin
    margin:
      joint_margin_deg: 5
      travel_margin_m: 0.02
      wrist_clearance_m: 0.10
  # Beyond the paper: the arm's own limits, then the approach corridor clear of the scene
  # (other apples, leaves and wood in the frame's depth points).
  - id: labels_corridor
    kind: label
    inputs: [points]
    oracle: analytic
    collision: corridor
  - id: envelope
    kind: envelope
    inputs: [labels]
  # The paper's scale mapping, kept beside the registered one so perception_eval measures both.
  - id: candidates_scale
    kind: depth
    inputs: [detections]
    mapping: scale
    min_size_ratio: 0        # as the paper: no size check
  - id: points_scale
    kind: project
    inputs: [candidates_scale]
  - id: perception_eval
    kind: perception_eval
    inputs: [points, points_scale]
  - id: overlays
    kind: overlays
    inputs: [candidates]
    every_n_frames: 10
    max_per_session: 3
    show_ground_truth: true
  # The same frames with boxes coloured by the IK oracle's verdict (paper Fig. 5): reachable
  # cyan, unreachable purple; the report shows the one with the most labelled candidates.
  - id: reach_overlays
    kind: overlays
    inputs: [points, labels]
    every_n_frames: 10
    max_per_session: 3
  - id: frame_quality
    kind: frame_quality
    inputs: [frames]
  - id: gt_apples
    kind: gt_apples
    inputs: [frames]
  - id: previews
    kind: previews
    inputs: [frames]
    every_n_frames: 10
    max_per_session: 3
  - id: session_summary
    kind: sql
    inputs: [frames, frame_quality]
    query: |
      SELECT f.session, count(*) AS frames,
             avg(q.depth_valid_frac) AS mean_depth_valid_frac,
             max(abs(f.sync_dt_ms)) AS max_sync_dt_ms
      FROM frames f JOIN frame_quality q ON f.session = q.session AND f.frame = q.frame
      GROUP BY f.session
# The paper's experiments at quickstart scale (about 1,000 candidates): smaller sets and fewer
# seeds than orchard.yaml, the same protocols and tables.
experiments:
  - id: al
    kind: active_learning
    inputs: [features, labels]
    repetitions: 5
    labelled: 300
    heldout: 300
    protocol_a:
      initial_sizes: [10, 30, 50]
      budgets: [50, 100]
    protocol_b:
      pool: null
      batch: 50
      rounds: 5
  - id: filter_eval
    kind: filter_eval
    inputs: [features, labels]
    repetitions: 5
    labelled: 300
    heldout: 300
    cost_sample: 100
  # The same on the corridor oracle's labels (an extension beyond the paper).
  - id: al_corridor
    kind: active_learning
    inputs: [features, labels_corridor]
    repetitions: 5
    labelled: 300
    heldout: 300
    protocol_a:
      initial_sizes: [10, 30, 50]
      budgets: [50, 100]
    protocol_b:
      pool: null
      batch: 50
      rounds: 5
  - id: filter_eval_corridor
    kind: filter_eval
    inputs: [features, labels_corridor]
    repetitions: 5
    labelled: 300
    heldout: 300
    cost_sample: 100
    collision: corridor
# After the run, RUN/report/index.html: learning curves, Table 1 (with the paper's numbers), the
# envelope, a qualitative frame, perception, label reasons and the filter sweep, PNG and SVG.
report:
  enabled: true
