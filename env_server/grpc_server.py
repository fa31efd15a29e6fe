"""The environment service over gRPC (``sosmarl.v1.EnvService``): many hosted worlds behind one port.

Status codes (docs/WIRE.md): a message that does not decode, bad actions, a
bad scenario or map: INVALID_ARGUMENT; an unknown environment id: NOT_FOUND;
a server at its bounds: RESOURCE_EXHAUSTED; a state that does not fit the
environment's map (Restore, Branch): FAILED_PRECONDITION; a missing token:
UNAUTHENTICATED (``protos.transport``). A failed call changes nothing else:
every other environment keeps being served.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import grpc

from env_server import wire
from env_server.constants import NUM_ACTIONS
from env_server.core import BoxPushCore
from env_server.errors import BoxPushError
from env_server.hosting import CapacityError, EnvRegistry, HostingConfig, UnknownEnvironment
from env_server.state import EnvState
from protos.arrays import WireError
from protos.sosmarl.v1 import env_pb2_grpc
from protos.transport import RunningServer, TransportConfig, start_server


@contextmanager
def _status(context: grpc.ServicerContext, precondition: bool = False) -> Iterator[None]:
    """Turn the domain's errors into status codes; ``precondition``: BoxPushError means the state does not fit."""
    try:
        yield
    except WireError as err:
        context.abort(grpc.StatusCode.INVALID_ARGUMENT, str(err))
    except UnknownEnvironment as err:
        context.abort(grpc.StatusCode.NOT_FOUND, str(err))
    except CapacityError as err:
        context.abort(grpc.StatusCode.RESOURCE_EXHAUSTED, str(err))
    except BoxPushError as err:
        code = grpc.StatusCode.FAILED_PRECONDITION if precondition else grpc.StatusCode.INVALID_ARGUMENT
        context.abort(code, str(err))


class EnvServicer(env_pb2_grpc.EnvServiceServicer):
    """The RPCs of ``EnvService`` over an :class:`EnvRegistry`."""

    def __init__(self, registry: EnvRegistry) -> None:
        self.registry = registry

    def Create(self, request: Any, context: grpc.ServicerContext) -> Any:
        with _status(context):
            info, view = self.registry.create(wire.spec_from_pb(request))
            return wire.info_to_pb(info, view)

    def Reset(self, request: Any, context: grpc.ServicerContext) -> Any:
        with _status(context):
            call = wire.reset_from_pb(request)
            with self.registry.use(call.env_id) as env:
                env.core.reset(seed=call.seed, env_ids=call.env_ids)
                return wire.view_to_pb(env.view())

    def Step(self, request: Any, context: grpc.ServicerContext) -> Any:
        with _status(context):
            call = wire.step_call_from_pb(request)
            with self.registry.use(call.env_id) as env:
                result = env.core.step(call.actions)
                calls = self.registry.record_step(env)
                after = env.view() if call.observe else None
                return wire.step_result_to_pb(result, after, calls)

    def Observe(self, request: Any, context: grpc.ServicerContext) -> Any:
        with _status(context):
            with self.registry.use(wire.env_ref_from_pb(request)) as env:
                return wire.view_to_pb(env.view())

    def Snapshot(self, request: Any, context: grpc.ServicerContext) -> Any:
        with _status(context):
            call = wire.copy_call_from_pb(request)
            with self.registry.use(call.env_id) as env:
                return wire.env_state_to_pb(env.core.snapshot(call.copy))

    def Restore(self, request: Any, context: grpc.ServicerContext) -> Any:
        with _status(context):
            call = wire.copy_call_from_pb(request)
            with self.registry.use(call.env_id) as env:
                assert call.state is not None  # a RestoreRequest always decodes with its state
                _check_fits(env.core, call.state, call.copy)
                with _status(context, precondition=True):
                    env.core.restore(call.copy, call.state)
                return wire.empty_pb()

    def Branch(self, request: Any, context: grpc.ServicerContext) -> Any:
        with _status(context):
            call = wire.branch_call_from_pb(request)
            with self.registry.use(call.env_id) as env:
                _check_fits(env.core, call.state)
                acts = call.joint_actions  # int [B, N]: out-of-range actions are a bad argument, not a misfit
                if acts.size and (acts.min() < 0 or acts.max() >= NUM_ACTIONS):
                    raise WireError(f"joint_actions must be in 0..{NUM_ACTIONS - 1}")
                with _status(context, precondition=True):
                    return wire.branch_result_to_pb(env.core.branch(call.state, acts))

    def Close(self, request: Any, context: grpc.ServicerContext) -> Any:
        with _status(context):
            self.registry.close(wire.env_ref_from_pb(request))
            return wire.empty_pb()



def _check_fits(core: BoxPushCore, state: EnvState, copy: int = 0) -> None:
    """Sizes of a state and a copy index are the caller's arguments (INVALID_ARGUMENT); only what is left
    (entities off the floor or overlapping) means the state does not fit this map (FAILED_PRECONDITION)."""
    n, m = core.n_agents, core.n_boxes
    for name, shape in (("agent_pos", (n, 2)), ("box_pos", (m, 2)), ("delivered", (m,)), ("last_action", (n,))):
        got = getattr(state, name).shape
        if got != shape:
            raise WireError(f"state.{name} must have shape {list(shape)} for this environment, got {list(got)}")
    if not 0 <= copy < core.n_envs:
        raise WireError(f"copy {copy} is out of range 0..{core.n_envs - 1}")
    if state.t < 0:
        raise WireError(f"state.t must be >= 0, got {state.t}")


SERVICE_NAME = wire.ENV_SERVICE_NAME


class EnvServer:
    """A started environment server: the gRPC server, its registry and the idle reaper."""

    def __init__(self, transport: TransportConfig, hosting: HostingConfig) -> None:
        self.registry = EnvRegistry(hosting)
        servicer = EnvServicer(self.registry)
        self.running: RunningServer = start_server(
            transport, lambda server: env_pb2_grpc.add_EnvServiceServicer_to_server(servicer, server), [SERVICE_NAME]
        )
        self.port = self.running.port
        self._stop = threading.Event()
        self._reaper: threading.Thread | None = None
        if hosting.idle_timeout_s:
            self._reaper = threading.Thread(target=self._reap_loop, name="sosmarl-reaper", daemon=True)
            self._reaper.start()

    def _reap_loop(self) -> None:
        period = min(max(self.registry.config.idle_timeout_s / 4, 0.05), 10.0)
        while not self._stop.wait(period):
            self.registry.reap()

    def stop(self, grace: float = 1.0) -> None:
        self._stop.set()
        self.running.stop(grace)
        if self._reaper is not None:
            self._reaper.join()

    def wait(self) -> None:
        """Block until the server stops (Ctrl-C ends ``sosmarl serve-env``)."""
        self.running.server.wait_for_termination()
