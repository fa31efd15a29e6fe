"""Prometheus metrics of a training run, named by Prometheus conventions.

Every component reports its figures with the data it already sends (a
rollout batch carries its env-step count and episode outcomes, an update
returns its losses and duration, a probe reply its label count), and the
driver records them here, in one registry per run. That keeps the numbers
consistent (one writer, no double counting across restarted actors) and costs
no extra messages. ``serve(port)`` exposes them over HTTP for Prometheus; the
run directory gets the same figures as JSON lines (``metrics.jsonl``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest, start_http_server

if TYPE_CHECKING:
    from actors.messages import RolloutInfo
    from runstore.buffered import OutboxStats

_SECONDS = (0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0)
"""Histogram buckets of the service's short durations, in seconds."""
KL_LOSS_NAMES = ("kl", "approx_kl")
"""Names under which a learner update may report the policy's KL divergence (exported as sosmarl_policy_kl)."""


@dataclass
class RunMetrics:
    """The metrics of one run, in their own registry (tests create many runs in one process)."""

    registry: CollectorRegistry = field(default_factory=CollectorRegistry)

    def __post_init__(self) -> None:
        r = self.registry
        self.env_steps = Counter("sosmarl_env_steps_total", "Environment steps (all copies) consumed by the learner", registry=r)
        self.agent_steps = Counter("sosmarl_agent_steps_total", "Agent-steps consumed by the learner", registry=r)
        self.episodes = Counter("sosmarl_episodes_total", "Episodes finished in rollout workers", registry=r)
        self.batches_dropped = Counter("sosmarl_batches_dropped_total", "Trajectory batches dropped as too stale", registry=r)
        self.updates = Counter("sosmarl_learner_updates_total", "Learner updates done", registry=r)
        self.update_seconds = Histogram(
            "sosmarl_learner_update_seconds",
            "Wall time of one learner update",
            buckets=(0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0),
            registry=r,
        )
        self.policy_lag = Histogram(
            "sosmarl_policy_lag", "Policy versions between sampling a batch and learning from it",
            buckets=(0, 1, 2, 3, 4, 6, 8, 16), registry=r,
        )
        self.policy_version = Gauge("sosmarl_policy_version", "Latest published policy version", registry=r)
        self.success_rate = Gauge("sosmarl_success_rate", "Fraction of recent episodes with every box delivered", registry=r)
        self.reach_rate = Gauge("sosmarl_reach_rate", "Mean fraction of boxes delivered in recent episodes", registry=r)
        self.episode_return = Gauge("sosmarl_episode_return", "Mean team return of recent episodes", registry=r)
        self.loss = Gauge("sosmarl_loss", "Latest value of each training loss", ["name"], registry=r)
        self.probe_labels = Counter("sosmarl_probe_labels_total", "Counterfactual labels produced by the probe pool", registry=r)
        self.probe_label_lag = Gauge("sosmarl_probe_label_lag_seconds", "Seconds from sampling a probe request to its labels reaching the learner", registry=r)
        self.queue_depth = Gauge("sosmarl_queue_depth", "Items waiting or in flight per queue", ["queue"], registry=r)
        self.worker_restarts = Counter("sosmarl_worker_restarts_total", "Actors restarted after a failure", ["role"], registry=r)
        # Figures the rollout and probe actors measure themselves and push with their results (the batch's info,
        # a label batch's compute_seconds): per worker, without a metrics endpoint on every actor.
        self.rollout_seconds = Histogram("sosmarl_rollout_seconds", "Rollout worker wall time to sample one batch",
                                         ["worker"], buckets=_SECONDS, registry=r)
        self.weight_pull_seconds = Histogram(
            "sosmarl_rollout_weight_pull_seconds", "Rollout worker time to check for and fetch new weights before a batch",
            ["worker"], buckets=_SECONDS, registry=r)
        self.rollout_env_steps = Counter("sosmarl_rollout_env_steps_total",
                                         "Environment steps sampled by each rollout worker (dropped batches too)",
                                         ["worker"], registry=r)
        self.rollout_version = Gauge("sosmarl_rollout_policy_version",
                                     "Policy version each rollout worker sampled its latest batch with", ["worker"], registry=r)
        self.probe_seconds = Histogram("sosmarl_probe_compute_seconds", "Probe worker wall time to label one request",
                                       buckets=_SECONDS, registry=r)
        self.probe_requests = Counter("sosmarl_probe_requests_total", "Probe requests by outcome", ["outcome"], registry=r)
        self.broadcast_seconds = Histogram("sosmarl_weight_broadcast_seconds",
                                           "Driver time to publish one new weight version to the weight store",
                                           buckets=_SECONDS, registry=r)
        self.time = Counter("sosmarl_time_seconds", "Wall seconds each process spent in each phase "
                            "(docs/PERFORMANCE.md, the time breakdown)", ["process", "phase"], registry=r)
        self.entropy = Gauge("sosmarl_policy_entropy", "Mean entropy of the actor's action distributions in the latest update", registry=r)
        self.kl = Gauge("sosmarl_policy_kl", "KL divergence of the updated policy from the behaviour policy, when the learner reports it", registry=r)
        self.eval_success = Gauge("sosmarl_eval_success_rate", "Success rate of the latest greedy evaluation", registry=r)
        self.eval_reach = Gauge("sosmarl_eval_reach_rate", "Reach rate of the latest greedy evaluation", registry=r)
        self.store_up = Gauge("sosmarl_run_store_up", "1 while the run store takes writes, 0 while it is away", registry=r)
        self.store_pending = Gauge("sosmarl_run_store_pending_writes",
                                   "Run-store writes held for sending (they pile up while the store is away)", registry=r)
        self.store_outages = Counter("sosmarl_run_store_outages_total", "Times the run store went away", registry=r)
        self.store_dropped = Counter("sosmarl_run_store_dropped_writes_total",
                                     "Held run-store writes dropped from a full backlog", registry=r)
        self._probe_outcomes: dict[str, int] = {}
        self._store_counts = (0, 0)

    def record_losses(self, losses: dict[str, float]) -> None:
        """One update's loss values (``sosmarl_loss{name}``) and the entropy and KL among them."""
        for name, value in losses.items():
            self.loss.labels(name=name).set(value)
        if "entropy" in losses:
            self.entropy.set(losses["entropy"])
        for name in KL_LOSS_NAMES:
            if name in losses:
                self.kl.set(losses[name])

    def record_rollout(self, info: RolloutInfo) -> None:
        """The summary a rollout actor sends with its batch."""
        label = str(info.worker_id)
        self.rollout_env_steps.labels(worker=label).inc(info.env_steps)
        self.rollout_version.labels(worker=label).set(info.version)
        self.rollout_seconds.labels(worker=label).observe(info.rollout_seconds)
        self.weight_pull_seconds.labels(worker=label).observe(info.pull_seconds)
        self.record_phases("rollout", info.phases)

    def record_phases(self, process: str, phases: dict[str, float]) -> None:
        """Wall seconds by phase of one process's piece of work (``sosmarl_time_seconds_total{process, phase}``)."""
        for phase, seconds in phases.items():
            self.time.labels(process=process, phase=phase).inc(max(0.0, seconds))

    def record_eval(self, success_rate: float, reach_rate: float) -> None:
        self.eval_success.set(success_rate)
        self.eval_reach.set(reach_rate)

    def record_store(self, stats: OutboxStats | None) -> None:
        """The run-store writer's state (None: the run has no store)."""
        if stats is None:
            return
        self.store_up.set(1.0 if stats.available else 0.0)
        self.store_pending.set(stats.pending)
        outages, dropped = self._store_counts
        self.store_outages.inc(max(0, stats.outages - outages))
        self.store_dropped.inc(max(0, stats.dropped - dropped))
        self._store_counts = (max(outages, stats.outages), max(dropped, stats.dropped))

    def record_probe_outcomes(self, outcomes: dict[str, int]) -> None:
        """Cumulative request counts of the probe pool (its own counters) as Prometheus counters."""
        for outcome, total in outcomes.items():
            delta = total - self._probe_outcomes.get(outcome, 0)
            if delta > 0:
                self.probe_requests.labels(outcome=outcome).inc(delta)
            self._probe_outcomes[outcome] = max(total, self._probe_outcomes.get(outcome, 0))

    def exposition(self) -> bytes:
        """The registry in Prometheus text format."""
        return generate_latest(self.registry)

    def serve(self, port: int, addr: str = "127.0.0.1") -> None:
        """Serve ``/metrics`` on ``addr:port`` from a daemon thread (loopback by default)."""
        start_http_server(port, addr=addr, registry=self.registry)
