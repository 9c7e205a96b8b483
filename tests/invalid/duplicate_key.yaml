# expect-error: :8:5: (yaml): duplicate key `sync_tolerance_ms` (first at 7:5)
name: duplicate_key
sources:
  - id: frames
    kind: mcap
    paths: [data/*.mcap]
    sync_tolerance_ms: 20
    sync_tolerance_ms: 30
