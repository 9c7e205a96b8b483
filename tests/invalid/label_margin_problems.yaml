# expect-error: :16:13: stages[3].margin: data/arms/orchard_pprrr.urdf: joint `d2_reach` ranges over [0, 0.55]: a margin of 0.3 m on both sides leaves nothing (lower `margin.travel_margin_m`)
# expect-error: :21:16: stages[4].collision: invalid value "scene"; valid values are `margin` or `corridor`
name: label_margin_problems
sources:
  - id: frames
    kind: mcap
    paths: [data/*.mcap]
stages:
  - {id: detections, kind: detect, inputs: [frames]}
  - {id: candidates, kind: depth, inputs: [detections]}
  - {id: points, kind: project, inputs: [candidates]}
  - id: labels
    kind: label
    inputs: [points]
    # 0.3 m off both ends of d2's 0.55 m travel leaves no travel at all.
    margin: {travel_margin_m: 0.3}
  - id: labels_scene
    kind: label
    inputs: [points]
    # The collision rules are `margin` (the paper's) and `corridor`.
    collision: scene
