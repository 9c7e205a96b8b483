# expect-error: :7:24: sources[0].sync_tolerance_ms: wrong type: expected number, found string "fast"
name: wrong_type
sources:
  - id: frames
    kind: mcap
    paths: [data/*.mcap]
    sync_tolerance_ms: "fast"
