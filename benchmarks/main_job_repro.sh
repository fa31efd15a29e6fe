#!/usr/bin/env bash
# The README main job, run N times from scratch the way a new user runs it, on a busy machine:
# a busy-loop process holds one of the two cores for the whole time (as another user's job would).
# Prints, per run, the first greedy evaluation at 100% success (wall seconds and env steps) and the final one.
#
#   bash benchmarks/main_job_repro.sh [RUNS=3] [MINUTES=4] [OUT=runs/main-job-repro]
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:-3}
minutes=${2:-4}
out=${3:-runs/main-job-repro}
mkdir -p "$out"
python3 -c 'while True: pass' &
busy=$!
trap 'kill $busy 2>/dev/null || true' EXIT
for i in $(seq 1 "$runs"); do
  dir="$out/run$i"
  rm -rf "$dir"
  .venv/bin/sosmarl train --scenario arena-1b2a-10 --minutes "$minutes" --run-dir "$dir" --gif "$dir/trained.gif" \
    > "$dir.log" 2>&1
  .venv/bin/python - "$dir" <<'EOF'
import json, sys
from pathlib import Path
rows = [json.loads(line) for line in (Path(sys.argv[1]) / "eval.jsonl").read_text().splitlines() if line.strip()]
first = next((r for r in rows if r["success_rate"] >= 1.0), None)
last = rows[-1]
where = "never" if first is None else f"{first['wall_seconds']:.0f} s ({first['env_steps']} env steps)"
print(f"{sys.argv[1]}: first 100% greedy success at {where}; final {last['success_rate']:.0%} over "
      f"{last['episodes']} episodes")
EOF
done
