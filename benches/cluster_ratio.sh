#!/usr/bin/env bash
# The overhead of the distributed path on one machine: a pipeline's frame pass run locally and on
# a local Ballista cluster (a scheduler and two executors on 127.0.0.1), from the same recordings
# and the same binary, into two fresh run directories.
#
#   benches/cluster_ratio.sh [PIPELINE] [BINARY]
#
# PIPELINE defaults to pipelines/orchard.yaml, BINARY to target/release/reachflow. Only the
# pipeline's sources and frame stages run (its table stages, experiments and report are left out,
# so the figure is the frame pass's); its recordings must exist (run it once first). Prints both
# wall times and their ratio. Run from the repository's root; everything it starts it stops.
set -euo pipefail

pipeline=${1:-pipelines/orchard.yaml}
bin=${2:-target/release/reachflow}
work=$(mktemp -d "${TMPDIR:-/tmp}/cluster-ratio.XXXXXX")
pids=()
cleanup() {
    for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
    # KEEP=1 keeps the runs and the nodes' logs.
    if [ -z "${KEEP:-}" ]; then rm -rf "$work"; else echo "kept $work" >&2; fi
}
trap cleanup EXIT

# The pipeline with its frame stages only, into run directories under $work.
frames_only() {
    python3 - "$pipeline" "$1" <<'PY'
import re, sys
text = open(sys.argv[1]).read()
out, skip = [], False
for line in text.splitlines():
    if not line.startswith(" ") and line.strip():
        skip = line.startswith(("experiments:", "report:"))
    if not skip:
        out.append(line)
text = "\n".join(out) + "\n"
# Table stages (sql, envelope) read whole tables: left out, the figure is the frame pass's.
blocks = re.split(r"(?m)^(?=  - id: )", text)
keep = [b for b in blocks if not re.search(r"(?m)^    kind: (sql|envelope)\s*$", b)]
text = "".join(keep)
text = re.sub(r"(?m)^run_dir: .*$", "run_dir: " + sys.argv[2], text)
print(text, end="")
PY
}

frames_only "$work/local" >"$work/local.yaml"
frames_only "$work/cluster" >"$work/cluster.yaml"

port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
sched=$(port)
"$bin" cluster scheduler --bind "127.0.0.1:$sched" >"$work/scheduler.log" 2>&1 &
pids+=($!)
sleep 2
for i in 1 2; do
    "$bin" cluster executor --scheduler "127.0.0.1:$sched" --bind "127.0.0.1:$(port)" \
        --work-dir "$work/executor-$i" >"$work/executor-$i.log" 2>&1 &
    pids+=($!)
done
sleep 3

"$bin" run "$work/local.yaml" --progress quiet >"$work/local.out"
"$bin" run "$work/cluster.yaml" --progress quiet --cluster "df://127.0.0.1:$sched" >"$work/cluster.out"
echo "local run:"; cat "$work/local.out"; echo "cluster run:"; cat "$work/cluster.out"
# The frame pass's time: every frame stage's summary line shows it (the source's line is the
# recording and index, left out).
python3 - "$work/local.out" "$work/cluster.out" <<'PY'
import re, sys
def frame_pass(path):
    times = [float(m.group(2)) for m in
             (re.match(r"\s+(\S+)\s+(?!mcap|folders)\S+\s+ran in ([0-9.]+) s", l)
              for l in open(path)) if m]
    return max(times)
local, cluster = frame_pass(sys.argv[1]), frame_pass(sys.argv[2])
print(f"frame pass, local: {local:.1f} s; on a 2-executor cluster on this machine: {cluster:.1f} s; "
      f"ratio {cluster / local:.2f}")
PY
