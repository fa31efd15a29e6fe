"""The generic array codec of the wire: numpy arrays <-> ``sosmarl.v1.Array`` messages, and the one wire error.

Arrays travel as ``Array{dtype, shape, data}``: the raw little-endian C-order bytes, one copy each way
instead of a varint per element (0/1 arrays may go one bit per element). Decoding validates what a remote
peer could get wrong (dtype, rank, byte count, expected sizes) and raises :class:`WireError`, which the
servers answer with INVALID_ARGUMENT.

This module knows no domain record: the world's records convert in ``env_server.wire`` and the policy
service's in ``serving.wire``, above it (as dm_env_rpc keeps its array codec apart from the adaptors). So
the wire stays the lowest level but one (``common``).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from common.input_error import InputError
from protos.sosmarl.v1 import array_pb2

DTYPES = ("uint8", "int8", "int16", "int32", "int64", "bool", "float32", "float64")
"""The dtype names an Array may carry."""
INTEGER = ("uint8", "int8", "int16", "int32", "int64")
"""Dtypes accepted where the domain takes any integer array (actions, positions, ids)."""
Shape = Sequence[int | None]
"""An expected shape: None matches any size of that dimension."""
_BIT_DTYPES = ("uint8", "bool")
"""Dtypes that may travel one bit per element."""
_LITTLE = {name: np.dtype(name).newbyteorder("<") for name in DTYPES}
"""Wire dtype name -> the little-endian numpy dtype (looked up, not rebuilt, on every array)."""
_NAMES = {np.dtype(name): name for name in DTYPES}
"""Native numpy dtype -> wire name (``dtype.name`` is slow enough to show in a profile)."""
if sys.byteorder != "little":  # the bytes go out as the host lays them out
    raise ImportError("protos.arrays sends arrays as they lie in memory: it needs a little-endian host")


class WireError(InputError):
    """A message that does not decode to a valid record (names the field and what was expected)."""


def array_to_pb(value: np.ndarray, bits: bool = False) -> array_pb2.Array:
    """An Array message of a numpy array (any layout, any byte order; sent C-ordered little-endian).

    ``bits``: send one bit per element (uint8 or bool arrays of 0/1 values only: nonzero values become 1).
    """
    msg = array_pb2.Array()
    fill_array(msg, value, bits)
    return msg


def fill_array(msg: array_pb2.Array, value: np.ndarray, bits: bool = False) -> None:
    """Write ``value`` into the (sub)message ``msg`` in place.

    Filling a parent's field in place costs one copy of the bytes; building an Array and passing it to
    the parent's constructor costs a deep copy per level (measured: 10x slower for 1 MB of observations).
    """
    arr = np.asarray(value)
    name = _NAMES.get(arr.dtype)
    if name is None:  # another byte order, or a dtype the wire does not carry
        name = _NAMES.get(arr.dtype.newbyteorder("="))
        if name is None:
            raise WireError(f"arrays of dtype {arr.dtype} cannot be sent; use one of {', '.join(DTYPES)}")
        arr = arr.astype(_LITTLE[name])
    msg.dtype = name
    msg.shape[:] = arr.shape
    if bits:
        if name not in _BIT_DTYPES:
            raise WireError(f"only {' and '.join(_BIT_DTYPES)} arrays can travel as bits, not {name}")
        msg.bits = True
        msg.data = np.packbits(arr.reshape(-1)).tobytes()
    else:
        msg.data = arr.tobytes()  # C order whatever the layout; little-endian (checked at import)


def array_from_pb(msg: array_pb2.Array, name: str, dtypes: Sequence[str], shape: Shape) -> np.ndarray:
    """The (writable, owned) array of ``msg``, checked: dtype in ``dtypes``, shape matching, bytes complete."""
    if msg.dtype not in dtypes:
        raise WireError(f"{name}: dtype must be {' or '.join(dtypes)}, got {msg.dtype or 'nothing'!r}")
    dims = tuple(msg.shape)
    if len(dims) != len(shape) or any(want is not None and d != want for d, want in zip(dims, shape)):
        want_text = "[" + ", ".join("*" if d is None else str(d) for d in shape) + "]"
        raise WireError(f"{name}: shape must be {want_text}, got {list(dims)}")
    if any(d < 0 for d in dims):
        raise WireError(f"{name}: negative dimension in shape {list(dims)}")
    dtype = _LITTLE[msg.dtype]
    count = math.prod(dims)
    if msg.bits:
        if msg.dtype not in _BIT_DTYPES:
            raise WireError(f"{name}: only {' and '.join(_BIT_DTYPES)} arrays can travel as bits, not {msg.dtype}")
        if len(msg.data) != (count + 7) // 8:
            raise WireError(f"{name}: {len(msg.data)} bytes do not hold {list(dims)} bits")
        packed = np.frombuffer(msg.data, dtype=np.uint8)
        return np.unpackbits(packed, count=count).view(dtype).reshape(dims)  # a fresh, writable array
    data = msg.data
    if len(data) != count * dtype.itemsize:
        raise WireError(f"{name}: {len(data)} bytes do not hold {list(dims)} x {msg.dtype}")
    return np.frombuffer(data, dtype=dtype).reshape(dims).copy()  # owned and writable, as the core's records are


def optional_array(msg: Any, field: str, name: str, dtypes: Sequence[str], shape: Shape) -> np.ndarray | None:
    """The array of the optional Array field ``field`` of ``msg`` (checked as :func:`array_from_pb`), None when unset."""
    return array_from_pb(getattr(msg, field), name, dtypes, shape) if msg.HasField(field) else None


def fill_fields(msg: Any, record: object, names: Sequence[str], bits: Sequence[str] = ()) -> None:
    """Fill the Array fields ``names`` of ``msg`` from the same-named fields of ``record``, in place."""
    for name in names:
        fill_array(getattr(msg, name), getattr(record, name), name in bits)
