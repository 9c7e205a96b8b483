# expect-error: :10:7: sources[0].generate: `no_such_orchard` is neither a built-in orchard configuration (standard, young_narrow, tall_dense, varying_distance) nor a file of parameters
# An orchard configuration is a built-in name or a file of parameters; the source's problem is
# its own (the stages reading it are not reported again).
name: generate_unknown_config
sources:
  - id: frames
    kind: mcap
    paths: [data/generate_unknown_config/*.mcap]
    generate:
      configs: [young_narrow, no_such_orchard]
      sessions: 1
      frames_per_session: 10
      out_dir: data/generate_unknown_config
stages:
  - {id: detections, kind: detect, inputs: [frames]}
