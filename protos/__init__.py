"""The wire: the ``sosmarl.v1`` gRPC definitions (``protos/sosmarl/v1/*.proto``, the single source of truth),
their generated code (``scripts/gen_protos.py``), the domain <-> message conversions (``protos.convert``) and
the transport shared by both servers (``protos.transport``). See docs/WIRE.md."""
