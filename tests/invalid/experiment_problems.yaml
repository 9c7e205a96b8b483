# expect-error: :21:12: stages[5].model: model file `runs/none/_models/filter_eval.json` does not exist
# expect-error: :28:7: experiments[0].protocol_a: initial size 50 + budget 900 exceeds the 800 train candidates
# expect-error: :32:17: experiments[1].strategies: the significance tests compare with `random`; add it to the list
# expect-error: :35:13: experiments[2].inputs: neither `features` nor `points` has a `reachable` column
# expect-error: :36:5: experiments[3]: missing required key `inputs`
name: experiment_problems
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
  # The model is written by a filter_eval experiment of another run.
  - id: filtered
    kind: filter
    inputs: [features]
    model: runs/none/_models/filter_eval.json
experiments:
  - id: al
    kind: active_learning
    inputs: [features, labels]
    # Protocol A's pool is what train has left after the initial set.
    protocol_a:
      budgets: [50, 900]
  - id: al_no_baseline
    kind: active_learning
    inputs: [features, labels]
    strategies: [entropy, margin]
  - id: al_no_labels
    kind: active_learning
    inputs: [features, points]
  - id: al_no_inputs
    kind: filter_eval
