"""Benchmark of the simulated world: camera env-steps/s, camera frames/s, against MuJoCo C.

    python experiments/bench_env.py --batch 1024 8192 32768            # GPU
    JAX_PLATFORMS=cpu python experiments/bench_env.py --batch 16 64    # quick CPU run
    python experiments/bench_env.py --world heldout_floor --supersample 2 --batch 1024

Every field of ``envs.hallway.EnvConfig`` is a flag (``--world`` a built-in name or an MJCF path,
``--collision-backend``, ``--supersample``, ...); ``--help`` lists them.

For each camera backend and batch size (cars, vmapped) it times, after compilation:
- ``env.step``: full steps (bicycle substeps, collision checks, lifelong backup, camera, frame stack),
  ``--steps`` of them scanned inside one jit call;
- camera only: ``env.render`` of a batch of poses (``--steps`` frames per car per call);
- collision only: chassis-world checks of a batch of poses;
and, in the same run on the same machine, MuJoCo C ``mj_multiRay`` single-thread frames/s at the
same resolution over the same world (the baseline the GPU numbers are compared with).
Prints a table; ``--csv PATH`` also writes it as CSV.
"""
from __future__ import annotations

import csv
import dataclasses
import os
import platform
import sys
import time
from typing import Annotated

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import tyro  # noqa: E402

from envs import camera  # noqa: E402
from envs.hallway import CameraBackend, EnvConfig, HallwayEnv  # noqa: E402
from envs.cli_help import with_field_help  # noqa: E402


def timed(fn, *args, repeats: int):
    """Best wall time of ``repeats`` calls (after one compile + warm-up call)."""
    jax.block_until_ready(fn(*args))
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return best


def random_poses(env, n, seed=0):
    """Collision-free poses spread over the floor plan (so the camera sees the world's depth range)."""
    return env.free_poses(n, seed)


def bench_env_step(env, batch, steps, repeats):
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    s = jax.jit(jax.vmap(env.reset))(keys)
    phase = jnp.linspace(0, 6.28, batch)

    @jax.jit
    def run(s):
        def body(s, t):
            a = jnp.sin(0.3 * t + phase)[:, None]  # a cheap, varied steering signal
            return jax.vmap(env.step)(s, a), ()
        return jax.lax.scan(body, s, jnp.arange(steps, dtype=jnp.float32))[0]

    dt = timed(run, s, repeats=repeats)
    return batch * steps / dt


def bench_camera(env, batch, steps, repeats):
    poses = random_poses(env, batch)

    @jax.jit
    def run(poses):
        def body(acc, t):  # shift the poses each iteration so nothing is loop-invariant
            f = jax.vmap(env.render)(poses + jnp.array([0.01, 0.0, 0.001]) * t)
            # Every pixel feeds the carry: reading one pixel would let XLA skip all the others.
            return acc + f.astype(jnp.int32).sum(axis=(1, 2)), ()
        return jax.lax.scan(body, jnp.zeros(batch, jnp.int32), jnp.arange(steps, dtype=jnp.float32))[0]

    dt = timed(run, poses, repeats=repeats)
    return batch * steps / dt


def bench_collision(env, batch, steps, repeats):
    poses = random_poses(env, batch)

    @jax.jit
    def run(poses):
        def body(acc, t):
            return acc + jax.vmap(env.collider)(poses + jnp.array([0.01, 0.0, 0.001]) * t), ()
        return jax.lax.scan(body, jnp.zeros(batch, jnp.int32), jnp.arange(steps, dtype=jnp.float32))[0]

    dt = timed(run, poses, repeats=repeats)
    return batch * steps / dt


def bench_mujoco_c(env, seconds=1.0):
    """MuJoCo C mj_multiRay, one thread: frames/s at the env's resolution (no depth->gray)."""
    w = env.world
    d = mujoco.MjData(w.model)
    mujoco.mj_forward(w.model, d)
    poses = np.asarray(random_poses(env, 64, seed=1), np.float64)
    dirs = camera.ray_dirs(w, env.cfg.height, env.cfg.width, env.cfg.hfov, env.cfg.supersample).reshape(-1, 3)
    n = len(dirs)
    geomid = np.zeros(n, np.int32)
    dist = np.zeros(n)
    frames, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        origin, vec = camera.camera_rays(w, poses[frames % len(poses)], dirs)
        mujoco.mj_multiRay(w.model, d, origin, vec.reshape(-1), None, 1, w.car_body, geomid, dist, None, n,
                           mujoco.mjMAXVAL)
        frames += 1
    return frames / (time.perf_counter() - t0)


@dataclasses.dataclass(frozen=True)
class Args:
    """Benchmark of the simulated world: camera env-steps/s, camera frames/s, against MuJoCo C."""

    env: Annotated[EnvConfig, tyro.conf.OmitArgPrefixes] = EnvConfig()
    batch: tuple[int, ...] = (1024, 8192, 32768)
    """Cars (vmapped)."""
    steps: int = 20
    """Steps / frames per car per timed call."""
    repeats: int = 3
    """Timed calls; the best is reported."""
    camera_backends: tuple[CameraBackend, ...] = ("analytic", "mjx")
    """Camera backends benchmarked (each replaces the env's ``camera_backend``)."""
    mjx_max_batch: int = 8192
    """Skip the mjx camera above this batch (memory)."""
    no_step: bool = False
    """Camera and collision only."""
    csv: str | None = None
    """Also write the table as CSV here."""


def main(argv=None):
    a = tyro.cli(with_field_help(Args), args=argv, prog="python -m experiments.bench_env")
    dev = jax.devices()[0]
    print(f"device: {dev.platform} {dev.device_kind} ({len(jax.devices())} visible), jax {jax.__version__}, "
          f"mujoco {mujoco.__version__}, host {platform.node()} / {platform.processor() or platform.machine()}")
    try:
        base = HallwayEnv(a.env)
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    c_fps = bench_mujoco_c(base)
    cfg = base.cfg
    print(f"world {cfg.world}: {len(base.world.static)} static geoms, camera {cfg.width}x{cfg.height} "
          f"(supersample {cfg.supersample}), {cfg.substeps} substeps + {cfg.backup_substeps} backup checks a step")
    print(f"MuJoCo C mj_multiRay, 1 thread: {c_fps:,.0f} frames/s ({c_fps * cfg.width * cfg.height:,.0f} rays/s)")
    rows = []
    for backend in a.camera_backends:
        env = HallwayEnv(dataclasses.replace(cfg, camera_backend=backend))
        for b in a.batch:
            if backend == "mjx" and b > a.mjx_max_batch:
                continue
            cam = bench_camera(env, b, a.steps, a.repeats)
            col = bench_collision(env, b, a.steps, a.repeats)
            step = np.nan if a.no_step else bench_env_step(env, b, a.steps, a.repeats)
            rows.append(dict(camera=backend, collision=cfg.collision_backend, batch=b, env_steps_per_s=step,
                             camera_frames_per_s=cam, collision_checks_per_s=col, camera_vs_c=cam / c_fps,
                             c_frames_per_s=c_fps, device=dev.device_kind))
            r = rows[-1]
            print(f"  {backend:>8} batch {b:>6}: env.step {r['env_steps_per_s']:>12,.0f}/s   camera "
                  f"{cam:>12,.0f} frames/s ({cam / c_fps:,.0f}x C)   collision {col:>13,.0f} checks/s", flush=True)
    print()
    head = ["camera", "batch", "env steps/s", "camera frames/s", "x C 1-thread", "collision checks/s"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in rows:
        print(f"| {r['camera']} | {r['batch']} | {r['env_steps_per_s']:,.0f} | {r['camera_frames_per_s']:,.0f} | "
              f"{r['camera_vs_c']:,.0f} | {r['collision_checks_per_s']:,.0f} |")
    print(f"\nMuJoCo C mj_multiRay 1 thread, same machine: {c_fps:,.0f} frames/s; device {dev.device_kind}")
    if a.csv:
        with open(a.csv, "w", newline="") as f:
            wr = csv.DictWriter(f, fieldnames=list(rows[0]))
            wr.writeheader()
            wr.writerows(rows)
        print(f"wrote {a.csv}")


if __name__ == "__main__":
    main()
