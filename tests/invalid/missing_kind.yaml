# expect-error: :8:5: stages[0]: missing `kind`; stage kinds are `detect`, `depth`, `project`, `featurize`, `label`, `envelope`, `filter`, `perception_eval`, `overlays`, `frame_quality`, `gt_apples`, `previews` or `sql`
name: no_kind
sources:
  - id: frames
    kind: mcap
    paths: [data/*.mcap]
stages:
  - id: quality
    inputs: [frames]
