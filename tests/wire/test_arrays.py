"""protos.arrays: every dtype survives the trip to an Array message and back; malformed arrays are named WireErrors."""

from __future__ import annotations

import numpy as np
import pytest

from protos import arrays
from tests.wire.records import same


@pytest.mark.parametrize("dtype", arrays.DTYPES)
def test_arrays_of_every_dtype(dtype: str) -> None:
    arr = (np.arange(24).reshape(2, 3, 4) % 2).astype(dtype)
    same(arr, arrays.array_from_pb(arrays.array_to_pb(arr), "x", (dtype,), (2, 3, None)))
    scalar = np.asarray(3, dtype=dtype)
    same(scalar, arrays.array_from_pb(arrays.array_to_pb(scalar), "x", (dtype,), ()))


@pytest.mark.parametrize("dtype", ["uint8", "bool"])
def test_zero_one_arrays_travel_as_bits(dtype: str) -> None:
    arr = (np.random.default_rng(0).random((3, 5, 7)) < 0.3).astype(dtype)  # 105 elements: not a multiple of 8
    msg = arrays.array_to_pb(arr, bits=True)
    assert msg.bits and len(msg.data) == 14
    same(arr, arrays.array_from_pb(msg, "x", (dtype,), (3, 5, 7)))
    msg.data = msg.data[:-1]
    with pytest.raises(arrays.WireError, match="13 bytes do not hold"):
        arrays.array_from_pb(msg, "x", (dtype,), (3, 5, 7))
    with pytest.raises(arrays.WireError, match="as bits"):
        arrays.array_to_pb(np.zeros(3, np.int16), bits=True)


def test_views_big_endian_and_strided_arrays_go_as_plain_c_order() -> None:
    arr = np.arange(12, dtype=">i4").reshape(3, 4)[:, ::2]
    back = arrays.array_from_pb(arrays.array_to_pb(arr), "x", ("int32",), (3, 2))
    assert back.dtype == np.dtype("int32") and np.array_equal(back, arr)


def test_malformed_arrays_are_named() -> None:
    msg = arrays.array_to_pb(np.zeros((2, 3), np.int8))
    with pytest.raises(arrays.WireError, match="actions: dtype must be"):
        arrays.array_from_pb(msg, "actions", ("float32",), (2, 3))
    with pytest.raises(arrays.WireError, match=r"actions: shape must be \[\*, 4\]"):
        arrays.array_from_pb(msg, "actions", ("int8",), (None, 4))
    msg.data = msg.data[:-1]
    with pytest.raises(arrays.WireError, match="5 bytes do not hold"):
        arrays.array_from_pb(msg, "actions", ("int8",), (2, 3))
    with pytest.raises(arrays.WireError, match="cannot be sent"):
        arrays.array_to_pb(np.zeros(2, np.complex64))
