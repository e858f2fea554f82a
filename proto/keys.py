"""Every Zenoh key expression of the system, in one place; build and parse them.

All keys live under `vtt/<run>/`. `run`, actor ids, roles and service ids are bounded
identifiers: 1..64 characters of `[A-Za-z0-9_-]` (so they can never contain `/`, `*`, `$`
or `?` and cannot escape their subtree).

    vtt/<run>/chunks/<actor_id>          put      StepChunk   actor -> replay
    vtt/<run>/acks/<actor_id>            put      Ack         replay -> actor
    vtt/<run>/sample                     query    SampleRequest -> Batch | ErrorReply
    vtt/<run>/weights                    query    -> Weights (the latest)
    vtt/<run>/weights/announce           put      WeightsAnnounce  learner -> actors
    vtt/<run>/alive/<role>/<id>          liveliness token of a running service
    vtt/<run>/control/status/<role>/<id> query    -> Status
    vtt/<run>/control/heartbeat/<role>/<id> put   Heartbeat
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from proto.errors import ProtocolError
from proto.limits import DEFAULT_LIMITS

ROOT = "vtt"
ROLES = ("actor", "replay", "learner", "local", "robot", "bench")
_ID = re.compile(r"[A-Za-z0-9_-]+")


def valid_id(value: object, max_len: int = DEFAULT_LIMITS.max_id_len) -> bool:
    return isinstance(value, str) and 0 < len(value) <= max_len and _ID.fullmatch(value) is not None


def check_id(value: object, what: str = "id", max_len: int = DEFAULT_LIMITS.max_id_len) -> str:
    """Return `value` if it is a valid identifier, else raise ProtocolError('bad_id')."""
    if not valid_id(value, max_len):
        raise ProtocolError(
            "bad_id", f"{what} must be 1..{max_len} chars of [A-Za-z0-9_-], got {value!r:.80}"
        )
    return value  # type: ignore[return-value]


def check_role(role: object) -> str:
    if role not in ROLES:
        raise ProtocolError("bad_id", f"role must be one of {ROLES}, got {role!r:.80}")
    return role  # type: ignore[return-value]


def _base(run: str) -> str:
    return f"{ROOT}/{check_id(run, 'run')}"


def chunks(run: str, actor_id: str) -> str:
    return f"{_base(run)}/chunks/{check_id(actor_id, 'actor_id')}"


def chunks_all(run: str) -> str:
    return f"{_base(run)}/chunks/*"


def acks(run: str, actor_id: str) -> str:
    return f"{_base(run)}/acks/{check_id(actor_id, 'actor_id')}"


def sample(run: str) -> str:
    return f"{_base(run)}/sample"


def weights(run: str) -> str:
    return f"{_base(run)}/weights"


def weights_announce(run: str) -> str:
    return f"{_base(run)}/weights/announce"


def alive(run: str, role: str, id_: str) -> str:
    return f"{_base(run)}/alive/{check_role(role)}/{check_id(id_)}"


def alive_all(run: str, role: str) -> str:
    return f"{_base(run)}/alive/{check_role(role)}/*"


def status(run: str, role: str, id_: str) -> str:
    return f"{_base(run)}/control/status/{check_role(role)}/{check_id(id_)}"


def status_all(run: str, role: str) -> str:
    return f"{_base(run)}/control/status/{check_role(role)}/*"


def status_every_role(run: str) -> str:
    return f"{_base(run)}/control/status/**"


def heartbeat(run: str, role: str, id_: str) -> str:
    return f"{_base(run)}/control/heartbeat/{check_role(role)}/{check_id(id_)}"


@dataclass(frozen=True)
class ParsedKey:
    run: str
    kind: str  # chunks | acks | sample | weights | weights_announce | alive | status | heartbeat
    role: str | None = None  # alive / status / heartbeat
    id: str | None = None  # the actor id (chunks, acks) or the service id


def parse(key: object) -> ParsedKey:
    """Parse and validate a concrete key of this contract; raise ProtocolError('bad_id')."""
    if not isinstance(key, str) or len(key) > 512:
        raise ProtocolError("bad_id", f"not a key expression: {key!r:.80}")
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise ProtocolError("bad_id", f"key must start with {ROOT}/<run>/: {key!r:.80}")
    run = check_id(parts[1], "run")
    rest = parts[2:]
    match rest:
        case ["chunks", actor_id]:
            return ParsedKey(run, "chunks", id=check_id(actor_id, "actor_id"))
        case ["acks", actor_id]:
            return ParsedKey(run, "acks", id=check_id(actor_id, "actor_id"))
        case ["sample"]:
            return ParsedKey(run, "sample")
        case ["weights"]:
            return ParsedKey(run, "weights")
        case ["weights", "announce"]:
            return ParsedKey(run, "weights_announce")
        case ["alive", role, id_]:
            return ParsedKey(run, "alive", check_role(role), check_id(id_))
        case ["control", ("status" | "heartbeat") as kind, role, id_]:
            return ParsedKey(run, kind, check_role(role), check_id(id_))
    raise ProtocolError("bad_id", f"unknown key under vtt/{run}/: {'/'.join(rest)!r:.80}")
