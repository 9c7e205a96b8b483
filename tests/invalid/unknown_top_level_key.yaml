# expect-error: :8:1: stagse: unknown key `stagse`
# expect-error: valid keys are `experiments`, `name`, `report`, `run_dir`, `sources` or `stages`
name: typo
sources:
  - id: frames
    kind: mcap
    paths: [data/*.mcap]
stagse: []
