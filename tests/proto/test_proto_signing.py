"""Signed weights (proto/signing.py): a tag verifies only under its key and only for the
run, version, step and tensors it was made for; it survives the wire; key files are
checked."""

from __future__ import annotations

import os

import numpy as np
import pytest

from proto import ProtocolError
from proto.messages import Weights, WeightsAnnounce
from proto.signing import WeightsKeyError, load_key, new_key_file

ARRAYS = {"actor.w": np.arange(6, dtype=np.float32).reshape(2, 3)}


def test_a_signed_message_verifies_after_the_wire_and_nothing_else_does(tmp_path):
    key = load_key(new_key_file(tmp_path / "k"))
    other = load_key(new_key_file(tmp_path / "other"))
    w = Weights.from_arrays("r1", 3, 120, ARRAYS).signed(key)
    back = Weights.decode(w.encode(), run="r1")
    back.verify(key)  # no raise
    WeightsAnnounce.decode(back.announce().encode(), run="r1").verify(key)
    with pytest.raises(ProtocolError) as exc:
        back.verify(other)
    assert exc.value.reason == "bad_signature"
    with pytest.raises(ProtocolError, match="unsigned"):
        Weights.from_arrays("r1", 3, 120, ARRAYS).verify(key)
    # the same tag on a raised version, another run, or other tensors fails
    for changed in (Weights.from_arrays("r1", 4, 120, ARRAYS),
                    Weights.from_arrays("r2", 3, 120, ARRAYS),
                    Weights.from_arrays("r1", 3, 120, {"actor.w": np.zeros((2, 3), np.float32)})):
        changed.signature = w.signature
        with pytest.raises(ProtocolError, match="fails this key"):
            changed.verify(key)
    # an unsigned message still decodes (a learner without a key): no field on the wire
    plain = Weights.from_arrays("r1", 1, 0, ARRAYS).encode()
    assert Weights.decode(plain).signature is None and b"signature" not in plain


def test_a_malformed_signature_field_is_refused_on_decode():
    w = Weights.from_arrays("r1", 1, 0, ARRAYS)
    w.signature = "not-hex"
    with pytest.raises(ProtocolError) as exc:
        Weights.decode(w.encode())
    assert exc.value.reason == "bad_value"


def test_key_files_are_owner_only_never_overwritten_and_checked(tmp_path):
    path = new_key_file(tmp_path / "secrets" / "w.key")
    assert os.stat(path).st_mode & 0o777 == 0o600 and len(load_key(path)) == 32
    with pytest.raises(WeightsKeyError, match="exists"):
        new_key_file(path)
    (tmp_path / "short").write_text("abcd\n")
    with pytest.raises(WeightsKeyError, match="at least 64 lowercase hex"):
        load_key(tmp_path / "short")
    with pytest.raises(WeightsKeyError, match="No such file"):
        load_key(tmp_path / "missing")
