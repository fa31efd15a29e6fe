"""Many environments hosted in one process: ids, bounds, per-environment locks, idle reaping (no gRPC here).

``env_server.grpc_server`` puts the wire in front of it. Each hosted
environment is one ``BoxPushCore`` of E copies with its own lock: the core is
not thread-safe, so calls on one environment are serialised while calls on
different environments run side by side in the server's worker threads.
"""

from __future__ import annotations


import secrets
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field

from env_server.ascii_map import parse_ascii
from env_server.core import BoxPushCore
from env_server.errors import BoxPushError
from env_server.remote_types import DEFAULT_OBS_BOXES, EnvInfo, EnvSpec, EnvView
from env_server.scenarios import Scenario, apply_overrides, build_layout, get_scenario, scenario_from_ascii
from env_server.state import Observation

_FORBIDDEN_OVERRIDES = ("ascii_map", "map_kind", "name")
"""Scenario fields a client may not override: ``ascii_map`` would make the server read a file of its choosing."""


class UnknownEnvironment(LookupError):
    """No hosted environment has that id (closed, reaped, or never created)."""


class CapacityError(RuntimeError):
    """Hosting one more environment would exceed a bound of :class:`HostingConfig`."""


@dataclass(frozen=True)
class HostingConfig:
    """Bounds of one environment server."""

    max_envs: int = 64
    """Environments hosted at once; Create beyond it is refused (RESOURCE_EXHAUSTED)."""
    max_agent_slots: int = 200_000
    """Sum of E x N over every hosted environment: bounds the server's memory (observations scale with it)."""
    max_cells: int = 300 * 300
    """Largest map (H x W) a client may ask for (the paper's largest is 300 x 300)."""
    idle_timeout_s: float = 600.0
    """An environment that no call has touched for this long is closed (0 = never)."""

    def __post_init__(self) -> None:
        if self.max_envs < 1 or self.max_agent_slots < 1 or self.max_cells < 16 or self.idle_timeout_s < 0:
            raise ValueError("hosting bounds must be positive (idle_timeout_s >= 0)")


@dataclass
class HostedEnv:
    """One environment on the server."""

    info: EnvInfo
    """Its static description (sent once, at Create)."""
    core: BoxPushCore
    """The world."""
    lock: threading.Lock = field(default_factory=threading.Lock)
    """Held for every call on this environment."""
    last_used: float = 0.0
    """Clock time of the last call (for reaping)."""
    step_calls: int = 0
    """Step calls served since Create (the client compares it with its own count)."""
    _obs: Observation | None = None

    def view(self, reuse: bool = True) -> EnvView:
        """The current state. ``reuse``: the observation is written into this environment's own buffer,
        valid only while the caller holds the lock (a reply is encoded before the lock is released)."""
        if reuse:
            if self._obs is None:
                self._obs = self.core.observe()
            obs = self.core.observe(out=self._obs)
        else:
            obs = self.core.observe()
        return EnvView(observation=obs, state=self.core.state(), steps=self.core.steps)


def resolve_spec(spec: EnvSpec) -> Scenario:
    """The scenario a spec asks for; BoxPushError names what is wrong. Reads no file."""
    bad = [o for o in spec.overrides if o.partition("=")[0].strip() in _FORBIDDEN_OVERRIDES]
    if bad:
        raise BoxPushError(f"override {bad[0]!r} is not allowed over the wire (send the map text as ascii_map)")
    if bool(spec.scenario) == bool(spec.ascii_map):
        raise BoxPushError("give exactly one of a scenario name or the text of an ASCII map")
    if spec.ascii_map:
        text = spec.ascii_map if "\n" in spec.ascii_map else spec.ascii_map + "\n"  # text, never a path
        parse_ascii(text)  # the map's own errors first, with their row and column
        scenario = scenario_from_ascii(text, spec.mode or "close")
    else:
        scenario = get_scenario(spec.scenario)
        if spec.mode:
            scenario = scenario.with_overrides(mode=spec.mode)
    scenario = apply_overrides(scenario, spec.overrides)
    if spec.max_steps:
        scenario = scenario.with_overrides(max_steps=spec.max_steps)
    return scenario


class EnvRegistry:
    """The hosted environments by id, within the bounds of a :class:`HostingConfig`."""

    def __init__(self, config: HostingConfig, clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self._clock = clock
        self._envs: dict[str, HostedEnv] = {}
        self._lock = threading.Lock()  # guards the dict and the slot count, never held during a step
        self._slots = 0
        self._building = 0  # creates that reserved their room and are still building their maps
        self.created = 0  # environments created since start
        self.reaped = 0  # environments closed for idleness
        self.stepped_copies = 0  # copy-steps served since start (E per Step call)

    def __len__(self) -> int:
        return len(self._envs)

    def create(self, spec: EnvSpec) -> tuple[EnvInfo, EnvView]:
        """Build and host an environment; CapacityError when a bound would be exceeded."""
        if spec.n_envs < 1:
            raise BoxPushError(f"n_envs must be >= 1, got {spec.n_envs}")
        scenario = resolve_spec(spec)
        slots = spec.n_envs * scenario.n_agents
        if scenario.height * scenario.width > self.config.max_cells:
            raise CapacityError(f"a {scenario.height}x{scenario.width} map exceeds this server's "
                                f"{self.config.max_cells} cells")
        with self._lock:  # reserve first: the (slow) map build must not let two creates overshoot
            self._check_room(slots)
            self._slots += slots
            self._building += 1
        try:
            layout = build_layout(scenario, spec.map_seed)
            core = BoxPushCore(layout, n_envs=spec.n_envs, mode=scenario.mode, max_steps=scenario.max_steps,
                               obs_boxes=spec.obs_boxes or DEFAULT_OBS_BOXES, seed=spec.seed,
                               auto_reset=spec.auto_reset, far_boxes=spec.far_boxes)
        except BaseException:
            with self._lock:
                self._slots -= slots
                self._building -= 1
            raise
        env_id = secrets.token_hex(8)  # unguessable: one client cannot address another's environment by luck
        info = EnvInfo(env_id=env_id, scenario=scenario.name, mode=core.mode.value, max_steps=core.max_steps,
                       n_envs=core.n_envs, obs_boxes=core.obs_boxes, auto_reset=core.auto_reset, layout=layout,
                       potential=core.potential, best_push_dir=core.best_push_dir, far_boxes=core.far_boxes)
        hosted = HostedEnv(info=info, core=core, last_used=self._clock())
        with self._lock:
            self._envs[env_id] = hosted
            self._building -= 1
            self.created += 1
        return info, hosted.view(reuse=False)

    def _check_room(self, slots: int) -> None:
        if len(self._envs) + self._building >= self.config.max_envs:
            raise CapacityError(f"this server hosts its maximum of {self.config.max_envs} environments; close one")
        if self._slots + slots > self.config.max_agent_slots:
            raise CapacityError(
                f"{slots} more agent slots (E x N) would exceed this server's {self.config.max_agent_slots} "
                f"({self._slots} in use)"
            )

    @contextmanager
    def use(self, env_id: str) -> Iterator[HostedEnv]:
        """The environment ``env_id``, locked for the duration of the block."""
        with self._lock:
            hosted = self._envs.get(env_id)
        if hosted is None:
            raise UnknownEnvironment(f"no environment {env_id!r} on this server (closed, reaped after "
                                     f"{self.config.idle_timeout_s:g} s idle, or never created)")
        with hosted.lock:
            if self._envs.get(env_id) is not hosted:  # closed while we waited for its lock
                raise UnknownEnvironment(f"environment {env_id!r} was closed")
            hosted.last_used = self._clock()
            yield hosted

    def record_step(self, hosted: HostedEnv) -> int:
        """Count one Step call of ``hosted`` (held by the caller); returns its step calls so far."""
        hosted.step_calls += 1
        with self._lock:
            self.stepped_copies += hosted.core.n_envs
        return hosted.step_calls

    def close(self, env_id: str) -> None:
        """Drop an environment; UnknownEnvironment when there is none of that id."""
        with self._lock:
            hosted = self._envs.pop(env_id, None)
            if hosted is None:
                raise UnknownEnvironment(f"no environment {env_id!r} on this server")
            self._slots -= hosted.core.n_envs * hosted.core.n_agents

    def reap(self) -> int:
        """Close every environment idle for longer than the timeout; returns how many."""
        if not self.config.idle_timeout_s:
            return 0
        now = self._clock()
        with self._lock:
            idle = [k for k, h in self._envs.items()
                    if now - h.last_used > self.config.idle_timeout_s and not h.lock.locked()]
        count = 0
        for env_id in idle:
            with suppress(UnknownEnvironment):  # closed by its client meanwhile: nothing to reap
                self.close(env_id)
                count += 1
        self.reaped += count
        return count
