"""Whether an actor may trust the weights it is sent: a key, TLS links, or --insecure; a
robot actor refuses anything else with one line, a sim actor warns."""

from __future__ import annotations

import logging

import pytest

from proto.signing import new_key_file
from services.actor.config import ActorConfig
from services.commands.actor import check_weights_trust
from services.errors import UserError
from services.transport import ZenohConfig, links_authenticated

PLAIN = ZenohConfig(mode="client", connect=["tcp/127.0.0.1:7447"])
TLS = ZenohConfig(mode="client", connect=["tls/router.example:7447"])


def robot(**kw) -> ActorConfig:
    return ActorConfig(task="pushing", env="robot", robot_config="robot.json", **kw)


def test_links_are_authenticated_only_when_every_endpoint_is_tls_and_nothing_scouts():
    assert links_authenticated(TLS)
    assert links_authenticated(ZenohConfig())  # in-process: no links at all
    assert not links_authenticated(PLAIN)
    assert not links_authenticated(ZenohConfig(mode="client", connect=[
        "tls/a.example:7447", "tcp/b.example:7447"]))
    assert not links_authenticated(ZenohConfig(scouting=True))
    # the endpoints of a config file count too (the deploy's TLS client config)
    assert links_authenticated(ZenohConfig(mode="client",
                                           config_file="deploy/zenohd/client-tls.json5"))


def test_a_robot_actor_needs_a_key_tls_or_insecure(tmp_path, caplog):
    key = str(new_key_file(tmp_path / "k"))
    assert check_weights_trust(robot(weights_key=key), PLAIN) == "signed"
    assert check_weights_trust(robot(), TLS) == "tls"
    with pytest.raises(UserError, match="^robot actor refused: anyone who reaches"):
        check_weights_trust(robot(), PLAIN)
    with caplog.at_level(logging.WARNING):
        assert check_weights_trust(robot(insecure=True), PLAIN) == "none"
        assert check_weights_trust(ActorConfig(), PLAIN) == "none"  # a sim actor starts
    assert len([r for r in caplog.records if r.levelno == logging.WARNING]) == 2
    (tmp_path / "bad").write_text("xyz")
    with pytest.raises(UserError, match="lowercase hex"):
        check_weights_trust(robot(weights_key=str(tmp_path / "bad")), PLAIN)


def test_weights_key_new_if_missing_keeps_a_valid_key_and_refuses_a_bad_one(tmp_path, capsys):
    from proto.signing import load_key
    from services.cli import main

    path = tmp_path / "weights.key"
    assert main(["weights-key", "new", "--if-missing", str(path)]) == 0
    key = load_key(path)
    assert main(["weights-key", "new", "--if-missing", str(path)]) == 0
    assert load_key(path) == key  # kept, not replaced
    assert main(["weights-key", "new", str(path)]) == 2  # without the flag: must not exist
    path.write_text("not a key\n")
    assert main(["weights-key", "new", "--if-missing", str(path)]) == 2
    assert "it is not replaced" in capsys.readouterr().err
    assert path.read_text() == "not a key\n"
