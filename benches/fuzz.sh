#!/usr/bin/env bash
# Run every fuzz target of examples/fuzz.rs for SECONDS each (default 600), as many at once as
# the machine has cores, and print each target's summary line (inputs run, findings, peak memory).
# Findings go to runs/fuzz/<target>/; the exit status is 1 if any target found anything.
#
#   benches/fuzz.sh [SECONDS] [TARGET...]
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-600}
shift || true
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    targets=(mcap cdr ros2 image pipeline calibration)
fi
cargo build --example fuzz
bin=target/debug/examples/fuzz
out=runs/fuzz
mkdir -p "$out"
jobs=$(nproc 2>/dev/null || echo 2)
status=0
running=0
for t in "${targets[@]}"; do
    ("$bin" --seconds "$seconds" --out "$out" "$t" >"$out/$t.summary" 2>"$out/$t.log"; echo $? >"$out/$t.status") &
    running=$((running + 1))
    if [ "$running" -ge "$jobs" ]; then
        wait -n || true
        running=$((running - 1))
    fi
done
wait || true
for t in "${targets[@]}"; do
    if [ "$(cat "$out/$t.status" 2>/dev/null)" != 0 ]; then
        status=1
        echo "$t: stopped with status $(cat "$out/$t.status" 2>/dev/null || echo '?'); see $out/$t.log" >&2
        tail -3 "$out/$t.log" >&2 || true
    fi
    cat "$out/$t.summary" 2>/dev/null || true
done
exit $status
