#!/usr/bin/env bash
# The ablation table of docs/LEARNING.md: every variant of the recipe, the same seeds, the same budget in
# learner updates (so that the outcome does not depend on the machine's load), in-process
# (benchmarks/bench_learning.py), JOBS runs at a time, seed-major (every variant's seed 0 first), so that
# a stopped table still holds every variant.
#
#   [JOBS=2] [UPDATES=500] [EVAL_UPDATES=100] [SEEDS="0 1 2"] [VARIANTS=FILE] bash benchmarks/learning_ablation.sh SCENARIO OUT
#
# The variants are the lines "name: key=value ..." of VARIANTS (default benchmarks/ablations.txt; an empty
# setting list is the recipe itself). A run whose OUT/NAME-sSEED.json exists is skipped: the table can be built over sittings.
# Afterwards: python benchmarks/learning_table.py --label NAME OUT/NAME-s*.json ...
set -euo pipefail
cd "$(dirname "$0")/.."
scenario=${1:?usage: learning_ablation.sh SCENARIO OUT}
out=${2:?usage: learning_ablation.sh SCENARIO OUT}
jobs=${JOBS:-2}
updates=${UPDATES:-500}
eval_updates=${EVAL_UPDATES:-100}
seeds=${SEEDS:-0 1 2}
variants=${VARIANTS:-benchmarks/ablations.txt}
mkdir -p "$out"
config=()
[[ -f "configs/$scenario.yaml" ]] && config=(--config "configs/$scenario.yaml")

queue="$out/queue.txt"
: > "$queue"
for seed in $seeds; do
  while IFS= read -r line; do
    [[ -z "$line" || "$line" == \#* ]] && continue
    name=${line%%:*}
    settings=${line#*:}
    [[ -f "$out/$name-s$seed.json" ]] && continue
    sets=""
    for setting in $settings; do
      sets+=" --set $setting"
    done
    echo "$name $seed$sets" >> "$queue"
  done < "$variants"
done

run_one() {
  local name=$1 seed=$2
  shift 2
  .venv/bin/python benchmarks/bench_learning.py --scenario "$scenario" "${config[@]}" --minutes 1000 \
    --updates "$updates" --eval-updates "$eval_updates" --set "seed=$seed" "$@" --out "$out/$name-s$seed" \
    > "$out/$name-s$seed.log" 2>&1 && echo "done $name seed $seed" || echo "FAILED $name seed $seed (see $out/$name-s$seed.log)"
}
export -f run_one
export scenario out updates eval_updates
export config_flags="${config[*]}"
# xargs runs JOBS lines of the queue at a time; each line is "name seed --set k=v ...".
xargs -P "$jobs" -L 1 bash -c 'config=($config_flags); run_one "$@"' _ < "$queue"
