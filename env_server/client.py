"""``EnvClient``: an environment hosted by ``sosmarl serve-env``, used like the in-process ``BoxPushCore``.

The client mirrors the core's interface (``reset``, ``step``, ``observe``,
``state``, ``steps``, ``snapshot``, ``restore``, ``branch`` and the static
``layout``, ``potential``, ``best_push_dir``, sizes), so the rollout worker,
the curriculum and the PettingZoo env run on it unchanged. One step is one
call: the server returns the observation and state after the step with its
result, and ``observe``/``state``/``steps`` read that copy (the caller owns
what it gets: a second read before the next step gets copies). Bad input raises
:class:`RemoteEnvError` (a ``BoxPushError``, as the core would raise)
carrying the status code.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import grpc
import numpy as np

from env_server import wire
from env_server.constants import NUM_ACTIONS, Mode, parse_mode
from env_server.errors import BoxPushError
from env_server.layout import Layout
from env_server.pz_env import BoxPushParallelEnv
from env_server.remote_types import BranchCall, CopyCall, EnvInfo, EnvSpec, EnvView, ResetCall, StepCall
from env_server.scenarios import MapKind, Scenario, get_scenario
from env_server.state import BranchResult, EnvState, GlobalState, Observation, StepResult
from protos.sosmarl.v1 import env_pb2_grpc
from protos.transport import ClientAuth, call_metadata, open_channel

_R = TypeVar("_R")
_SCALARS = ("height", "width")
"""Fields of the view's records that are not arrays."""


class RemoteEnvError(BoxPushError):
    """A call the environment server refused; ``code`` is the gRPC status code's name (``NOT_FOUND``, ...)."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code


class EnvClient:
    """One remote environment of E copies; see the module docstring. Not thread-safe, like the core."""

    def __init__(
        self,
        target: str,
        spec: EnvSpec,
        *,
        auth: ClientAuth | None = None,
        timeout: float = 60.0,
        channel: grpc.Channel | None = None,
    ) -> None:
        self._channel = channel if channel is not None else open_channel(target, auth)
        self._owns_channel = channel is None
        self._stub = env_pb2_grpc.EnvServiceStub(self._channel)
        self._metadata = call_metadata(auth)
        self._timeout = timeout
        self._closed = False
        try:
            info, view = self._call(self._stub.Create, wire.spec_to_pb(spec), wire.info_from_pb)
        except BaseException:
            if self._owns_channel:  # nothing was created: release the connection too
                self._channel.close()
            raise
        self.info: EnvInfo = info
        self.mode: Mode = parse_mode(info.mode)
        self._view: EnvView | None = view  # the current state, as the last call brought it
        self._given: set[str] = set()  # parts of _view already handed out (handed out again as copies)
        self.step_calls = 0  # Step calls made; the server's own count must match it

    # ------------------------------------------------------------------ calls

    def _call(self, method: Callable[..., Any], request: Any, decode: Callable[[Any], _R]) -> _R:
        try:
            reply = method(request, timeout=self._timeout, metadata=self._metadata)
        except grpc.RpcError as err:
            call: Any = err  # a call's RpcError is also a grpc.Call: code() and details()
            code = call.code()
            raise RemoteEnvError(code.name if code else "UNKNOWN", call.details() or "") from None
        return decode(reply)

    def _keep(self, view: EnvView | None) -> None:
        self._view = view
        self._given.clear()

    def _current(self) -> EnvView:
        """The current view, fetched when the last call did not bring it (after a restore)."""
        if self._view is None:
            self._keep(self._call(self._stub.Observe, wire.env_ref_to_pb(self.env_id), wire.view_from_pb))
        assert self._view is not None
        return self._view

    def _take(self, part: str) -> Any:
        """A part of the current view (``observation`` or ``state``): the arrays once, copies after."""
        record = getattr(self._current(), part)
        if part not in self._given:
            self._given.add(part)
            return record
        return dataclasses.replace(record, **{f.name: getattr(record, f.name).copy()
                                              for f in dataclasses.fields(record) if f.name not in _SCALARS})

    # ------------------------------------------------------------------ the core's static interface

    @property
    def env_id(self) -> str:
        return self.info.env_id

    @property
    def layout(self) -> Layout:
        return self.info.layout

    @property
    def n_envs(self) -> int:
        return self.info.n_envs

    @property
    def n_agents(self) -> int:
        return self.info.layout.n_agents

    @property
    def n_boxes(self) -> int:
        return self.info.layout.n_boxes

    @property
    def obs_boxes(self) -> int:
        return self.info.obs_boxes

    @property
    def far_boxes(self) -> bool:
        return self.info.far_boxes

    @property
    def n_channels(self) -> int:
        return 3 + 2 * self.info.obs_boxes

    @property
    def max_steps(self) -> int:
        return self.info.max_steps

    @property
    def auto_reset(self) -> bool:
        return self.info.auto_reset

    @property
    def potential(self) -> np.ndarray:
        """int32 [H, W] box potential (read-only, as the core's)."""
        return self.info.potential

    @property
    def best_push_dir(self) -> np.ndarray:
        """int8 [H, W] direction of each anchor's best push, -1 where none."""
        return self.info.best_push_dir

    # ------------------------------------------------------------------ episodes and steps

    @property
    def steps(self) -> np.ndarray:
        """int32 [E] steps of each copy's current episode."""
        return self._current().steps.copy()

    def reset(self, seed: int | None = None, env_ids: Sequence[int] | np.ndarray | None = None) -> None:
        ids = None if env_ids is None else np.asarray(env_ids, dtype=np.int64).reshape(-1)
        self._keep(None)
        self._keep(self._call(self._stub.Reset, wire.reset_to_pb(ResetCall(self.env_id, seed, ids)),
                              wire.view_from_pb))

    def step(self, actions: np.ndarray) -> StepResult:
        """Step every copy under actions int [E, N] in 0..4; one call, which also brings the next observation."""
        self._keep(None)
        call = StepCall(self.env_id, _compact(actions), observe=True)
        result, after, server_calls = self._call(self._stub.Step, wire.step_call_to_pb(call),
                                                 wire.step_result_from_pb)
        self.step_calls += 1
        if server_calls != self.step_calls:
            raise RemoteEnvError("DATA_LOSS", f"the server counts {server_calls} steps of {self.env_id}, "
                                              f"this client made {self.step_calls}")
        self._keep(after)
        return result

    def observe(self, out: Observation | None = None) -> Observation:
        obs: Observation = self._take("observation")
        if out is None:
            return obs
        if out.grid.shape != obs.grid.shape or out.box_mask.shape != obs.box_mask.shape:
            raise BoxPushError(f"observe(out=...) needs grid {obs.grid.shape} and box_mask {obs.box_mask.shape}")
        out.grid[...] = obs.grid
        out.box_mask[...] = obs.box_mask
        return out

    def state(self) -> GlobalState:
        state: GlobalState = self._take("state")
        return state

    # ------------------------------------------------------------------ snapshots and branches

    def snapshot(self, e: int) -> EnvState:
        return self._call(self._stub.Snapshot, wire.copy_call_to_pb(CopyCall(self.env_id, int(e))),
                          wire.env_state_from_pb)

    def restore(self, e: int, state: EnvState) -> None:
        self._keep(None)
        self._call(self._stub.Restore, wire.copy_call_to_pb(CopyCall(self.env_id, int(e), state)), _ignore)

    def branch(self, state: EnvState, joint_actions: np.ndarray) -> BranchResult:
        call = BranchCall(self.env_id, state, _compact(joint_actions))
        return self._call(self._stub.Branch, wire.branch_call_to_pb(call), wire.branch_result_from_pb)

    # ------------------------------------------------------------------ lifetime

    def close(self) -> None:
        """Close the remote environment (once) and the channel this client opened."""
        if self._closed:
            return
        self._closed = True
        try:
            self._call(self._stub.Close, wire.env_ref_to_pb(self.env_id), _ignore)
        except RemoteEnvError as err:
            if err.code != "NOT_FOUND":  # already reaped: nothing left to close
                raise
        finally:
            if self._owns_channel:
                self._channel.close()

    def __enter__(self) -> EnvClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _ignore(reply: Any) -> None:
    return None


def _compact(actions: np.ndarray) -> np.ndarray:
    """int8 actions when every value is in range (a quarter of the bytes of int32); as given otherwise,
    so that the server's range check sees the real values (a cast would wrap 256 to 0)."""
    arr = np.asarray(actions)
    if arr.dtype != np.int8 and arr.dtype.kind in "iu" and arr.size and 0 <= arr.min() and arr.max() < NUM_ACTIONS:
        return arr.astype(np.int8)
    return arr


def spec_for_scenario(scenario: Scenario, **settings: Any) -> EnvSpec:
    """The EnvSpec that rebuilds ``scenario`` on a server: its registry name plus the fields that differ,
    or, for an ASCII scenario, the map text (a path is read here, on the client: a server reads no files)."""
    if scenario.map_kind is MapKind.ASCII:
        assert scenario.ascii_map is not None
        text = scenario.ascii_map
        if "\n" not in text:
            with open(text, encoding="utf-8") as fh:
                text = fh.read()
        return EnvSpec(ascii_map=text, mode=scenario.mode.value, max_steps=scenario.max_steps, **settings)
    base = get_scenario(scenario.name.split("[", 1)[0])
    changed = [f"{key}={_show(getattr(scenario, key))}" for key in ("mode", "height", "width", "n_agents",
               "n_boxes", "n_goals", "max_steps", "corridor_width", "wall_thickness", "loop_fraction",
               "obstacle_density") if getattr(scenario, key) != getattr(base, key)]
    return EnvSpec(scenario=base.name, overrides=tuple(changed), **settings)


def _show(value: object) -> str:
    return value.value if isinstance(value, Mode) else str(value)


def remote_parallel_env(target: str, spec: EnvSpec, *, auth: ClientAuth | None = None) -> BoxPushParallelEnv:
    """A PettingZoo ``ParallelEnv`` whose world runs on the server at ``target`` (one copy)."""
    if spec.n_envs != 1:
        raise BoxPushError(f"a PettingZoo env steps one copy; the spec asks for n_envs={spec.n_envs}")
    client = EnvClient(target, spec, auth=auth)
    return BoxPushParallelEnv(client.layout, mode=client.mode, max_steps=client.max_steps,
                              obs_boxes=client.obs_boxes, name=client.info.scenario, core=client,
                              far_boxes=client.far_boxes)


def check_env_server(target: str, tls_ca: str = "", timeout: float = 5.0) -> None:
    """RemoteEnvError unless an env server answers SERVING at ``target`` (a run's check before it starts)."""
    from protos.transport import check_health  # health only: the token is not needed for it

    with open_channel(target, ClientAuth(tls_ca=tls_ca)) as channel:
        try:
            status = check_health(channel, wire.ENV_SERVICE_NAME, timeout)
        except grpc.RpcError as err:
            failed: Any = err  # also a grpc.Call
            code = failed.code().name if failed.code() else "UNKNOWN"
            raise RemoteEnvError(code, f"no env server answers at {target} (rollout.env_address; start one "
                                       f"with `sosmarl serve-env`)") from None
    if status != "SERVING":
        raise RemoteEnvError("UNAVAILABLE", f"the env server at {target} is {status}")
