"""Kinematic bicycle model of the car, integrated exactly over substeps.

State: ``pose = (x, y, yaw)`` of the rear axle (the car frame of the MJCF; ``qpos`` of the car).
With wheelbase ``L``, speed ``v`` and front steering angle ``delta``::

    x' = v cos(yaw),  y' = v sin(yaw),  yaw' = v tan(delta) / L

For a constant ``v`` and ``delta`` over a substep of length ``h`` the solution is an arc of radius
``L / tan(delta)``: with ``w = v tan(delta) / L`` and ``a = w h`` the rear axle moves along the chord
``v h sinc(a / 2)`` in the direction ``yaw + a / 2``. This is exact (no integration error), and
reduces to a straight line at ``delta = 0``.
"""
from __future__ import annotations

import jax.numpy as jnp


def arc(pose, speed, delta, wheelbase: float, h):
    """Pose after driving ``h`` seconds at ``speed`` with steering ``delta`` (radians). pose f32[..., 3]."""
    a = speed * jnp.tan(delta) / wheelbase * h  # heading change
    chord = speed * h * jnp.sinc(a / (2 * jnp.pi))  # jnp.sinc(x) = sin(pi x) / (pi x)
    mid = pose[..., 2] + a / 2
    return jnp.stack([pose[..., 0] + chord * jnp.cos(mid), pose[..., 1] + chord * jnp.sin(mid),
                      pose[..., 2] + a], -1)


def substep_poses(pose, speed, delta, wheelbase: float, h: float, n: int):
    """The poses after 1..n substeps of length h, f32[n, 3] (all computed at once, no scan)."""
    k = jnp.arange(1, n + 1, dtype=pose.dtype)
    return arc(pose[None, :], speed, delta, wheelbase, k * h)


def wrap_angle(a):
    """Angle to [-pi, pi)."""
    return (a + jnp.pi) % (2 * jnp.pi) - jnp.pi
