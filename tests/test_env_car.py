"""Bicycle model against the closed-form circle for constant steer."""
import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs import car


def _circle_check(poses, start, steer_rad, L, speed, times):
    x0, y0, yaw0 = start
    R = L / np.tan(steer_rad)  # signed turning radius of the rear axle
    cx, cy = x0 - R * np.sin(yaw0), y0 + R * np.cos(yaw0)
    for p, t in zip(poses, times):
        ang = speed * t / R  # swept heading
        want = (cx + R * np.sin(yaw0 + ang), cy - R * np.cos(yaw0 + ang), yaw0 + ang)
        np.testing.assert_allclose(p[:2], want[:2], atol=1e-4)
        np.testing.assert_allclose(np.angle(np.exp(1j * (p[2] - want[2]))), 0.0, atol=1e-5)


def test_arc_is_circle():
    start = np.array([1.0, -2.0, 0.7])
    for steer in (0.3, -0.52):
        times = np.linspace(0.05, 4.0, 9)
        poses = np.asarray(car.arc(jnp.asarray(start)[None].repeat(9, 0), 2.0, steer, 1.0, jnp.asarray(times)))
        _circle_check(poses, start, steer, 1.0, 2.0, times)
    straight = np.asarray(car.arc(jnp.asarray(start), 2.0, 0.0, 1.0, 0.25))
    np.testing.assert_allclose(straight, start + [0.5 * np.cos(0.7), 0.5 * np.sin(0.7), 0.0], atol=1e-6)


def test_env_steps_follow_circle():
    env = envs.make("empty_hallway")
    assert abs(env.world.wheelbase - 1.0) < 1e-9
    s = env.reset(jax.random.PRNGKey(0))
    start = np.array([20.0, -10.0, np.pi / 2])
    s = s.replace(pose=jnp.asarray(start, jnp.float32))
    step = jax.jit(env.step)
    poses = []
    for _ in range(4):
        s = step(s, jnp.array([0.5]))
        assert not bool(s.crash)
        poses.append(np.asarray(s.pose))
    _circle_check(poses, start, 0.5 * np.radians(30), 1.0, 2.0, 0.25 * np.arange(1, 5))
    assert abs(float(s.ep_distance) - 2.0) < 1e-5 and int(s.ep_steps) == 4
    # actions are clipped to [-1, 1]
    s2 = step(s, jnp.array([7.0])); s3 = step(s, jnp.array([1.0]))
    np.testing.assert_allclose(np.asarray(s2.pose), np.asarray(s3.pose))
