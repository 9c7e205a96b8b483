# expect-error: :9:5: stages[0].model: `detector: onnx` needs `model:`
# expect-error: :15:13: stages[1].inputs: input `frames` has no column `det` (UInt32)
name: onnx_without_model
sources:
  - id: frames
    kind: mcap
    paths: [data/*.mcap]
stages:
  - id: detections
    kind: detect
    inputs: [frames]
    detector: onnx
  - id: candidates
    kind: depth
    inputs: [frames]
    mapping: registered
