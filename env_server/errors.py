"""Errors the world raises for bad input: a clear one-line message naming the problem."""


class BoxPushError(ValueError):
    """Bad input to the box-pushing world: unknown scenario, malformed map, bad actions, ..."""
