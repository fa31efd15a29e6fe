"""Errors the world raises for bad input: a clear one-line message naming the problem."""

from common.input_error import InputError


class BoxPushError(InputError):
    """Bad input to the box-pushing world: unknown scenario, malformed map, bad actions, ..."""
