# expect-error: :17:11: stages[3].urdf: tests/fixtures/arms/rrrrr.urdf: the analytic oracle needs a prismatic, prismatic, revolute, revolute, revolute chain
# expect-error: :22:11: stages[4].urdf: URDF file `data/arms/no_such_arm.urdf` does not exist
name: label_arm_problems
sources:
  - id: frames
    kind: mcap
    paths: [data/*.mcap]
stages:
  - {id: detections, kind: detect, inputs: [frames]}
  - {id: candidates, kind: depth, inputs: [detections]}
  - {id: points, kind: project, inputs: [candidates]}
  - id: labels
    kind: label
    inputs: [points]
    oracle: analytic
    # A five-revolute arm is no PPRRR: the analytic oracle refuses it (numeric would take it).
    urdf: tests/fixtures/arms/rrrrr.urdf
  - id: labels_missing
    kind: label
    inputs: [points]
    oracle: numeric
    urdf: data/arms/no_such_arm.urdf
