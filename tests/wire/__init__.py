"""Tests of the wire: the array codec, both services over gRPC, their command lines and metrics."""
