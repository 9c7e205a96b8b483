# expect-error: :8:12: sources[0].paths: [] has less than 1 item
# expect-error: sources[1].topics.rgb
# expect-error: sources[1].generate.sessions
name: source_lists_and_counts
sources:
  - id: frames
    kind: mcap
    paths: []
  - id: other
    kind: mcap
    paths: [data/*.mcap]
    topics: {rgb: []}
    generate: {sessions: 0, frames_per_session: 3, out_dir: data}
stages:
  - {id: points, kind: project, inputs: [candidates]}
  - {id: detections, kind: detect, inputs: [frames]}
  - {id: candidates, kind: depth, inputs: [detections]}
  - {id: features, kind: featurize, inputs: [points]}
  - {id: labels, kind: label, inputs: [points]}
