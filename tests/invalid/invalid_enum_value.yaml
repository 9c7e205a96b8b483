# expect-error: :8:17: sources[0].on_corrupt: invalid value "maybe"
# expect-error: valid values are `fail` or `recover`
name: bad_enum
sources:
  - id: frames
    kind: mcap
    paths: [data/*.mcap]
    on_corrupt: maybe
