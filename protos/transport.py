"""What both services share on the wire: binding, TLS, the shared-token check, health, reflection, metrics.

A server built by :func:`start_server` binds 127.0.0.1 unless told
otherwise, serves ``grpc.health.v1.Health`` and server reflection beside its
own services, and, when a token is set, answers every call of its own
services that lacks ``authorization: Bearer <token>`` metadata with
UNAUTHENTICATED. Health and reflection stay open: they reveal nothing but
liveness and the public .proto schema, and probes (Kubernetes, load
balancers) carry no token. With a certificate and key it speaks TLS only.
Every unary call that reaches a handler is counted and timed in Prometheus
metrics of the server's own registry (:class:`GrpcMetrics`), which
:meth:`RunningServer.serve_metrics` serves over HTTP on loopback.
"""

from __future__ import annotations

import hmac
import ipaddress
import os
import time
from collections.abc import Callable, Sequence
from concurrent import futures
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection
from prometheus_client import CollectorRegistry, Counter, Histogram, start_http_server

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
        handler = continuation(handler_call_details)
        # An unknown method stays UNIMPLEMENTED (the schema is public through reflection anyway): a refusal
        # would be a handler, and the metrics would count a label for every name a caller makes up.
        if handler is None or handler_call_details.method.startswith(_OPEN_PREFIXES):
            return handler
        for key, value in handler_call_details.invocation_metadata or ():
            # compare_digest: the time taken does not reveal how much of the token was right
            if key == _AUTH_KEY and hmac.compare_digest(str(value).encode(), self._expected):
                return handler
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


_RPC_SECONDS = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)
"""Histogram buckets of a call's handler time: a health check takes well under a millisecond, a big Step or
Act call tens to hundreds of milliseconds."""


class GrpcMetrics:
    """Request counts and latencies of one server, in a registry of its own: a process (a test, a benchmark)
    may run several servers, and each serves only its own figures."""

    def __init__(self, registry: CollectorRegistry | None = None) -> None:
        self.registry = registry if registry is not None else CollectorRegistry()
        self.requests = Counter("sosmarl_grpc_requests_total",
                                "gRPC calls answered, by service, method and status code",
                                ["service", "method", "code"], registry=self.registry)
        self.seconds = Histogram("sosmarl_grpc_request_seconds",
                                 "Handler time of one gRPC call, from the decoded request to the reply",
                                 ["service", "method"], buckets=_RPC_SECONDS, registry=self.registry)

    def observe(self, full_method: str, code: str, seconds: float) -> None:
        """One finished call of ``/package.Service/Method``."""
        service, _, method = full_method.lstrip("/").rpartition("/")
        self.requests.labels(service=service, method=method, code=code).inc()
        self.seconds.labels(service=service, method=method).observe(seconds)


class MetricsInterceptor(grpc.ServerInterceptor):
    """Counts and times every unary call that has a handler, whatever its outcome.

    It is the outermost interceptor, so calls the token check or the decode guard refuse are counted with
    their codes too. Unknown methods (gRPC answers UNIMPLEMENTED without a handler) are not: their names are
    the caller's to choose, and labels must stay a bounded set. Streaming calls (health Watch, reflection)
    are passed through; limits gRPC enforces before any handler (message size, calls in progress) are not
    seen here either.
    """

    def __init__(self, metrics: GrpcMetrics) -> None:
        self.metrics = metrics

    def intercept_service(
        self, continuation: Callable[[grpc.HandlerCallDetails], grpc.RpcMethodHandler | None],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> grpc.RpcMethodHandler | None:
        handler = continuation(handler_call_details)
        if handler is None or handler.unary_unary is None:
            return handler
        behaviour, method, metrics = handler.unary_unary, handler_call_details.method, self.metrics

        def measured(request: Any, context: grpc.ServicerContext) -> Any:
            started, failed = time.perf_counter(), False
            try:
                return behaviour(request, context)
            except BaseException:  # context.abort raises; the code it set is in the context
                failed = True
                raise
            finally:
                code = context.code()  # set by abort or set_code; None after a plain return
                name = code.name if isinstance(code, grpc.StatusCode) else ("UNKNOWN" if failed else "OK")
                metrics.observe(method, name, time.perf_counter() - started)

        return grpc.unary_unary_rpc_method_handler(measured, request_deserializer=handler.request_deserializer,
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
    metrics: GrpcMetrics
    """The server's request counts and latencies."""
    _metrics_http: Any = None
    """The HTTP server of :meth:`serve_metrics`, once started."""

    def serve_metrics(self, port: int, host: str = "127.0.0.1") -> int:
        """Serve the metrics as ``http://host:port/metrics`` (loopback by default) until :meth:`stop`;
        returns the bound port (``port`` 0 picks a free one). OSError when the port is taken."""
        httpd, _ = start_http_server(port, addr=host, registry=self.metrics.registry)
        self._metrics_http = httpd
        return int(httpd.server_port)

    def stop(self, grace: float = 1.0) -> None:
        """Mark every service NOT_SERVING, then stop, letting calls in progress finish for ``grace`` seconds."""
        self.health.enter_graceful_shutdown()
        self.server.stop(grace).wait()
        if self._metrics_http is not None:
            self._metrics_http.shutdown()
            self._metrics_http.server_close()
            self._metrics_http = None


def start_server(
    config: TransportConfig,
    register: Callable[[grpc.Server], None],
    service_names: Sequence[str],
    metrics: GrpcMetrics | None = None,
) -> RunningServer:
    """Build, bind and start a server: ``register`` adds the project's servicers, named ``service_names``;
    its calls are counted in ``metrics`` (a fresh registry of its own when None)."""
    metrics = metrics if metrics is not None else GrpcMetrics()
    # metrics outermost: refused calls count too; then the token: a caller without it learns nothing, not
    # even whether its bytes parse
    interceptors: list[grpc.ServerInterceptor] = [MetricsInterceptor(metrics)]
    if config.token:
        interceptors.append(TokenInterceptor(config.token))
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
    return RunningServer(server, port, health_servicer, metrics)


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
