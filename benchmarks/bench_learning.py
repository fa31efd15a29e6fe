"""Learning smoke benchmark: train SOS-MARL in-process (no Ray) for a wall-clock budget and record the curve.

It runs :class:`actors.local_runner.LocalRunner`, the service's classes in one
process: :class:`actors.rollout.RolloutWorker` replicas produce trajectory
batches with the latest weights, a :class:`learner.trainer.Trainer` (the
learner, its scoring replay and scoring steps, as ``actors.ray_actors.LearnerActor``
runs it) updates from them, and, when the grouping uses the scoring nets
(``auto``) and ``probe.num_workers > 0``, an in-process
:class:`actors.probe.ProbeWorker` labels the rollouts' probe requests. Every
``--eval-seconds`` of training the policy is evaluated greedily
(``actors.evaluation.evaluate_policy``, ``limits.eval_episodes`` episodes, fixed
seed); evaluation time is excluded from the training clock.

Usage::

    python benchmarks/bench_learning.py --scenario close-1b2a-10 --minutes 5 --out runs/bench/curve
    python benchmarks/bench_learning.py --map tiny.txt --max-steps 30 --minutes 3 --out /tmp/tiny \\
        --set grouping.mode=single --set learner.critic_epochs=12

writes ``OUT.json`` (config, machine, curve), ``OUT.safetensors`` (the final policy: with ``learner.ema_decay`` the
moving average, and then the newest weights beside it as ``OUT.newest.safetensors``, so that one run compares
both) and ``OUT.png`` (success and reach vs env steps and vs wall time) and prints one line per evaluation.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from actors.local_runner import Budget, CurvePoint, LocalRunner  # noqa: E402
from actors.run_config import RunConfig, load_run_config, run_config_dict  # noqa: E402
from env_server.scenarios import Scenario, apply_overrides, get_scenario, scenario_from_ascii  # noqa: E402

__all__ = ["CurvePoint", "main", "plot", "train"]


def _scenario(args: argparse.Namespace, config: RunConfig) -> Scenario:
    if args.map:
        return scenario_from_ascii(Path(args.map).read_text(), args.mode, args.max_steps)
    return apply_overrides(get_scenario(config.scenario), config.scenario_set)


def _print_point(point: CurvePoint, radius: int) -> None:
    print(f"steps {point.env_steps:8d}  train {point.train_seconds:6.0f}s  updates {point.updates:4d}  "
          f"greedy success {point.success_rate:.2f}  reach {point.reach_rate:.2f}  "
          f"return {point.mean_return:6.2f}  train success {point.train_success:.2f}  "
          f"entropy {point.entropy:.2f}  radius {radius}", flush=True)


def train(config: RunConfig, scenario: Scenario, minutes: float, eval_seconds: float,
          save: Path | None = None, max_updates: int = 0, eval_updates: int = 0) -> list[CurvePoint]:
    """Train for ``minutes`` of wall time with :class:`actors.local_runner.LocalRunner`, printing each point.

    With ``max_updates`` > 0 the budget is that many updates instead, and with ``eval_updates`` > 0 the
    evaluations come every that many updates. With ``save``, the final policy is written there."""
    runner = LocalRunner(config, scenario)
    curve = runner.run(Budget(minutes, eval_seconds, max_updates, eval_updates), on_eval=_print_point)
    if save is not None:
        runner.save_policy(save)
        if config.learner.ema_decay > 0:
            from learner.weights_io import save_policy

            learner = runner.trainer.learner
            save_policy(learner.policy, save.with_suffix(".newest.safetensors"), learner.version)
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
