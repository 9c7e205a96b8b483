# expect-error: :4:5: sources[0]: missing required key `paths`
name: no_paths
sources:
  - id: frames
    kind: mcap
    sync_tolerance_ms: 20
