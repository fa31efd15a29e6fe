"""The generalisation row of docs/RESULTS.md (paper Table III) from `sosmarl eval --json` results.

    python benchmarks/generalisation_table.py OUT/generalisation/*.json

Each file is one trained policy (``<scenario>__<algo>__seed<k>.json``) played on a larger scenario; prints a
Markdown table with one row per algorithm: success and reach rate, mean over the seeds (and per seed).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from actors.comparison_tables import PAPER_ROW_NAMES as NAMES  # noqa: E402  (the compare tables' row names)


def main(paths: list[str]) -> int:
    if not paths:
        print("usage: generalisation_table.py RESULT.json ...", file=sys.stderr)
        return 2
    rows: dict[str, list[dict]] = {}
    scenario, episodes = "", set()
    for path in sorted(paths):
        _, algo, seed = Path(path).stem.split("__")
        result = json.loads(Path(path).read_text())
        scenario = result["scenario"]
        episodes.add(result["episodes"])
        rows.setdefault(algo, []).append({"seed": seed.removeprefix("seed"), **result})
    print(f"| algorithm | {scenario}: S-rate | R-rate | per seed (S / R) |")
    print("|---|---|---|---|")
    for algo in [a for a in NAMES if a in rows] + sorted(a for a in rows if a not in NAMES):
        runs = rows[algo]
        s = sum(r["success_rate"] for r in runs) / len(runs)
        r_ = sum(r["reach_rate"] for r in runs) / len(runs)
        per = ", ".join(f"{r['success_rate']:.0%} / {r['reach_rate']:.1%}" for r in runs)
        print(f"| {NAMES.get(algo, algo)} | {s:.0%} | {r_:.1%} | {per} |")
    print(f"\n{len(paths)} policies, {'/'.join(str(e) for e in sorted(episodes))} episodes each")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
