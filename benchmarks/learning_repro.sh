#!/usr/bin/env bash
# A scenario's recipe through the real command, once per training seed, one run after another:
#   sosmarl train --scenario S --minutes M --set seed=K, then sosmarl eval (greedy and sampled, 200 fresh
#   episodes, evaluation seeds disjoint from training) of the final policy.
# Prints, per seed, the first periodic greedy evaluation at >= 90% success and the final evaluations.
# BUSY=1 holds one of the two cores with a busy loop for the whole time (as another user's job would).
# SETTINGS="key=value ..." adds --set overrides to every training run (a variant of the recipe).
#
#   [BUSY=1] [SETTINGS="..."] bash benchmarks/learning_repro.sh SCENARIO [SEEDS="0 1 2"] [MINUTES=10] [OUT=runs/repro-SCENARIO]
set -euo pipefail
cd "$(dirname "$0")/.."
scenario=${1:?usage: learning_repro.sh SCENARIO [SEEDS] [MINUTES] [OUT]}
seeds=${2:-0 1 2}
minutes=${3:-10}
out=${4:-runs/repro-$scenario}
mkdir -p "$out"
if [[ "${BUSY:-0}" == 1 ]]; then
  python3 -c 'while True: pass' &
  busy=$!
  trap 'kill $busy 2>/dev/null || true' EXIT
fi
extra=()
for setting in ${SETTINGS:-}; do
  extra+=(--set "$setting")
done
for seed in $seeds; do
  dir="$out/seed$seed"
  rm -rf "$dir"
  .venv/bin/sosmarl train --scenario "$scenario" --minutes "$minutes" --set "seed=$seed" "${extra[@]}" --run-dir "$dir" \
    > "$dir.log" 2>&1
  .venv/bin/sosmarl eval --checkpoint "$dir" --scenario "$scenario" --episodes 200 --json > "$dir/eval_greedy.json"
  .venv/bin/sosmarl eval --checkpoint "$dir" --scenario "$scenario" --episodes 200 --sample --json \
    > "$dir/eval_sampled.json"
  .venv/bin/python - "$dir" <<'PY'
import json, sys
from pathlib import Path
run = Path(sys.argv[1])
rows = [json.loads(line) for line in (run / "eval.jsonl").read_text().splitlines() if line.strip()]
first = next((r for r in rows if r["success_rate"] >= 0.9), None)
best = max(rows, key=lambda r: r["success_rate"])
greedy = json.loads((run / "eval_greedy.json").read_text())
sampled = json.loads((run / "eval_sampled.json").read_text())
where = "never" if first is None else f"{first['wall_seconds']:.0f} s ({first['env_steps']} env steps)"
print(f"{run}: first periodic greedy >= 90% at {where}; best {best['success_rate']:.0%} at "
      f"{best['wall_seconds']:.0f} s; last {rows[-1]['success_rate']:.0%}; final policy over 200 fresh episodes: "
      f"greedy {greedy['success_rate']:.1%} {greedy['success_ci95']}, sampled {sampled['success_rate']:.1%}")
PY
done
