# expect-error: :8:5: sources[0].sync_tolerance: unknown key `sync_tolerance`
# expect-error: valid keys are `generate`, `id`, `kind`, `on_corrupt`, `paths`, `sync_tolerance_ms` or `topics`
name: typo
sources:
  - id: frames
    kind: mcap
    paths: [data/*.mcap]
    sync_tolerance: 20
