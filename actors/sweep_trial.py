"""A sweep's trials on Ray Tune: each trial is one ``run_training`` of the service, reported to Tune.

The trial function (:func:`sweep_trial`) is the same training as ``sosmarl train``: it builds the trial's
run config (``actors.sweep.trial_config``), creates its run directory under ``OUT/runs/<trial id>`` and
calls :func:`actors.wiring.run_training`, which starts the learner, rollout and probe actors as a train
run does. Each greedy evaluation (``on_eval``) is reported with ``ray.tune.report``, the reporting call of
a function trainable in Ray 2.60 (``ray.train.report`` is the Train-side one), with ``env_steps``: the
time axis of ASHA and of the trial budget.

Resources. Tune runs the trial function in a Ray actor whose placement group captures every actor and
task the function starts. The trial therefore asks for what its service's actors ask for (the learner's,
the rollout workers' and the probe workers' CPUs and the learner's GPUs, :func:`trial_bundles`) in one
bundle, and nothing for itself (the driver loop waits on Ray most of the time): two trials of one rollout
worker (0.5 + 0.5 CPU) fit the 2-CPU local cluster side by side, and a trial that does not fit waits for
one that ends instead of starting actors that could never be placed (a deadlock).

Stopping. A trial that ASHA stops (or a sweep interrupted with Ctrl-C) ends as a train run that gets
SIGTERM does: the update in flight, a final checkpoint, the final policy and evaluation, then its actors
are closed. Tune's own stop of a function trainable only flags the training thread and returns (the
trial's actor, and with it every actor it owns, is then ended); :class:`StopsItsService` makes the
trainable's ``cleanup`` set the run's stop event and wait for ``run_training`` to return first.
"""

from __future__ import annotations

import shutil
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from actors.run_config import RunConfig
from actors.sweep import Grid, SweepSpec, Uniform, trial_config

STOP_GRACE_SECONDS = 300.0
"""How long a stopped trial may take for its final checkpoint, policy and evaluation before Tune ends it (Tune
itself kills a trial's actor 600 s after asking it to stop, ``TUNE_FORCE_TRIAL_CLEANUP_S``). The final
evaluation can need a fresh worker process, which imports torch: on a loaded 2-core machine that alone has
taken 40 s."""

REPORTED = ("success_rate", "reach_rate", "mean_return", "mean_length", "env_steps", "wall_seconds")
"""The numbers of each evaluation record that go to Tune (the metrics ``actors.sweep.METRICS`` and the clock)."""

_STOPS: dict[str, threading.Event] = {}
"""Trial id -> the stop event of its run (one trial per actor process; Tune does not reuse actors here)."""


def _stop_event(trial_id: str) -> threading.Event:
    return _STOPS.setdefault(trial_id, threading.Event())


@dataclass(frozen=True)
class TrialPlan:
    """What every trial of a sweep shares: the spec, where run directories go, the cluster address."""

    spec: SweepSpec
    runs: Path
    """``OUT/runs``, absolute: a trial's actor runs in a directory of Tune's."""
    address: str = ""


class StopsItsService:
    """Mixin of the trial's function trainable: its ``cleanup`` stops the run and waits for it (module docstring)."""

    trial_id: str

    def cleanup(self) -> None:
        from ray.train._internal.session import get_session

        _stop_event(self.trial_id).set()
        session = get_session()
        if session is not None and session.training_started:
            # A report waits for Tune's next step: let it return (without Tune's stop flag, which would end the
            # thread inside the report), so the run sees its stop event and ends as a stopped train run does.
            session.continue_lock.release()
            session.training_thread.join(STOP_GRACE_SECONDS)
        super().cleanup()  # type: ignore[misc]

    def reset_config(self, new_config: dict[str, Any]) -> bool:
        """Never reused for another trial (False: Tune starts a new actor): a trial's actor process holds its
        run's stop event and owns its service's actors, and a reused one would be ended without cleanup."""
        return False


def sweep_trial(params: dict[str, Any], plan: TrialPlan) -> None:
    """One trial: ``run_training`` of the trial's run config, each evaluation reported to Tune.

    A trial restarted by a restored sweep finds its run directory and continues it from its newest readable
    checkpoint, as ``sosmarl train --resume`` does.
    """
    from ray import tune

    from actors.run_dir import RunDirectory
    from actors.wiring import run_training
    from learner.checkpoint import readable_checkpoint

    trial_id = tune.get_context().get_trial_id()
    stop = _stop_event(trial_id)
    run_dir = RunDirectory(plan.runs / trial_id)
    resume_from = readable_checkpoint(run_dir.checkpoints)[0] if run_dir.config_path.is_file() else None
    if resume_from is not None:
        config = run_dir.load_config()
    else:  # a new trial, or one interrupted before its first checkpoint: from nothing, without its old records
        shutil.rmtree(run_dir.root, ignore_errors=True)
        config = trial_config(plan.spec, params, plan.address)
        run_dir.create(config)

    def report(record: dict[str, Any]) -> None:
        if not stop.is_set():  # a stopped trial's final evaluation is in eval.jsonl; Tune no longer listens
            tune.report({key: record[key] for key in REPORTED} | {"run_dir": str(run_dir.root)})

    run_training(config, run_dir, resume_from=resume_from, stop=stop, on_eval=report)
    if stop.is_set():
        raise SystemExit(0)  # how Tune itself ends a stopped trial's thread: no end-of-function report


sweep_trial.__mixins__ = (StopsItsService,)  # type: ignore[attr-defined]  # read by Tune's wrap_function


def trial_bundles(config: RunConfig) -> list[dict[str, float]]:
    """The placement-group bundles of one trial: nothing for the trial's own actor, one bundle for its service.

    One bundle, not one per actor: an actor may take its share from any bundle of the group, and with
    unequal shares (a 0.25-CPU probe in a 0.5-CPU learner bundle) the last actor could find no bundle
    with room. A trial's service is therefore placed on one node.
    """
    cpus = (config.cluster.learner_num_cpus + config.rollout.num_workers * config.rollout.num_cpus
            + config.probe.num_workers * config.probe.num_cpus)
    service = {name: amount for name, amount in (("CPU", cpus), ("GPU", config.cluster.learner_num_gpus))
               if amount > 0}
    return [{}, service] if service else [{"CPU": 0.01}]


def param_space(spec: SweepSpec) -> dict[str, Any]:
    """Tune's search space of the spec: dotted run-config key -> its sampler."""
    from ray import tune

    space: dict[str, Any] = {}
    for key, dim in spec.space:
        if isinstance(dim, Uniform):
            space[key] = (tune.loguniform if dim.log else tune.uniform)(dim.low, dim.high)
        elif isinstance(dim, Grid):
            space[key] = tune.grid_search([list(v) if isinstance(v, tuple) else v for v in dim.values])
        else:
            space[key] = tune.choice([list(v) if isinstance(v, tuple) else v for v in dim.values])
    return space


def trainable(plan: TrialPlan, config: RunConfig) -> Any:
    """The trial function with its plan and its resources (``config``: a trial's run config)."""
    from ray import tune

    return tune.with_resources(tune.with_parameters(sweep_trial, plan=plan),
                               tune.PlacementGroupFactory(trial_bundles(config), strategy="PACK"))
