# expect-error: :11:13: stages[0].inputs: inputs form a cycle: b -> a -> b
# expect-error: :15:13: stages[1].inputs: inputs form a cycle
name: cycle
sources:
  - id: frames
    kind: mcap
    paths: [data/*.mcap]
stages:
  - id: a
    kind: sql
    inputs: [frames, b]
    query: SELECT f.session FROM frames f JOIN b ON f.session = b.session
  - id: b
    kind: sql
    inputs: [a]
    query: SELECT session FROM a
