"""A car of the fleet: drives a ``Robot`` with the newest policy and streams chunks to the learner.

``CarCore`` is the car's own loop in plain Python (one jitted planning call per control step, the
way a real car would run it); ``CarServer`` is that loop as a Ray actor with reconnection.

Per control step: stack the last F camera frames (older ones zeroed across an episode start, as
the simulator does) -> plan + explore (``gcgjax.planner``) -> ``robot.command`` -> crash from the
simulator's flag or from ``robot.detect`` on the IMU/encoder -> ``backup`` after a crash ->
record the step. Every ``chunk`` steps the chunk is sent; the car keeps each chunk in its
``Outbox`` until the learner reports it checkpointed, and after a reconnect resends from the
learner's ``next_seq``. In memory that covers a learner restart; with ``outbox_dir`` each chunk is
also on disk from the moment it is made, so a car restarted on that directory -- even while the
learner restarts from an older checkpoint -- resends what the learner lacks and numbers on after
its own newest chunk (``gcgjax.fleet.outbox``).
"""
from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

import envs
from gcgjax import compile_options, planner
from gcgjax.config import Config
from gcgjax.fleet import robot as robot_mod
from gcgjax.fleet.outbox import Outbox
from gcgjax.fleet.protocol import NO_VERSION, Ack, Chunk, Params, Version
from gcgjax.graph import Graph

PACES = ("realtime", "free")
CRASH_SIGNALS = ("sim", "detector")


class CarCore:
    """One car. pace: "realtime" (one step per ``robot.dt`` of wall time) or "free" (flat out).
    crash_signal: "sim" (the simulator's exact flag) or "detector" (IMU + encoder only)."""

    def __init__(self, cfg: Config, actor_id: int, chunk: int, seed: int, pace: str = "free",
                 crash_signal: str = "sim", crash_cfg: robot_mod.CrashConfig = robot_mod.CrashConfig()):
        if pace not in PACES or crash_signal not in CRASH_SIGNALS:
            raise ValueError(f"pace {pace!r} / crash_signal {crash_signal!r}: expected one of "
                             f"{PACES} / {CRASH_SIGNALS}")
        self.cfg, self.actor_id, self.chunk = cfg, actor_id, chunk
        self.pace, self.crash_signal, self.crash_cfg = pace, crash_signal, crash_cfg
        t = cfg.train
        env = envs.make(t.env, mode=t.env_mode, reward=cfg.output)
        key = jax.random.fold_in(jax.random.key(seed), actor_id)
        k_robot, self.key = jax.random.split(key)
        self.robot = robot_mod.SimCar(env, k_robot, crash_cfg)
        self.speed = env.cfg.speed
        self.max_episode_steps = env.max_episode_steps
        self.graph = Graph(cfg)
        h, w, f = cfg.model.obs_shape
        self.obs = np.zeros((h, w, f), np.uint8)
        self.obs[..., -1] = self.robot.camera()
        self.first, self.ep_steps, self.ep_distance = True, 0, 0.0
        self.prev_plan = jnp.zeros((1, cfg.horizon, cfg.model.action_dim), jnp.float32)
        self.params, self.version, self.learner_steps, self.steps_since_pull = None, NO_VERSION, 0, 0
        self._act = compile_options.jit(cfg, self._act_fn)
        self.steps = 0

    def _act_fn(self, params, obs, key, step, prev_plan):
        cfg = self.cfg
        k_plan, k_explore, k_random = jax.random.split(key, 3)
        if cfg.policy == "random":
            p = planner.random_plan(cfg, 1, k_plan)
            return p.action[0], p.sequence
        p = planner.plan(cfg, self.graph, params, obs[None], k_plan, prev_plan)
        explored = planner.explore(cfg, p.action[0], step, k_explore)
        uniform = jax.random.uniform(k_random, explored.shape, minval=-1.0, maxval=1.0)
        return jnp.where(step < cfg.train.random_steps, uniform, explored), p.sequence

    def set_params(self, p: Params) -> None:
        if tuple(p.version) <= tuple(self.version):
            return  # versions an actor uses only increase
        self.params = jax.device_put(p.params)
        self.version, self.learner_steps, self.steps_since_pull = tuple(p.version), p.steps, 0

    def crashed(self) -> bool:
        if self.crash_signal == "sim":
            return bool(self.robot.state.crash)
        s = robot_mod.Sensors(self.robot.imu(), self.robot.wheel_speed())
        return bool(robot_mod.detect(self.crash_cfg, s, self.speed))

    def drive(self, seq: int) -> Chunk:
        """``chunk`` control steps with the current params -> the chunk numbered ``seq``."""
        T, a_dim = self.chunk, self.cfg.model.action_dim
        frames = np.zeros((T,) + self.obs.shape[:2], np.uint8)
        first, crash, done = (np.zeros(T, bool) for _ in range(3))
        actions, rewards = np.zeros((T, a_dim), np.float32), np.zeros(T, np.float32)
        ended = []
        t0 = time.perf_counter()
        for i in range(T):
            self.key, k = jax.random.split(self.key)
            step = self.learner_steps + self.steps_since_pull  # the env step the schedules read
            action, self.prev_plan = self._act(self.params, self.obs, k, step, self.prev_plan)
            action = np.asarray(action)
            self.robot.command(float(action[0]), self.speed)
            c = self.crashed()
            if c:
                self.robot.backup()
            self.ep_steps += 1
            self.ep_distance += 0.0 if c else self.speed * self.robot.dt
            if self.crash_signal == "sim":  # the simulator knows the metres exactly
                self.ep_distance = float(self.robot.state.ep_distance)
            d = c or self.ep_steps >= self.max_episode_steps
            frames[i], first[i], actions[i] = self.obs[..., -1], self.first, action
            rewards[i], crash[i], done[i] = self._reward(c), c, d
            if d:
                ended.append(self.ep_distance)
                self.ep_steps, self.ep_distance = 0, 0.0
                self.obs[:] = 0
            else:
                self.obs[..., :-1] = self.obs[..., 1:]
            self.obs[..., -1] = self.robot.camera()
            self.first = d
            self.steps += 1
            self.steps_since_pull += 1
            if self.pace == "realtime":
                time.sleep(max(0.0, t0 + (i + 1) * self.robot.dt - time.perf_counter()))
        return Chunk(self.actor_id, seq, frames, first, actions, rewards, crash, done,
                     self.version, tuple(ended))

    def _reward(self, crash: bool) -> float:
        # The simulator's reward (envs.hallway) computed from the crash we saw: a real car has
        # no reward signal but its own crash detection.
        if self.cfg.output == "collision":
            return -1.0 if crash else 0.0
        return 0.0 if crash else self.speed


class CarServer:
    """``CarCore`` as a Ray actor talking to the learner actor named ``learner_name``.

    ``run`` drives until ``stop()`` or ``num_chunks`` chunks; a dead learner is looked up again
    by name (it may be restarting from its checkpoint) and the unconfirmed chunks resent. The car
    waits for each chunk's ack, so a lockstep learner (which trains before acking) holds it.
    outbox_dir: None keeps the unconfirmed chunks in memory (lost if this car dies); a directory
    (this car's own, on its machine) keeps them on disk too, and a car started again on it
    resends them (``gcgjax.fleet.outbox``).
    """

    def __init__(self, cfg: Config, actor_id: int, chunk: int, seed: int, learner_name: str,
                 pace: str = "free", crash_signal: str = "sim", outbox_dir: str | None = None):
        self.outbox = Outbox(outbox_dir)
        if any(c.actor_id != actor_id for c in self.outbox.chunks):
            raise ValueError(f"outbox {outbox_dir} holds another car's chunks (car {actor_id})")
        self.core = CarCore(cfg, actor_id, chunk, seed, pace, crash_signal)
        self.learner_name = learner_name
        self.learner = None
        self.seq = None
        self._stop = False
        self.versions_seen: list[Version] = []
        self.reconnects = 0

    def _connect(self, timeout: float = 120.0):
        """Find the learner (waiting while it restarts), resend what it lacks, pull params."""
        import ray
        deadline = time.perf_counter() + timeout
        while True:
            try:
                self.learner = ray.get_actor(self.learner_name)
            except ValueError:  # no actor of that name (yet): the learner is restarting
                pass
            else:
                try:
                    return self._sync()
                except ray.exceptions.RayActorError:  # it died (again) meanwhile
                    pass
            if time.perf_counter() > deadline:
                raise TimeoutError(f"no learner {self.learner_name!r} for {timeout:.0f} s")
            time.sleep(0.2)

    def _sync(self):
        import ray
        ack = ray.get(self.learner.ack.remote(self.core.actor_id))
        self.seq, resend = self.outbox.reconnect(ack, self.seq)
        for c in resend:
            self._handle(ray.get(self.learner.push.remote(c)))
        self._pull()

    def _call(self, fn):
        """Run ``fn()`` against the learner, reconnecting (and resending) on its death."""
        import ray
        while True:
            try:
                return fn()
            except ray.exceptions.RayActorError:
                self.reconnects += 1
                self._connect()

    def _handle(self, ack: Ack):
        self.outbox.confirm(ack.durable)
        if tuple(ack.version) > tuple(self.core.version):
            self._pull()

    def _pull(self):
        import ray
        p = ray.get(self.learner.pull.remote(self.core.version))
        if p is not None:
            self.core.set_params(p)
            self.versions_seen.append(tuple(self.core.version))

    def run(self, num_chunks: int | None = None) -> dict:
        import ray
        self._connect()
        while self.core.params is None and self.core.cfg.policy == "planner":
            time.sleep(0.05)
            self._call(self._pull)
        sent = 0
        while not self._stop and (num_chunks is None or sent < num_chunks):
            chunk = self.core.drive(self.seq)
            self.outbox.add(chunk)
            self.seq += 1
            self._call(lambda: self._handle(ray.get(self.learner.push.remote(chunk))))
            sent += 1
        return self.stats()

    def stop(self) -> None:
        self._stop = True

    def stats(self) -> dict:
        return dict(actor_id=self.core.actor_id, steps=self.core.steps, seq=self.seq,
                    versions_seen=list(self.versions_seen), reconnects=self.reconnects,
                    outbox=len(self.outbox))
