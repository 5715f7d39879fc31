"""The car's camera: ray directions, two ray casters (MJX and analytic), depth -> gray.

Camera model: a pinhole at the MJCF camera ``front`` (on the car body; MuJoCo convention: x right,
y up, looking along -z), horizontal field of view ``hfov``, square pixels, so the vertical field of
view follows from the image size (120 deg at 64x36 -> 88.5 deg). With supersampling ``ss`` the
camera casts ``(h*ss) x (w*ss)`` rays (the sub-pixel centres of a regular grid) and averages the gray
values of each ``ss x ss`` block: an area-resized render, as the reference resized 160x90 renders.

Depth -> gray: each ray's Euclidean hit distance ``d`` (metres) becomes the intensity
``255 * min(1, depth_scale / d)`` (inverse depth, ``depth_scale`` = 1 m by default): anything
within 1 m is white, 2 m is 128, 10 m is 26, and a ray that hits nothing is 0 (black). The
supersampled gray values are averaged and rounded to uint8.

Casters (both return the hit distance per ray, ``inf`` where nothing is hit, and both are checked
pixel by pixel against MuJoCo C ``mj_ray`` in tests/test_env_camera.py):

- ``"mjx"``: ``mujoco.mjx.ray`` vmapped over rays, against an MJX ``Data`` whose static geom poses
  were computed once (the world is static; the car body is excluded from the rays).
- ``"analytic"``: the same intersection maths specialised to this world at construction time: the
  static geoms (planes, boxes, capsules) are read from the compiled MJCF and unrolled into one
  elementwise expression per ray, boxes whose axes are a permutation of the world axes as slab tests
  against world-frame bounds; the running minimum over geoms never leaves registers when XLA fuses
  it. Much faster than the generic loop over geom types in ``mjx.ray``.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs.world import World

_MINVAL = mujoco.mjMINVAL
_PLANE, _BOX, _CAPSULE = (int(mujoco.mjtGeom.mjGEOM_PLANE), int(mujoco.mjtGeom.mjGEOM_BOX),
                          int(mujoco.mjtGeom.mjGEOM_CAPSULE))


def ray_dirs(world: World, h: int, w: int, hfov_deg: float, ss: int = 1) -> np.ndarray:
    """Unit ray directions in the car frame, f64[h*ss, w*ss, 3], row 0 = top of the image."""
    H, W = h * ss, w * ss
    f = (W / 2) / np.tan(np.radians(hfov_deg) / 2)  # focal length in sub-pixels
    u = (np.arange(W) + 0.5 - W / 2) / f  # right
    v = (H / 2 - np.arange(H) - 0.5) / f  # up
    cam = np.stack(np.broadcast_arrays(u[None, :], v[:, None], -np.ones((H, W))), -1)
    d = cam @ world.cam_mat.T  # camera frame -> car frame
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def camera_rays(world: World, pose, dirs):
    """World-frame ray origin f[3] and directions f[..., 3] for the car at ``pose`` (x, y, yaw)."""
    xp = jnp if isinstance(pose, jax.Array) else np
    c, s = xp.cos(pose[2]), xp.sin(pose[2])
    px, py, pz = world.cam_pos
    origin = xp.stack([pose[0] + c * px - s * py, pose[1] + s * px + c * py, xp.asarray(pz, dtype=pose.dtype)])
    bx, by, bz = dirs[..., 0], dirs[..., 1], dirs[..., 2]
    vec = xp.stack([c * bx - s * by, s * bx + c * by, xp.broadcast_to(bz, bx.shape)], -1)
    return origin, vec


def depth_to_gray(depth, depth_scale: float, ss: int):
    """f32[H*ss, W*ss] hit distances (inf = miss) -> uint8[H, W] (see the module docstring)."""
    g = 255.0 * jnp.minimum(1.0, depth_scale / depth)  # inf -> 0
    if ss > 1:
        H, W = g.shape[0] // ss, g.shape[1] // ss
        g = g.reshape(H, ss, W, ss).mean(axis=(1, 3))
    return jnp.round(g).astype(jnp.uint8)


class MjxCaster:
    """Distances by ``mjx.ray`` vmapped over rays; static geom poses precomputed once."""

    def __init__(self, world: World, dirs: np.ndarray):
        self.world = world
        self.dirs = jnp.asarray(dirs, jnp.float32)
        self.mx = mjx.put_model(world.model)
        d = mujoco.MjData(world.model)
        mujoco.mj_kinematics(world.model, d)
        self.d0 = mjx.put_data(world.model, d)

    def __call__(self, pose):
        """pose f32[3] -> distances f32[H, W] (inf = no hit)."""
        origin, vec = camera_rays(self.world, pose, self.dirs)
        ray = lambda v: mjx.ray(self.mx, self.d0, origin, v, bodyexclude=self.world.car_body)[0]
        dist = jax.vmap(jax.vmap(ray))(vec)
        return jnp.where(dist < 0, jnp.inf, dist)


def _signed_permutation(mat):
    return np.allclose(np.abs(mat), np.round(np.abs(mat))) and np.allclose(np.abs(mat).sum(0), 1)


class AnalyticCaster:
    """Distances by the world's static planes/boxes/capsules, unrolled at construction time.

    Reproduces MuJoCo's ``mj_ray`` for these geom types (same acceptance rules: rays start at
    distance 0, a ray starting inside a box reports the exit, a plane is hit from its front only and
    only within its size rectangle when that is non-zero).
    """

    def __init__(self, world: World, dirs: np.ndarray):
        self.world = world
        self.dirs = jnp.asarray(dirs, jnp.float32)
        self.cam_z = float(world.cam_pos[2])  # the car moves in the plane: camera height is fixed
        self.geoms = world.static

    def __call__(self, pose):
        """pose f32[3] -> distances f32[H, W] (inf = no hit)."""
        c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
        px, py, _ = self.world.cam_pos
        ox, oy, oz = pose[0] + c * px - s * py, pose[1] + s * px + c * py, self.cam_z
        bx, by, bz = self.dirs[..., 0], self.dirs[..., 1], self.dirs[..., 2]
        dx, dy, dz = c * bx - s * by, s * bx + c * by, bz
        tiny = 1e-12
        nz = lambda a: jnp.where(jnp.abs(a) < tiny, tiny, a)
        ix, iy, iz = 1.0 / nz(dx), 1.0 / nz(dy), 1.0 / nz(dz)
        best = jnp.full(dx.shape, jnp.inf, jnp.float32)
        for g in self.geoms:
            if g.type == _BOX and _signed_permutation(g.mat):
                half = np.abs(g.mat) @ g.size
                lo, hi = g.pos - half, g.pos + half
                t = []
                for o, inv, a, b in ((ox, ix, lo[0], hi[0]), (oy, iy, lo[1], hi[1]), (oz, iz, lo[2], hi[2])):
                    t1, t2 = (a - o) * inv, (b - o) * inv
                    t.append((jnp.minimum(t1, t2), jnp.maximum(t1, t2)))
                dist = self._slab(t)
            else:
                lo_, ld = self._to_local(g, (ox, oy, oz), (dx, dy, dz))
                if g.type == _BOX:
                    t = []
                    for o, d, sz in zip(lo_, ld, g.size):
                        inv = 1.0 / nz(d)
                        t1, t2 = (-sz - o) * inv, (sz - o) * inv
                        t.append((jnp.minimum(t1, t2), jnp.maximum(t1, t2)))
                    dist = self._slab(t)
                elif g.type == _CAPSULE:
                    dist = self._capsule(g.size, lo_, ld)
                elif g.type == _PLANE:
                    dist = self._plane(g.size, lo_, ld)
                else:
                    raise ValueError(f"analytic caster: unsupported geom type {g.type} ({g.name})")
            best = jnp.minimum(best, dist)
        return best

    @staticmethod
    def _slab(t):
        (a0, b0), (a1, b1), (a2, b2) = t
        near = jnp.maximum(jnp.maximum(a0, a1), a2)
        far = jnp.minimum(jnp.minimum(b0, b1), b2)
        hit = (near <= far) & (far >= 0)
        return jnp.where(hit, jnp.where(near >= 0, near, far), jnp.inf)

    @staticmethod
    def _to_local(g, o, d):
        """Ray origin (per car) and directions (per ray) in the geom's frame, cheapest exact form."""
        R = g.mat  # columns = geom axes in world; local = R^T (world - pos)
        rel = [o[i] - g.pos[i] for i in range(3)]
        if np.allclose(R, np.eye(3)):
            return rel, list(d)
        if np.allclose(R[:, 2], [0, 0, 1]):  # rotated about z only
            ca, sa = R[0, 0], R[1, 0]
            lo = [ca * rel[0] + sa * rel[1], -sa * rel[0] + ca * rel[1], rel[2]]
            return lo, [ca * d[0] + sa * d[1], -sa * d[0] + ca * d[1], d[2]]
        lo = [sum(R[j, i] * rel[j] for j in range(3)) for i in range(3)]
        return lo, [sum(R[j, i] * d[j] for j in range(3)) for i in range(3)]

    @staticmethod
    def _capsule(size, p, v):
        """MuJoCo's ray_capsule (the directions are unit vectors)."""
        r, hl = float(size[0]), float(size[1])

        def quad(a, b, c):  # roots of a x^2 + 2 b x + c, inf where invalid or negative
            det = b * b - a * c
            sq = jnp.sqrt(jnp.maximum(det, 0.0))
            x0, x1 = (-b - sq) / a, (-b + sq) / a
            bad = det < _MINVAL
            return jnp.where(bad | (x0 < 0), jnp.inf, x0), jnp.where(bad | (x1 < 0), jnp.inf, x1)

        a = v[0] * v[0] + v[1] * v[1]
        x0, x1 = quad(jnp.maximum(a, _MINVAL), v[0] * p[0] + v[1] * p[1], p[0] * p[0] + p[1] * p[1] - r * r)
        x = jnp.where(jnp.isinf(x0), x1, x0)
        x = jnp.where((a >= _MINVAL) & (jnp.abs(p[2] + x * v[2]) <= hl), x, jnp.inf)
        for side in (1.0, -1.0):
            dz = p[2] - side * hl
            b = v[0] * p[0] + v[1] * p[1] + v[2] * dz
            c = p[0] * p[0] + p[1] * p[1] + dz * dz - r * r
            y0, y1 = quad(1.0, b, c)
            for y in (y0, y1):
                zh = p[2] + y * v[2]
                ok = (zh >= hl) if side > 0 else (zh <= -hl)
                x = jnp.where(ok & (y < x), y, x)
        return x

    @staticmethod
    def _plane(size, p, v):
        x = -p[2] / jnp.where(jnp.abs(v[2]) < _MINVAL, -_MINVAL, v[2])
        ok = (v[2] <= -_MINVAL) & (x >= 0)
        for i in range(2):
            if size[i] > 0:
                ok &= jnp.abs(p[i] + x * v[i]) <= size[i]
        return jnp.where(ok, x, jnp.inf)


CASTERS = {"mjx": MjxCaster, "analytic": AnalyticCaster}
