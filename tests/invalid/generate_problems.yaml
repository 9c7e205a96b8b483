# expect-error: :11:7: sources[0].generate: missing required key `frames_per_session`
# expect-error: :11:17: sources[0].generate.sessions: -1 is less than the minimum of 1
# expect-error: :12:7: sources[0].generate.frames_per_sesion: unknown key `frames_per_sesion`; valid keys are `configs`, `frames_per_session`, `out_dir`, `seed`, `sessions` or `total_frames`
# The optional `generate` mapping is checked field by field (not "matches no schema").
name: bad_generate
sources:
  - id: frames
    kind: mcap
    paths: [data/gen/*.mcap]
    generate:
      sessions: -1
      frames_per_sesion: 30
      out_dir: data/gen
