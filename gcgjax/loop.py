"""Alg. 1 of the paper as one scanned step: plan -> act -> store -> learn, vmapped over seeds.

``Trainer(cfg)`` holds the static parts (config, worlds, graph, replay sizes); its methods are pure
functions of ``Carry`` (one seed's whole state). ``run_chunk`` scans ``Trainer.step`` over a chunk
of env steps and ``run_lanes`` computes that for all seeds at once (a scan of the vmapped step); the
Python driver (``gcgjax.driver``) logs and checkpoints between chunks.

An eval car drives alongside the training car in the reset-mode world with no exploration: one
eval step per training step (or per ``train.eval_every`` steps), so evaluation never stalls
learning. As in the reference (which ran whole eval episodes with the params of the moment they
began), the eval car's params are fixed for its whole episode: ``Carry.eval_params`` is the copy
taken when its episode started, refreshed by a select when it ends (``docs/design.md``,
"Evaluation").
"""
from __future__ import annotations

import copy
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.experimental import compute_on

import envs
from gcgjax import compile_options, lanes, learner, planner
from gcgjax.config import Config
from gcgjax.graph import Graph
from gcgjax.replay import Replay, ReplayState


class Carry(NamedTuple):
    """Everything one seed needs to continue: what a checkpoint holds."""

    train: learner.TrainState
    eval_params: dict  # the params driving the eval car, fixed since its episode began
    car: object  # envs EnvState, leading axis [N]: the training cars (lifelong or reset world)
    eval_car: object  # envs EnvState: the evaluation car (reset world)
    plan: jax.Array  # f32[N + 1, H, A]: last plans of the N cars and the eval car (CEM warm start)
    replay: ReplayState
    key: jax.Array  # this seed's own key stream
    step: jax.Array  # i32[]: env steps taken


class StepLog(NamedTuple):
    """What one env step reports (a chunk stacks them): the training cars' fields are [N], the
    rest scalars."""

    reward: jax.Array
    crash: jax.Array
    done: jax.Array
    ep_steps: jax.Array
    ep_distance: jax.Array
    eval_done: jax.Array
    eval_ep_steps: jax.Array
    eval_ep_distance: jax.Array
    updated: jax.Array  # bool: gradient steps ran at this env step
    loss: jax.Array  # mean over this step's updates (0 when none ran)
    grad_norm: jax.Array
    pred_mean: jax.Array  # mean prediction (collision quantity or Q_h) on the trained entries
    label_mean: jax.Array  # mean label on the same entries
    mask_frac: jax.Array  # fraction of (window, step) entries in the loss


_LEARN_METRICS = ("loss", "grad_norm", "pred_mean", "label_mean", "mask_frac")
"""``learner.update`` metrics a step logs (means over its updates; 0 when none ran)."""


def _pack(leaves) -> tuple[jax.Array, jax.Array]:
    """A step's log leaves as one f32 and one i32 vector (bools as 0/1): the chunk's scan then
    writes two stacked buffers a step, not one per field (each write is a kernel on a GPU)."""
    floats = [x.reshape(-1) for x in leaves if jnp.issubdtype(x.dtype, jnp.floating)]
    ints = [x.reshape(-1).astype(jnp.int32) for x in leaves
            if not jnp.issubdtype(x.dtype, jnp.floating)]
    return (jnp.concatenate(floats).astype(jnp.float32) if floats else jnp.zeros((0,)),
            jnp.concatenate(ints) if ints else jnp.zeros((0,), jnp.int32))


def _unpack(packed, like) -> list[jax.Array]:
    """``_pack``'s vectors stacked over T steps ([T, n] each) back to the leaves, [T, *shape]."""
    out, at = [], {True: 0, False: 0}
    for x in like:
        f = bool(jnp.issubdtype(x.dtype, jnp.floating))
        buf, i = packed[0 if f else 1], at[f]
        out.append(buf[:, i:i + x.size].reshape(buf.shape[:1] + x.shape).astype(x.dtype))
        at[f] = i + x.size
    return out


def car_keys(key: jax.Array, n: int) -> jax.Array:
    """One key per training car: car 0 takes ``key`` itself, so a one-car run draws exactly the
    numbers it always did; car i > 0 takes fold_in(key, i)."""
    return jnp.stack([key] + [jax.random.fold_in(key, i) for i in range(1, n)])


def _env_kwargs(cfg: Config) -> dict:
    return dict(reward=cfg.output)  # collision: 0 / -1 on crash; value: speed / 0 on crash


def _inlined(fn):
    """fn traced with the jitted functions it calls inlined (no nested calls): XLA's GPU compile
    rejects a call nested in a stream-annotated one ("No ExecutionStreamId found", jaxlib
    0.10.2)."""
    def inline(*args):
        with jax.disable_jit():
            return fn(*args)
    return inline


def _on_stream(fn, stream: str):
    """fn as one call on a GPU stream (``stream``: "gpu_stream:N"), through jax's function form of
    the annotation: ``compute_on2`` up to jax 0.10, ``compute_on`` itself from 0.11 (where the
    context-manager form is gone)."""
    wrap = getattr(compute_on, "compute_on2", compute_on.compute_on)
    return wrap(fn, compute_type=stream, out_memory_spaces=jax.memory.Space.Device)


class Trainer:
    """Static parts of a run. cfg: a validated ``Config``; lanes: the lanes (seeds) a device of
    the program it traces, for the "auto" choices that depend on them (``model.planner_kernel``;
    None: not known). ``self.cfg`` has them resolved."""

    def __init__(self, cfg: Config, lanes: int | None = None):
        cfg = compile_options.with_lanes(cfg, lanes)
        self.cfg = cfg
        t = cfg.train
        self.env = envs.make(t.env, mode=t.env_mode, **_env_kwargs(cfg))
        self.eval_env = envs.make(t.env, mode="reset", **_env_kwargs(cfg))
        if tuple(self.env.obs_shape) != tuple(cfg.model.obs_shape):
            raise ValueError(f"config field `model.obs_shape`: {cfg.model.obs_shape} does not match "
                             f"the world's observation {self.env.obs_shape}")
        self.graph = Graph(cfg)
        h, w, f = cfg.model.obs_shape
        self.replay = Replay(
            capacity=t.replay_capacity,
            frame_shape=(h, w), action_dim=cfg.model.action_dim, frame_stack=f,
            horizon=cfg.horizon, label_horizon=cfg.label_steps, cars=t.cars)
        self.cars = t.cars
        self.learns = cfg.policy == "planner"  # the `random` baseline has no learner

    def init(self, key: jax.Array) -> Carry:
        """A fresh seed from its own key."""
        k_params, k_car, k_eval, key = jax.random.split(key, 4)
        cfg = self.cfg
        train = learner.init(cfg, k_params)
        return Carry(
            train=train,
            eval_params=train.params,
            car=jax.vmap(self.env.reset)(car_keys(k_car, self.cars)),
            eval_car=self.eval_env.reset(k_eval),
            plan=jnp.zeros((self.cars + 1, cfg.horizon, cfg.model.action_dim), jnp.float32),
            replay=self.replay.init(),
            key=key,
            step=jnp.zeros((), jnp.int32),
        )

    def clock(self, step, xp=jnp):
        """What the schedules read at env step ``step`` (int or i32[]): the step, or the
        transitions stored before it (``train.schedule_clock``; f32, as thousands of cars times
        the paper's 8e5 steps overflow int32). ``xp=np``: on the host."""
        if self.cfg.train.schedule_clock == "transitions":
            return xp.asarray(step, xp.float32) * xp.float32(self.cars)
        return step

    def eval_turn(self, now) -> jax.Array | None:
        """Whether the eval car drives at env step ``now`` (bool[]); None when it drives every
        step (``train.eval_every`` 1: no branch in the program)."""
        m = self.cfg.train.eval_every
        return None if m == 1 else jnp.asarray(now) % m == 0

    def act(self, c: Carry, key: jax.Array,
            eval_on: jax.Array | None = None) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Actions f32[N, A] of the training cars (explored), f32[A] of the eval car (greedy), and
        the plans f32[N + 1, H, A]. ``eval_on`` (``eval_turn``) False: the eval car is not planned
        for; its action is then meaningless and its last plan kept."""
        cfg, n = self.cfg, self.cars
        k_plan, k_explore, k_random = jax.random.split(key, 3)
        if cfg.policy == "random":
            p = planner.random_plan(cfg, n + 1, k_plan)
            return p.action[:n], p.action[n], p.sequence
        cars, ev = self._plan(c, k_plan, eval_on)
        clock = self.clock(c.step)
        explored = planner.explore(cfg, cars.action, clock, k_explore)
        uniform = jax.random.uniform(k_random, explored.shape, minval=-1.0, maxval=1.0)
        action = jnp.where(clock < cfg.train.random_steps, uniform, explored)
        return action, ev.action[0], jnp.concatenate([cars.sequence, ev.sequence])

    def _plan(self, c: Carry, key: jax.Array,
              eval_on: jax.Array | None) -> tuple[planner.PlanResult, planner.PlanResult]:
        """Plans of the training cars (current params; batch N) and of the eval car (its
        episode's params; batch 1), or, where ``eval_on`` is False, the eval car's last plan."""
        cfg, n = self.cfg, self.cars
        keys = jax.random.split(key, 2)
        plan = lambda pr, o, k, prev: planner.plan(cfg, self.graph, pr, o, k, prev)
        cars = lambda: plan(c.train.params, c.car.obs, keys[0], c.plan[:n])  # noqa: E731

        def both():
            if n == 1 and cfg.train.eval_plan == "batched":  # one call vmapped over the two
                params = jax.tree.map(lambda a, b: jnp.stack([a, b]), c.train.params,
                                      c.eval_params)
                obs = jnp.stack([c.car.obs, c.eval_car.obs[None]])      # [2, 1, h, w, F]
                p = jax.vmap(plan)(params, obs, keys, c.plan[:, None])
                return jax.tree.map(lambda x: x[0], p), jax.tree.map(lambda x: x[1], p)
            ev_args = (c.eval_params, c.eval_car.obs[None], keys[1], c.plan[n:])
            if cfg.train.eval_plan == "stream":  # the annotation is ignored off a GPU
                ev = _on_stream(_inlined(plan), "gpu_stream:1")(*ev_args)  # a call of its own
            else:
                ev = plan(*ev_args)
            return cars(), ev

        def cars_only():  # the training cars' key and numbers are those of both()
            return cars(), planner.PlanResult(c.plan[n:, 0], c.plan[n:], jnp.zeros((1,)))

        # A real branch only where eval_on is unbatched (``run_lanes``); under a batched one
        # vmap runs both and selects, which is still correct.
        return both() if eval_on is None else jax.lax.cond(eval_on, both, cars_only)

    def learn(self, c: Carry, replay: ReplayState, key: jax.Array):
        """``updates_per_step`` gradient steps on fresh minibatches, gated by the schedule."""
        cfg, t = self.cfg, self.cfg.train
        gate = (self.clock(c.step) >= t.learning_starts) & self.replay.can_sample(replay)
        k_sample, k_update = jnp.moveaxis(
            jax.vmap(jax.random.split)(jax.random.split(key, t.updates_per_step)), 1, 0)
        # The replay does not change during this step's updates: all minibatches are gathered in
        # one go (same windows as sampling them one by one), leaving the scan only the updates.
        batches = jax.vmap(lambda k: self.replay.sample(replay, k, t.batch_size, cfg.obs_steps,
                                                        cfg.prioritized))(k_sample)

        def one(train, xs):
            new, m = learner.update(cfg, train, *xs)
            return new, {k: m[k] for k in _LEARN_METRICS}

        # Unrolled: a few updates, so no device loop (and no per-iteration sync) around them.
        new, ms = jax.lax.scan(one, c.train, (batches, k_update), unroll=True)
        # Select, not lax.cond: under the seed vmap a cond would run both branches anyway. The
        # gate is fixed within a step, so one select after all updates is the same as one each.
        train = jax.tree.map(lambda a, b: jnp.where(gate, a, b), new, c.train)
        train = learner.follow_target(cfg, train, (c.step + 1) % t.target_update_every == 0)
        return train, gate, {k: jnp.where(gate, v.mean(), 0.0) for k, v in ms.items()}

    def step(self, c: Carry, now=None) -> tuple[Carry, StepLog]:
        """One step of Alg. 1 for one seed (all its training cars). ``now``: this env step as
        every lane has it (``run_lanes``, unbatched), for the eval car's turn; default
        ``c.step``."""
        key, k_act, k_learn = jax.random.split(c.key, 3)
        eval_on = self.eval_turn(c.step if now is None else now)
        # Named scopes label each kernel's part of the step in a profile (experiments.profile_step).
        with jax.named_scope("plan"):
            action, eval_action, plans = self.act(c, k_act, eval_on)
        with jax.named_scope("env"):
            car = jax.vmap(self.env.step)(c.car, action)
            drive = lambda: self.eval_env.step(c.eval_car, eval_action)
            eval_car = drive() if eval_on is None else jax.lax.cond(eval_on, drive,
                                                                    lambda: c.eval_car)
        with jax.named_scope("replay"):
            replay = self.replay.add_cars(c.replay, c.car.frame, c.car.first, action, car.reward,
                                          car.crash, car.done)
        train, updated = c.train, jnp.zeros((), bool)
        metrics = {k: jnp.zeros((), jnp.float32) for k in _LEARN_METRICS}
        if self.learns:  # static: the `random` baseline has no update graph at all
            with jax.named_scope("learn"):
                if self.cfg.train.learn_replay == "after_store":
                    train, updated, metrics = self.learn(c, replay, k_learn)
                else:
                    # The barrier keeps XLA from merging the updates' products with the plan's
                    # that share their weights (one GEMM over both): that would make the
                    # updates wait for the plan again. It computes nothing.
                    start = c._replace(train=jax.lax.optimization_barrier(c.train))
                    train, updated, metrics = self.learn(start, c.replay, k_learn)
        # The eval car's next episode starts with the params of now; until then they stay fixed.
        ended = jnp.asarray(eval_car.done, bool)
        if eval_on is not None:  # a car standing still ends nothing (its done is last turn's)
            ended = ended & eval_on
        with jax.named_scope("eval_params"):
            eval_params = jax.tree.map(lambda new, old: jnp.where(ended, new, old), train.params,
                                       c.eval_params)
        log = StepLog(car.reward, car.crash, car.done, car.ep_steps, car.ep_distance,
                      ended, eval_car.ep_steps, eval_car.ep_distance, updated, **metrics)
        return Carry(train, eval_params, car, eval_car, plans, replay, key, c.step + 1), log

    def for_lane(self, values) -> "Trainer":
        """This trainer reading the decisions ``values`` ({name: i32[]}, one packed lane's,
        ``gcgjax.lanes``) in place of its config's; itself when ``values`` is None or empty."""
        if not values:
            return self
        t = copy.copy(self)
        t.cfg = lanes.view(self.cfg, values)
        t.graph = Graph(t.cfg)
        return t

    def run_chunk(self, c: Carry, num_steps: int, lane=None,
                  start=None) -> tuple[Carry, StepLog]:
        """``num_steps`` steps of one seed under ``lax.scan``; logs stacked on axis 0. ``lane``:
        the decisions of one packed lane (``for_lane``), None for a plain run. ``start``: the
        chunk's first env step as all lanes have it (``run_lanes``), default ``c.step``."""
        t = self.for_lane(lane)
        first = c.step if start is None else start
        traced = {}  # the step log's leaves and structure as traced (scan traces the body once)

        def body(cc, i):
            cc, log = t.step(cc, first + i)
            traced["leaves"], traced["tree"] = jax.tree.flatten(log)
            return cc, _pack(traced["leaves"])

        c, packed = jax.lax.scan(body, c, jnp.arange(num_steps))
        return c, jax.tree.unflatten(traced["tree"], _unpack(packed, traced["leaves"]))

    def run_lanes(self, c: Carry, num_steps: int, values=None) -> tuple[Carry, StepLog]:
        """``run_chunk`` for every lane (seeds, or packed (run, seed) pairs): ``c`` has a
        leading lane axis, ``values`` is None or the packed lanes' decisions ({name: i32[L]}).
        Lanes run in step (they start together), so lane 0's step tells every lane's: the eval
        car's turn is then unbatched and a real branch, not both branches and a select."""
        start = c.step[0]
        traced = {}  # one lane's step log leaves and structure as traced

        def lane_step(cc, lv, now):
            cc, log = self.for_lane(lv).step(cc, now)
            traced["leaves"], traced["tree"] = jax.tree.flatten(log)
            return cc, _pack(traced["leaves"])

        # The scan over steps of the vmapped step, not the vmap of run_chunk's scan: the same
        # program, but the step is traced once under the vmap, where vmapping a scan traces its
        # body and then batches the body's jaxpr again (half of a chunk's tracing).
        def body(cc, i):
            if not values:
                return jax.vmap(lambda one: lane_step(one, None, start + i))(cc)
            return jax.vmap(lambda one, lv: lane_step(one, lv, start + i))(cc, values)

        c, packed = jax.lax.scan(body, c, jnp.arange(num_steps))
        packed = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), packed)  # [lanes, steps, n]
        leaves = jax.vmap(lambda p: _unpack(p, traced["leaves"]))(packed)
        return c, jax.tree.unflatten(traced["tree"], leaves)


def seed_keys(seeds) -> jax.Array:
    """One independent key per seed value: seed s always gets the same stream, in any run."""
    return jnp.stack([jax.random.key_data(jax.random.key(int(s))) for s in seeds])
