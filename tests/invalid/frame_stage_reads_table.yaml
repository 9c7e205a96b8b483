# expect-error: :14:13: stages[1].inputs: input `per_session` is not a frames table
name: frame_stage_reads_table
sources:
  - id: frames
    kind: mcap
    paths: [data/*.mcap]
stages:
  - id: per_session
    kind: sql
    inputs: [frames]
    query: SELECT session, frame FROM frames
  - id: quality
    kind: frame_quality
    inputs: [per_session]
