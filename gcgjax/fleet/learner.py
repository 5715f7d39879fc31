"""The fleet's learner: one replay per car, Alg. 1's updates, versioned parameters, checkpoints.

``LearnerCore`` is plain Python around jitted pure functions (testable without Ray);
``LearnerServer`` is the same learner as a Ray actor: a background thread runs updates while
cars push chunks and pull parameters.

Same algorithm as the synchronous loop (``gcgjax.loop``): a *round* is ``updates_per_step``
gradient steps, gated exactly as there (``learning_starts``, a full window stored), with a target
update every ``target_update_every`` rounds. The learner runs at most one round per transition
received -- the synchronous loop's ratio -- so a fast learner waits for data and a slow one runs
flat out. ``lockstep`` runs the rounds of a chunk inside ``push`` before answering: with one car
and 1-step chunks that is Alg. 1 step for step (its own random numbers).

Each car has its own replay ring (stacked on a leading car axis): a window never mixes two cars'
time lines. A minibatch draws ``ceil(B / cars)`` windows from every car and keeps B of those from
cars with a full window.
"""
from __future__ import annotations

import math
import secrets
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gcgjax import compile_options, learner
from gcgjax.batch import Batch
from gcgjax.config import Config
from gcgjax.fleet.protocol import NO_VERSION, Ack, Chunk, Params, Version
from gcgjax.replay import Replay, ReplayState

HISTORY = 10_000  # entries each of the learner's logs keeps (totals cover the whole life)


class Stream:
    """An append-only log of numbers (or tuples) in bounded memory: count, sum and max over
    everything added, and the last ``keep`` entries."""

    def __init__(self, keep: int = HISTORY):
        self.n, self.total, self._max = 0, 0.0, None
        self.recent: deque = deque(maxlen=keep)

    def add(self, x) -> None:
        self.n += 1
        self.recent.append(x)
        if isinstance(x, (int, float, np.number)):
            self.total += float(x)
            self._max = x if self._max is None else max(self._max, x)

    def mean(self) -> float:
        return self.total / self.n if self.n else float("nan")

    def max(self):
        return 0 if self._max is None else self._max


class LearnerState(NamedTuple):
    """Everything a restarted learner needs: what its checkpoint holds."""

    train: learner.TrainState
    replay: ReplayState   # leaves stacked [cars, ...]
    key: jax.Array
    steps: jax.Array      # i32[]: transitions added (all cars)
    rounds: jax.Array     # i32[]: update rounds run (one per transition at most)
    acked: jax.Array      # i32[cars]: next seq expected from each car
    generation: jax.Array  # i32[]: learner lives so far
    published: jax.Array  # i32[]: publish count of this generation
    run_id: jax.Array     # u32[2]: drawn once per fresh run (not from the seed), restored after


@dataclass(frozen=True)
class FleetSizes:
    """Static sizes of a fleet learner. capacity: replay steps kept per car."""

    cars: int
    chunk: int
    capacity: int


def replay_for(cfg: Config, capacity: int) -> Replay:
    h, w, f = cfg.model.obs_shape
    return Replay(capacity=capacity, frame_shape=(h, w), action_dim=cfg.model.action_dim,
                  frame_stack=f, horizon=cfg.horizon, label_horizon=cfg.label_steps)


def per_car_capacity(cfg: Config, cars: int) -> int:
    """The run's replay budget split over the cars (each at least two windows)."""
    r = replay_for(cfg, 1)
    return max(math.ceil(cfg.train.replay_capacity / cars), 2 * r.window + 2)


class LearnerCore:
    """The learner's state and its jitted steps. Not thread-safe (``LearnerServer`` locks)."""

    def __init__(self, cfg: Config, sizes: FleetSizes, key: jax.Array, ckpt_dir: Path | None = None):
        self.cfg, self.sizes = cfg, sizes
        self.replay = replay_for(cfg, sizes.capacity)
        n = sizes.cars
        k_params, key = jax.random.split(key)
        self.state = LearnerState(
            train=learner.init(cfg, k_params),
            replay=jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape),
                                self.replay.init()),
            key=key, steps=jnp.zeros((), jnp.int32), rounds=jnp.zeros((), jnp.int32),
            acked=jnp.zeros((n,), jnp.int32), generation=jnp.zeros((), jnp.int32),
            published=jnp.zeros((), jnp.int32),
            # From the OS, not the key: two runs of one seed are still two runs to a car's outbox.
            run_id=jnp.asarray([secrets.randbits(32), secrets.randbits(32)], jnp.uint32))
        self._add = compile_options.jit(cfg, self._add_chunk, donate_argnums=0)
        self._rounds = compile_options.jit(cfg, self._run_rounds, static_argnums=2)
        self.mngr = None
        self.durable = np.zeros((n,), np.int64)
        if ckpt_dir is not None:
            import orbax.checkpoint as ocp
            opts = ocp.CheckpointManagerOptions(max_to_keep=2, enable_async_checkpointing=False)
            self.mngr = ocp.CheckpointManager(Path(ckpt_dir).resolve(), options=opts)
            if self.mngr.latest_step() is not None:
                self.restore()
        # This run's id as hex: the same after a restore from its checkpoint (``Ack.run``).
        self.run = "".join(f"{int(x):08x}" for x in np.asarray(self.state.run_id))
        self.acked = np.asarray(self.state.acked).astype(np.int64)  # host copy: no sync per push
        self.steps = int(self.state.steps)
        self.rounds = int(self.state.rounds)
        self.version: Version = NO_VERSION
        self.published: Params | None = None
        # Bounded logs, so a long run's learner does not grow without limit: totals over the
        # whole life, the last HISTORY entries kept.
        self.staleness = Stream()          # versions behind, per received chunk
        self.received = Stream()           # (actor_id, seq) in the order added
        self.episode_distances = Stream()  # metres per episode the cars finished
        self.publish()

    # ------------------------------------------------------------------ pure pieces
    def _add_chunk(self, replay: ReplayState, car: jax.Array, arrays) -> ReplayState:
        buf = jax.tree.map(lambda x: x[car], replay)

        def one(b, step):
            return self.replay.add(b, *step), None

        buf, _ = jax.lax.scan(one, buf, arrays)
        return jax.tree.map(lambda big, x: big.at[car].set(x), replay, buf)

    def _sample(self, replay: ReplayState, key: jax.Array) -> tuple[Batch, jax.Array]:
        """B windows from the cars that hold a full one; and whether any car does."""
        cfg, n = self.cfg, self.sizes.cars
        b = cfg.train.batch_size
        per = -(-b // n)
        keys = jax.random.split(key, n + 1)
        batches = jax.vmap(lambda buf, k: self.replay.sample(buf, k, per, cfg.obs_steps,
                                                             cfg.prioritized))(replay, keys[:n])
        ready = jax.vmap(self.replay.can_sample)(replay)            # bool[n]
        rows = jnp.repeat(ready, per)                                # bool[n * per]
        # Rows of ready cars first (random order), then take B of them cyclically.
        order = jnp.argsort(~rows + jax.random.uniform(keys[n], rows.shape), stable=True)
        pick = order[jnp.arange(b) % jnp.maximum(rows.sum(), 1)]
        flat = jax.tree.map(lambda x: x.reshape((n * per,) + x.shape[2:])[pick], batches)
        return flat, ready.any()

    def _run_rounds(self, train: learner.TrainState, replay: ReplayState, n: int,
                    key: jax.Array, round0: jax.Array):
        """``n`` rounds of ``updates_per_step`` updates; round i plays env step ``round0 + i``."""
        cfg, t = self.cfg, self.cfg.train

        def round_(train, x):
            k, step = x

            def one(tr, kk):
                k_sample, k_update = jax.random.split(kk)
                batch, any_ready = self._sample(replay, k_sample)
                new, m = learner.update(cfg, tr, batch, k_update)
                gate = (step >= t.learning_starts) & any_ready
                tr = jax.tree.map(lambda a, b: jnp.where(gate, a, b), new, tr)
                return tr, (m["loss"], gate)

            train, loss = jax.lax.scan(one, train, jax.random.split(k, t.updates_per_step))
            train = learner.follow_target(cfg, train, (step + 1) % t.target_update_every == 0)
            return train, loss

        steps = round0 + jnp.arange(n, dtype=jnp.int32)
        return jax.lax.scan(round_, train, (jax.random.split(key, n), steps))

    # ------------------------------------------------------------------ API
    def push(self, chunk: Chunk) -> tuple[Ack, bool]:
        """Add ``chunk`` if it is the next one expected from its car. Returns (ack, added)."""
        a = chunk.actor_id
        if not 0 <= a < self.sizes.cars:
            raise ValueError(f"actor_id {a} outside 0..{self.sizes.cars - 1}")
        if len(chunk) != self.sizes.chunk:
            raise ValueError(f"chunk of {len(chunk)} steps; this learner takes {self.sizes.chunk}")
        added = chunk.seq == self.acked[a]
        if added:
            arrays = tuple(jnp.asarray(x) for x in chunk.arrays())
            self.state = self.state._replace(replay=self._add(self.state.replay, a, arrays))
            self.acked[a] += 1
            self.steps += len(chunk)
            self.received.add((a, chunk.seq))
            for d in chunk.episode_distances:
                self.episode_distances.add(d)
            if chunk.version[0] == self.version[0]:
                self.staleness.add(self.version[1] - chunk.version[1])
        return self.ack(a, added), added

    def ack(self, actor_id: int, added: bool = False) -> Ack:
        return Ack(int(self.acked[actor_id]), int(self.durable[actor_id]), added, self.version,
                   self.run)

    def pending_rounds(self) -> int:
        """Rounds the ratio allows now: one per transition received."""
        return self.steps - self.rounds

    def train(self, n: int) -> np.ndarray:
        """Run ``n`` rounds (caller checks ``pending_rounds``). Returns their losses f32[n, U] (NaN where gated off)."""
        key, k = jax.random.split(self.state.key)
        train, loss = self._rounds(self.state.train, self.state.replay, n, k,
                                   jnp.asarray(self.rounds, jnp.int32))
        self.state = self.state._replace(train=train, key=key)
        self.rounds += n
        loss, ran = np.asarray(loss[0]), np.asarray(loss[1])
        if not np.isfinite(loss[ran]).all():  # NaNs stop the run; the last checkpoint stays
            raise FloatingPointError(f"non-finite loss in rounds up to {self.rounds}")
        return np.where(ran, loss, np.nan)

    def publish(self) -> Params:
        """Make the current online params the newest version."""
        gen = int(self.state.generation)
        count = int(self.state.published) + 1
        self.state = self.state._replace(published=jnp.asarray(count, jnp.int32))
        self.version = (gen, count)
        self.published = Params(self.version, self.steps, jax.device_get(self.state.train.params))
        return self.published

    def pull(self, have: Version) -> Params | None:
        """The newest params if newer than ``have``, else None."""
        return self.published if self.version > tuple(have) else None

    def full_state(self) -> LearnerState:
        return self.state._replace(steps=jnp.asarray(self.steps, jnp.int32),
                                   rounds=jnp.asarray(self.rounds, jnp.int32),
                                   acked=jnp.asarray(self.acked, jnp.int32))

    def checkpoint(self) -> None:
        """Save the full state (orbax); chunks below ``acked`` become durable."""
        import orbax.checkpoint as ocp
        if self.mngr is None:
            return
        # Numbered by save, not by transitions: a save with no new data (newer params) is a new
        # step, so the one before stays on disk until this one is whole -- a learner killed
        # mid-save restores a checkpoint holding every chunk it has reported durable.
        last = self.mngr.latest_step()
        self.mngr.save(0 if last is None else last + 1,
                       args=ocp.args.StandardSave(self.full_state()), force=True)
        self.mngr.wait_until_finished()
        self.durable = self.acked.copy()

    def restore(self) -> None:
        import orbax.checkpoint as ocp
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, self.state)
        state = self.mngr.restore(self.mngr.latest_step(), args=ocp.args.StandardRestore(abstract))
        # A new life: versions continue in a new generation, so they sort after the old ones.
        self.state = state._replace(generation=state.generation + 1,
                                    published=jnp.zeros((), jnp.int32))
        self.durable = np.asarray(state.acked).astype(np.int64)

    def stats(self) -> dict:
        return dict(steps=self.steps, rounds=self.rounds, version=self.version,
                    n_updates=int(self.state.train.n_updates), acked=self.acked.tolist(),
                    generation=int(self.state.generation), run=self.run)


class LearnerServer:
    """``LearnerCore`` as a Ray actor (create with ``ray.remote(max_concurrency=...)``).

    mode "async": a background thread runs update rounds whenever the ratio allows, publishing
    every ``publish_every`` rounds; "lockstep": ``push`` runs the chunk's rounds and publishes
    before it returns. Checkpoints every ``checkpoint_every`` transitions.
    """

    def __init__(self, cfg: Config, sizes: FleetSizes, seed: int, ckpt_dir: str | None,
                 mode: str = "async", publish_every: int = 1, rounds_per_call: int = 1,
                 checkpoint_every: int | None = None):
        if mode not in ("async", "lockstep"):
            raise ValueError(f"mode {mode!r}: expected 'async' or 'lockstep'")
        self.core = LearnerCore(cfg, sizes, jax.random.key(seed),
                                None if ckpt_dir is None else Path(ckpt_dir))
        self.mode, self.publish_every, self.rounds_per_call = mode, publish_every, rounds_per_call
        self.checkpoint_every = checkpoint_every or cfg.train.checkpoint_every
        self.lock = threading.Lock()
        self.learns = cfg.policy == "planner"
        self._last_ckpt = self.core.steps
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self.t0 = time.perf_counter()
        if mode == "async" and self.learns:
            threading.Thread(target=self._loop, daemon=True).start()

    def _loop(self):
        since_publish = 0
        try:
            while not self._stop.is_set():
                with self.lock:
                    n = min(self.core.pending_rounds(), self.rounds_per_call)
                if n < self.rounds_per_call:
                    time.sleep(0.002)
                    continue
                with self.lock:
                    self.core.train(n)
                    since_publish += n
                    if since_publish >= self.publish_every:
                        self.core.publish()
                        since_publish = 0
        except BaseException as e:  # surfaced to callers of push/stats
            self._error = e

    def _check(self):
        if self._error is not None:
            raise RuntimeError(f"learner update thread failed: {self._error!r}")

    def push(self, chunk: Chunk) -> Ack:
        self._check()
        with self.lock:
            ack, added = self.core.push(chunk)
            if added and self.mode == "lockstep" and self.learns:
                self.core.train(self.core.pending_rounds())
                self.core.publish()
                ack = self.core.ack(chunk.actor_id, True)
            if self.core.steps - self._last_ckpt >= self.checkpoint_every:
                self.core.checkpoint()
                self._last_ckpt = self.core.steps
                ack = self.core.ack(chunk.actor_id, added)
        return ack

    def ack(self, actor_id: int) -> Ack:
        """Where car ``actor_id`` stands (next seq expected, durable below) without a chunk."""
        with self.lock:
            return self.core.ack(actor_id)

    def pull(self, have: Version) -> Params | None:
        with self.lock:
            return self.core.pull(have)

    def checkpoint(self) -> None:
        with self.lock:
            self.core.checkpoint()
            self._last_ckpt = self.core.steps

    def stats(self) -> dict:
        self._check()
        with self.lock:
            s = self.core.stats()
            st = self.core.staleness
            s.update(wall=time.perf_counter() - self.t0,
                     staleness_mean=st.mean(), staleness_max=int(st.max()),
                     staleness_n=st.n, staleness=list(st.recent),
                     episodes=self.core.episode_distances.n,
                     replay_counts=np.asarray(self.core.state.replay.count).tolist(),
                     received_n=self.core.received.n, received=list(self.core.received.recent))
            return s

    def params(self) -> dict:
        with self.lock:
            return jax.device_get(self.core.state.train.params)

    def stop(self) -> None:
        self._stop.set()
