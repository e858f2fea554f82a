"""The wire contract of VTT-SLAC: key expressions, messages, msgpack codec, limits.

Imports only numpy, msgpack and the standard library. See proto/README.md.
"""

from proto import keys
from proto.codec import SCHEMA_VERSION
from proto.errors import REASONS, ProtocolError
from proto.limits import DEFAULT_LIMITS, Limits
from proto.messages import (
    ACK_STATUSES,
    BATCH_KEYS,
    DEMO_WINDOWS,
    MESSAGES,
    SAMPLE_KINDS,
    Ack,
    Batch,
    ErrorReply,
    Heartbeat,
    Message,
    SampleRequest,
    Status,
    StepChunk,
    Weights,
    WeightsAnnounce,
    weights_digest,
)

__all__ = [
    "ACK_STATUSES",
    "BATCH_KEYS",
    "DEMO_WINDOWS",
    "DEFAULT_LIMITS",
    "MESSAGES",
    "REASONS",
    "SAMPLE_KINDS",
    "SCHEMA_VERSION",
    "Ack",
    "Batch",
    "ErrorReply",
    "Heartbeat",
    "Limits",
    "Message",
    "ProtocolError",
    "SampleRequest",
    "Status",
    "StepChunk",
    "Weights",
    "WeightsAnnounce",
    "keys",
    "weights_digest",
]
