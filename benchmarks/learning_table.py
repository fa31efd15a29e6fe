"""Markdown table of learning-benchmark results: one row per ``bench_learning.py`` output (OUT.json).

Usage::

    python benchmarks/learning_table.py --label recipe runs/abl/recipe-s0.json runs/abl/recipe-s1.json \\
        --label no-replay runs/abl/norep-s0.json ...

Each ``--label`` names the variant of the files that follow it; the table gives, per variant, the seeds,
how many reached 90% greedy success, the best and the final greedy success (mean over seeds), and the
median training time to 90% over the seeds that reached it.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path


def _variants(argv: list[str]) -> list[tuple[str, list[Path]]]:
    out: list[tuple[str, list[Path]]] = []
    it = iter(argv)
    for token in it:
        if token == "--label":
            out.append((next(it), []))
        elif not out:
            raise SystemExit("error: give --label NAME before the files of each variant")
        else:
            out[-1][1].append(Path(token))
    return out


def row(label: str, files: list[Path]) -> str:
    runs = [json.loads(f.read_text()) for f in files]
    best = [r["summary"]["best_success"] for r in runs]
    final = [r["curve"][-1]["success_rate"] for r in runs]
    hits = [r["summary"]["first_90"] for r in runs if r["summary"]["first_90"] is not None]
    times = [h["train_seconds"] for h in hits]
    median = f"{statistics.median(times):.0f} s" if times else "never"
    return (f"| {label} | {len(runs)} | {len(hits)}/{len(runs)} | {statistics.mean(best):.2f} | "
            f"{statistics.mean(final):.2f} | {median} |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     usage="%(prog)s --label NAME FILE.json [FILE.json ...] [--label NAME ...]")
    # The --label groups are read by hand: argparse cannot collect repeated "--label NAME files..." groups.
    _, items = parser.parse_known_args(argv)
    variants = _variants(items)
    if not variants:
        raise SystemExit("error: no --label given")
    print("| variant | seeds | reached 90% | best greedy success | final greedy success | median time to 90% |")
    print("|---|---|---|---|---|---|")
    for label, files in variants:
        print(row(label, files))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
