"""A car's outbox (gcgjax.fleet.outbox): chunks round-trip through disk exactly, a crash mid-write
leaves nothing that loads, and a restarted car resends and numbers as the learner needs."""
import os

import numpy as np
import pytest

from gcgjax.fleet.outbox import Outbox, chunk_path, load_chunk, save_chunk
from gcgjax.fleet.protocol import Ack, Chunk


def _chunk(seq, t=5, actor=3):
    rng = np.random.default_rng(seq)
    return Chunk(actor, seq, rng.integers(0, 256, (t, 36, 64), dtype=np.uint8),
                 rng.random(t) < 0.5, rng.uniform(-1, 1, (t, 2)).astype(np.float32),
                 rng.normal(size=t).astype(np.float32), rng.random(t) < 0.3, rng.random(t) < 0.3,
                 (2, 17), (0.1 + seq, 12.75))


def _seqs(chunks):
    return [c.seq for c in chunks]


def _on_disk(d):
    return sorted(p.name for p in d.iterdir())


def test_a_chunk_round_trips_through_disk_exactly(tmp_path):
    c = _chunk(7)
    back = load_chunk(save_chunk(tmp_path, c))
    for field in ("frames", "first", "actions", "rewards", "crash", "done"):
        a, b = getattr(c, field), getattr(back, field)
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)
    assert (back.actor_id, back.seq, back.version, back.episode_distances) == (3, 7, (2, 17),
                                                                               (7.1, 12.75))
    assert type(back.version[0]) is int and type(back.seq) is int
    empty = load_chunk(save_chunk(tmp_path, Chunk(0, 8, *c.arrays(), (0, 1))))
    assert empty.episode_distances == ()
    assert _on_disk(tmp_path) == ["chunk_0000000007.npz", "chunk_0000000008.npz"]  # no temp left


def test_a_write_cut_short_leaves_nothing_that_loads(tmp_path, monkeypatch):
    box = Outbox(tmp_path)
    box.add(_chunk(0))
    # The car dies between writing chunk 1's bytes and renaming them into place ...
    def power_cut(src, dst):
        raise OSError("power cut")
    monkeypatch.setattr(os, "replace", power_cut)
    with pytest.raises(OSError, match="power cut"):
        box.add(_chunk(1))
    monkeypatch.undo()
    # ... or halfway through the bytes (a truncated temp file of chunk 2).
    whole = save_chunk(tmp_path, _chunk(2)).read_bytes()
    chunk_path(tmp_path, 2).unlink()
    chunk_path(tmp_path, 2).with_suffix(".npz.tmp").write_bytes(whole[:len(whole) // 2])
    assert _on_disk(tmp_path) == ["chunk_0000000000.npz", "chunk_0000000001.npz.tmp",
                                  "chunk_0000000002.npz.tmp"]
    back = Outbox(tmp_path)
    assert _seqs(back.chunks) == [0]
    np.testing.assert_array_equal(back.chunks[0].frames, _chunk(0).frames)
    assert _on_disk(tmp_path) == ["chunk_0000000000.npz"]  # the temp files are gone


def test_confirm_deletes_the_files_of_durable_chunks(tmp_path):
    box = Outbox(tmp_path)
    for s in range(4):
        box.add(_chunk(s))
    with pytest.raises(ValueError, match="seqs only grow"):
        box.add(_chunk(2))
    box.confirm(3)
    assert _seqs(box.chunks) == [3] and _on_disk(tmp_path) == ["chunk_0000000003.npz"]
    assert _seqs(Outbox(tmp_path).chunks) == [3]


def test_a_restarted_car_keeps_what_the_learner_has_not_checkpointed(tmp_path):
    """The car died after chunks 0..4 were acked (next 5) but only 0..1 checkpointed (durable 2);
    the learner is still up. The new car must not drop 2..4 on reconnect: if the learner dies
    before its next checkpoint it comes back expecting 2."""
    box = Outbox(tmp_path)
    for s in range(5):
        box.add(_chunk(s))
    box = Outbox(tmp_path)  # the car restarts
    seq, resend = box.reconnect(Ack(next_seq=5, durable=2, added=False, version=(0, 3)), None)
    assert (seq, resend) == (5, []) and _seqs(box.chunks) == [2, 3, 4]
    # Now the learner dies and is restored from its checkpoint.
    seq, resend = box.reconnect(Ack(2, 2, False, (1, 1)), seq)
    assert seq == 5 and _seqs(resend) == [2, 3, 4]


def test_a_restarted_car_resends_a_chunk_it_made_but_never_sent(tmp_path):
    box = Outbox(tmp_path)
    for s in range(4):  # the car died after writing chunk 3, before pushing it
        box.add(_chunk(s))
    seq, resend = Outbox(tmp_path).reconnect(Ack(3, 1, False, (0, 1)), None)
    assert seq == 4 and _seqs(resend) == [3]
    assert _on_disk(tmp_path)[0] == "chunk_0000000001.npz"  # chunk 0 was durable: deleted


def test_a_hole_the_car_cannot_fill_is_an_error(tmp_path):
    box = Outbox(tmp_path)
    for s in range(2, 5):
        box.add(_chunk(s))
    # A learner expecting 0 from a car whose chunks 0, 1 were reported checkpointed (another
    # run's outbox, or a lost checkpoint): resending 2.. would only be refused, forever.
    with pytest.raises(RuntimeError, match="expects seq 0 .* start at 2"):
        Outbox(tmp_path).reconnect(Ack(0, 0, False, (0, 1)), None)
    mem = Outbox()  # in memory: the car's own numbering says the same
    assert mem.reconnect(Ack(4, 4, False, (0, 1)), None) == (4, [])
    assert mem.reconnect(Ack(4, 4, False, (1, 1)), 4) == (4, [])
    with pytest.raises(RuntimeError, match="expects seq 1 .* start at 4"):
        mem.reconnect(Ack(1, 1, False, (2, 1)), 4)


def test_an_outbox_of_another_run_is_refused_and_left_as_it_was(tmp_path):
    box = Outbox(tmp_path)
    box.reconnect(Ack(0, 0, False, (0, 1), run="00aa"), None)  # the first ack ties it to run 00aa
    for s in range(3):
        box.add(_chunk(s))
    before = _on_disk(tmp_path)
    assert before == ["chunk_0000000000.npz", "chunk_0000000001.npz", "chunk_0000000002.npz",
                      "run_id"]
    # A fresh run's learner (next 0, nothing durable) and a restored one (durable 2) alike: the
    # car must neither resend these chunks into it nor delete them as confirmed.
    for ack in (Ack(0, 0, False, (0, 1), run="00bb"), Ack(3, 2, False, (1, 1), run="00bb")):
        with pytest.raises(RuntimeError, match="run 00aa, but the learner is run 00bb"):
            Outbox(tmp_path).reconnect(ack, None)
        assert _on_disk(tmp_path) == before
    seq, resend = Outbox(tmp_path).reconnect(Ack(1, 1, False, (1, 1), run="00aa"), None)
    assert seq == 3 and _seqs(resend) == [1, 2]  # its own run: resent as before
    mem = Outbox()  # in memory: tied to the first learner run it meets
    mem.reconnect(Ack(0, 0, False, (0, 1), run="00aa"), None)
    with pytest.raises(RuntimeError, match="outbox \\(memory\\) holds chunks of learner run 00aa"):
        mem.reconnect(Ack(0, 0, False, (0, 1), run="00cc"), 0)
