# expect-error: stage id `cam_sessions` clashes with a table of `cam`
name: clash
sources:
  - id: cam
    kind: mcap
    paths: [bags/*.mcap]
stages:
  - id: cam_sessions
    kind: sql
    inputs: [cam]
    query: SELECT session, count(*) AS n FROM cam GROUP BY session
