# expect-error: :18:13: experiments[0].inputs: protocol C needs the sessions table of the frames' source
# expect-error: :21:5: experiments[1].protocol_c: names no (source, target) pair
name: adaptation_problems
sources:
  - id: frames
    kind: mcap
    paths: [data/adaptation_problems/*.mcap]
stages:
  - {id: detections, kind: detect, inputs: [frames]}
  - {id: candidates, kind: depth, inputs: [detections]}
  - {id: points, kind: project, inputs: [candidates]}
  - {id: features, kind: featurize, inputs: [points]}
  - {id: labels, kind: label, inputs: [points]}
experiments:
  # Protocol C reads each session's configuration from the sessions table.
  - id: al_no_sessions
    kind: active_learning
    inputs: [features, labels]
    protocols: [C]
    protocol_c: {configs: [young_narrow, tall_dense]}
  - id: al_no_pairs
    kind: active_learning
    inputs: [features, labels, frames_sessions]
    protocols: [C]
