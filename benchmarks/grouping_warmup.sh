#!/usr/bin/env bash
# The grouping warm-up experiment of docs/RESULTS.md ("close-1b2a-10"), with the existing commands only:
#   bash benchmarks/grouping_warmup.sh OUT_DIR WARM_STEPS TOTAL_STEPS [SEEDS]
# Per seed (two at a time): `sosmarl train` of close-1b2a-10 with random grouping and the probe pool (the
# scorers learn from grouped play) for WARM_STEPS env steps, then `--resume` with the learned (auto) grouping
# up to TOTAL_STEPS, then `sosmarl eval` of the final policy (100 greedy episodes, the evaluation seeds) into
# OUT_DIR/<seed>.eval.json and `benchmarks/group_stats.py` (sampled play) into OUT_DIR/<seed>.groups.json.
# The settings are those of the `sos` cell of `sosmarl compare` (the recipe, auto grouping, one probe worker).
set -euo pipefail
cd "$(dirname "$0")/.."
[[ $# -ge 3 ]] || { echo "usage: $0 OUT_DIR WARM_STEPS TOTAL_STEPS [SEEDS]" >&2; exit 2; }
out=$1; warm=$2; total=$3; seeds=${4:-"0 1 2"}
mkdir -p "$out"
one() {
  local seed=$1 run=$out/seed$1
  if [[ ! -f $run/config.yaml ]]; then
    .venv/bin/sosmarl train --scenario close-1b2a-10 --run-dir "$run" --steps "$warm" --set seed="$seed" \
        --set grouping.mode=random --set probe.num_workers=1 --set cluster.num_cpus=2 > "$out/seed$seed.log" 2>&1
  fi
  .venv/bin/sosmarl train --resume "$run" --steps "$total" --set grouping.mode=auto >> "$out/seed$seed.log" 2>&1
  .venv/bin/sosmarl eval --checkpoint "$run" --scenario close-1b2a-10 --episodes 100 --json > "$out/seed$seed.eval.json"
  .venv/bin/python benchmarks/group_stats.py --checkpoint "$run" --scenario close-1b2a-10 --episodes 50 --sample \
      > "$out/seed$seed.groups.json"
}
running=0
for seed in $seeds; do
  one "$seed" &
  running=$((running + 1))
  if (( running == 2 )); then wait -n; running=$((running - 1)); fi
done
wait
cat "$out"/seed*.eval.json
