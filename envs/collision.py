"""Crash detection: does the chassis touch the world at a pose?

``"mjx"`` backend: the pose is written into the MJX state (``qpos``), ``mjx.kinematics`` places the
chassis, ``mjx.collision`` runs MuJoCo's narrow phase for every chassis-world geom pair the model
allows (contype/conaffinity; the floor is excluded), and a crash is any contact with negative
distance (penetration) -- the same rule MuJoCo C uses to create a contact with zero margin.
The static geoms' poses were computed once: kinematics only moves the car. Known gap: MJX's
capsule-box test clips the capsule against the box's faces only, so it misses some contacts where a
capsule (e.g. a 0.35 m column of the held-out floor) meets the chassis at a vertical edge; MuJoCo C
and the analytic backend (the default) find them (tests/test_env_collision.py).

``"analytic"`` backend: the same question answered by exact overlap tests specialised at
construction time to the world's static geoms (read from the compiled MJCF): separating-axis test
(15 axes) for chassis-box against each box, segment-to-box distance (convex in the segment
parameter, minimised by a fixed-length golden-section search) against each capsule, the lowest
chassis corner against each collidable plane. A crash is a strictly positive overlap, i.e. MuJoCo's
negative contact distance. Both backends are checked against MuJoCo C contacts in
tests/test_env_collision.py.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs.world import World


class MjxCollider:
    """pose f32[3] -> bool[]: the chassis penetrates some world geom."""

    def __init__(self, world: World):
        m = world.model
        self.mx = mjx.put_model(m)
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        self.d0 = mjx.put_data(m, d)
        # The car's only geom is the chassis (world.py checks it) and world geoms never collide with
        # each other (one weld body), so every contact slot MJX fills is a chassis-world pair.
        if not world.colliders:
            raise ValueError("the chassis has no collision pairs with the world")

    def __call__(self, pose):
        d = self.d0.replace(qpos=pose.astype(self.d0.qpos.dtype))
        d = mjx.collision(self.mx, mjx.kinematics(self.mx, d))
        return jnp.any(d._impl.contact.dist < 0)


_PLANE, _BOX, _CAPSULE = (int(mujoco.mjtGeom.mjGEOM_PLANE), int(mujoco.mjtGeom.mjGEOM_BOX),
                          int(mujoco.mjtGeom.mjGEOM_CAPSULE))
_GOLDEN_ITERS = 32  # interval shrinks to 0.618**32 ~ 2e-7 of the capsule's length


class AnalyticCollider:
    """pose f32[3] -> bool[]: exact overlap tests of the chassis box with the static geoms.

    The geoms of each type are stacked into constant arrays, so each test is a handful of
    array operations over geoms (small graphs, quick to compile).
    """

    def __init__(self, world: World):
        self.world = world
        geoms = world.colliders
        if not geoms:
            raise ValueError("the chassis has no collision pairs with the world")
        for g in geoms:
            if g.type not in (_PLANE, _BOX, _CAPSULE):
                raise ValueError(f"analytic collider: unsupported geom type {g.type} ({g.name})")
        pick = lambda t: [g for g in geoms if g.type == t]
        f32 = lambda x: np.asarray(x, np.float32)
        boxes, caps, planes = pick(_BOX), pick(_CAPSULE), pick(_PLANE)
        self.box = [f32([g.pos for g in boxes]), f32([g.mat for g in boxes]), f32([g.size for g in boxes])]
        self.cap = [f32([g.pos - g.size[1] * g.mat[:, 2] for g in caps]),
                    f32([g.pos + g.size[1] * g.mat[:, 2] for g in caps]), f32([g.size[0] for g in caps])]
        self.plane = [f32([g.pos for g in planes]), f32([g.mat[:, 2] for g in planes])]

    def __call__(self, pose):
        # The chassis turns about z only (the car's joints), so its frame is (c, s) and every product
        # with it is written out elementwise over geoms: no tiny matmuls, one fused kernel.
        c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
        px, py, pz = self.world.chassis_pos
        a = (pose[0] + c * px - s * py, pose[1] + s * px + c * py, pz)
        ea = tuple(float(e) for e in self.world.chassis_size)
        to_car = lambda v: (c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2])  # A^T v
        hit = jnp.array(False)
        if len(self.box[0]):
            hit |= jnp.any(self._box_box(a, to_car, ea, *self.box))
        if len(self.cap[0]):
            hit |= jnp.any(self._box_capsule(a, to_car, ea, *self.cap))
        if len(self.plane[0]):
            hit |= jnp.any(self._box_plane(a, to_car, ea, *self.plane))
        return hit

    @staticmethod
    def _box_box(a, to_car, ea, pos, mat, eb):
        """Separating-axis test (Gottschalk et al. / Ericson 4.4.1): overlap iff no axis separates.

        pos f32[G, 3], mat f32[G, 3, 3] (columns = box axes), eb f32[G, 3] half sizes -> bool[G]."""
        cols = [to_car([mat[:, k, j] for k in range(3)]) for j in range(3)]  # box axis j in the car frame
        R = [[cols[j][i] for j in range(3)] for i in range(3)]  # R[i][j] f[G]
        t = to_car([pos[:, k] - a[k] for k in range(3)])  # box centre in the car frame
        absr = [[jnp.abs(R[i][j]) + 1e-6 for j in range(3)] for i in range(3)]  # parallel edges -> ~0 axes
        eb = [eb[:, j] for j in range(3)]
        sep = []
        for i in range(3):  # the chassis' face normals
            sep.append(jnp.abs(t[i]) >= ea[i] + sum(absr[i][j] * eb[j] for j in range(3)))
        for j in range(3):  # the box's face normals
            sep.append(jnp.abs(sum(t[i] * R[i][j] for i in range(3))) >= sum(ea[i] * absr[i][j] for i in range(3)) + eb[j])
        for i in range(3):  # edge-edge axes A_i x B_j
            i1, i2 = (i + 1) % 3, (i + 2) % 3
            for j in range(3):
                j1, j2 = (j + 1) % 3, (j + 2) % 3
                ra = ea[i1] * absr[i2][j] + ea[i2] * absr[i1][j]
                rb = eb[j1] * absr[i][j2] + eb[j2] * absr[i][j1]
                sep.append(jnp.abs(t[i2] * R[i1][j] - t[i1] * R[i2][j]) >= ra + rb)
        return ~functools.reduce(jnp.logical_or, sep)

    @staticmethod
    def _box_capsule(a, to_car, ea, p0, p1, r):
        """Capsule (segment p0-p1, radius r) penetrates the box iff the segment-box distance < r."""
        q0 = to_car([p0[:, k] - a[k] for k in range(3)])  # segment ends in the car frame, f[G] each
        q1 = to_car([p1[:, k] - a[k] for k in range(3)])

        def dist2(t):  # t f[G] -> squared distance of the segment point to the box
            q = [jnp.maximum(jnp.abs(q0[k] + t * (q1[k] - q0[k])) - ea[k], 0.0) for k in range(3)]
            return q[0] * q[0] + q[1] * q[1] + q[2] * q[2]

        phi = (np.sqrt(5.0) - 1) / 2

        def shrink(bracket, _):  # dist2 is convex in t: keep the bracket holding the minimum
            lo, hi = bracket
            m1, m2 = hi - phi * (hi - lo), lo + phi * (hi - lo)
            left = dist2(m1) <= dist2(m2)
            return (jnp.where(left, lo, m1), jnp.where(left, m2, hi)), None

        # Traced once, unrolled when lowered: the same straight-line program as a Python loop
        # (no device loop), for a 32nd of the tracing (most of an env step's, every process).
        bracket = (jnp.zeros(r.shape, q0[0].dtype), jnp.ones(r.shape, q0[0].dtype))
        (lo, hi), _ = jax.lax.scan(shrink, bracket, None, length=_GOLDEN_ITERS, unroll=True)
        d2 = jnp.minimum(jnp.minimum(dist2(jnp.zeros_like(lo)), dist2(jnp.ones_like(lo))), dist2((lo + hi) / 2))
        return d2 < r * r

    @staticmethod
    def _box_plane(a, to_car, ea, pos, normal):
        """Some chassis corner below the (infinite, as in MuJoCo's collision) plane."""
        n = to_car([normal[:, k] for k in range(3)])
        height = sum(normal[:, k] * (a[k] - pos[:, k]) for k in range(3))
        return height - sum(jnp.abs(n[k]) * ea[k] for k in range(3)) < 0


COLLIDERS = {"mjx": MjxCollider, "analytic": AnalyticCollider}
