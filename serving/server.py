"""The policy service (``sosmarl.v1.PolicyService``): a trained policy acting for a remote arena or simulator.

The maths stays in ``learner.policy``; this module only puts the wire in front of it
(:class:`PolicyServicer`, over a ``serving.holder.PolicyHolder``) and starts a server that swaps in newer
weights while it serves (:class:`PolicyServer`, with an updater of ``serving.updaters``). The package sits
above the learner and the run store (docs/INTERFACES.md, "Levels"): the learner knows nothing of gRPC.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import grpc

from learner.config import ConfigError
from protos.arrays import WireError
from protos.sosmarl.v1 import policy_pb2_grpc
from protos.transport import RunningServer, TransportConfig, start_server
from serving import wire
from serving.holder import Loader, PolicyHolder, ServedPolicy, TooManyAgents, describe
from serving.updaters import PolicyUpdater, RunWatcher


class PolicyServicer(policy_pb2_grpc.PolicyServiceServicer):
    """Act and GetConfig over a :class:`PolicyHolder`."""

    def __init__(self, holder: PolicyHolder) -> None:
        self.holder = holder

    def Act(self, request: Any, context: grpc.ServicerContext) -> Any:
        try:
            return wire.act_output_to_pb(self.holder.act(request))
        except (WireError, ConfigError) as err:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, str(err))
        except TooManyAgents as err:
            context.abort(grpc.StatusCode.RESOURCE_EXHAUSTED, str(err))

    def GetConfig(self, request: Any, context: grpc.ServicerContext) -> Any:
        return wire.policy_info_to_pb(describe(self.holder.current))


class PolicyServer:
    """A started policy server (and its watcher, when given a run directory, or its follower of a run store)."""

    def __init__(self, transport: TransportConfig, served: ServedPolicy, watch: Path | None = None,
                 loader: Loader | None = None, poll_s: float = 1.0, max_agents: int = 20_000,
                 follow: Callable[[PolicyHolder], PolicyUpdater] | None = None) -> None:
        self.holder = PolicyHolder(served, max_agents)
        servicer = PolicyServicer(self.holder)
        self.running: RunningServer = start_server(
            transport, lambda server: policy_pb2_grpc.add_PolicyServiceServicer_to_server(servicer, server),
            [wire.POLICY_SERVICE_NAME],
        )
        self.port = self.running.port
        if watch is not None and follow is not None:
            raise ValueError("a server either watches a run directory or follows a run store")
        self.watcher: PolicyUpdater | None = None
        if watch is not None:
            if loader is None:
                raise ValueError("watching a run directory needs a loader")
            self.watcher = RunWatcher(self.holder, watch, loader, poll_s).start()
        elif follow is not None:
            self.watcher = follow(self.holder).start()

    def stop(self, grace: float = 1.0) -> None:
        if self.watcher is not None:
            self.watcher.stop()
        self.running.stop(grace)

    def wait(self) -> None:
        self.running.server.wait_for_termination()
