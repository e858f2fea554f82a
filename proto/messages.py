"""The messages of the wire contract, as dataclasses with `encode()` and `decode()`.

Every message is a msgpack map with `schema` (int, SCHEMA_VERSION), `type` (its name
below) and `run` (the run id), plus its own fields. Decoding is strict: a missing or extra
field, a wrong type, dtype or shape, NaN/inf, an id out of bounds, a size over `Limits`, or
(when `run=` is given) another run's message raises `ProtocolError` with a reason code.
Decoded arrays are read-only views into the payload (see proto/codec.py).

    msg = StepChunk(...);  data = msg.encode()
    msg = StepChunk.decode(data, limits=limits, run="r1")
"""

from __future__ import annotations

import hashlib
import math
import re
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

from proto.codec import (
    DTYPES,
    FLOAT_DTYPES,
    SCHEMA_VERSION,
    ArraySlot,
    PackedLayout,
    Reader,
    array_to_wire,
    check_size,
    pack,
    shape_from_wire,
    unpack_views,
    wire_dtype,
)
from proto.errors import REASONS, ProtocolError
from proto.keys import ROLES
from proto.limits import DEFAULT_LIMITS, Limits
from proto.signing import tag_matches, weights_tag

SAMPLE_KINDS = ("model", "sac", "misaligned")
ACK_STATUSES = ("stored", "duplicate", "rejected", "held")
MAX_RETRY_AFTER_S = 3600.0
BATCH_KEYS = ("rgb", "wrench", "contact", "action", "reward", "done")
DEMO_WINDOWS = "demo_windows"  # a batch dict's int: its last this-many windows are demonstrations
_BATCH_DTYPES = {"rgb": "uint8", **{k: "float32" for k in BATCH_KEYS[1:]}}
_I63 = (1 << 63) - 1
_TENSOR_NAME = re.compile(r"[A-Za-z0-9_.:/-]{1,256}")
_FIELD_NAME = re.compile(r"[A-Za-z0-9_.-]{1,64}")
_SHA256_HEX = re.compile(r"[0-9a-f]{64}")  # a digest or an HMAC-SHA256 tag


class Message:
    """Base: `encode()` to bytes; `decode(data, limits, run)` from bytes."""

    TYPE: ClassVar[str]
    MAX_BYTES: ClassVar[str] = "max_small_bytes"  # the Limits field bounding the payload

    def to_wire(self) -> dict[str, Any]:
        out: dict[str, Any] = {"schema": SCHEMA_VERSION, "type": self.TYPE}
        for f in fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            if v is None:
                continue
            out[f.name] = array_to_wire(v) if isinstance(v, np.ndarray) else v
        return out

    def encode(self) -> bytes:
        return pack(self.to_wire())

    @classmethod
    def decode(cls, data: bytes, limits: Limits = DEFAULT_LIMITS, run: str | None = None):
        obj = unpack_views(data, getattr(limits, cls.MAX_BYTES))
        r = Reader(obj, cls.TYPE, limits, _bounds(limits))
        msg = cls._read(r)
        r.finish()
        if run is not None and msg.run != run:
            raise ProtocolError(
                "wrong_run", f"message of run {msg.run!r}, this service serves {run!r}"
            )
        return msg

    @classmethod
    def _read(cls, r: Reader):  # pragma: no cover - every message defines it
        raise NotImplementedError


def _bounds(limits: Limits) -> dict[str, int]:
    return {
        "K": limits.max_chunk_steps,
        "A": limits.max_action_dim,
        "B": limits.max_batch_size,
        "S": limits.max_seq_len,
        "T": limits.max_seq_len + 1,
    }


def _img(limits: Limits) -> tuple[int, int, int]:
    return tuple(limits.image_shape)  # type: ignore[return-value]


@dataclass
class StepChunk(Message):
    """K consecutive steps of one episode of one actor (see proto/README.md)."""

    TYPE: ClassVar[str] = "step_chunk"
    MAX_BYTES: ClassVar[str] = "max_chunk_bytes"
    run: str
    actor_id: str
    episode_id: int  # unique per actor; with actor_id names the episode
    chunk_seq: int  # per actor, strictly increasing over all its envs and episodes
    first_step: int  # index t (0-based) of this chunk's first step in its episode
    policy_version: int  # weights version that chose the actions (0: initial/random)
    task: str
    rgb: np.ndarray  # uint8 (K,3,84,84): o_{t+1} for each step
    wrench: np.ndarray  # float32 (K,6)
    contact: np.ndarray  # bool (K,)
    action: np.ndarray  # float32 (K,A): a_t
    reward: np.ndarray  # float32 (K,): r_{t+1}
    terminated: np.ndarray  # bool (K,)
    truncated: np.ndarray  # bool (K,)
    rgb0: np.ndarray | None = None  # uint8 (3,84,84): reset observation, first chunk only
    wrench0: np.ndarray | None = None  # float32 (6,)
    contact0: bool | None = None

    @property
    def num_steps(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def ends_episode(self) -> bool:
        return bool(self.terminated[-1] or self.truncated[-1])

    @classmethod
    def _read(cls, r: Reader) -> StepChunk:
        lim = r.limits
        img, w = _img(lim), lim.wrench_dim
        msg = cls(
            run=r.ident("run"),
            actor_id=r.ident("actor_id"),
            episode_id=r.integer("episode_id", 0, lim.max_episode_id),
            chunk_seq=r.integer("chunk_seq", 0, lim.max_chunk_seq),
            first_step=r.integer("first_step", 0, lim.max_first_step),
            policy_version=r.integer("policy_version", 0, _I63),
            task=r.ident("task"),
            rgb=r.array("rgb", "uint8", ("K", *img)),
            wrench=r.array("wrench", "float32", ("K", w)),
            contact=r.array("contact", "bool", ("K",)),
            action=r.array("action", "float32", ("K", "A")),
            reward=r.array("reward", "float32", ("K",)),
            terminated=r.array("terminated", "bool", ("K",)),
            truncated=r.array("truncated", "bool", ("K",)),
            rgb0=r.array("rgb0", "uint8", img, optional=True),
            wrench0=r.array("wrench0", "float32", (w,), optional=True),
            contact0=r.boolean("contact0", optional=True),
        )
        reset = (msg.rgb0, msg.wrench0, msg.contact0)
        if msg.first_step == 0 and any(v is None for v in reset):
            raise ProtocolError(
                "missing_field", "an episode's first chunk needs rgb0, wrench0, contact0"
            )
        if msg.first_step > 0 and any(v is not None for v in reset):
            raise ProtocolError("bad_value", "rgb0/wrench0/contact0 belong to the first chunk only")
        ended = msg.terminated | msg.truncated
        if ended[:-1].any():
            raise ProtocolError("bad_value", "an episode may end only at the last step of a chunk")
        return msg


@dataclass
class Ack(Message):
    """The replay's answer to one chunk: stored (durably), a duplicate, or rejected for good;
    or `held`: received and held (e.g. its insert waits on the rate limiter), a final answer
    follows, do not resend before `retry_after` seconds pass without further word."""

    TYPE: ClassVar[str] = "ack"
    run: str
    actor_id: str
    chunk_seq: int
    status: str  # one of ACK_STATUSES
    reason: str = ""  # a REASONS code when status == "rejected", else ""
    replay_id: str = "replay"
    retry_after: float | None = None  # seconds; with (and only with) status "held"

    @classmethod
    def _read(cls, r: Reader) -> Ack:
        msg = cls(
            run=r.ident("run"),
            actor_id=r.ident("actor_id"),
            chunk_seq=r.integer("chunk_seq", 0, r.limits.max_chunk_seq),
            status=r.choice("status", ACK_STATUSES),
            reason=r.choice("reason", ("", *REASONS)),
            replay_id=r.ident("replay_id"),
            retry_after=r.number("retry_after", 0.0, MAX_RETRY_AFTER_S, optional=True),
        )
        if (msg.status == "rejected") != (msg.reason != ""):
            raise ProtocolError(
                "bad_value", "reason is required for, and only for, a rejected chunk"
            )
        if (msg.status == "held") != (msg.retry_after is not None):
            raise ProtocolError(
                "bad_value", "retry_after is required for, and only for, a held chunk"
            )
        return msg


@dataclass
class SampleRequest(Message):
    """Payload of a query on `vtt/<run>/sample`."""

    TYPE: ClassVar[str] = "sample_request"
    run: str
    kind: str  # one of SAMPLE_KINDS
    batch_size: int  # B windows
    timeout: float = 5.0  # seconds the replay may wait for the rate limiter
    request_id: int = 0  # echoed in the Batch

    @classmethod
    def _read(cls, r: Reader) -> SampleRequest:
        return cls(
            run=r.ident("run"),
            kind=r.choice("kind", SAMPLE_KINDS),
            batch_size=r.integer("batch_size", 1, r.limits.max_batch_size),
            timeout=r.number("timeout", 0.0, r.limits.max_timeout_s),
            request_id=r.integer("request_id", 0, _I63),
        )


@dataclass
class Batch(Message):
    """B windows of S+1 frames (the training batch contract of the project)."""

    TYPE: ClassVar[str] = "batch"
    MAX_BYTES: ClassVar[str] = "max_batch_bytes"
    run: str
    kind: str
    request_id: int
    rgb: np.ndarray  # uint8 (B,S+1,3,84,84)
    wrench: np.ndarray  # float32 (B,S+1,6)
    contact: np.ndarray  # float32 (B,S+1)
    action: np.ndarray  # float32 (B,S,A)
    reward: np.ndarray  # float32 (B,S)
    done: np.ndarray  # float32 (B,S)
    # the last demo_windows of the B windows are demonstrations (0..B; absent on the wire: 0)
    demo_windows: int = 0

    @classmethod
    def from_arrays(
        cls, run: str, kind: str, arrays: dict[str, np.ndarray], request_id: int = 0
    ) -> Batch:
        return cls(run=run, kind=kind, request_id=request_id,
                   demo_windows=int(arrays.get(DEMO_WINDOWS, 0)),
                   **{k: arrays[k] for k in BATCH_KEYS})

    def arrays(self) -> dict[str, np.ndarray]:
        """BATCH_KEYS' arrays, and DEMO_WINDOWS (an int) when the batch holds demonstrations."""
        out: dict[str, Any] = {k: getattr(self, k) for k in BATCH_KEYS}
        if self.demo_windows:
            out[DEMO_WINDOWS] = self.demo_windows
        return out

    @classmethod
    def layout(
        cls,
        run: str,
        kind: str,
        request_id: int,
        shapes: dict[str, tuple[tuple[int, ...], Any]],
        demo_windows: int = 0,
    ) -> PackedLayout:
        """The encoded Batch with its arrays left to fill in place (see `PackedLayout`).

        `shapes` maps each of BATCH_KEYS to (shape, dtype), e.g. a store's `batch_shapes(B)`.
        Filling the views gives exactly the bytes `Batch(...).encode()` gives.
        """
        if kind not in SAMPLE_KINDS:
            raise ValueError(f"kind {kind!r} not one of {SAMPLE_KINDS}")
        if set(shapes) != set(BATCH_KEYS):
            raise ValueError(f"shapes must name exactly {BATCH_KEYS}, got {sorted(shapes)}")
        for k, want in _BATCH_DTYPES.items():
            if np.dtype(shapes[k][1]).name != want:
                raise ValueError(f"{k} must be {want}, got {np.dtype(shapes[k][1]).name}")
        head = {"schema": SCHEMA_VERSION, "type": cls.TYPE, "run": run, "kind": kind}
        head["request_id"] = int(request_id)
        if not 0 <= demo_windows <= shapes["rgb"][0][0]:
            raise ValueError(f"demo_windows={demo_windows} outside [0, B={shapes['rgb'][0][0]}]")
        slots = {k: ArraySlot(shapes[k][1], tuple(shapes[k][0])) for k in BATCH_KEYS}
        return PackedLayout({**head, **slots, "demo_windows": int(demo_windows)})

    @classmethod
    def _read(cls, r: Reader) -> Batch:
        img, w = _img(r.limits), r.limits.wrench_dim
        msg = cls(
            run=r.ident("run"),
            kind=r.choice("kind", SAMPLE_KINDS),
            request_id=r.integer("request_id", 0, _I63),
            rgb=r.array("rgb", "uint8", ("B", "T", *img)),
            wrench=r.array("wrench", "float32", ("B", "T", w)),
            contact=r.array("contact", "float32", ("B", "T")),
            action=r.array("action", "float32", ("B", "S", "A")),
            reward=r.array("reward", "float32", ("B", "S")),
            done=r.array("done", "float32", ("B", "S")),
            demo_windows=r.integer("demo_windows", 0, _I63, optional=True) or 0,
        )
        if msg.demo_windows > r.dims["B"]:
            raise ProtocolError(
                "bad_value", f"demo_windows={msg.demo_windows} over the batch's B={r.dims['B']}"
            )
        if r.dims["T"] != r.dims["S"] + 1:
            raise ProtocolError(
                "bad_shape", f"frames T={r.dims['T']} must be S+1={r.dims['S'] + 1}"
            )
        return msg


@dataclass
class ErrorReply(Message):
    """Error reply to a query (e.g. a sample the limiter or the data could not serve)."""

    TYPE: ClassVar[str] = "error"
    run: str
    reason: str  # one of REASONS
    detail: str = ""

    @classmethod
    def _read(cls, r: Reader) -> ErrorReply:
        return cls(run=r.ident("run"), reason=r.choice("reason", REASONS), detail=r.text("detail"))


@dataclass
class WeightsAnnounce(Message):
    """Published on `weights/announce` when new weights are available at `weights`."""

    TYPE: ClassVar[str] = "weights_announce"
    run: str
    version: int
    learner_step: int
    digest: str  # sha256 hex of the tensors (weights_digest)
    signature: str | None = None  # the tag of the Weights it announces (proto/signing.py)

    def verify(self, key: bytes) -> None:
        """Raise `bad_signature` unless the tag verifies under `key`."""
        _verify(key, self)

    @classmethod
    def _read(cls, r: Reader) -> WeightsAnnounce:
        return cls(
            run=r.ident("run"),
            version=r.integer("version", 0, _I63),
            learner_step=r.integer("learner_step", 0, _I63),
            digest=_digest_field(r),
            signature=_signature_field(r),
        )


def _signature_field(r: Reader) -> str | None:
    s = r.raw("signature", optional=True)
    if s is not None and not (isinstance(s, str) and _SHA256_HEX.fullmatch(s)):
        raise ProtocolError("bad_value", "signature must be 64 lowercase hex characters")
    return s


def _verify(key: bytes, m: Weights | WeightsAnnounce) -> None:
    if not tag_matches(key, m.signature, m.run, m.version, m.learner_step, m.digest):
        raise ProtocolError("bad_signature", "unsigned weights" if not m.signature
                            else f"weights v{m.version}: the tag fails this key")


def _digest_field(r: Reader) -> str:
    d = r.text("digest", 64)
    if not _SHA256_HEX.fullmatch(d):
        raise ProtocolError("bad_value", "digest must be 64 lowercase hex characters (sha256)")
    return d


def weights_digest(names, dtypes, shapes, tensors) -> str:
    """sha256 over (name, dtype, shape, byte length, bytes) of every tensor, in order."""
    h = hashlib.sha256()
    for name, dtype, shape, data in zip(names, dtypes, shapes, tensors, strict=True):
        h.update(f"{name}\0{dtype}\0{','.join(map(str, shape))}\0".encode())
        h.update(len(data).to_bytes(8, "little"))
        h.update(data)
    return h.hexdigest()


@dataclass
class Weights(Message):
    """The weights actors need, answered by the `weights` queryable (latest version)."""

    TYPE: ClassVar[str] = "weights"
    MAX_BYTES: ClassVar[str] = "max_weights_bytes"
    run: str
    version: int
    learner_step: int
    digest: str
    names: list[str]
    dtypes: list[str]
    shapes: list[list[int]]
    tensors: list[bytes]  # raw little-endian C-order bytes of each tensor
    # HMAC-SHA256 of run, version, learner step and digest under the run's weights key
    # (proto/signing.py), lowercase hex; absent when the learner has no key
    signature: str | None = None

    def signed(self, key: bytes) -> Weights:
        """This message with its tag under `key`."""
        self.signature = weights_tag(key, self.run, self.version, self.learner_step, self.digest)
        return self

    def verify(self, key: bytes) -> None:
        """Raise `bad_signature` unless the tag verifies under `key`."""
        _verify(key, self)

    @classmethod
    def from_arrays(
        cls, run: str, version: int, learner_step: int, arrays: dict[str, np.ndarray]
    ) -> Weights:
        names, dtypes, shapes, tensors = [], [], [], []
        for name, value in arrays.items():
            a = np.ascontiguousarray(np.asarray(value))
            if a.dtype.name not in DTYPES:
                raise ValueError(f"tensor {name!r}: dtype {a.dtype} not one of {DTYPES}")
            a = a.astype(wire_dtype(a.dtype.name), copy=False)
            names.append(name)
            dtypes.append(a.dtype.name)
            shapes.append(list(a.shape))
            tensors.append(a.tobytes())
        digest = weights_digest(names, dtypes, shapes, tensors)
        return cls(run, version, learner_step, digest, names, dtypes, shapes, tensors)

    def arrays(self) -> dict[str, np.ndarray]:
        """name -> read-only numpy view of each tensor."""
        return {
            n: np.frombuffer(t, dtype=wire_dtype(d)).reshape(s)
            for n, d, s, t in zip(self.names, self.dtypes, self.shapes, self.tensors, strict=True)
        }

    def announce(self) -> WeightsAnnounce:
        return WeightsAnnounce(self.run, self.version, self.learner_step, self.digest,
                               self.signature)

    @classmethod
    def _read(cls, r: Reader) -> Weights:
        run = r.ident("run")
        version = r.integer("version", 0, _I63)
        step = r.integer("learner_step", 0, _I63)
        digest = _digest_field(r)
        lists = {k: r.raw(k) for k in ("names", "dtypes", "shapes", "tensors")}
        for k, v in lists.items():
            if not isinstance(v, list):
                raise ProtocolError("bad_field_type", f"{k} must be a list")
        n = len(lists["names"])
        if n > r.limits.max_tensors:
            raise ProtocolError("over_limit", f"{n} tensors over the limit {r.limits.max_tensors}")
        if any(len(v) != n for v in lists.values()):
            raise ProtocolError(
                "bad_shape", "names, dtypes, shapes and tensors must have one entry per tensor"
            )
        shapes = []
        for name, dtype, shape, data in zip(*lists.values(), strict=True):
            if not isinstance(name, str) or not _TENSOR_NAME.fullmatch(name):
                raise ProtocolError(
                    "bad_id", f"tensor name {name!r:.80} not [A-Za-z0-9_.:/-]{{1,256}}"
                )
            if not isinstance(dtype, str) or dtype not in DTYPES:
                raise ProtocolError("bad_dtype", f"tensor {name}: dtype {dtype!r:.40}")
            shp = shape_from_wire(shape, name)
            if not isinstance(data, bytes | memoryview):
                raise ProtocolError("bad_field_type", f"tensor {name}: data must be bin")
            dt = wire_dtype(dtype)
            check_size(shp, dt, f"tensor {name}")
            if len(data) != math.prod(shp) * dt.itemsize:  # memoryviews here are of bytes
                raise ProtocolError(
                    "bad_shape", f"tensor {name}: {len(data)} bytes for {shp} {dtype}"
                )
            if dtype in FLOAT_DTYPES and not np.isfinite(np.frombuffer(data, dtype=dt)).all():
                raise ProtocolError("non_finite", f"tensor {name} holds NaN or inf")
            shapes.append(list(shp))
        if len(set(lists["names"])) != n:
            raise ProtocolError("bad_value", "tensor names must be unique")
        if weights_digest(lists["names"], lists["dtypes"], shapes, lists["tensors"]) != digest:
            raise ProtocolError("bad_digest", "digest does not match the tensors")
        return cls(run, version, step, digest, lists["names"], lists["dtypes"], shapes,
                   lists["tensors"], _signature_field(r))


@dataclass
class Heartbeat(Message):
    """Published now and then on `control/heartbeat/<role>/<id>`."""

    TYPE: ClassVar[str] = "heartbeat"
    run: str
    role: str
    id: str
    seq: int  # increases by one per heartbeat of this sender
    time: float  # sender's wall clock, seconds since the Unix epoch

    @classmethod
    def _read(cls, r: Reader) -> Heartbeat:
        return cls(
            run=r.ident("run"),
            role=r.choice("role", ROLES),
            id=r.ident("id"),
            seq=r.integer("seq", 0, _I63),
            time=r.number("time", 0.0, 1e11),
        )


@dataclass
class Status(Message):
    """A service's counters, answered by its `control/status/<role>/<id>` queryable."""

    TYPE: ClassVar[str] = "status"
    run: str
    role: str
    id: str
    time: float
    fields: dict[str, int | float | str | bool] = field(default_factory=dict)

    @classmethod
    def _read(cls, r: Reader) -> Status:
        msg = cls(
            run=r.ident("run"),
            role=r.choice("role", ROLES),
            id=r.ident("id"),
            time=r.number("time", 0.0, 1e11),
            fields=r.raw("fields"),
        )
        f = msg.fields
        if not isinstance(f, dict):
            raise ProtocolError("bad_field_type", "fields must be a map")
        if len(f) > r.limits.max_status_fields:
            raise ProtocolError(
                "over_limit", f"{len(f)} status fields over {r.limits.max_status_fields}"
            )
        for k, v in f.items():
            if not isinstance(k, str) or not _FIELD_NAME.fullmatch(k):
                raise ProtocolError("bad_id", f"status field name {k!r:.80}")
            if type(v) not in (int, float, str, bool):
                raise ProtocolError("bad_field_type", f"status field {k} must be a scalar")
            if isinstance(v, float) and not math.isfinite(v):
                raise ProtocolError("non_finite", f"status field {k} is {v}")
            if isinstance(v, str) and len(v) > r.limits.max_text_len:
                raise ProtocolError("over_limit", f"status field {k} too long")
        return msg


MESSAGES: dict[str, type[Message]] = {
    m.TYPE: m
    for m in (
        StepChunk,
        Ack,
        SampleRequest,
        Batch,
        ErrorReply,
        WeightsAnnounce,
        Weights,
        Heartbeat,
        Status,
    )
}
