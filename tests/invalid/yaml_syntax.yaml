# expect-error: :8:7: (yaml): illegal placement of ':' indicator
# expect-error: the `[` opened at 7:12 is still open here
name: bad_yaml
sources:
  - id: frames
    kind: mcap
    paths: [data/*.mcap
stages: []
