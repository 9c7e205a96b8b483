# expect-error: :9:7: sources[0].topics.colour: unknown key `colour`
# expect-error: valid keys are `depth`, `depth_info`, `ground_truth`, `rgb`, `rgb_info` or `tf`
name: typo
sources:
  - id: frames
    kind: mcap
    paths: [data/*.mcap]
    topics:
      colour: [/camera/color]
