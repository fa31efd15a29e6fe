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

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest, start_http_server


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

    def exposition(self) -> bytes:
        """The registry in Prometheus text format."""
        return generate_latest(self.registry)

    def serve(self, port: int, addr: str = "127.0.0.1") -> None:
        """Serve ``/metrics`` on ``addr:port`` from a daemon thread (loopback by default)."""
        start_http_server(port, addr=addr, registry=self.registry)
