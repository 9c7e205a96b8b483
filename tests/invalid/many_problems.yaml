# expect-error: many_problems.yaml: 11 problems found
# expect-error: many_problems.yaml:15:1: run_directory: unknown key `run_directory`
# expect-error: many_problems.yaml:20:24: sources[0].sync_tolerance_ms: wrong type: expected number, found string "fast"
# expect-error: many_problems.yaml:21:17: sources[0].on_corrupt: invalid value "maybe"; valid values are `fail` or `recover`
# expect-error: many_problems.yaml:23:7: sources[0].topics.colour: unknown key `colour`
# expect-error: many_problems.yaml:29:11: stages[0].kind: unknown stage kind `frame_qualty`
# expect-error: many_problems.yaml:31:5: stages[1]: missing required key `query`
# expect-error: many_problems.yaml:36:14: stages[2].inputs[0]: unknown input `cam2_sesions`
# expect-error: many_problems.yaml:38:9: stages[3].id: duplicate id `cam2` (first defined at 24:9)
# expect-error: many_problems.yaml:48:13: stages[5].inputs: inputs form a cycle: right -> left -> right
# expect-error: many_problems.yaml:52:13: stages[6].inputs: inputs form a cycle
# expect-error: many_problems.yaml:57:12: stages[7].query: the query does not plan: Schema error: No field named sync_dt
# Several independent problems at once: every one is reported, each at its own line:column.
name: many
run_directory: runs/many
sources:
  - id: frames
    kind: mcap
    paths: [data/*.mcap]
    sync_tolerance_ms: "fast"
    on_corrupt: maybe
    topics:
      colour: [/camera/color]
  - id: cam2
    kind: mcap
    paths: [data/cam2/*.mcap]
stages:
  - id: quality
    kind: frame_qualty
    inputs: [frames]
  - id: summary
    kind: sql
    inputs: [cam2]
  - id: per_session
    kind: sql
    inputs: [cam2_sesions]
    query: SELECT session FROM cam2_sesions
  - id: cam2
    kind: frame_quality
    inputs: [cam2]
  # Reads a broken source: not reported again (its problems are reported at the source).
  - id: by_frames
    kind: sql
    inputs: [frames_sessions]
    query: SELECT session FROM frames_sessions
  - id: left
    kind: sql
    inputs: [right]
    query: SELECT * FROM right
  - id: right
    kind: sql
    inputs: [left]
    query: SELECT * FROM left
  - id: worst
    kind: sql
    inputs: [cam2]
    query: SELECT max(sync_dt) AS worst FROM cam2
