"""The wire: the ``sosmarl.v1`` gRPC definitions (``protos/sosmarl/v1/*.proto``, the single source of truth),
their generated code (``scripts/gen_protos.py``), the generic array codec (``protos.arrays``) and the
transport shared by both servers (``protos.transport``). See docs/WIRE.md.

It knows no domain record: the world's records convert in ``env_server.wire`` and the policy service's in
``serving.wire``, the levels above (docs/INTERFACES.md, "Levels").
"""
