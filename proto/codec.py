"""msgpack encoding of messages and arrays, and the strict field reader decoders use.

A message is a msgpack map. An array is the map `{"dtype": str, "shape": [int, ...],
"data": bin}` holding the C-order, little-endian bytes of the array. Decoding builds it with
`numpy.frombuffer` over the `bytes` object msgpack produced: no copy beyond msgpack's own,
and the result is a READ-ONLY view (writing to it raises); call `.copy()` to own a writable
array. Encoding passes arrays to msgpack as memoryviews (no intermediate `tobytes`).
"""

from __future__ import annotations

import math
import struct
from typing import Any

import msgpack
import numpy as np

from proto.errors import ProtocolError
from proto.keys import valid_id
from proto.limits import Limits

SCHEMA_VERSION = 1
DTYPES = (
    "bool",
    "uint8",
    "int8",
    "uint16",
    "int16",
    "uint32",
    "int32",
    "uint64",
    "int64",
    "float16",
    "float32",
    "float64",
)
FLOAT_DTYPES = ("float16", "float32", "float64")
_WIRE_DTYPES = {name: np.dtype(name).newbyteorder("<") for name in DTYPES}
_MAX_DIM = 1 << 31
_MAX_ARRAY_BYTES = 1 << 40  # no wire array is near this (payloads are at most 1 GiB)


def wire_dtype(name: str) -> np.dtype:
    """The little-endian numpy dtype of a wire dtype name."""
    dt = _WIRE_DTYPES.get(name)
    return np.dtype(name).newbyteorder("<") if dt is None else dt


def array_to_wire(value: Any) -> dict[str, Any]:
    a = np.asarray(value)
    if a.dtype.name not in DTYPES:
        raise ValueError(f"dtype {a.dtype} cannot travel on the wire; allowed: {DTYPES}")
    a = np.ascontiguousarray(a, dtype=wire_dtype(a.dtype.name))
    return {"dtype": a.dtype.name, "shape": list(a.shape), "data": _raw(a)}


def _raw(a: np.ndarray) -> memoryview | bytes:
    """The bytes of a contiguous array without copying them (bytes for empty arrays)."""
    if a.size == 0:
        return b""
    return memoryview(a.reshape(-1).view(np.uint8))


def array_from_wire(obj: Any, name: str) -> np.ndarray:
    """Decode an array map (any allowed dtype/shape); raise ProtocolError on any defect."""
    if not isinstance(obj, dict):
        raise ProtocolError(
            "bad_field_type", f"{name}: an array must be a map, got {type(obj).__name__}"
        )
    if set(obj) != {"dtype", "shape", "data"}:
        missing = {"dtype", "shape", "data"} - set(obj)
        if missing:
            raise ProtocolError("missing_field", f"{name}: array map lacks {sorted(missing)}")
        raise ProtocolError(
            "extra_field", f"{name}: array map has {sorted(set(obj) - {'dtype', 'shape', 'data'})}"
        )
    dtype, shape, data = obj["dtype"], obj["shape"], obj["data"]
    if not isinstance(dtype, str) or dtype not in DTYPES:
        raise ProtocolError("bad_dtype", f"{name}: dtype {dtype!r:.40} not one of {DTYPES}")
    shape = shape_from_wire(shape, name)
    if not isinstance(data, bytes | memoryview):
        raise ProtocolError(
            "bad_field_type", f"{name}: data must be bin, got {type(data).__name__}"
        )
    dt = wire_dtype(dtype)
    check_size(shape, dt, name)
    expected = math.prod(shape) * dt.itemsize
    if memoryview(data).nbytes != expected:
        raise ProtocolError(
            "bad_shape",
            f"{name}: {memoryview(data).nbytes} bytes for shape {shape} {dtype} "
            f"(expected {expected})",
        )
    try:
        a = np.frombuffer(data, dtype=dt).reshape(shape)
    except (ValueError, TypeError) as exc:  # any numpy refusal is the sender's shape
        raise ProtocolError("bad_shape", f"{name}: shape {shape} {dtype}: {exc}") from None
    if dtype == "bool" and a.size and (a.view(np.uint8) > 1).any():
        raise ProtocolError("bad_value", f"{name}: bool array bytes must be 0 or 1")
    a.flags.writeable = False  # also when the payload was a writable buffer
    return a


def check_size(shape: tuple[int, ...], dt: np.dtype, name: str) -> None:
    """Refuse a shape numpy cannot build: it rejects shapes whose non-zero dims multiply past
    its index range even when a zero dim makes the array empty ([0, 2**31-1, 2**31-1, ...])."""
    if math.prod(max(d, 1) for d in shape) * dt.itemsize > _MAX_ARRAY_BYTES:
        raise ProtocolError("bad_shape", f"{name}: shape {list(shape)} {dt.name} is too large")


def shape_from_wire(shape: Any, name: str) -> tuple[int, ...]:
    if not isinstance(shape, list) or len(shape) > 8:
        raise ProtocolError("bad_shape", f"{name}: shape must be a list of at most 8 ints")
    for d in shape:
        if type(d) is not int or not 0 <= d < _MAX_DIM:
            raise ProtocolError("bad_shape", f"{name}: bad dimension {d!r:.40} in shape")
    return tuple(shape)


def pack(message: dict[str, Any]) -> bytes:
    return msgpack.packb(message, use_bin_type=True)


def unpack(data: bytes | bytearray | memoryview, max_bytes: int) -> dict[str, Any]:
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ProtocolError("malformed", f"payload must be bytes, got {type(data).__name__}")
    n = memoryview(data).nbytes
    if n > max_bytes:
        raise ProtocolError("oversized", f"payload of {n} bytes over the limit of {max_bytes}")
    try:
        obj = msgpack.unpackb(data, raw=False, strict_map_key=True, use_list=True)
    except Exception as exc:  # msgpack raises several types (ExtraData, ValueError, ...)
        raise ProtocolError("malformed", f"not a msgpack message: {type(exc).__name__}") from None
    if not isinstance(obj, dict):
        raise ProtocolError(
            "malformed", f"a message must be a msgpack map, got {type(obj).__name__}"
        )
    return obj


class Reader:
    """Take the fields of one decoded map, checking each; `finish()` refuses leftovers.

    Array shapes are patterns of ints and symbols; a symbol (e.g. "K") binds on first use,
    must agree everywhere after, and is bounded by `bounds[symbol]` (else "over_limit").
    """

    def __init__(self, obj: dict[str, Any], msg_type: str, limits: Limits, bounds: dict[str, int]):
        self.obj = obj
        self.limits = limits
        self.bounds = bounds
        self.dims: dict[str, int] = {}
        self.taken: set[str] = set()
        if "schema" not in obj:
            raise ProtocolError("unknown_schema", "message has no schema field")
        if obj["schema"] != SCHEMA_VERSION or type(obj["schema"]) is not int:
            raise ProtocolError(
                "unknown_schema", f"schema {obj['schema']!r:.40}; this side speaks {SCHEMA_VERSION}"
            )
        if obj.get("type") != msg_type:
            raise ProtocolError(
                "wrong_message", f"expected a {msg_type!r}, got type {obj.get('type')!r:.40}"
            )
        self.taken.update(("schema", "type"))

    def _get(self, name: str, optional: bool) -> Any:
        """The field's value; None only for an absent or nil optional field."""
        self.taken.add(name)
        if name not in self.obj or (optional and self.obj[name] is None):
            if optional:
                return None
            raise ProtocolError("missing_field", f"field {name!r} is required")
        v = self.obj[name]
        if v is None:
            raise ProtocolError("bad_field_type", f"field {name!r} is required, got nil")
        return v

    def ident(self, name: str, optional: bool = False) -> str | None:
        v = self._get(name, optional)
        if v is None:
            return None
        if not isinstance(v, str):
            raise ProtocolError(
                "bad_field_type", f"{name} must be a string, got {type(v).__name__}"
            )
        if not valid_id(v, self.limits.max_id_len):
            raise ProtocolError(
                "bad_id",
                f"{name} must be 1..{self.limits.max_id_len} chars of [A-Za-z0-9_-]: {v!r:.80}",
            )
        return v

    def text(self, name: str, max_len: int | None = None) -> str:
        v = self._get(name, False)
        if not isinstance(v, str):
            raise ProtocolError(
                "bad_field_type", f"{name} must be a string, got {type(v).__name__}"
            )
        limit = self.limits.max_text_len if max_len is None else max_len
        if len(v) > limit:
            raise ProtocolError("over_limit", f"{name} longer than {limit} characters")
        return v

    def integer(self, name: str, lo: int, hi: int, optional: bool = False) -> int | None:
        v = self._get(name, optional)
        if v is None:
            return None
        if type(v) is not int:
            raise ProtocolError("bad_field_type", f"{name} must be an int, got {type(v).__name__}")
        if not lo <= v <= hi:
            raise ProtocolError("bad_value", f"{name}={v} outside [{lo}, {hi}]")
        return v

    def number(self, name: str, lo: float, hi: float, optional: bool = False) -> float | None:
        v = self._get(name, optional)
        if v is None:
            return None
        if type(v) not in (int, float):
            raise ProtocolError(
                "bad_field_type", f"{name} must be a number, got {type(v).__name__}"
            )
        if not math.isfinite(v):
            raise ProtocolError("non_finite", f"{name} is {v}")
        if not lo <= v <= hi:
            raise ProtocolError("bad_value", f"{name}={v} outside [{lo}, {hi}]")
        return float(v)

    def boolean(self, name: str, optional: bool = False) -> bool | None:
        v = self._get(name, optional)
        if v is None:
            return None
        if type(v) is not bool:
            raise ProtocolError("bad_field_type", f"{name} must be a bool, got {type(v).__name__}")
        return v

    def choice(self, name: str, allowed: tuple[str, ...]) -> str:
        v = self._get(name, False)
        if not isinstance(v, str):
            raise ProtocolError(
                "bad_field_type", f"{name} must be a string, got {type(v).__name__}"
            )
        if v not in allowed:
            raise ProtocolError("bad_value", f"{name}={v!r:.40} not one of {allowed}")
        return v

    def raw(self, name: str, optional: bool = False) -> Any:
        return self._get(name, optional)

    def array(self, name: str, dtype: str, pattern: tuple[int | str, ...], optional: bool = False):
        v = self._get(name, optional)
        if v is None:
            return None
        a = array_from_wire(v, name)
        if v["dtype"] != dtype:  # the wire name is the dtype's name (array_from_wire checked)
            raise ProtocolError("bad_dtype", f"{name} must be {dtype}, got {v['dtype']}")
        self.bind_shape(name, a.shape, pattern)
        if dtype in FLOAT_DTYPES and a.size and not np.isfinite(a).all():
            raise ProtocolError("non_finite", f"{name} holds NaN or inf")
        return a

    def bind_shape(self, name: str, shape: tuple[int, ...], pattern: tuple[int | str, ...]) -> None:
        if len(shape) != len(pattern):
            raise ProtocolError("bad_shape", f"{name} has shape {shape}, expected {pattern}")
        for d, p in zip(shape, pattern, strict=True):
            if isinstance(p, int):
                if d != p:
                    raise ProtocolError(
                        "bad_shape", f"{name} has shape {shape}, expected {pattern}"
                    )
            elif p in self.dims:
                if d != self.dims[p]:
                    raise ProtocolError(
                        "bad_shape", f"{name} has {p}={d}, other fields say {self.dims[p]}"
                    )
            else:
                lo, hi = 1, self.bounds[p]
                if d > hi:
                    raise ProtocolError("over_limit", f"{name}: {p}={d} over the limit {hi}")
                if d < lo:
                    raise ProtocolError("bad_shape", f"{name}: {p}={d} must be at least {lo}")
                self.dims[p] = d

    def finish(self) -> None:
        extra = set(self.obj) - self.taken
        if extra:
            raise ProtocolError(
                "extra_field", f"fields not in the schema: {sorted(map(str, extra))[:8]}"
            )


# ---------------------------------------------------------------- zero-copy msgpack reader
class _Views:
    """A strict msgpack reader returning `bin` values as memoryviews into the payload.

    msgpack-python copies every bin into a new bytes object; for 50 MB batches that copy is
    a large share of the decode. This reader covers the whole msgpack format except ext
    types (refused), allows only string map keys, refuses duplicate keys, nesting deeper
    than 16 and trailing bytes.
    """

    def __init__(self, data: memoryview):
        self.b = data
        self.n = len(data)
        self.i = 0

    def take(self, k: int) -> memoryview:
        j = self.i + k
        if k < 0 or j > self.n:
            raise ProtocolError("malformed", "truncated msgpack")
        v = self.b[self.i : j]
        self.i = j
        return v

    def uint(self, k: int) -> int:
        i = self.i
        j = i + k
        if j > self.n:
            raise ProtocolError("malformed", "truncated msgpack")
        self.i = j
        if k == 1:
            return self.b[i]
        return _UINTS[k].unpack_from(self.b, i)[0]

    def value(self, depth: int = 0) -> Any:
        if depth > 16:
            raise ProtocolError("malformed", "msgpack nested too deep")
        i = self.i
        if i >= self.n:
            raise ProtocolError("malformed", "truncated msgpack")
        t = self.b[i]
        self.i = i + 1
        if t <= 0x7F:
            return t
        if t >= 0xE0:
            return t - 0x100
        if 0x80 <= t <= 0x8F:
            return self.map(t & 0x0F, depth)
        if 0x90 <= t <= 0x9F:
            return self.array(t & 0x0F, depth)
        if 0xA0 <= t <= 0xBF:
            return self.str(t & 0x1F)
        match t:
            case 0xC0:
                return None
            case 0xC2:
                return False
            case 0xC3:
                return True
            case 0xC4 | 0xC5 | 0xC6:
                return self.take(self.uint(1 << (t - 0xC4)))
            case 0xCA:
                return _F32.unpack(self.take(4))[0]
            case 0xCB:
                return _F64.unpack(self.take(8))[0]
            case 0xCC | 0xCD | 0xCE | 0xCF:
                return self.uint(1 << (t - 0xCC))
            case 0xD0 | 0xD1 | 0xD2 | 0xD3:
                k = 1 << (t - 0xD0)
                if self.i + k > self.n:
                    raise ProtocolError("malformed", "truncated msgpack")
                v = _INTS[k].unpack_from(self.b, self.i)[0]
                self.i += k
                return v
            case 0xD9 | 0xDA | 0xDB:
                return self.str(self.uint(1 << (t - 0xD9)))
            case 0xDC | 0xDD:
                return self.array(self.uint(2 if t == 0xDC else 4), depth)
            case 0xDE | 0xDF:
                return self.map(self.uint(2 if t == 0xDE else 4), depth)
        raise ProtocolError(
            "malformed", f"msgpack type byte 0x{t:02x} not accepted (ext or reserved)"
        )

    def str(self, k: int) -> str:
        try:
            return str(self.take(k), "utf-8")
        except UnicodeDecodeError:
            raise ProtocolError("malformed", "invalid utf-8 in a msgpack string") from None

    def array(self, k: int, depth: int) -> list:
        if k > self.n - self.i:  # every element takes at least one byte
            raise ProtocolError("malformed", "msgpack array longer than the payload")
        return [self.value(depth + 1) for _ in range(k)]

    def map(self, k: int, depth: int) -> dict:
        if 2 * k > self.n - self.i:
            raise ProtocolError("malformed", "msgpack map longer than the payload")
        out: dict = {}
        for _ in range(k):
            key = self.value(depth + 1)
            if not isinstance(key, str):
                raise ProtocolError("malformed", "msgpack map keys must be strings")
            if key in out:
                raise ProtocolError("malformed", f"duplicate key {key!r:.40}")
            out[key] = self.value(depth + 1)
        return out


_F32 = struct.Struct(">f")
_F64 = struct.Struct(">d")
_UINTS = {2: struct.Struct(">H"), 4: struct.Struct(">I"), 8: struct.Struct(">Q")}
_INTS = {1: struct.Struct(">b"), 2: struct.Struct(">h"), 4: struct.Struct(">i"),
         8: struct.Struct(">q")}


def unpack_views(data: bytes | bytearray | memoryview, max_bytes: int) -> dict[str, Any]:
    """Like `unpack`, but bin values are memoryviews into `data` (read-only when it is bytes)."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ProtocolError("malformed", f"payload must be bytes, got {type(data).__name__}")
    view = memoryview(data).cast("B")
    if view.nbytes > max_bytes:
        raise ProtocolError(
            "oversized", f"payload of {view.nbytes} bytes over the limit of {max_bytes}"
        )
    r = _Views(view)
    obj = r.value()
    if r.i != r.n:
        raise ProtocolError("malformed", "trailing bytes after the message")
    if not isinstance(obj, dict):
        raise ProtocolError(
            "malformed", f"a message must be a msgpack map, got {type(obj).__name__}"
        )
    return obj


# ---------------------------------------------------------------- in-place message layout
class ArraySlot:
    """Stands for an array in a message laid out by `PackedLayout`: its bytes come later."""

    __slots__ = ("dtype", "shape")

    def __init__(self, dtype: str | np.dtype, shape: tuple[int, ...]):
        name = np.dtype(dtype).name
        if name not in DTYPES:
            raise ValueError(f"dtype {name} cannot travel on the wire; allowed: {DTYPES}")
        ok = len(shape) <= 8 and all(
            isinstance(d, int | np.integer) and not isinstance(d, bool) and 0 <= d < _MAX_DIM
            for d in shape
        )
        if not ok:
            raise ValueError(f"shape {shape!r} must be at most 8 ints in [0, 2^31)")
        self.dtype = name
        self.shape = tuple(int(d) for d in shape)

    @property
    def nbytes(self) -> int:
        return math.prod(self.shape) * wire_dtype(self.dtype).itemsize


class PackedLayout:
    """One msgpack map whose array data is written in place, into one buffer.

    `message` maps field names to msgpack-able values or `ArraySlot`s. `fill(buffer)` writes
    every header into a buffer of exactly `nbytes` bytes and returns writable numpy views of
    the arrays' data regions; once the caller has filled them, the buffer holds the same
    bytes `pack()` produces for that message with those arrays (one top-level map, keys in
    the order given). Filling the views is the only pass over the array data.
    """

    def __init__(self, message: dict[str, Any]):
        n = len(message)
        head = bytes([0x80 | n]) if n < 16 else b"\xde" + n.to_bytes(2, "big")
        # parts: (header bytes written before the region, slot name or None)
        self._parts: list[tuple[bytes, str | None, ArraySlot | None]] = []
        pending = bytearray(head)
        for key, value in message.items():
            pending += pack(key)
            if isinstance(value, ArraySlot):
                pending += b"\x83" + pack("dtype") + pack(value.dtype)
                pending += pack("shape") + pack(list(value.shape)) + pack("data")
                pending += _bin_header(value.nbytes)
                self._parts.append((bytes(pending), key, value))
                pending = bytearray()
            else:
                pending += pack(value)
        self._parts.append((bytes(pending), None, None))
        self.nbytes = sum(len(h) + (s.nbytes if s else 0) for h, _, s in self._parts)

    def fill(self, buffer: bytearray) -> dict[str, np.ndarray]:
        if not isinstance(buffer, bytearray) or len(buffer) != self.nbytes:
            raise ValueError(f"buffer must be a bytearray of exactly {self.nbytes} bytes")
        views: dict[str, np.ndarray] = {}
        i = 0
        for header, name, slot in self._parts:
            buffer[i : i + len(header)] = header
            i += len(header)
            if slot is not None:
                dt = wire_dtype(slot.dtype)
                count = math.prod(slot.shape)
                views[name] = np.frombuffer(buffer, dt, count, i).reshape(slot.shape)
                i += slot.nbytes
        return views


def _bin_header(n: int) -> bytes:
    """The msgpack bin header msgpack itself writes for n bytes (bin8, bin16 or bin32)."""
    if n < 1 << 8:
        return b"\xc4" + n.to_bytes(1, "big")
    if n < 1 << 16:
        return b"\xc5" + n.to_bytes(2, "big")
    if n < 1 << 32:
        return b"\xc6" + n.to_bytes(4, "big")
    raise ValueError(f"an array of {n} bytes is over msgpack's 4 GiB bin limit")
