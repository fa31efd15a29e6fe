#!/usr/bin/env bash
# The measurements of docs/RESULTS.md, in one command:
#   bash benchmarks/paper_results.sh OUT_DIR STEPS_PER_CELL PARALLEL [GEN_EPISODES]
# 1. `sosmarl compare` of sos, mappo and qmix on Table I's close-2b4a-30, close-4b8a-30 and normal-2b4a-30,
#    and of the grouping ablations (single, random, none) on close-2b4a-30; three seeds, STEPS_PER_CELL env steps
#    per cell, PARALLEL cells at a time (each on a local Ray cluster of its own); then Table V's latency;
# 2. generalisation (Table III): every close-2b4a-30 policy of sos, mappo and qmix played without retraining
#    on close-50b100a-100 (100x100, 50 boxes, 100 agents, T = 2000), GEN_EPISODES episodes each (default 5);
# 3. the groups GIF of the first seed's sos (auto grouping) policy on close-2b4a-30.
# Resumable like `sosmarl compare`: finished cells and existing generalisation results are kept.
set -euo pipefail
cd "$(dirname "$0")/.."
[[ $# -ge 3 ]] || { echo "usage: $0 OUT_DIR STEPS_PER_CELL PARALLEL [GEN_EPISODES]" >&2; exit 2; }
out=$1; steps=$2; parallel=$3; gen_episodes=${4:-5}
sosmarl=.venv/bin/sosmarl
common=(--seeds 3 --budget-steps "$steps" --parallel "$parallel" --out "$out" --set cluster.num_cpus=2)
# Table I's algorithms on its three scenarios first, then the grouping ablations on close-2b4a-30 (Table IV's
# question on the smallest close task), then every table from all stored cells.
$sosmarl compare --algos sos,mappo,qmix --no-ablations --scenarios close-2b4a-30,close-4b8a-30,normal-2b4a-30 \
    "${common[@]}"
$sosmarl compare --algos sos-single,sos-random,sos-none --scenarios close-2b4a-30 "${common[@]}"
$sosmarl compare --tables-only --out "$out" --latency
mkdir -p "$out/generalisation"
for algo in sos mappo qmix; do
  for seed in 0 1 2; do
    cell=close-2b4a-30__${algo}__seed$seed
    result=$out/generalisation/$cell.json
    [[ -s $result ]] && continue
    $sosmarl eval --checkpoint "$out/runs/$cell" --scenario close-50b100a-100 --episodes "$gen_episodes" --json \
        > "$result.part" && mv "$result.part" "$result"
  done
done
$sosmarl render --checkpoint "$out/runs/close-2b4a-30__sos__seed0" --scenario close-2b4a-30 --steps 60 --fps 5 \
    --out "$out/groups_close-2b4a-30.gif"
