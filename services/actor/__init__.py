"""The actor service: the library's actor core over Zenoh, a weight puller and an outbox of
chunks."""

from services.actor.actor import Actor, ActorConfig, make_envs
from services.actor.outbox import Outbox

__all__ = ["Actor", "ActorConfig", "Outbox", "make_envs"]
