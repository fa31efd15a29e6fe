"""The ``sosmarl`` application: the command line, the one place that wires every part.

The packages that hold the system are ``env_server`` (the world), ``actors``
(Ray actors that act in it), ``learner`` (the maths that learns) and ``protos``
(the wire). This package only parses the command line and calls them.
"""
