"""The fleet on a local Ray cluster (CPU): exactly-once chunks across car and learner deaths,
versions that only increase, and the lockstep fleet learning like Alg. 1 (beats random)."""
import dataclasses
import time

import jax
import numpy as np
import pytest

ray = pytest.importorskip("ray")

from gcgjax import presets, variants  # noqa: E402
from gcgjax.config import ModelConfig  # noqa: E402
from gcgjax.fleet import cluster  # noqa: E402
from gcgjax.fleet.evaluate import eval_distances  # noqa: E402
from gcgjax.fleet.learner import FleetSizes, LearnerCore, Stream  # noqa: E402
from gcgjax.fleet.outbox import Outbox  # noqa: E402
from gcgjax.fleet.protocol import Chunk  # noqa: E402

CHUNK = 8


def ON_RAY(test):
    """The tests on the local Ray cluster run on one pytest-xdist worker, one at a time (with
    tests/test_sweep_ray.py): each starts processes that need the CPUs it asked Ray for. They
    run end to end, so they are also marked slow (``-m 'not slow'`` skips them)."""
    return pytest.mark.slow(pytest.mark.xdist_group("ray")(test))


def _small():
    """The method at toy size: the fault tests check delivery, not learning."""
    cfg = presets.tiny(variants.get("collision_nobootstrap"))
    m = ModelConfig(conv_channels=(4, 4, 4), obs_fc=(16,), action_fc=(8, 8), lstm_units=8,
                    head_fc=(8,))
    t = dataclasses.replace(cfg.train, env="empty_hallway", learning_starts=8)
    return dataclasses.replace(cfg, horizon=4, model=m, train=t)


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def _chunk(actor, seq, t=CHUNK, value=0):
    return Chunk(actor, seq, np.full((t, 36, 64), value, np.uint8), np.zeros(t, bool),
                 np.zeros((t, 1), np.float32), np.zeros(t, np.float32), np.zeros(t, bool),
                 np.zeros(t, bool), (0, 1))


def _wait(pred, timeout=300.0):  # generous: a cold XLA cache compiles in every actor
    end = time.perf_counter() + timeout
    while not pred():
        assert time.perf_counter() < end, "timed out"
        time.sleep(0.1)


def test_stream_keeps_totals_of_everything_and_only_the_last_entries():
    s = Stream(keep=3)
    for x in [4, 1, 9, 2, 5]:
        s.add(x)
    assert (s.n, s.mean(), s.max()) == (5, 4.2, 9)  # over all five, though 9 is no longer kept
    assert list(s.recent) == [9, 2, 5]
    assert Stream().max() == 0 and np.isnan(Stream().mean())


def test_learner_adds_each_chunk_once_and_refuses_gaps():
    core = LearnerCore(_small(), FleetSizes(cars=2, chunk=CHUNK, capacity=64), jax.random.key(0))
    assert core.push(_chunk(0, 0, value=1))[1]
    ack, added = core.push(_chunk(0, 0, value=2))  # a resend after a lost ack
    assert not added and ack.next_seq == 1
    assert not core.push(_chunk(0, 2))[1]  # a gap: refused, the car resends from next_seq
    assert core.push(_chunk(1, 0, value=3))[1] and core.push(_chunk(0, 1, value=4))[1]
    rp = core.state.replay
    assert rp.count.tolist() == [2 * CHUNK, CHUNK]
    # Car 0's ring holds its two chunks in order (frames 1 then 4), car 1's its own (3).
    np.testing.assert_array_equal(rp.frames[0, :2 * CHUNK, 0, 0], [1] * CHUNK + [4] * CHUNK)
    np.testing.assert_array_equal(rp.frames[1, :CHUNK, 0, 0], [3] * CHUNK)
    assert list(core.received.recent) == [(0, 0), (1, 0), (0, 1)]
    with pytest.raises(ValueError, match="chunk of 3 steps"):
        core.push(_chunk(1, 1, t=3))


def _increasing(versions):
    return all(tuple(a) < tuple(b) for a, b in zip(versions, versions[1:]))


@ON_RAY
def test_car_killed_mid_chunk_loses_and_duplicates_nothing(local_ray):
    cfg = _small()
    learner = cluster.start_learner(cfg, 1, CHUNK, None, name="L-car-kill", num_cpus=0.5)
    car = cluster.start_car(cfg, 0, CHUNK, name="L-car-kill", num_cpus=0.5)
    run = car.run.remote()
    _wait(lambda: ray.get(learner.stats.remote())["steps"] >= 2 * CHUNK)
    ray.kill(car)  # somewhere inside a chunk (or a push)
    with pytest.raises(ray.exceptions.RayActorError):
        ray.get(run)  # the car is gone
    before = ray.get(learner.stats.remote())["acked"][0]
    car = cluster.start_car(cfg, 0, CHUNK, seed=1, name="L-car-kill", num_cpus=0.5)
    out = ray.get(car.run.remote(num_chunks=3))
    s = ray.get(learner.stats.remote())
    n = out["seq"]
    # The new car continues the numbering from the learner's ack: 3 more chunks, after the one
    # push the dead car may still have had in flight when `before` was read.
    assert n in (before + 3, before + 4) and s["acked"] == [n]
    assert s["received"] == [(0, i) for i in range(n)]  # each seq once, in order
    assert s["replay_counts"] == [n * CHUNK]
    assert _increasing(out["versions_seen"])
    ray.kill(learner)


@ON_RAY
def test_learner_killed_resumes_from_checkpoint_and_cars_reconnect(local_ray, tmp_path):
    cfg = _small()
    name, total = "L-learner-kill", 10
    learner = cluster.start_learner(cfg, 1, CHUNK, tmp_path, name=name, num_cpus=0.5,
                                    checkpoint_every=2 * CHUNK)
    car = cluster.start_car(cfg, 0, CHUNK, name=name, num_cpus=0.5)
    run = car.run.remote(num_chunks=total)
    _wait(lambda: ray.get(learner.stats.remote())["steps"] >= 5 * CHUNK)
    old = ray.get(learner.stats.remote())
    ray.kill(learner)
    learner = cluster.start_learner(cfg, 1, CHUNK, tmp_path, name=name, num_cpus=0.5,
                                    checkpoint_every=2 * CHUNK)
    out = ray.get(run)
    s = ray.get(learner.stats.remote())
    assert s["generation"] == 1 and out["reconnects"] >= 1
    restored = s["received"][0][1]  # the first seq this life added = what the checkpoint held
    assert 2 <= restored <= old["acked"][0]
    assert s["received"] == [(0, i) for i in range(restored, total)]
    assert s["acked"] == [total] and s["replay_counts"] == [total * CHUNK]
    assert s["n_updates"] >= old["n_updates"] - 5 * CHUNK  # optimiser state came back
    assert _increasing(out["versions_seen"]) and out["versions_seen"][-1][0] == 1
    ray.kill(learner)


@ON_RAY
def test_lockstep_fleet_beats_random_policy(local_ray):
    """One car in lockstep with the learner = Alg. 1; after a short run on the empty hallway
    its greedy policy drives further than the random policy (as tests/test_learning.py)."""
    steps, chunk = 1500, 10  # as long as tests/test_learning.py: at 800 steps it did not learn yet
    cfg = presets.tiny(variants.get("collision_nobootstrap"))
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(
        cfg.train, env="empty_hallway", total_steps=steps, replay_capacity=steps + 1))
    learner = cluster.start_learner(cfg, 1, chunk, None, mode="lockstep", name="L-lockstep",
                                    num_cpus=0.5)
    car = cluster.start_car(cfg, 0, chunk, name="L-lockstep", num_cpus=0.5)
    out = ray.get(car.run.remote(num_chunks=steps // chunk))
    s = ray.get(learner.stats.remote())
    assert s["steps"] == steps and s["rounds"] == steps
    assert s["n_updates"] == steps - cfg.train.learning_starts  # one update a step, as Alg. 1
    assert _increasing(out["versions_seen"])
    key = jax.random.key(7)
    learned = eval_distances(cfg, ray.get(learner.params.remote()), key, steps=300, cars=8)
    rand = eval_distances(cfg.replace(policy="random"), None, key, steps=300, cars=8)
    print("eval distance per episode: fleet", learned, "random", rand)
    assert rand.size >= 8  # the random car crashes often: a fair comparison
    assert learned.mean() > 1.5 * rand.mean(), (learned, rand)
    ray.kill(learner)


def test_cli_rejects_bad_input_before_starting_anything(tmp_path, capsys):
    from gcgjax.fleet.__main__ import main
    assert main(["--variant", "nope", "--out", str(tmp_path / "a")]) == 2
    assert "unknown variant 'nope'" in capsys.readouterr().err
    assert main(["--actors", "0", "--out", str(tmp_path / "b")]) == 2
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    (tmp_path / "file").write_text("")
    assert main(["--outbox-dir", str(tmp_path / "file" / "box"), "--out", str(tmp_path / "c")]) == 2
    assert "error:" in capsys.readouterr().err and not (tmp_path / "c").exists()


def test_car_labels_from_the_crash_detector_equal_the_simulator_flags():
    """Same seed, same random actions: the IMU/encoder detector labels exactly the simulator's
    crashes, so a car can drop the simulator's flag (as a real car must)."""
    from gcgjax.fleet.actor import CarCore
    cfg = presets.tiny(variants.get("random"))
    chunks = [CarCore(cfg, 0, 120, seed=3, crash_signal=s).drive(0) for s in ("sim", "detector")]
    sim, det = chunks
    np.testing.assert_array_equal(sim.actions, det.actions)
    assert sim.crash.sum() >= 3
    np.testing.assert_array_equal(det.crash, sim.crash)
    np.testing.assert_array_equal(det.done, sim.done)
    np.testing.assert_array_equal(det.rewards, -sim.crash.astype(np.float32))


def test_learner_checkpoint_restores_the_full_state(tmp_path):
    cfg = _small()
    sizes = FleetSizes(cars=2, chunk=CHUNK, capacity=64)
    core = LearnerCore(cfg, sizes, jax.random.key(0), tmp_path)
    for seq in range(2):
        core.push(_chunk(0, seq, value=seq + 1))
    core.push(_chunk(1, 0, value=9))
    core.checkpoint()
    core.train(core.pending_rounds())  # newer params, no new data: saved as a newer checkpoint
    core.checkpoint()
    assert core.ack(0).durable == 2 and core.ack(1).durable == 1
    # The earlier save was kept while the newer one was written: a kill mid-save falls back to it.
    assert core.mngr.all_steps() == [0, 1]
    back = LearnerCore(cfg, sizes, jax.random.key(1), tmp_path)
    assert back.acked.tolist() == [2, 1] and back.steps == 3 * CHUNK and back.rounds == 3 * CHUNK
    assert back.version[0] == 1 and back.version > core.version  # a new life sorts after
    assert back.run == core.run == back.ack(0).run and len(core.run) == 16  # the same run
    assert LearnerCore(cfg, sizes, jax.random.key(0), tmp_path / "other").run != core.run
    for a, b in zip(jax.tree.leaves(core.state.train), jax.tree.leaves(back.state.train)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(back.state.replay.frames, core.state.replay.frames)
    assert int(back.state.train.n_updates) > 0


def test_car_outbox_on_disk_survives_the_car_and_the_learner_dying_together(tmp_path):
    """Car 0 sends chunks 0..4; the learner acks all (next 5) but has checkpointed only 0..1
    (durable 2); both die. A new car on the same outbox directory and the learner restored from
    its checkpoint (expecting 2) end with chunks 2, 3, 4 in the learner exactly once."""
    cfg = _small()
    sizes = FleetSizes(cars=1, chunk=CHUNK, capacity=64)
    learner = LearnerCore(cfg, sizes, jax.random.key(0), tmp_path / "learner")
    car = Outbox(tmp_path / "car_0")
    seq, _ = car.reconnect(learner.ack(0), None)
    for seq in range(seq, 5):  # CarServer.run's order: on disk first, then push, then confirm
        c = _chunk(0, seq, value=10 + seq)
        car.add(c)
        car.confirm(learner.push(c)[0].durable)
        if seq == 1:
            learner.checkpoint()
    ack = learner.ack(0)
    assert (ack.next_seq, ack.durable) == (5, 2) and [c.seq for c in car.chunks] == [2, 3, 4]
    del learner, car  # both die

    learner = LearnerCore(cfg, sizes, jax.random.key(1), tmp_path / "learner")
    car = Outbox(tmp_path / "car_0")
    assert learner.acked.tolist() == [2]
    seq, resend = car.reconnect(learner.ack(0), None)
    assert seq == 5  # after the car's own files, not the learner's older next_seq
    for c in resend + resend:  # a second resend (a lost ack) adds nothing
        car.confirm(learner.push(c)[0].durable)
    new = _chunk(0, seq, value=15)
    car.add(new)
    car.confirm(learner.push(new)[0].durable)
    assert list(learner.received.recent) == [(0, 2), (0, 3), (0, 4), (0, 5)]
    assert learner.acked.tolist() == [6] and learner.state.replay.count.tolist() == [6 * CHUNK]
    np.testing.assert_array_equal(learner.state.replay.frames[0, :6 * CHUNK, 0, 0],
                                  np.repeat(np.arange(10, 16), CHUNK))
    learner.checkpoint()
    car.confirm(learner.ack(0).durable)
    # Every chunk file deleted once durable; the run id stays, the run's own.
    assert len(car) == 0 and [p.name for p in (tmp_path / "car_0").iterdir()] == ["run_id"]
    assert (tmp_path / "car_0" / "run_id").read_text() == learner.run


@ON_RAY
def test_car_restarted_on_its_outbox_dir_resends_what_the_restored_learner_lacks(local_ray,
                                                                                   tmp_path):
    """cluster.start_car(outbox_dir=...) end to end: chunk 2 was acked, not checkpointed, when
    car and learner died; the new car drives one chunk (3) and the learner has 2 and 3."""
    cfg, name = _small(), "L-outbox"

    def learner_():
        return cluster.start_learner(cfg, 1, CHUNK, tmp_path, name=name, num_cpus=0.5,
                                     checkpoint_every=2 * CHUNK)  # after chunk 1: durable 2

    def car_(seed):
        return cluster.start_car(cfg, 0, CHUNK, seed=seed, name=name, num_cpus=0.5,
                                 outbox_dir=tmp_path / "outbox")

    learner, car = learner_(), car_(0)
    out = ray.get(car.run.remote(num_chunks=3))
    assert out["seq"] == 3 and out["outbox"] == 1  # chunk 2
    ray.kill(car)
    ray.kill(learner)
    learner, car = learner_(), car_(1)
    out = ray.get(car.run.remote(num_chunks=1))
    s = ray.get(learner.stats.remote())
    assert out["steps"] == CHUNK and out["seq"] == 4
    assert s["received"] == [(0, 2), (0, 3)] and s["acked"] == [4]
    assert s["replay_counts"] == [4 * CHUNK]
    ray.kill(learner)


def test_supervise_stops_with_one_clear_error_when_a_car_raises(monkeypatch):
    """A car whose run raises (here the outbox's "hole") is not restarted over and over: the
    supervisor stops with CarFailed naming the car and the cause (the CLI prints it, exit 2).
    A stand-in for ray: no cluster needed."""
    import sys
    import types

    class TaskError(Exception):
        def __init__(self, cause):
            super().__init__(str(cause))
            self.cause = cause

    failing = object()

    def get(x):
        if x is failing:
            raise TaskError(RuntimeError("the learner expects seq 0 but this car's chunks start at 5"))
        return x

    fake = types.SimpleNamespace(
        exceptions=types.SimpleNamespace(RayActorError=type("ActorDied", (Exception,), {}),
                                         RayTaskError=TaskError),
        get=get, wait=lambda refs, timeout, num_returns: (refs[:1], refs[1:]))
    monkeypatch.setitem(sys.modules, "ray", fake)
    learner = types.SimpleNamespace(stats=types.SimpleNamespace(remote=lambda: {"steps": 0}))
    with pytest.raises(cluster.CarFailed, match="car 3 stopped: RuntimeError: the learner expects"):
        cluster.supervise(None, {3: None}, {3: failing}, learner, total_steps=10, chunk=CHUNK)
