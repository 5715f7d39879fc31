"""What goes over the wire between cars (actors) and the learner: chunks, acks, parameters.

Everything here is plain numpy and Python numbers, so a message pickles the same way through Ray,
a socket or a file, and a real car needs no JAX to build one.

Delivery is exactly-once by sequence numbers: car ``actor_id`` numbers its chunks 0, 1, 2, ...;
the learner adds chunk ``seq`` only when ``seq`` is the next one it expects from that car, answers
a repeat with the same ack without adding it again, and refuses a gap. A car keeps every chunk the
learner has not yet *checkpointed* (``Ack.durable``) and resends from ``Ack.next_seq`` after any
reconnect, so a learner restored from its checkpoint gets back exactly what it lost.

Parameter versions are pairs ``(generation, count)`` compared as tuples: ``count`` grows with each
publish, ``generation`` with each learner (re)start, so a restarted learner's versions still sort
after everything its previous life published.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Version = tuple[int, int]
"""(learner generation, publish count): compare as tuples; (-1, -1) = none yet."""
NO_VERSION: Version = (-1, -1)


@dataclass(frozen=True)
class Chunk:
    """T consecutive control steps of one car, as the replay stores them (``gcgjax.replay``).

    Step i holds the newest frame of the observation the car acted on, whether that observation
    started an episode, the action, and the reward/crash/done that step produced.
    """

    actor_id: int
    seq: int
    frames: np.ndarray   # uint8[T, h, w]
    first: np.ndarray    # bool[T]
    actions: np.ndarray  # f32[T, A]
    rewards: np.ndarray  # f32[T]
    crash: np.ndarray    # bool[T]
    done: np.ndarray     # bool[T]
    version: Version     # parameters the car acted with (for staleness)
    episode_distances: tuple[float, ...] = ()  # metres of the episodes that ended in this chunk

    def __len__(self) -> int:
        return int(self.frames.shape[0])

    def arrays(self) -> tuple[np.ndarray, ...]:
        """(frames, first, actions, rewards, crash, done): the order ``Replay.add`` takes them."""
        return (self.frames, self.first, self.actions, self.rewards, self.crash, self.done)


@dataclass(frozen=True)
class Ack:
    """The learner's answer to a chunk.

    next_seq: the next seq it expects from this car (everything below is in its replay).
    durable: seqs below this are in its latest checkpoint: the car may forget them.
    added: this chunk was added now (False for a duplicate or a refused gap).
    version: the newest parameter version published (the car pulls when it is newer).
    run: the learner's run id (hex; kept across restores from its checkpoint, new for a fresh
        run), so a car's outbox on disk is never resent into another run; "" = not told.
    """

    next_seq: int
    durable: int
    added: bool
    version: Version
    run: str = ""


@dataclass(frozen=True)
class Params:
    """A published parameter set. steps: transitions the learner had received when publishing
    (the cars' exploration schedules read it as the env step)."""

    version: Version
    steps: int
    params: dict  # the graph's parameter pytree, numpy leaves
