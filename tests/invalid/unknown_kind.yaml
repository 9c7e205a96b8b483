# expect-error: :10:11: stages[0].kind: unknown stage kind `frame_qualty`
# expect-error: stage kinds are `detect`, `depth`, `project`, `featurize`, `label`, `envelope`, `filter`, `perception_eval`, `overlays`, `frame_quality`, `gt_apples`, `previews` or `sql`
name: bad_kind
sources:
  - id: frames
    kind: mcap
    paths: [data/*.mcap]
stages:
  - id: quality
    kind: frame_qualty
    inputs: [frames]
