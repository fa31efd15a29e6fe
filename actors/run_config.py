"""The config of a training run: one tree of frozen pydantic models, from YAML and ``--set`` overrides.

``RunConfig`` composes the model-side configs of the learner (networks,
grouping, losses, the update) with the service's own (rollout workers, probe
pool, run limits). Every key is checked (a typo is an error naming the key);
derived values are properties.
"""

from __future__ import annotations

import enum
import json
from pathlib import Path
from typing import TYPE_CHECKING

from pydantic import Field, model_validator

from actors.curriculum import ExplorationConfig
from actors.probe_types import ProbeConfig
from learner.config import ConfigModel, GroupingConfig, LossConfig, ModelConfig, load_yaml, require, to_dict
from learner.baseline_config import BaselineConfig
from learner.train_config import LearnerConfig
from runstore.config import RunStoreConfig

if TYPE_CHECKING:  # the rollout worker pulls in torch; reading a config must not
    from actors.rollout import RolloutSettings


class Algorithm(enum.Enum):
    """The learning algorithm of a run."""

    SOS = "sos"
    """SOS-MARL: self-organised groups (grouping.mode picks the ablation), sequential actor, group critic, mixer."""
    MAPPO = "mappo"
    """MAPPO: shared-parameter PPO, value critic on the global state (docs/BASELINES.md)."""
    IPPO = "ippo"
    """IPPO: MAPPO with each agent's value on its own observation."""
    QMIX = "qmix"
    """QMIX: per-agent Q-networks, monotonic mixer, replay, epsilon-greedy, target network, double-Q."""
    VDN = "vdn"
    """VDN: QMIX with a sum for the mixer."""

    @property
    def is_baseline(self) -> bool:
        """A baseline acts per agent: it needs grouping.mode=none and no probe pool."""
        return self is not Algorithm.SOS


class RolloutConfig(ConfigModel):
    """Rollout workers: each steps ``envs_per_worker`` copies with a CPU policy replica."""

    SECTION = "rollout"

    num_workers: int = Field(2, ge=1)
    """Rollout worker actors."""
    envs_per_worker: int = Field(32, ge=1)
    """E: environment copies per worker."""
    length: int = Field(32, ge=1)
    """T: transitions per trajectory batch."""
    num_cpus: float = Field(0.5, ge=0)
    """Logical CPUs each rollout actor requests (fractional so the local mode fits on 2 cores)."""
    max_queued_batches: int = Field(2, ge=1)
    """Batches waiting for the learner; beyond it the oldest is dropped (counted)."""
    flow_control: bool = True
    """Hold a finished worker back while max_queued_batches wait, instead of letting it sample batches that
    would be dropped: on a machine where workers and learner share cores, dropped batches only steal the
    learner's CPU. False: workers never pause and the oldest waiting batch is dropped."""
    synchronous: bool = False
    """Each worker waits for the weights of the update its batch went into before it samples again: with
    one worker every batch has policy lag 0 and rollout and learning never overlap (about half the
    throughput). For telling the effect of the service's asynchrony apart (docs/LEARNING.md)."""
    env_address: str = ""
    """host:port of a ``sosmarl serve-env`` server hosting the workers' environments (empty = in-process
    copies): each worker creates its E copies there and steps them with one call per step. The token, if the
    server wants one, comes from $SOSMARL_TOKEN in the workers' environment (docs/WIRE.md)."""
    env_tls_ca: str = ""
    """PEM file of the CA of the env server's certificate: reach ``env_address`` over TLS (empty = plaintext)."""


    @property
    def env_steps_per_batch(self) -> int:
        return self.envs_per_worker * self.length


class RunLimits(ConfigModel):
    """When a run stops and how often it reports, checkpoints and evaluates."""

    SECTION = "limits"

    env_steps: int = Field(2_000_000, ge=1)
    """Stop after this many environment steps (all copies) consumed by the learner."""
    minutes: float = Field(0.0, ge=0)
    """Stop after this many minutes of training (0 = no time limit)."""
    checkpoint_every: int = Field(50, ge=1)
    """Learner updates between checkpoints (a final one is always written)."""
    keep_checkpoints: int = Field(3, ge=1)
    """Checkpoints kept in the run directory (older ones are deleted)."""
    eval_every: int = Field(25, ge=0)
    """Learner updates between greedy evaluations (0 = only at the end)."""
    eval_episodes: int = Field(20, ge=1)
    """Episodes per greedy evaluation."""
    tensorboard: bool = True
    """Write TensorBoard event files into RUN_DIR/tensorboard/ (``actors.tensorboard_log``): the curves of
    ``metrics.jsonl`` and ``eval.jsonl`` against env steps, and the run config as text."""


class ClusterConfig(ConfigModel):
    """Where the Ray actors run."""

    SECTION = "cluster"

    address: str = ""
    """Ray cluster to join ("auto" or host:port); empty = start a single-node cluster here (the local mode)."""
    num_cpus: int = Field(0, ge=0)
    """Logical CPUs of the local cluster (0 = this machine's core count)."""
    learner_num_cpus: float = Field(0.5, ge=0)
    """Logical CPUs the learner actor requests."""
    learner_num_gpus: float = Field(0.0, ge=0)
    """GPUs the learner actor requests (the learner then trains on CUDA)."""
    metrics_port: int = Field(0, ge=0, le=65535)
    """Serve Prometheus metrics on 127.0.0.1:PORT (0 = off)."""
    max_learner_restarts: int = Field(3, ge=0)
    """Times Ray restarts a crashed learner actor (from the run's newest readable checkpoint) before the run ends."""
    max_store_restarts: int = Field(3, ge=0)
    """Times Ray restarts a crashed weight-store actor before the run ends (with a final checkpoint)."""
    learner_restart_wait_seconds: float = Field(300.0, gt=0)
    """How long the driver waits for a restarting learner to answer (its constructor imports torch and loads the
    checkpoint; on a cluster Ray may first have to find or start a node for it) before the run ends as if the
    learner were gone for good."""
    worker_niceness: int = Field(0, ge=0, le=19)
    """Scheduling niceness of the local cluster's actors (rollout, learner, probe, weight store). Ray's own
    default is 15, which suits background tasks beside an interactive driver but here gives any other process
    on the machine about 60 times the actors' share of a busy core, while the actors are the run's whole
    work (measured: a test suite's Ray actors at 3-5% CPU beside two nice-0 jobs on 2 cores). 0 = the
    driver's priority; 19 = yield to everything. A joined cluster (``address``) keeps its own setting
    (``ray start --system-config='{"worker_niceness": 0}'``)."""
    capacity_wait_seconds: float = Field(600.0, gt=0)
    """How long a run whose every rollout worker waits for a node (its own was lost, no other has room) goes
    on waiting, with the learner idle, before it ends with a final checkpoint (``actors.capacity``)."""
    task_events_kept: int = Field(1000, ge=1)
    """Tasks whose events the local cluster's GCS keeps for ``ray list tasks`` and the dashboard (Ray's
    ``task_events_max_num_task_in_gcs``; Ray's default is 100,000). A run submits tasks without end (rollouts,
    updates, weight pulls, evaluations), and at Ray's default the GCS grew by about 0.8 MiB a minute for the
    whole of a 30-minute soak; 1,000 keeps the last few minutes of a run inspectable. A joined cluster keeps
    its own setting."""


class PlacementConfig(ConfigModel):
    """Which nodes of a Ray cluster each role of a run goes to, by a Ray custom resource the nodes offer.

    A node offers a resource when it is started with it (``ray start --resources '{"rollout": 1}'``, or
    ``rayStartParams.resources`` in KubeRay). Every actor of a role whose resource is named here requests a
    thousandth of a unit of it: the resource is a label of the node, and how many actors a node holds is
    still set by their CPU requests (``rollout.num_cpus``, ...). The weight store goes with the learner.
    Empty (the default): the role goes wherever Ray finds CPUs, as on a single node. docs/OPERATIONS.md,
    "Several nodes"."""

    SECTION = "placement"

    learner: str = ""
    """Resource of the node(s) that hold the learner actor and the weight store (e.g. ``learner`` on the head)."""
    rollout: str = ""
    """Resource of the nodes that hold rollout workers."""
    probe: str = ""
    """Resource of the nodes that hold counterfactual-probe workers."""
    evaluation: str = ""
    """Resource of the nodes where the periodic greedy evaluations run."""

    @model_validator(mode="after")
    def _custom_resources(self) -> PlacementConfig:
        for role, name in self.named().items():
            require(name == name.strip() and name not in RAY_OWN_RESOURCES,
                    f"placement.{role} must name a custom resource of the nodes (not one of Ray's own "
                    f"{', '.join(sorted(RAY_OWN_RESOURCES))}, no spaces around it), got {name!r}")
        return self

    def named(self) -> dict[str, str]:
        """Role -> the resource it is placed by, for the roles that name one (every field is a role)."""
        return {role: getattr(self, role) for role in type(self).model_fields if getattr(self, role)}

    def request(self, role: str) -> dict[str, float]:
        """The custom resources an actor or task of ``role`` requests (``ray.remote(resources=...)``)."""
        name = getattr(self, role)
        return {name: LABEL_SHARE} if name else {}

    @property
    def is_set(self) -> bool:
        return bool(self.named())


RAY_OWN_RESOURCES = frozenset({"CPU", "GPU", "memory", "object_store_memory"})
LABEL_SHARE = 0.001
"""Share of its role's resource that each actor requests: a label, so that one unit holds a thousand actors."""


class RunConfig(ConfigModel):
    """A whole training run."""

    scenario: str = "close-2b4a-30"
    """Registry name of the scenario (``sosmarl scenarios`` lists them)."""
    scenario_set: tuple[str, ...] = ()
    """Scenario overrides as ``key=value`` strings (e.g. ``max_steps=100``)."""
    map_seed: int = Field(0, ge=0)
    """Seed of the scenario's map: one map for the whole run."""
    seed: int = Field(0, ge=0)
    """Seed of the networks, the workers' episodes and the minibatch order."""
    algorithm: Algorithm = Algorithm.SOS
    """Learning algorithm (``sosmarl train --algo``)."""
    baselines: BaselineConfig = BaselineConfig()
    """Hyperparameters of the baselines (read only when ``algorithm`` is not sos)."""
    model: ModelConfig = ModelConfig()
    """Network sizes."""
    grouping: GroupingConfig = GroupingConfig()
    """Self-organised grouping and its ablations."""
    loss: LossConfig = LossConfig()
    """Loss coefficients and targets."""
    learner: LearnerConfig = LearnerConfig()
    """The update step."""
    rollout: RolloutConfig = RolloutConfig()
    """Rollout workers."""
    probe: ProbeConfig = ProbeConfig()
    """Counterfactual-probe pool: its size and the labels it makes (one flat section)."""
    explore: ExplorationConfig = ExplorationConfig()
    """Training-side exploration aids: shaping and start curriculum (evaluation never uses them)."""
    limits: RunLimits = RunLimits()
    """Stopping, checkpoints, evaluation."""
    cluster: ClusterConfig = ClusterConfig()
    """Ray cluster and metrics endpoint."""
    placement: PlacementConfig = PlacementConfig()
    """Which nodes each role runs on (custom resources); empty: wherever Ray finds CPUs."""
    store: RunStoreConfig = RunStoreConfig()
    """Run-store write rates and outage handling (the store itself: ``--run-store`` / SOSMARL_RUN_STORE)."""

    @model_validator(mode="after")
    def _sections_agree(self) -> RunConfig:
        require(
            self.probe.neighbour_distance == self.grouping.neighbour_distance,
            f"probe.neighbour_distance ({self.probe.neighbour_distance}) must equal "
            f"grouping.neighbour_distance ({self.grouping.neighbour_distance}): labels must be made for the "
            "pairs the grouping scores",
        )
        require(
            not self.algorithm.is_baseline or (self.grouping.mode.value == "none" and not self.probe.num_workers),
            f"algorithm {self.algorithm.value} acts per agent: it needs grouping.mode=none and probe.num_workers=0 "
            f"(got {self.grouping.mode.value} and {self.probe.num_workers}; `sosmarl train --algo` sets both)",
        )
        require(not self.grouping.train_random_share or self.grouping.mode.value == "auto",
                f"grouping.train_random_share mixes random grouping into the learned one: it needs grouping.mode=auto "
                f"(got {self.grouping.mode.value})")
        require(not self.grouping.min_group_lifetime or self.grouping.mode.value == "auto",
                f"grouping.min_group_lifetime holds the learned groups: it needs grouping.mode=auto "
                f"(got {self.grouping.mode.value})")
        length = self.learner.sequence_length
        if length:
            require(self.model.recurrent, "learner.sequence_length needs model.recurrent=true: only the memory "
                    "is trained along sequences")
            require(self.rollout.length % length == 0,
                    f"learner.sequence_length ({length}) must divide rollout.length ({self.rollout.length})")
            windows = self.rollout.length // length * self.rollout.envs_per_worker
            require(windows >= self.learner.minibatches,
                    f"learner.minibatches ({self.learner.minibatches}) must not exceed the {windows} windows of a batch "
                    "(rollout.length / learner.sequence_length x rollout.envs_per_worker)")
            require(self.algorithm is Algorithm.SOS, f"learner.sequence_length is SOS-MARL's learner's; algorithm "
                    f"{self.algorithm.value} has its own (MAPPO, IPPO: baselines.mappo.chunk_length)")
        chunk = self.baselines.mappo.chunk_length
        if chunk and self.algorithm in (Algorithm.MAPPO, Algorithm.IPPO):
            require(self.model.recurrent, "baselines.mappo.chunk_length needs model.recurrent=true")
            require(self.rollout.length % chunk == 0,
                    f"baselines.mappo.chunk_length ({chunk}) must divide rollout.length ({self.rollout.length})")
            chunks = self.rollout.length // chunk * self.rollout.envs_per_worker
            require(chunks >= self.baselines.mappo.minibatches,
                    f"baselines.mappo.minibatches ({self.baselines.mappo.minibatches}) must not exceed the {chunks} "
                    "chunks of a batch")
        return self


def rollout_settings(config: RunConfig, seed: int, probe_fraction: float | None = None) -> RolloutSettings:
    """The settings of one rollout worker of ``config`` with its own ``seed``."""
    from actors.rollout import RolloutSettings

    return RolloutSettings(
        n_envs=config.rollout.envs_per_worker,
        rollout_length=config.rollout.length,
        seed=seed,
        map_seed=config.map_seed,
        probe_fraction=config.probe.sampled_fraction if probe_fraction is None else probe_fraction,
        probe_window=config.probe.window,
        exploration=config.explore,
        gamma=config.loss.gamma,
        env_address=config.rollout.env_address,
        env_tls_ca=config.rollout.env_tls_ca,
    )


CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
"""Per-scenario recipes: ``configs/<scenario>.yaml`` is the run config of ``--scenario <scenario>`` without
``--config`` (``sosmarl train``) and of every cell of ``sosmarl compare`` on that scenario."""


def scenario_config(scenario: str) -> Path | None:
    """The recipe file of ``scenario`` under configs/, if the project ships one (None: the defaults)."""
    path = CONFIG_DIR / f"{scenario}.yaml"
    return path if path.is_file() else None


def load_run_config(path: str | Path | None, overrides: tuple[str, ...] | list[str] = ()) -> RunConfig:
    """Defaults, then the YAML file (if any), then ``--set`` overrides; validated."""
    return load_yaml(RunConfig, path, list(overrides))


def run_config_dict(config: RunConfig) -> dict[str, object]:
    """Plain-data form (for ``config.yaml`` in the run directory)."""
    return to_dict(config)


def with_run_config(weights: bytes, config: RunConfig) -> bytes:
    """The policy weights with the run's config in their metadata (what ``policies/*.safetensors`` ship)."""
    from learner.weights_io import with_metadata

    return with_metadata(weights, {"run_config": json.dumps(run_config_dict(config), default=str),
                                   "scenario": config.scenario, "map_seed": str(config.map_seed)})
