#!/usr/bin/env bash
# The comparison on the one close-cooperation task this 2-core machine trains far enough for the algorithms to
# separate (docs/RESULTS.md, "close-1b2a-10"):
#   bash benchmarks/room_results.sh OUT_DIR STEPS_PER_CELL PARALLEL
# 1. `sosmarl compare` of sos (auto grouping), mappo and qmix on close-1b2a-10 (10x10 room, 1 box, 2 agents),
#    three seeds, STEPS_PER_CELL env steps per cell, PARALLEL cells at a time;
# 2. the grouping ablations (single, random, none) with the same settings;
# 3. every table and curve from the stored cells;
# 4. the groups GIF of the first seed's sos policy (paper figure 5);
# 5. generalisation (Table III's question at this scale): every policy played without retraining on a larger
#    room with twice the boxes and agents (14x14, 2 boxes, 4 agents, one goal, T = 100), 100 greedy episodes.
# Resumable like `sosmarl compare`: finished cells are kept.
set -euo pipefail
cd "$(dirname "$0")/.."
[[ $# -eq 3 ]] || { echo "usage: $0 OUT_DIR STEPS_PER_CELL PARALLEL" >&2; exit 2; }
out=$1; steps=$2; parallel=$3
sosmarl=.venv/bin/sosmarl
common=(--scenarios close-1b2a-10 --seeds 3 --budget-steps "$steps" --parallel "$parallel" --out "$out"
        --set cluster.num_cpus=2)
$sosmarl compare --algos sos,mappo,qmix --no-ablations "${common[@]}"
$sosmarl compare --algos sos-single,sos-random,sos-none "${common[@]}"
$sosmarl compare --tables-only --out "$out"
$sosmarl render --checkpoint "$out/runs/close-1b2a-10__sos__seed0" --scenario close-1b2a-10 --steps 40 --fps 4 \
    --out "$out/groups_close-1b2a-10.gif"
mkdir -p "$out/generalisation"
larger=(--set n_boxes=2 --set n_agents=4 --set height=14 --set width=14 --set max_steps=100)
for algo in sos sos-single sos-random sos-none mappo qmix; do
  for seed in 0 1 2; do
    cell=close-1b2a-10__${algo}__seed$seed
    result=$out/generalisation/$cell.json
    [[ -s $result ]] && continue
    $sosmarl eval --checkpoint "$out/runs/$cell" --scenario close-1b2a-10 "${larger[@]}" --episodes 100 --json \
        > "$result.part" && mv "$result.part" "$result"
  done
done
.venv/bin/python benchmarks/generalisation_table.py "$out"/generalisation/*.json
