"""proto.keys: every key builds under vtt/<run>/, parses back, and rejects bad ids."""

import pytest

from proto import ProtocolError, keys


def test_keys_build_and_parse():
    built = {
        keys.chunks("r1", "actor-0"): ("chunks", None, "actor-0"),
        keys.acks("r1", "actor-0"): ("acks", None, "actor-0"),
        keys.sample("r1"): ("sample", None, None),
        keys.weights("r1"): ("weights", None, None),
        keys.weights_announce("r1"): ("weights_announce", None, None),
        keys.alive("r1", "actor", "a_1"): ("alive", "actor", "a_1"),
        keys.status("r1", "replay", "replay"): ("status", "replay", "replay"),
        keys.heartbeat("r1", "learner", "L"): ("heartbeat", "learner", "L"),
    }
    for key, (kind, role, id_) in built.items():
        assert key.startswith("vtt/r1/")
        p = keys.parse(key)
        assert (p.run, p.kind, p.role, p.id) == ("r1", kind, role, id_)
    assert keys.chunks_all("r1") == "vtt/r1/chunks/*"
    assert keys.alive_all("r1", "actor") == "vtt/r1/alive/actor/*"


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "$x", "a b", "x" * 65, "é", None, 3])
def test_bad_ids_rejected(bad):
    with pytest.raises(ProtocolError) as e:
        keys.chunks("r1", bad)
    assert e.value.reason == "bad_id"
    with pytest.raises(ProtocolError):
        keys.sample(bad)


@pytest.mark.parametrize(
    "key",
    [
        "vtt/r1",
        "other/r1/sample",
        "vtt/r1/chunks",
        "vtt/r1/chunks/a/b",
        "vtt/r1/alive/king/x",
        "vtt/r1/nope",
        "vtt/r 1/sample",
        "vtt/r1/chunks/*",
    ],
)
def test_bad_keys_rejected(key):
    with pytest.raises(ProtocolError) as e:
        keys.parse(key)
    assert e.value.reason == "bad_id"
