"""The one error type of the wire contract, and the fixed set of reason codes.

Every decoder in `proto/` raises `ProtocolError(reason, detail)`; services catch it, count it
in a metric labelled `reason`, and keep serving. The replay also uses the service-level
reasons at the bottom of REASONS for chunks that decode but cannot be stored, so one metric
(`vtt_replay_rejected_total{reason=...}`) counts every refusal.
"""

from __future__ import annotations

REASONS: tuple[str, ...] = (
    # decoding: bytes -> message
    "oversized",  # payload longer than the configured limit for its message type
    "malformed",  # not msgpack, not a map, trailing bytes
    "unknown_schema",  # `schema` missing or not a version this code speaks
    "wrong_message",  # `type` missing or not the message type expected on this key
    "missing_field",  # a required field is absent
    "extra_field",  # a field this schema does not define
    "bad_field_type",  # a field of the wrong msgpack type (str for int, ...)
    "bad_value",  # a value out of its allowed range or set (negative seq, unknown kind, ...)
    "bad_id",  # run / actor id / role / task not matching [A-Za-z0-9_-]{1,max_id_len}
    "bad_dtype",  # an array whose dtype is not the one the field requires
    "bad_shape",  # an array whose shape is wrong or inconsistent with the other arrays
    "non_finite",  # NaN or inf in a float array or float field
    "over_limit",  # a size (steps, action dim, batch, tensors) over the configured limit
    "wrong_run",  # a message of another run
    "key_mismatch",  # the key expression disagrees with the message (actor id in key vs body)
    "bad_digest",  # weights whose digest does not match their tensors
    "bad_signature",  # weights unsigned, or whose tag fails the actor's key (proto/signing.py)
    # service level: a valid message the replay cannot take
    "out_of_order",  # chunk whose first_step is beyond the episode's stored length (resend)
    "overlap",  # chunk whose first_step is before the episode's stored length (not a dup)
    "unknown_episode",  # chunk continuing an episode whose start the replay never saw
    "store_error",  # the store refused the chunk (action dim of another task, episode ended)
    "disk_error",  # the segment log could not write the chunk (not acked: resend later)
    # sampling
    "insufficient_data",  # the store has too few windows for the request
    "rate_limited",  # the rate limiter did not allow the sample within the timeout
    "busy",  # the sample queue, or the ingest queue (chunk left unacked: resent), is full
)

_REASON_SET = frozenset(REASONS)


class ProtocolError(ValueError):
    """A message that does not meet the wire contract; `reason` is one of REASONS."""

    def __init__(self, reason: str, detail: str = ""):
        if reason not in _REASON_SET:
            raise ValueError(f"unknown ProtocolError reason {reason!r}; allowed: {REASONS}")
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail
