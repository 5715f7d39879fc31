"""Lifelong backup, reset-mode restarts, time limits, frame stacks, counters, rewards, batching."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import car
from env_reference import c_crash


def rollout(env, s, actions):
    """Scan env.step over actions f32[T, 1]; returns the stacked states (leading axis T)."""
    def body(s, a):
        s = env.step(s, a)
        return s, s
    return jax.lax.scan(body, s, actions)[1]


@pytest.fixture(scope="module")
def lifelong():
    env = envs.make("cluttered_hallway", mode="lifelong")
    keys = jax.random.split(jax.random.PRNGKey(3), 8)
    s0 = jax.vmap(env.reset)(keys)
    acts = jax.random.uniform(jax.random.PRNGKey(4), (8, 60, 1), minval=-1, maxval=1)
    traj = jax.jit(jax.vmap(lambda s, a: rollout(env, s, a)))(s0, acts)
    return env, s0, acts, jax.tree.map(np.asarray, traj)


def test_reset_state(lifelong):
    env, s0, _, _ = lifelong
    assert env.obs_shape == (36, 64, 4) and env.action_dim == 1 and env.max_episode_steps == 1000
    assert env.dt == 0.25
    assert s0.obs.shape == (8, 36, 64, 4) and s0.obs.dtype == jnp.uint8 and s0.frame.dtype == jnp.uint8
    assert bool(jnp.all(s0.first)) and not bool(jnp.any(s0.done | s0.crash)) and float(jnp.abs(s0.reward).max()) == 0
    assert bool(jnp.all(s0.obs[..., :-1] == 0)) and bool(jnp.all(s0.obs[..., -1] == s0.frame))
    assert int(s0.frame.astype(jnp.int32).sum()) > 0
    restarts = np.asarray(env.world.restarts, np.float32)
    assert all(np.abs(restarts - p).max(1).min() < 1e-6 for p in np.asarray(s0.pose))


def test_lifelong_backup_is_collision_free(lifelong):
    env, s0, acts, tr = lifelong
    crashes = np.argwhere(tr.crash)
    assert len(crashes) >= 3, "the random policy should crash a few times"
    backups = []
    for b, t in crashes:
        assert not c_crash(env.world, tr.pose[b, t])
        prev = tr.pose[b, t - 1] if t > 0 else np.asarray(s0.pose[b])
        # where the car stopped: the collision-free part of this step's arc
        driven = tr.ep_distance[b, t] - (tr.ep_distance[b, t - 1] if t > 0 and not tr.done[b, t - 1] else 0.0)
        delta = np.clip(acts[b, t, 0], -1, 1) * np.radians(30)
        stop = np.asarray(car.arc(jnp.asarray(prev), 2.0, delta, 1.0, driven / 2.0))
        assert c_crash(env.world, np.asarray(car.arc(jnp.asarray(prev), 2.0, delta, 1.0, driven / 2.0 + 0.05)))
        back = np.linalg.norm(tr.pose[b, t, :2] - stop[:2])
        assert back <= 3.0 + 1e-3
        # reversing: the car ends up behind where it stopped
        heading = np.array([np.cos(stop[2]), np.sin(stop[2])])
        assert (tr.pose[b, t, :2] - stop[:2]) @ heading <= 1e-4
        backups.append(back)
        # the crash step's observation is the first of a new episode, rendered after the backup
        assert tr.first[b, t] and tr.done[b, t] and tr.reward[b, t] == -1.0
        assert np.all(tr.obs[b, t, ..., :-1] == 0)
        np.testing.assert_array_equal(tr.frame[b, t], np.asarray(env.render(jnp.asarray(tr.pose[b, t]))))
        if t + 1 < tr.crash.shape[1]:
            assert tr.ep_steps[b, t + 1] == 1 and not tr.first[b, t + 1]
    assert max(backups) > 2.9  # a free reverse path: the full 3 m (chord of a gentle arc)


def test_backup_stops_before_obstacle_behind():
    env = envs.make("cluttered_hallway", mode="lifelong")
    # heading west between the block face (x = 17.5) and pillar_e0 (x >= 21.25) 0.15 m behind the car
    s = env.reset(jax.random.PRNGKey(0)).replace(pose=jnp.array([20.6, -12.0, np.pi], jnp.float32))
    tr = jax.tree.map(np.asarray, jax.jit(lambda s: rollout(env, s, jnp.zeros((6, 1))))(s))
    t = int(np.argmax(tr.crash))
    assert tr.crash[t]
    x = tr.pose[t, 0]
    assert x + 0.5 <= 21.25 and x > 19.0  # rear end (0.5 m behind the axle) short of the pillar
    assert not c_crash(env.world, tr.pose[t])


def test_frame_stack_and_counters(lifelong):
    _, _, _, tr = lifelong
    B, T = tr.done.shape
    np.testing.assert_array_equal(tr.obs[..., -1], tr.frame)
    for b in range(B):
        for t in range(T):
            if t > 0 and not tr.done[b, t - 1]:
                if not tr.done[b, t]:  # frames shift by one; on a done step the older ones are zeroed
                    np.testing.assert_array_equal(tr.obs[b, t, ..., :-1], tr.obs[b, t - 1, ..., 1:])
                assert tr.ep_steps[b, t] == tr.ep_steps[b, t - 1] + 1
                assert 0 <= tr.ep_distance[b, t] - tr.ep_distance[b, t - 1] <= 0.5 + 1e-5
            assert tr.first[b, t] == tr.done[b, t]
            assert tr.t[b, t] == t + 1
            if not tr.crash[b, t]:
                assert tr.reward[b, t] == 0.0
                if t > 0 and not tr.done[b, t - 1]:
                    assert abs(tr.ep_distance[b, t] - tr.ep_distance[b, t - 1] - 0.5) < 1e-5


def test_time_limit_lifelong_and_value_reward():
    env = envs.make("empty_hallway", mode="lifelong", reward="value", max_episode_steps=5)
    s = env.reset(jax.random.PRNGKey(0)).replace(pose=jnp.array([20.0, -20.0, np.pi / 2], jnp.float32))
    tr = jax.tree.map(np.asarray, jax.jit(lambda s: rollout(env, s, jnp.zeros((7, 1))))(s))
    np.testing.assert_array_equal(tr.done, [0, 0, 0, 0, 1, 0, 0])
    assert not tr.crash.any() and np.all(tr.reward == 2.0)
    np.testing.assert_array_equal(tr.ep_steps, [1, 2, 3, 4, 5, 1, 2])
    np.testing.assert_allclose(tr.ep_distance, [0.5, 1.0, 1.5, 2.0, 2.5, 0.5, 1.0], atol=1e-5)
    np.testing.assert_allclose(tr.pose[:, 1], -20 + 0.5 * np.arange(1, 8), atol=1e-4)  # never moved back
    assert np.all(tr.obs[4, ..., :-1] == 0) and tr.first[4] and not tr.first[5]


def test_value_reward_on_crash():
    env = envs.make("empty_hallway", mode="lifelong", reward="value")
    s = env.reset(jax.random.PRNGKey(0)).replace(pose=jnp.array([20.0, 19.0, np.pi / 2], jnp.float32))
    tr = jax.tree.map(np.asarray, jax.jit(lambda s: rollout(env, s, jnp.zeros((5, 1))))(s))
    t = int(np.argmax(tr.crash))
    assert tr.crash[t] and tr.reward[t] == 0.0 and np.all(tr.reward[:t] == 2.0)


def test_reset_mode_cycles_restarts():
    env = envs.make("cluttered_hallway_reset", max_episode_steps=30)
    R = env.world.restarts.astype(np.float32)
    assert len(R) == 4
    np.testing.assert_allclose(R[:, :2], [[20, -20], [20, 15], [-20, 15], [-20, -20]])
    s = env.reset(jax.random.PRNGKey(0))
    s = s.replace(pose=jnp.asarray(R[0]), restart=jnp.array(0, jnp.int32))
    tr = jax.tree.map(np.asarray, jax.jit(lambda s: rollout(env, s, jnp.zeros((120, 1))))(s))
    ends = np.nonzero(tr.done)[0]
    assert len(ends) >= 4 and tr.crash.any() and (tr.done & ~tr.crash).any()  # crashes and time limits
    for k, t in enumerate(ends):
        want = (k + 1) % 4
        assert tr.restart[t] == want
        np.testing.assert_allclose(tr.pose[t], R[want], atol=1e-6)
        assert tr.first[t] and np.all(tr.obs[t, ..., :-1] == 0)


def test_single_car_equals_batch(lifelong):
    env, s0, acts, tr = lifelong
    one = jax.jit(lambda s, a: rollout(env, s, a))
    for b in (0, 5):
        single = jax.tree.map(np.asarray, one(jax.tree.map(lambda x: x[b], s0), acts[b]))
        for name in ("obs", "pose", "crash", "done", "reward", "ep_steps", "ep_distance", "restart"):
            np.testing.assert_array_equal(getattr(single, name), getattr(tr, name)[b], err_msg=name)


def test_wedged_backup_retraces_its_path_instead_of_sticking():
    # Facing the outer wall across the 5 m corridor, with a 12 m reverse arc: the inner block stops
    # the reverse after ~2 of its 12 substeps, so the car retraces its own (free) path instead.
    env = envs.make("empty_hallway", mode="lifelong", backup_speed=4.0, backup_steer=0.0)
    start = jnp.array([19.0, 0.0, 0.0], jnp.float32)
    s = env.reset(jax.random.PRNGKey(0)).replace(pose=start)
    s = s.replace(trail=jnp.broadcast_to(start, s.trail.shape))
    tr = jax.tree.map(np.asarray, jax.jit(lambda s: rollout(env, s, jnp.zeros((8, 1))))(s))
    hits = np.nonzero(tr.crash)[0]
    assert len(hits) >= 2, "drives into the wall again and again"
    assert hits[0] <= 4
    for t in hits:  # every crash puts the car back at a free pose it drove through
        np.testing.assert_allclose(tr.pose[t], start, atol=1e-5)
        assert not c_crash(env.world, tr.pose[t])
    assert np.diff(hits).min() > 1, "never crashes twice in a row in place"
    # With the default manoeuvre (3 m at 1 m/s) the same crash backs up along the arc, not retraced.
    env1 = envs.make("empty_hallway", mode="lifelong", backup_steer=0.0)
    s1 = env1.reset(jax.random.PRNGKey(0)).replace(pose=start)
    tr1 = jax.tree.map(np.asarray, jax.jit(lambda s: rollout(env1, s, jnp.zeros((8, 1))))(s1))
    t = int(np.argmax(tr1.crash))
    assert tr1.crash[t] and tr1.pose[t, 0] < start[0] - 0.5 and not c_crash(env1.world, tr1.pose[t])
