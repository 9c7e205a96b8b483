# expect-error: :12:12: stages[0].query: the query does not plan
# expect-error: No field named sync_dt. Did you mean 'frames.sync_dt_ms'?
name: sql_unknown_column
sources:
  - id: frames
    kind: mcap
    paths: [data/*.mcap]
stages:
  - id: summary
    kind: sql
    inputs: [frames]
    query: SELECT session, max(sync_dt) AS worst FROM frames GROUP BY session
