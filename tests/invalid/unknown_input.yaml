# expect-error: :11:14: stages[0].inputs[0]: unknown input `frame`
# expect-error: tables defined in this file are `frames`, `frames_sessions`, `frames_unpaired` or `quality`
name: bad_input
sources:
  - id: frames
    kind: mcap
    paths: [data/*.mcap]
stages:
  - id: quality
    kind: frame_quality
    inputs: [frame]
