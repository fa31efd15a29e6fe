#!/usr/bin/env bash
# A refactor's speed check: each benchmark at a BEFORE revision and at this checkout, alternating
# (before, after, before, after), in one run on the same machine, so that the two sides see the same load.
#
#   bash benchmarks/before_after.sh BEFORE_REV OUT_DIR ROUNDS "bench_env.py --quick" "bench_probe.py --skip-pool" ...
#
# BEFORE_REV is checked out in a temporary git worktree that uses this checkout's .venv; every command runs
# from the root of its side with NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1; its output goes to
# OUT_DIR/<bench>.<side>.<round>.txt. Nothing is compared automatically: the outputs are the figures.
set -euo pipefail
cd "$(dirname "$0")/.."
after=$(pwd)
[[ $# -ge 4 ]] || { echo "usage: $0 BEFORE_REV OUT_DIR ROUNDS 'BENCH ARGS' ..." >&2; exit 2; }
rev=$1; out=$(mkdir -p "$2" && cd "$2" && pwd); rounds=$3; shift 3
before=$(mktemp -d /tmp/before.XXXXXX)
git worktree add --detach -q "$before" "$rev"
trap 'git worktree remove --force "$before"' EXIT
ln -s "$after/.venv" "$before/.venv"
echo "before: $rev ($(git -C "$before" log -1 --format=%h)), after: $(git log -1 --format=%h)$(git diff --quiet || echo '+changes')" \
    | tee "$out/sides.txt"
for round in $(seq 1 "$rounds"); do
  for bench in "$@"; do
    name=$(basename "${bench%% *}" .py)
    for side in before after; do
      root=$before; [[ $side == after ]] && root=$after
      echo "round $round: $side $bench" >&2
      start=$(date +%s)
      (cd "$root" && NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 .venv/bin/python benchmarks/$bench) \
          > "$out/$name.$side.$round.txt" 2>&1 || echo "  exit $? (see $out/$name.$side.$round.txt)" >&2
      echo "  $(( $(date +%s) - start )) s" >&2
    done
  done
done
