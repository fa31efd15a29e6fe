"""The policy service (``sosmarl.v1.PolicyService``, ``sosmarl serve-policy``): a trained policy acting over gRPC.

``serving.types`` holds its records, ``serving.wire`` converts them to messages, ``serving.holder`` the
version served now, ``serving.updaters`` the threads that swap newer versions in (from a run directory or
a run store), ``serving.server`` the server and ``serving.client`` the client (docs/WIRE.md). It sits above
the learner and the run store, and beside the service of ``actors`` (docs/INTERFACES.md, "Levels"): the
learner's maths has no gRPC inside, and nothing but the command line imports this package.
"""
