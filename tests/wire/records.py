"""Comparing records after a trip over the wire: what the conversion tests of every level share."""

from __future__ import annotations

import dataclasses

import numpy as np


def same(a: object, b: object) -> None:
    """Field by field equality of (nested) records, arrays compared with their dtype."""
    assert type(a) is type(b)
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
        assert b.flags.writeable
    elif dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            same(getattr(a, f.name), getattr(b, f.name))
    elif isinstance(a, tuple):
        assert len(a) == len(b)  # type: ignore[arg-type]
        for x, y in zip(a, b):  # type: ignore[call-overload]
            same(x, y)
    else:
        assert a == b
