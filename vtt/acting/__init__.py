"""Acting without a transport: the actor core (`core.ActorCore`: policy, random phase, weight
swaps, the env loop over E envs, episode tallies) and the chunker that cuts each env's
episode stream into StepChunk field dicts (`chunker.EpisodeChunker`). Whatever receives the
chunks is an `Adder`; the actor service (services/actor/) publishes them over Zenoh and
fetches the weights the core swaps in."""

from vtt.acting.chunker import EpisodeChunker
from vtt.acting.core import ActorCore, ActorObserver, Adder, ChunkList, env_seeds, noise_seed

__all__ = ["ActorCore", "ActorObserver", "Adder", "ChunkList", "EpisodeChunker", "env_seeds",
           "noise_seed"]
