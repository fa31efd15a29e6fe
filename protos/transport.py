"""What both services share on the wire: binding, TLS, the shared-token check, health and reflection.

A server built by :func:`start_server` binds 127.0.0.1 unless told
otherwise, serves ``grpc.health.v1.Health`` and server reflection beside its
own services, and, when a token is set, answers every call of its own
services that lacks ``authorization: Bearer <token>`` metadata with
UNAUTHENTICATED. Health and reflection stay open: they reveal nothing but
liveness and the public .proto schema, and probes (Kubernetes, load
balancers) carry no token. With a certificate and key it speaks TLS only.
"""

from __future__ import annotations

import hmac
import ipaddress
import os
from collections.abc import Callable, Sequence
from concurrent import futures
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

TOKEN_ENV = "SOSMARL_TOKEN"
"""Environment variable a client (or ``sosmarl serve-*``) reads the shared token from when none is given."""
_OPEN_PREFIXES = ("/grpc.health.v1.Health/", "/grpc.reflection.")
"""Methods that need no token (see the module docstring)."""
_AUTH_KEY = "authorization"


@dataclass(frozen=True)
class TransportConfig:
    """How a server listens and whom it answers."""

    host: str = "127.0.0.1"
    """Address to bind; loopback unless told otherwise (``0.0.0.0`` for every interface)."""
    port: int = 0
    """TCP port; 0 picks a free one (the bound port is returned by ``start_server``)."""
    token: str = ""
    """Shared secret every call must carry as ``authorization: Bearer <token>``; empty = no check."""
    tls_cert: str = ""
    """PEM certificate chain file; with ``tls_key`` the server speaks TLS only."""
    tls_key: str = ""
    """PEM private key file of ``tls_cert``."""
    threads: int = 8
    """Worker threads handling calls (calls on one environment are serialised by its own lock)."""
    max_concurrent_rpcs: int = 64
    """Calls in progress at once; beyond it gRPC answers RESOURCE_EXHAUSTED instead of queueing without bound."""
    max_message_bytes: int = 64 << 20
    """Largest message received or sent; a larger request gets RESOURCE_EXHAUSTED from gRPC itself."""

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port must be in 0..65535, got {self.port}")
        if bool(self.tls_cert) != bool(self.tls_key):
            raise ValueError("TLS needs both a certificate and a key (--tls-cert and --tls-key)")
        if self.threads < 1 or self.max_concurrent_rpcs < 1 or self.max_message_bytes < 1024:
            raise ValueError("threads and max_concurrent_rpcs must be >= 1, max_message_bytes >= 1024")

    @property
    def loopback(self) -> bool:
        """True when only this machine can reach the server."""
        if self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False


def _reject(code: grpc.StatusCode, message: str) -> grpc.RpcMethodHandler:
    def handler(request: Any, context: grpc.ServicerContext) -> Any:
        context.abort(code, message)

    return grpc.unary_unary_rpc_method_handler(handler)


class TokenInterceptor(grpc.ServerInterceptor):
    """UNAUTHENTICATED for calls of the project's services without the shared token."""

    def __init__(self, token: str) -> None:
        self._expected = f"Bearer {token}".encode()
        self._denied = _reject(grpc.StatusCode.UNAUTHENTICATED, "missing or wrong token (authorization: Bearer ...)")

    def intercept_service(
        self, continuation: Callable[[grpc.HandlerCallDetails], grpc.RpcMethodHandler | None],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> grpc.RpcMethodHandler | None:
        if handler_call_details.method.startswith(_OPEN_PREFIXES):
            return continuation(handler_call_details)
        for key, value in handler_call_details.invocation_metadata or ():
            # compare_digest: the time taken does not reveal how much of the token was right
            if key == _AUTH_KEY and hmac.compare_digest(str(value).encode(), self._expected):
                return continuation(handler_call_details)
        return self._denied


_MALFORMED = object()
"""What a request that does not parse decodes to (see :class:`DecodeGuard`)."""


class DecodeGuard(grpc.ServerInterceptor):
    """INVALID_ARGUMENT for request bytes that do not parse as the method's message.

    Without it gRPC answers such a request with INTERNAL ("Exception deserializing request"), which tells a
    client the server failed rather than that its request was malformed.
    """

    def intercept_service(
        self, continuation: Callable[[grpc.HandlerCallDetails], grpc.RpcMethodHandler | None],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> grpc.RpcMethodHandler | None:
        handler = continuation(handler_call_details)
        if handler is None or handler.unary_unary is None or handler.request_deserializer is None:
            return handler  # streaming (health Watch, reflection): left as gRPC made them
        decode, behaviour = handler.request_deserializer, handler.unary_unary

        def safe_decode(data: bytes) -> Any:
            try:
                return decode(data)
            except Exception:  # protobuf's DecodeError and whatever a parser raises on foreign bytes
                return _MALFORMED

        def guarded(request: Any, context: grpc.ServicerContext) -> Any:
            if request is _MALFORMED:
                context.abort(grpc.StatusCode.INVALID_ARGUMENT,
                              f"the request to {handler_call_details.method} is not a valid message of its type")
            return behaviour(request, context)

        return grpc.unary_unary_rpc_method_handler(guarded, request_deserializer=safe_decode,
                                                   response_serializer=handler.response_serializer)


@dataclass
class RunningServer:
    """A started server: its port, its health servicer, and how to stop it."""

    server: grpc.Server
    """The gRPC server."""
    port: int
    """The bound port."""
    health: health.HealthServicer
    """Health servicer (SERVING once started; NOT_SERVING while stopping)."""

    def stop(self, grace: float = 1.0) -> None:
        """Mark every service NOT_SERVING, then stop, letting calls in progress finish for ``grace`` seconds."""
        self.health.enter_graceful_shutdown()
        self.server.stop(grace).wait()


def start_server(
    config: TransportConfig,
    register: Callable[[grpc.Server], None],
    service_names: Sequence[str],
) -> RunningServer:
    """Build, bind and start a server: ``register`` adds the project's servicers, named ``service_names``."""
    # the token first: a caller without it learns nothing, not even whether its bytes parse
    interceptors: list[grpc.ServerInterceptor] = [TokenInterceptor(config.token)] if config.token else []
    interceptors.append(DecodeGuard())
    options = [("grpc.max_receive_message_length", config.max_message_bytes),
               ("grpc.max_send_message_length", config.max_message_bytes),
               ("grpc.so_reuseport", 0)]  # port 0 must give a port nobody else holds
    server = grpc.server(
        futures.ThreadPoolExecutor(max_workers=config.threads, thread_name_prefix="sosmarl-rpc"),
        interceptors=interceptors, options=options, maximum_concurrent_rpcs=config.max_concurrent_rpcs,
    )
    register(server)
    health_servicer = health.HealthServicer()
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
    reflection.enable_server_reflection((*service_names, health.SERVICE_NAME, reflection.SERVICE_NAME), server)
    address = f"{config.host}:{config.port}"
    if config.tls_cert:
        credentials = grpc.ssl_server_credentials([(_read(config.tls_key), _read(config.tls_cert))])
        port = server.add_secure_port(address, credentials)
    else:
        port = server.add_insecure_port(address)
    if port == 0:
        raise OSError(f"cannot bind {address} (in use, or not an address of this machine)")
    server.start()
    for name in ("", *service_names):  # "" is the whole server's status
        health_servicer.set(name, health_pb2.HealthCheckResponse.SERVING)
    return RunningServer(server, port, health_servicer)


def _read(path: str) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as err:
        raise ValueError(f"cannot read {path!r}: {err.strerror}") from None


@dataclass(frozen=True)
class ClientAuth:
    """How a client reaches a server: token and TLS trust."""

    token: str = ""
    """Shared token sent as ``authorization: Bearer <token>``; empty: ``$SOSMARL_TOKEN`` when set, else none."""
    tls_ca: str = ""
    """PEM file of the CA (or self-signed certificate) to trust; empty = plaintext."""
    tls_server_name: str = ""
    """Name to check the server's certificate against, when it differs from the address's host."""

    def resolved_token(self) -> str:
        return self.token or os.environ.get(TOKEN_ENV, "")


def open_channel(target: str, auth: ClientAuth | None = None, max_message_bytes: int = 64 << 20) -> grpc.Channel:
    """A channel to ``target`` (host:port) with the auth's TLS; the token is added per call (``call_metadata``)."""
    auth = auth or ClientAuth()
    options: list[tuple[str, Any]] = [("grpc.max_receive_message_length", max_message_bytes),
                                      ("grpc.max_send_message_length", max_message_bytes)]
    if not auth.tls_ca:
        return grpc.insecure_channel(target, options=options)
    if auth.tls_server_name:
        options.append(("grpc.ssl_target_name_override", auth.tls_server_name))
    credentials = grpc.ssl_channel_credentials(root_certificates=_read(auth.tls_ca))
    return grpc.secure_channel(target, credentials, options=options)


def call_metadata(auth: ClientAuth | None) -> tuple[tuple[str, str], ...]:
    """The metadata every call carries (the token, when there is one)."""
    token = (auth or ClientAuth()).resolved_token()
    return ((_AUTH_KEY, f"Bearer {token}"),) if token else ()


def check_health(channel: grpc.Channel, service: str = "", timeout: float = 5.0) -> str:
    """The health status name (``SERVING``, ...) the server reports for ``service``."""
    stub = health_pb2_grpc.HealthStub(channel)
    reply = stub.Check(health_pb2.HealthCheckRequest(service=service), timeout=timeout)
    return health_pb2.HealthCheckResponse.ServingStatus.Name(reply.status)
