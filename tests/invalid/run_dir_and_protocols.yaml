# expect-error: :4:10: run_dir: an empty path: name a folder of its own
# expect-error: experiments[0].protocols: lists a protocol twice
name: run_dir_and_protocols
run_dir: ""
sources:
  - id: frames
    kind: mcap
    paths: [data/*.mcap]
stages:
  - {id: detections, kind: detect, inputs: [frames]}
  - {id: candidates, kind: depth, inputs: [detections]}
  - {id: points, kind: project, inputs: [candidates]}
  - {id: features, kind: featurize, inputs: [points]}
  - {id: labels, kind: label, inputs: [points]}
experiments:
  - id: al
    kind: active_learning
    inputs: [features, labels]
    protocols: [A, A]
