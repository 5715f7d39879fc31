"""Every named variant (and CEM) builds a Trainer whose Alg. 1 step traces with fixed shapes."""
import dataclasses

import jax
import numpy as np
import pytest

from gcgjax import planner, presets, variants
from gcgjax.driver import Runner
from gcgjax.loop import Trainer, car_keys, seed_keys

CASES = [(v, "random_shooting") for v in variants.VARIANTS] + [("collision_nobootstrap", "cem")]


@pytest.mark.parametrize("variant,planner", CASES)
def test_step_traces_and_keeps_the_carry_shape(variant, planner):
    cfg = presets.tiny(variants.get(variant))
    cfg = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, kind=planner),
                              train=dataclasses.replace(cfg.train, env="empty_hallway"))
    tr = Trainer(cfg)
    carry = jax.eval_shape(tr.init, seed_keys([0])[0])
    after, log = jax.eval_shape(tr.step, carry)  # traces everything; compiles nothing
    assert jax.tree.structure(after) == jax.tree.structure(carry)
    assert all(a.shape == b.shape and a.dtype == b.dtype
               for a, b in zip(jax.tree.leaves(after), jax.tree.leaves(carry)))
    cars = ("reward", "crash", "done", "ep_steps", "ep_distance")  # one entry per training car
    assert all(x.shape == ((1,) if name in cars else ()) for name, x in log._asdict().items())


def test_eval_car_keeps_its_episode_params_and_plans_with_them():
    """The eval car drives with the params of its episode's start (refreshed when it ends), the
    training car with the current ones; both planned in one call."""

    cfg = presets.tiny(variants.get("collision_nobootstrap"))
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, env="empty_hallway",
                                                             learning_starts=0))
    tr = Trainer(cfg)
    step = jax.jit(tr.step)
    c = jax.jit(tr.init)(seed_keys([0])[0])
    same = lambda a, b: all(np.array_equal(x, y) for x, y in  # noqa: E731
                            zip(jax.tree.leaves(a), jax.tree.leaves(b)))
    assert same(c.eval_params, c.train.params)
    held = refreshed = 0
    for _ in range(25):  # updates from step 17 on; the untrained eval car ends episodes often
        prev = c.eval_params
        c, log = step(c)
        if bool(log.eval_done):                 # its episode ended: the next starts with params now
            assert same(c.eval_params, c.train.params)
            refreshed += bool(log.updated)
        else:                                   # mid-episode: fixed, whatever the learner did
            assert same(c.eval_params, prev)
            held += bool(log.updated) and not same(c.train.params, prev)
    assert held > 0 and refreshed > 0
    assert float(log.mask_frac) > 0 and np.isfinite(float(log.pred_mean))
    # one planning call, two parameter sets: the eval car's action is its own params' plan
    c = c._replace(eval_params=jax.tree.map(lambda x: 0.9 * x, c.train.params))
    key = jax.random.key(3)
    _, eval_action, _ = jax.jit(tr.act)(c, key)
    k_car = jax.random.split(jax.random.split(key, 3)[0], 2)
    want = planner.plan(cfg, tr.graph, c.eval_params, c.eval_car.obs[None], k_car[1], c.plan[1:2])
    np.testing.assert_allclose(eval_action, want.action[0], rtol=1e-6)
    cur = planner.plan(cfg, tr.graph, c.train.params, c.eval_car.obs[None], k_car[1], c.plan[1:2])
    assert not np.allclose(cur.value, want.value)    # the current params would score differently


def _cars_cfg(n, **train):
    cfg = presets.tiny(variants.get("collision_nobootstrap"))
    train = {"learning_starts": 10, **train}
    return dataclasses.replace(cfg, train=dataclasses.replace(
        cfg.train, env="empty_hallway", cars=n, random_steps=20, replay_capacity=400, **train))


def test_one_car_draws_the_numbers_of_the_single_car_loop():
    """cars=1 is the paper's loop: car 0 takes the seed's own car key, the plans are the one
    vmapped call over (training car, eval car), one transition is stored a step. A plain
    re-derivation of the first steps (independent of the Trainer's car code) must agree."""
    cfg = _cars_cfg(1)
    tr = Trainer(cfg)
    key = seed_keys([5])[0]
    c = jax.jit(tr.init)(key)
    _, k_car, _, _ = jax.random.split(key, 4)
    single = tr.env.reset(k_car)
    np.testing.assert_array_equal(np.asarray(c.car.pose[0]), np.asarray(single.pose))
    np.testing.assert_array_equal(np.asarray(car_keys(k_car, 1)[0]), np.asarray(k_car))
    step = jax.jit(tr.step)
    for _ in range(30):  # through learning_starts and random_steps
        before = c
        c, log = step(c)
        assert int(c.replay.count) == int(before.replay.count) + 1
    # the training car's next action by hand: the planner on its own, then exploration
    _, k_act, _ = jax.random.split(c.key, 3)
    k_plan, k_explore, _ = jax.random.split(k_act, 3)
    k_train = jax.random.split(k_plan, 2)[0]
    p = planner.plan(cfg, tr.graph, c.train.params, c.car.obs, k_train, c.plan[:1])
    want = planner.explore(cfg, p.action, c.step, k_explore)
    got, _, _ = jax.jit(tr.act)(c, k_act)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-6)


def test_four_cars_store_four_transitions_a_step_from_four_poses():
    tr = Trainer(_cars_cfg(4))
    c = jax.jit(tr.init)(seed_keys([0])[0])
    assert c.car.pose.shape == (4, 3) and c.plan.shape == (5, tr.cfg.horizon, 1)
    step = jax.jit(tr.step)
    poses = []
    for _ in range(25):
        c, log = step(c)
        poses.append(np.asarray(c.car.pose))
        assert log.reward.shape == (4,)
    assert int(c.replay.count) == 4 * 25
    # four different cars: their poses differ, and a sampled window reads one car's own steps
    assert len({tuple(np.round(p, 4)) for p in poses[-1]}) == 4
    b = tr.replay.gather(c.replay, jax.numpy.array([1, 6]), 1)  # car 1 from step 0, car 2 from 1
    acts = np.asarray(c.replay.actions)
    np.testing.assert_array_equal(np.asarray(b.actions[0, :, 0]), acts[1:1 + 4 * 16:4, 0])
    np.testing.assert_array_equal(np.asarray(b.actions[1, :, 0]), acts[6:6 + 4 * 16:4, 0])
    assert bool(log.updated)  # learning ran on the shared replay


def test_the_transitions_clock_ends_the_random_phase_cars_times_sooner():
    """random_steps=20 with 4 cars: at env step 5 (20 transitions stored) the steps clock still
    acts uniformly at random, the transitions clock already plans (and explores)."""
    for clock, random_phase in (("steps", True), ("transitions", False)):
        tr = Trainer(_cars_cfg(4, schedule_clock=clock))
        assert tr.clock(5) == (5 if clock == "steps" else 20)
        if clock == "transitions":  # 8,192 cars x 8e5 steps: past int32, not wrapped negative
            big = Trainer(_cars_cfg(8192, schedule_clock=clock))
            assert float(big.clock(800_000)) > 6e9
            assert big.clock(800_000, np) == np.asarray(big.clock(800_000))  # the logs' host twin
        c = jax.jit(tr.init)(seed_keys([0])[0])._replace(step=jax.numpy.int32(5))
        key = jax.random.PRNGKey(3)
        got, _, _ = jax.jit(tr.act)(c, key)
        uniform = jax.random.uniform(jax.random.split(key, 3)[2], got.shape, minval=-1.0, maxval=1.0)
        assert np.allclose(np.asarray(got), np.asarray(uniform)) == random_phase, clock


def test_eval_every_drives_the_eval_car_one_step_in_m_and_changes_nothing_else():
    """eval_every=3: the eval car drives on env steps 0, 3, 6, ... only, whatever the chunks
    (3 × 8 steps, whose bounds fall off the turns, equal one chunk of 24; one compile for the
    three), and ends no episode between its turns; the training
    cars, replay and learner get the numbers of eval_every=1 (same keys and planning for them)."""

    def run(every, chunks):
        cfg = _cars_cfg(1, eval_every=every)
        runner = Runner(cfg, [0, 1])
        c, logs = runner.init(), []
        for n in chunks:
            c, log = runner.chunk(c, n)
            logs.append(jax.device_get(log))
        return c, jax.tree.map(lambda *x: np.concatenate(x, axis=1), *logs), runner

    every1, _, _ = run(1, [24])
    once, log, runner = run(3, [24])
    split, _, _ = run(3, [8, 8, 8])
    for a, b in zip(jax.tree.leaves(once), jax.tree.leaves(split)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert np.asarray(once.eval_car.t).tolist() == [8, 8] and int(every1.eval_car.t[0]) == 24
    off = np.arange(24) % 3 != 0
    assert not log.eval_done[:, off].any()
    np.testing.assert_allclose(np.asarray(once.car.pose), np.asarray(every1.car.pose), atol=1e-5)
    np.testing.assert_allclose(np.asarray(once.replay.actions), np.asarray(every1.replay.actions),
                               atol=1e-5)
    for a, b in zip(jax.tree.leaves(once.train.params), jax.tree.leaves(every1.train.params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-5)
    assert bool(log.updated[0, -1])
    # The turn is read from lane 0's step, unbatched: the program branches (the eval car's plan
    # is skipped on its off steps) rather than running both branches and selecting.
    spec = runner._spec(runner.init())
    lanes_text = jax.jit(lambda c: runner.trainer.run_lanes(c, 3)).lower(spec).as_text()
    batched = jax.jit(jax.vmap(lambda c: runner.trainer.run_chunk(c, 3))).lower(spec).as_text()
    assert "stablehlo.case" in lanes_text and "stablehlo.case" not in batched


def test_eval_plan_apart_or_on_a_stream_gives_the_numbers_of_the_batched_call():
    """train.eval_plan is a speed knob: the eval car planned in its own call ("apart"), or in its
    own call on GPU stream 1 ("stream"), drives, stores and learns as the one vmapped call over
    both cars does (24 steps, updates from step 10, eval episodes ending); the stream form's
    program carries the stream annotation (on a GPU, an async call on stream 1)."""

    def run(how):
        runner = Runner(_cars_cfg(1, eval_plan=how), [0, 1])
        c, log = runner.chunk(runner.init(), 24)
        return c, jax.device_get(log), runner

    want, want_log, _ = run("batched")
    assert bool(want_log.updated[0, -1]) and want_log.eval_done.any()
    for how in ("apart", "stream"):
        got, got_log, runner = run(how)
        np.testing.assert_array_equal(np.asarray(got_log.eval_done), np.asarray(want_log.eval_done))
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_allclose(np.asarray(a, np.float64), np.asarray(b, np.float64),
                                       rtol=1e-5, atol=1e-5)
    text = jax.jit(lambda c: runner.trainer.run_lanes(c, 1)).lower(runner._spec(
        runner.init())).as_text()
    assert '_xla_stream_annotation = "1"' in text


def test_learning_before_the_store_samples_the_replay_the_step_found():
    """train.learn_replay="before_store": a step's updates sample the replay as the step found
    it, so the first update comes one step later than with Alg. 1's order (the replay must hold a
    whole window first), and a step's new train state is that of updates on its old replay."""

    def first_update(how):
        runner = Runner(_cars_cfg(1, learning_starts=0, learn_replay=how), [0])
        _, log = runner.chunk(runner.init(), 24)
        updated = np.asarray(jax.device_get(log).updated[0])
        assert updated.any() and updated[np.argmax(updated):].all()
        return int(np.argmax(updated))

    after, before = first_update("after_store"), first_update("before_store")
    assert 0 < after and before == after + 1
    tr = Trainer(_cars_cfg(1, learning_starts=0, learn_replay="before_store"))
    c = jax.jit(tr.init)(seed_keys([0])[0])
    step = jax.jit(tr.step)  # one wrapper: a bound method jitted afresh is traced afresh
    for _ in range(before + 2):
        c, _ = step(c)
    new, _ = step(c)
    k_learn = jax.random.split(c.key, 3)[2]
    want, updated, _ = jax.jit(tr.learn)(c, c.replay, k_learn)
    assert bool(updated)
    for a, b in zip(jax.tree.leaves(new.train), jax.tree.leaves(want)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_lanes_scan_the_vmapped_step_with_the_numbers_of_vmapped_chunks():
    """``run_lanes`` (a scan of the vmapped step, for quicker tracing) computes what vmapping
    ``run_chunk`` (each seed's own scan) does: the same carries and logs over 24 steps of 2 seeds,
    updates from step 10 included."""
    tr = Trainer(_cars_cfg(1), 2)
    carry = jax.jit(jax.vmap(tr.init))(seed_keys([0, 1]))
    got = jax.jit(lambda c: tr.run_lanes(c, 24))(carry)
    want = jax.jit(jax.vmap(lambda c: tr.run_chunk(c, 24, start=c.step)))(carry)
    assert bool(got[1].updated[0, -1])
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        assert a.shape == b.shape
        np.testing.assert_allclose(np.asarray(a, np.float64), np.asarray(b, np.float64),
                                   rtol=1e-6, atol=1e-6)
