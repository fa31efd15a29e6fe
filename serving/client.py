"""The policy service's client: ``PolicyClient.act`` takes the batch ``Policy.act`` takes, over gRPC."""

from __future__ import annotations

from protos.sosmarl.v1 import policy_pb2_grpc
from protos.transport import ClientAuth, call_metadata, open_channel
from serving import wire
from serving.types import ActInput, ActOutput, PolicyInfo


class PolicyClient:
    """Calls a policy server: ``act`` as ``Policy.act`` takes its batch, ``config`` for what is served."""

    def __init__(self, target: str, *, auth: ClientAuth | None = None, timeout: float = 30.0) -> None:
        self._channel = open_channel(target, auth)
        self._stub = policy_pb2_grpc.PolicyServiceStub(self._channel)
        self._metadata = call_metadata(auth)
        self._timeout = timeout

    def act(self, request: ActInput) -> ActOutput:
        reply = self._stub.Act(wire.act_input_to_pb(request), timeout=self._timeout, metadata=self._metadata)
        return wire.act_output_from_pb(reply)

    def config(self) -> PolicyInfo:
        reply = self._stub.GetConfig(wire.config_request_pb(), timeout=self._timeout, metadata=self._metadata)
        return wire.policy_info_from_pb(reply)

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> PolicyClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
