# expect-error: :14:50: stages[3].inputs: input `candidates` has no column `reachable` (Boolean)
# expect-error: :16:12: report.enabled: wrong type: expected boolean, found string "sometimes"
# expect-error: :17:3: report.colour: unknown key `colour`; valid keys are `enabled` or `title`
name: report_problems
sources:
  - id: frames
    kind: mcap
    paths: [data/*.mcap]
stages:
  - {id: detections, kind: detect, inputs: [frames]}
  - {id: candidates, kind: depth, inputs: [detections]}
  - {id: points, kind: project, inputs: [candidates]}
  # The second input of an overlays stage must be a labels table.
  - {id: reach_overlays, kind: overlays, inputs: [points, candidates]}
report:
  enabled: sometimes
  colour: cyan
