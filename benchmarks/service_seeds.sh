#!/usr/bin/env bash
# A scenario's recipe through the real command, several training seeds, JOBS runs at a time (2 on 2 cores):
#   sosmarl train --scenario S --steps N --set seed=K [--set k=v ...] --run-dir OUT/seedK
# then, per seed, `sosmarl eval` (500 greedy episodes, evaluation seeds disjoint from training) of the final
# policy file (with learner.ema_decay: the moving average) and of the newest weights (the final checkpoint).
#
#   [JOBS=2] [SETTINGS="key=value ..."] bash benchmarks/service_seeds.sh SCENARIO STEPS OUT "SEEDS"
#
# Afterwards: python benchmarks/plot_run.py OUT/seed* OUT/curves.png; each OUT/seedK/ holds eval.jsonl (the
# periodic greedy evaluations, env steps and wall seconds), eval_final.json and eval_newest.json.
set -euo pipefail
cd "$(dirname "$0")/.."
scenario=${1:?usage: service_seeds.sh SCENARIO STEPS OUT SEEDS}
steps=${2:?usage: service_seeds.sh SCENARIO STEPS OUT SEEDS}
out=${3:?usage: service_seeds.sh SCENARIO STEPS OUT SEEDS}
seeds=${4:?usage: service_seeds.sh SCENARIO STEPS OUT SEEDS}
jobs=${JOBS:-2}
mkdir -p "$out"
extra=""
for setting in ${SETTINGS:-}; do
  extra+=" --set $setting"
done

run_seed() {
  local seed=$1 dir="$out/seed$1"
  rm -rf "$dir"
  # shellcheck disable=SC2086  # the settings are words on purpose
  .venv/bin/sosmarl train --scenario "$scenario" --steps "$steps" --set "seed=$seed" $extra --run-dir "$dir" \
    > "$dir.log" 2>&1 || { echo "FAILED seed $seed (see $dir.log)"; return 1; }
  .venv/bin/sosmarl eval --checkpoint "$dir/policy.safetensors" --scenario "$scenario" --episodes 500 --json \
    > "$dir/eval_final.json"
  local newest
  newest=$(ls "$dir"/checkpoints/ckpt_*.pt | sort -V | tail -1)
  .venv/bin/sosmarl eval --checkpoint "$newest" --scenario "$scenario" --episodes 500 --json > "$dir/eval_newest.json"
  echo "done seed $seed"
}
export -f run_seed
export scenario steps out extra
printf '%s\n' $seeds | xargs -P "$jobs" -I{} bash -c 'run_seed {}'
