"""Learning smoke benchmark: train SOS-MARL in-process (no Ray) for a wall-clock budget and record the curve.

It runs the classes the service runs: :class:`actors.rollout.RolloutWorker`
replicas produce trajectory batches with the latest weights, the
:class:`learner.update.Learner` updates from them, and, when the grouping
uses the scoring nets (``auto``) and ``probe.num_workers > 0``, an in-process
:class:`actors.probe.ProbeWorker` labels the rollouts' probe requests and the
scoring nets take ``learner.scoring_steps`` steps from a
:class:`learner.scoring_update.ScoringReplay` after every update (as
``actors.ray_actors.LearnerActor`` does). Every ``--eval-seconds`` of
training the policy is evaluated greedily (``actors.evaluation.evaluate_policy``,
``limits.eval_episodes`` episodes, fixed seed); evaluation time is excluded
from the training clock.

Usage::

    python benchmarks/bench_learning.py --scenario close-1b2a-10 --minutes 5 --out runs/bench/curve
    python benchmarks/bench_learning.py --map tiny.txt --max-steps 30 --minutes 3 --out /tmp/tiny \\
        --set grouping.mode=single --set learner.critic_epochs=12

writes ``OUT.json`` (config, machine, curve), ``OUT.safetensors`` (the final policy) and ``OUT.png`` (success and reach
vs env steps and vs wall time) and prints one line per evaluation.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from actors.evaluation import evaluate_policy  # noqa: E402
from actors.probe import ProbeWorker  # noqa: E402
from actors.rollout import RolloutSettings, RolloutWorker  # noqa: E402
from actors.run_config import RunConfig, load_run_config, rollout_settings, run_config_dict  # noqa: E402
from env_server.scenarios import Scenario, apply_overrides, get_scenario, scenario_from_ascii  # noqa: E402
from learner.config import GroupingMode  # noqa: E402
from learner.policy import Policy  # noqa: E402
from learner.scoring_update import ScoringReplay, scoring_step  # noqa: E402
from learner.update import Learner  # noqa: E402


@dataclass(frozen=True)
class CurvePoint:
    """One greedy evaluation during training."""

    env_steps: int
    """Environment steps (all copies) learned from so far."""
    train_seconds: float
    """Training wall time so far (evaluation excluded)."""
    updates: int
    """Learner updates so far."""
    success_rate: float
    """Greedy success rate over the evaluation episodes."""
    reach_rate: float
    """Greedy mean fraction of boxes delivered."""
    mean_return: float
    """Greedy mean team return."""
    train_success: float
    """Success rate of the (sampled) training episodes finished since the previous point."""
    entropy: float
    """Mean policy entropy of the last update."""


def _scenario(args: argparse.Namespace, config: RunConfig) -> Scenario:
    if args.map:
        return scenario_from_ascii(Path(args.map).read_text(), args.mode, args.max_steps)
    return apply_overrides(get_scenario(config.scenario), config.scenario_set)


def train(config: RunConfig, scenario: Scenario, minutes: float, eval_seconds: float,
          save: Path | None = None, max_updates: int = 0, eval_updates: int = 0) -> list[CurvePoint]:
    """Train for ``minutes`` of wall time; returns the evaluation curve (first point before any update).

    With ``max_updates`` > 0 the budget is that many updates instead, and with ``eval_updates`` > 0 the
    evaluations come every that many updates: a budget in updates compares variants on a machine too busy
    for wall-time budgets. With ``save``, the final policy is written there (safetensors weights, as the
    service's policy file)."""
    torch.set_num_threads(config.learner.threads)
    torch.manual_seed(config.seed)
    uses_scores = config.grouping.mode is GroupingMode.AUTO and config.probe.num_workers > 0
    settings = rollout_settings(config, seed=config.seed + 1,
                                probe_fraction=config.probe.request_fraction if uses_scores else 0.0)
    workers = [
        RolloutWorker(i, scenario, RolloutSettings(**{**settings.__dict__, "seed": settings.seed + 1000 * i}),
                      config.model, config.grouping)
        for i in range(config.rollout.num_workers)
    ]
    learner = Learner(Policy(config.model, config.grouping, seed=config.seed), config.learner, config.loss,
                      seed=config.seed)
    probe = ProbeWorker(scenario, config.probe.labels, layout_seed=config.map_seed,
                        obs_boxes=config.model.obs_boxes, seed=config.seed) if uses_scores else None
    replay = ScoringReplay(config.learner.label_replay_capacity, config.learner.label_replay_capacity,
                           config.probe.labels.window)
    scoring_rng = np.random.default_rng(config.seed + 17)
    curve: list[CurvePoint] = []
    env_steps, train_seconds, entropy = 0, 0.0, float("nan")
    finished: list[np.ndarray] = []

    def evaluate() -> None:
        result = evaluate_policy(learner.policy, learner.version, scenario, config.map_seed,
                                 config.limits.eval_episodes, seed=12345)
        learner.policy.train()
        recent = np.concatenate(finished) if finished else np.zeros(0, bool)
        finished.clear()
        point = CurvePoint(env_steps, train_seconds, learner.updates, result.success_rate, result.reach_rate,
                           result.mean_return, float(recent.mean()) if recent.size else float("nan"), entropy)
        curve.append(point)
        print(f"steps {point.env_steps:8d}  train {point.train_seconds:6.0f}s  updates {point.updates:4d}  "
              f"greedy success {point.success_rate:.2f}  reach {point.reach_rate:.2f}  "
              f"return {point.mean_return:6.2f}  train success {point.train_success:.2f}  "
              f"entropy {point.entropy:.2f}  radius {workers[0].curriculum_radius}", flush=True)

    evaluate()
    next_eval = eval_seconds
    turn = 0
    while (learner.updates < max_updates) if max_updates > 0 else (train_seconds < minutes * 60.0):
        start = time.perf_counter()
        worker = workers[turn % len(workers)]
        turn += 1
        worker.set_weights(learner.weights())
        batch, requests = worker.rollout_with_probes()
        stats = learner.update(batch)
        if probe is not None:
            for request in requests:
                replay.add(probe.compute(request))
            if config.learner.scoring_steps and len(replay) >= config.learner.scoring_batch:
                for _ in range(config.learner.scoring_steps):
                    sample = replay.sample(config.learner.scoring_batch, config.learner.scoring_batch, scoring_rng)
                    scoring_step(learner.policy, learner.scoring_optimizer, sample, config.loss)
        train_seconds += time.perf_counter() - start
        env_steps += batch.env_steps
        entropy = stats.losses.get("entropy", float("nan"))
        finished.append(batch.episodes.success)
        if eval_updates > 0:
            if learner.updates % eval_updates == 0:
                evaluate()
        elif train_seconds >= next_eval:
            evaluate()
            next_eval += eval_seconds
    if not curve or curve[-1].updates != learner.updates:
        evaluate()
    if save is not None:
        save.parent.mkdir(parents=True, exist_ok=True)
        learner.policy.save(save, learner.version)
    return curve


def plot(curve: list[CurvePoint], title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, x, label in ((axes[0], [p.env_steps for p in curve], "env steps"),
                         (axes[1], [p.train_seconds / 60 for p in curve], "training minutes")):
        ax.plot(x, [p.success_rate for p in curve], "o-", label="greedy success")
        ax.plot(x, [p.reach_rate for p in curve], "s--", label="greedy reach")
        ax.set_xlabel(label)
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("rate (20 greedy episodes)" if curve else "rate")
    axes[0].legend(loc="lower right")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="close-1b2a-10", help="registry scenario (ignored with --map)")
    parser.add_argument("--map", default="", help="ASCII map file instead of a registry scenario")
    parser.add_argument("--mode", default="close", help="mode of an ASCII map")
    parser.add_argument("--max-steps", type=int, default=30, help="step limit of an ASCII map")
    parser.add_argument("--minutes", type=float, default=5.0, help="training wall-time budget")
    parser.add_argument("--eval-seconds", type=float, default=20.0, help="training seconds between evaluations")
    parser.add_argument("--updates", type=int, default=0,
                        help="budget in learner updates instead of --minutes (for a busy machine)")
    parser.add_argument("--eval-updates", type=int, default=0,
                        help="updates between evaluations instead of --eval-seconds")
    parser.add_argument("--config", default=None, help="RunConfig YAML")
    parser.add_argument("--set", action="append", default=[], help="RunConfig override key=value (repeatable)")
    parser.add_argument("--out", required=True, help="output path stem: writes OUT.json and OUT.png")
    args = parser.parse_args(argv)
    overrides = [f"scenario={args.scenario}", *args.set]
    config = load_run_config(args.config, overrides)
    scenario = _scenario(args, config)
    machine = {"processor": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
               "torch_threads": config.learner.threads, "python": platform.python_version(),
               "torch": torch.__version__}
    print(f"scenario {scenario.name} ({scenario.mode.value}, T={scenario.max_steps}); machine {machine}", flush=True)
    out = Path(args.out)
    curve = train(config, scenario, args.minutes, args.eval_seconds, save=out.with_suffix(".safetensors"),
                  max_updates=args.updates, eval_updates=args.eval_updates)
    out.parent.mkdir(parents=True, exist_ok=True)
    best = max((p.success_rate for p in curve), default=0.0)
    first = next((p for p in curve if p.success_rate >= 0.9), None)
    summary = {"best_success": best, "first_90": None if first is None else first.__dict__}
    payload = {"scenario": scenario.name, "minutes": args.minutes, "updates": args.updates, "command": sys.argv, "machine": machine,
               "config": run_config_dict(config), "summary": summary, "curve": [p.__dict__ for p in curve]}
    out.with_suffix(".json").write_text(json.dumps(payload, indent=1, default=str))
    plot(curve, f"sos on {scenario.name}, {machine['processor']}, {machine['cpu_count']} cpus", out.with_suffix(".png"))
    print(f"best greedy success {best:.2f}; first >= 0.90: "
          f"{'never' if first is None else f'{first.env_steps} steps, {first.train_seconds:.0f}s'}")
    print(f"wrote {out.with_suffix('.json')} and {out.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
