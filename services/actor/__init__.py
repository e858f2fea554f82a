"""The actor service: E envs, a local policy, a weight puller and an outbox of chunks."""

from services.actor.actor import Actor, ActorConfig, make_envs
from services.actor.chunker import EpisodeChunker
from services.actor.outbox import Outbox

__all__ = ["Actor", "ActorConfig", "EpisodeChunker", "Outbox", "make_envs"]
