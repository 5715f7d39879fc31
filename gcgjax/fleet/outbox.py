"""A car's outbox: the chunks the learner has not checkpointed yet, in memory or on disk.

A car keeps every chunk it sends until an ``Ack.durable`` passes its seq, and after a reconnect
resends those at or after the learner's ``next_seq``. In memory that survives a learner restart
but not the car's own; with a directory each chunk is also a file (``chunk_<seq>.npz``), written
when the chunk is made and deleted once durable, so a car restarted after a crash -- or a power
cut -- picks up where it stopped, even if the learner died meanwhile too.

A file is written under a temporary name, flushed to disk and renamed, so a crash leaves either
the whole chunk or a ``*.tmp`` that loading ignores (and deletes). One directory per car. The
directory also keeps the learner's run id (``run_id``, from the first ack): a car started on
another run's outbox is stopped with an error before it deletes or resends any of its files.
"""
from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

from gcgjax.fleet.protocol import Ack, Chunk

ARRAYS = ("frames", "first", "actions", "rewards", "crash", "done")
RUN_FILE = "run_id"


def chunk_path(directory: Path, seq: int) -> Path:
    return directory / f"chunk_{seq:010d}.npz"


def save_chunk(directory: Path, chunk: Chunk) -> Path:
    """Write ``chunk`` to ``directory/chunk_<seq>.npz`` atomically. Returns the path."""
    path = chunk_path(directory, chunk.seq)
    # A file object: np.savez would otherwise rename the target.
    _write_atomic(path, lambda f: np.savez(
        f, actor_id=chunk.actor_id, seq=chunk.seq, version=np.asarray(chunk.version, np.int64),
        episode_distances=np.asarray(chunk.episode_distances, np.float64),
        **{k: getattr(chunk, k) for k in ARRAYS}))
    return path


def load_chunk(path: Path) -> Chunk:
    """The chunk ``save_chunk`` wrote to ``path``."""
    with np.load(path, allow_pickle=False) as z:
        return Chunk(int(z["actor_id"]), int(z["seq"]), *(z[k] for k in ARRAYS),
                     version=tuple(int(v) for v in z["version"]),
                     episode_distances=tuple(float(d) for d in z["episode_distances"]))


def _write_atomic(path: Path, write) -> None:
    """``write(f)`` into a binary temp file, flushed to disk, then renamed to ``path``."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())  # the bytes are on disk before the name says the file is whole
    os.replace(tmp, path)
    _fsync_dir(path.parent)  # ... and the rename itself survives a power cut


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class Outbox:
    """The unconfirmed chunks of one car, oldest first. directory: None keeps them in memory
    only; else they are mirrored there, and a new ``Outbox`` on that directory loads them back."""

    def __init__(self, directory: str | Path | None = None):
        self.dir = None if directory is None else Path(directory)
        self.chunks: list[Chunk] = []
        self.run: str | None = None  # the learner run these chunks belong to (first ack's)
        if self.dir is not None:
            self.dir.mkdir(parents=True, exist_ok=True)
            for tmp in self.dir.glob("*.tmp"):  # a write a crash interrupted: never complete
                tmp.unlink()
            if (self.dir / RUN_FILE).exists():
                self.run = (self.dir / RUN_FILE).read_text().strip() or None
            loaded = []
            for p in sorted(self.dir.glob("chunk_*.npz")):
                try:
                    loaded.append(load_chunk(p))
                except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
                    raise ValueError(f"outbox {self.dir}: unreadable chunk file {p.name}: {e}")
            self.chunks = sorted(loaded, key=lambda c: c.seq)

    def __len__(self) -> int:
        return len(self.chunks)

    def next_seq(self) -> int | None:
        """The seq after the newest chunk held (None when empty)."""
        return self.chunks[-1].seq + 1 if self.chunks else None

    def add(self, chunk: Chunk) -> None:
        """Keep ``chunk`` (on disk first, when there is a directory) until it is durable."""
        if self.chunks and chunk.seq <= self.chunks[-1].seq:
            raise ValueError(f"chunk seq {chunk.seq} after {self.chunks[-1].seq}: seqs only grow")
        if self.dir is not None:
            save_chunk(self.dir, chunk)
        self.chunks.append(chunk)

    def confirm(self, durable: int) -> None:
        """Forget the chunks with seq < ``durable`` (in the learner's checkpoint)."""
        keep = [c for c in self.chunks if c.seq >= durable]
        if self.dir is not None:
            for c in self.chunks[:len(self.chunks) - len(keep)]:
                chunk_path(self.dir, c.seq).unlink(missing_ok=True)
        self.chunks = keep

    def pending(self, next_seq: int) -> list[Chunk]:
        """The chunks the learner has not received: seq >= ``next_seq``, in order."""
        return [c for c in self.chunks if c.seq >= next_seq]

    def reconnect(self, ack: Ack, seq: int | None) -> tuple[int, list[Chunk]]:
        """After (re)connecting to a learner that answers ``ack`` for this car: forget what it
        has checkpointed and return (the seq of the car's next new chunk, the chunks to resend).

        ``seq``: the car's own next seq (None for a car just started). A new car continues after
        both the learner's ``next_seq`` and the newest chunk on disk: a learner restored from a
        checkpoint expects an older seq than the car has made. Chunks the learner has received
        but not checkpointed (``durable <= seq < next_seq``) stay until it has.
        Raises RuntimeError, touching nothing, when the outbox belongs to another learner run.
        """
        self._bind(ack.run)
        self.confirm(ack.durable)
        oldest = self.chunks[0].seq if self.chunks else seq
        if oldest is not None and oldest > ack.next_seq:
            # Only a learner that lost chunks it had reported checkpointed, or another run's
            # outbox, gets here: the car cannot fill the hole.
            where = self.dir if self.dir is not None else "memory"
            raise RuntimeError(
                f"the learner expects seq {ack.next_seq} but this car's chunks (outbox in "
                f"{where}) start at {oldest}, and those before were reported checkpointed: a "
                f"learner restored from an older checkpoint, or another run's outbox directory?")
        nxt = max(n for n in (ack.next_seq, seq, self.next_seq()) if n is not None)
        return nxt, self.pending(ack.next_seq)

    def _bind(self, run: str) -> None:
        """Tie this outbox to learner run ``run`` ("": not told, no check), or refuse another's."""
        if not run:
            return
        if self.run is None:
            if self.dir is not None:
                _write_atomic(self.dir / RUN_FILE, lambda f: f.write(run.encode()))
            self.run = run
        elif self.run != run:
            where = self.dir if self.dir is not None else "memory"
            raise RuntimeError(
                f"this car's outbox ({where}) holds chunks of learner run {self.run}, but the "
                f"learner is run {run}: give each run its own outbox directory (or resume the "
                f"run that made these chunks, from its checkpoint)")
