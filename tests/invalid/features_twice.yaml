# expect-error: experiments[0].features: lists `f_x` twice (again at position 2)
name: features_twice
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
    features: [f_x, f_y, f_x]
