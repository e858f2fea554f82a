"""Signed weights: an HMAC-SHA256 tag over what names a `Weights` message.

An actor loads the weights it is sent, so on a transport without per-role access control
(the plain router config) anyone who reaches the router could make it act on theirs. With a
shared key file given to the learner and the actors (`--weights-key FILE`), the learner
signs each message and the actors refuse any whose tag does not verify (`bad_signature`).
The tag covers the run, the version, the learner step and the digest; the digest covers
every tensor's name, dtype, shape and bytes (`weights_digest`, checked on decode), so a
changed tensor, a replayed message of another run or a raised version all fail.

    key = load_key("secrets/weights.key")        # vtt weights-key new FILE writes one
    tag = weights_tag(key, run, version, learner_step, digest)
    ok = tag_matches(key, tag, run, version, learner_step, digest)
"""

from __future__ import annotations

import hashlib
import hmac
import os
import re
import secrets
from pathlib import Path

KEY_BYTES = 32  # the key is stored as 64 hex characters
_HEX_KEY = re.compile(rf"[0-9a-f]{{{2 * KEY_BYTES},}}")


class WeightsKeyError(ValueError):
    """A key file that is missing, unreadable, too short or not hex (one line)."""


def new_key_file(path: str | Path) -> Path:
    """Write a fresh random key (hex) to `path`, readable by its owner only; refuses to
    overwrite an existing file (a key another process uses)."""
    p = Path(path)
    if p.exists():
        raise WeightsKeyError(f"weights key {p} exists; remove it first to make a new one")
    p.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(KEY_BYTES) + "\n")
    return p


def load_key(path: str | Path) -> bytes:
    """The key in `path`: at least 64 lowercase hex characters on its first line."""
    p = Path(path)
    try:
        text = p.read_text().strip()
    except OSError as exc:
        raise WeightsKeyError(f"weights key {p}: {exc.strerror or exc}") from exc
    if not _HEX_KEY.fullmatch(text):
        raise WeightsKeyError(f"weights key {p} must hold at least {2 * KEY_BYTES} lowercase hex "
                        f"characters (vtt weights-key new FILE writes one)")
    return bytes.fromhex(text)


def weights_tag(key: bytes, run: str, version: int, learner_step: int, digest: str) -> str:
    """The tag of a Weights message, lowercase hex."""
    text = f"vtt-weights/1\0{run}\0{int(version)}\0{int(learner_step)}\0{digest}".encode()
    return hmac.new(key, text, hashlib.sha256).hexdigest()


def tag_matches(key: bytes, tag: str | None, run: str, version: int, learner_step: int,
                digest: str) -> bool:
    """True if `tag` is the tag of these fields under `key` (constant-time compare)."""
    if not tag:
        return False
    return hmac.compare_digest(tag, weights_tag(key, run, version, learner_step, digest))
