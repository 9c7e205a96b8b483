# expect-error: :11:9: stages[1].id: duplicate id `quality` (first defined at 8:9)
name: duplicate_id
sources:
  - id: frames
    kind: mcap
    paths: [data/*.mcap]
stages:
  - id: quality
    kind: frame_quality
    inputs: [frames]
  - id: quality
    kind: sql
    inputs: [frames]
    query: SELECT session, count(*) AS n FROM frames GROUP BY session
