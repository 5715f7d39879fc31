"""A picture of a world: floor plan, a driven trajectory, camera frames along it.

    python -m envs.render --world cluttered_hallway --steps 300 --out hallway.png
    python -m envs.render --world heldout_floor --mode reset --steps 400 --out floor.png
    python -m envs.render --world path/to/my_floor.xml --plan-only --out plan.png

Every field of ``envs.hallway.EnvConfig`` is a flag (``--world`` takes a built-in name or an MJCF
path; ``--supersample 2``, ``--mode reset``, ...; ``--help`` lists them). The floor plan is drawn
from the compiled MJCF's geoms (box footprints, capsules, restart poses) and framed by the world's
bounds. The car drives in the env's own mode with a reactive rule that works in any floor plan:
steer towards the most open direction the camera's rays see (``open_steer``), so in a cluttered
world it also crashes and (lifelong) backs up now and then; crashes are marked with red crosses.
Numbered dots mark where the strip's frames were taken.
"""
from __future__ import annotations

import dataclasses
from typing import Annotated

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import tyro  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402

from envs.cli_help import with_field_help  # noqa: E402
from envs.hallway import EnvConfig, HallwayEnv  # noqa: E402

_WALL_PREFIXES = ("wall", "block", "door")  # drawn grey; everything else is an obstacle


def open_steer(env: HallwayEnv, pose, half_width: float = 1.2, max_range: float = 10.0):
    """f32[1] steer towards the most open direction seen from ``pose`` (x, y, yaw).

    Casts the camera's rays and keeps the hits that are not the floor, as points in the camera's
    horizontal frame. For each image column's direction the free length is the distance to the
    nearest point within ``half_width`` m of that line (a lane as wide as the car plus a margin),
    capped at ``max_range``; the car turns towards the longest lane, straight ahead among equals."""
    depth = env.caster(pose)  # f32[H, W] metres, inf where nothing is hit
    dirs = jnp.asarray(env.dirs, jnp.float32)  # f32[H, W, 3] in the car frame
    dz = dirs[..., 2]
    floor = jnp.where(dz < 0, env.world.cam_pos[2] / jnp.maximum(-dz, 1e-6), jnp.inf)
    solid = (depth < 0.98 * floor).reshape(-1)
    px = jnp.where(solid, (depth * dirs[..., 0]).reshape(-1), 1e6)  # f32[N] forward
    py = jnp.where(solid, (depth * dirs[..., 1]).reshape(-1), 0.0)  # f32[N] left
    angle = jnp.arctan2(dirs[dirs.shape[0] // 2, :, 1], dirs[dirs.shape[0] // 2, :, 0])  # f32[W]
    c, s = jnp.cos(angle)[:, None], jnp.sin(angle)[:, None]
    along, across = c * px + s * py, -s * px + c * py  # f32[W, N]
    blocked = (along > 0) & (jnp.abs(across) < half_width)
    free = jnp.minimum(jnp.min(jnp.where(blocked, along, max_range), axis=1), max_range)
    best = angle[jnp.argmax(free - 0.5 * jnp.abs(angle))]
    return jnp.clip(2.0 * best / np.radians(env.cfg.max_steer), -1.0, 1.0)[None]


def drive(env: HallwayEnv, steps: int, seed: int = 0, start: int = 0):
    """Drive ``steps`` steps from restart pose ``start``; returns (first state, stacked states) (numpy)."""
    s = env.reset(jax.random.PRNGKey(seed))
    s = s.replace(pose=env.restarts[start], restart=jnp.array(start, jnp.int32))
    s = s.replace(obs=s.obs.at[..., -1].set(env.render(s.pose)), frame=env.render(s.pose))

    def body(s, _):
        s = env.step(s, open_steer(env, s.pose))
        return s, s

    _, traj = jax.jit(lambda s: jax.lax.scan(body, s, None, length=steps))(s)
    return jax.device_get(s), jax.tree.map(np.asarray, traj)


def draw_plan(ax, world, restarts: bool = True):
    """The world's static geoms seen from above (boxes as footprints, capsules as discs)."""
    for g in world.static:
        colour = (0.55, 0.55, 0.6) if g.name.startswith(_WALL_PREFIXES) else (0.75, 0.45, 0.25)
        if g.type == int(mujoco.mjtGeom.mjGEOM_BOX):
            corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * g.size
            pts = (corners @ g.mat.T + g.pos)[:, :2]
            # the footprint is the convex hull of the projected corners
            c = pts.mean(0)
            pts = pts[np.argsort(np.arctan2(pts[:, 1] - c[1], pts[:, 0] - c[0]))]
            ax.add_patch(Polygon(pts, closed=True, fc=colour, ec="k", lw=0.3, alpha=0.9, zorder=2))
        elif g.type == int(mujoco.mjtGeom.mjGEOM_CAPSULE):
            ax.add_patch(Circle(g.pos[:2], g.size[0], fc=colour, ec="k", lw=0.3, zorder=3))
    if restarts:
        for i, (x, y, yaw) in enumerate(world.restarts):
            ax.annotate("", (x + 2 * np.cos(yaw), y + 2 * np.sin(yaw)), (x, y),
                        arrowprops=dict(arrowstyle="->", color="tab:green", lw=1.2), zorder=4)
            ax.text(x + 0.5, y - 1.2, f"R{i}", color="tab:green", fontsize=7, zorder=4)
    (x0, y0), (x1, y1) = world.bounds
    ax.set_xlim(x0 - 1, x1 + 1)
    ax.set_ylim(y0 - 1, y1 + 1)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=7)


def segments(poses, step_len: float):
    """Index runs of ``poses`` f[T, 3] between jumps (teleports, backups): longer than a step."""
    jump = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1) > step_len * 1.02
    return np.split(np.arange(len(poses)), np.nonzero(jump)[0] + 1)


def picture(env: HallwayEnv, steps: int, out: str, n_frames: int = 8, seed: int = 0, title: str = ""):
    s0, tr = drive(env, steps, seed)
    poses = np.concatenate([np.asarray(s0.pose)[None], tr.pose])
    fig = plt.figure(figsize=(10, 11.5))
    ax = fig.add_axes([0.08, 0.36, 0.84, 0.6])
    draw_plan(ax, env.world)
    for idx in segments(poses, env.cfg.speed * env.dt):
        ax.plot(poses[idx, 0], poses[idx, 1], "-", color="tab:blue", lw=1.2, zorder=5)
    crash_t = np.nonzero(tr.crash)[0]
    for t in crash_t:  # marked at the pose the crashing step started from
        ax.plot(poses[t, 0], poses[t, 1], "x", color="red", ms=7, mew=2, zorder=6)
    picks = np.linspace(0, steps - 1, n_frames).astype(int)
    for k, t in enumerate(picks):
        x, y, _ = tr.pose[t]
        ax.plot(x, y, "o", color="k", ms=4, zorder=7)
        ax.text(x + 0.4, y + 0.4, str(k + 1), fontsize=8, weight="bold", zorder=7)
    ax.set_title(title or f"{env.cfg.world}, {env.cfg.mode} mode: {steps} steps "
                 f"({steps * env.dt:.0f} s), {len(crash_t)} crashes (x), frames 1-{n_frames} below", fontsize=10)
    cols = n_frames // 2 if n_frames > 4 else n_frames
    for k, t in enumerate(picks):
        r, c = divmod(k, cols)
        fax = fig.add_axes([0.03 + c * (0.94 / cols), 0.18 - r * 0.165, 0.94 / cols - 0.01, 0.15])
        fax.imshow(tr.frame[t], cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        fax.set_xticks([])
        fax.set_yticks([])
        fax.set_title(f"{k + 1}: step {t + 1}" + (" (crash)" if tr.crash[t] else ""), fontsize=8)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return tr


def plan_picture(world, out: str, title: str = ""):
    """Only the floor plan (with restart poses and a metre grid)."""
    (x0, y0), (x1, y1) = world.bounds
    fig, ax = plt.subplots(figsize=(10, 10 * (y1 - y0 + 2) / (x1 - x0 + 2) + 0.6))
    draw_plan(ax, world)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.set_title(title or f"{world.path.rsplit('/', 1)[-1]}: {len(world.static)} static geoms, "
                 f"{len(world.restarts)} restart poses (R, arrows)", fontsize=10)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)


@dataclasses.dataclass(frozen=True)
class Args:
    """Draw a world: floor plan, a driven trajectory, camera frames along it."""

    env: Annotated[EnvConfig, tyro.conf.OmitArgPrefixes] = EnvConfig()
    steps: int = 300
    """Steps driven."""
    strip: int = 8
    """Camera frames in the strip below the plan."""
    seed: int = 0
    out: str = "hallway.png"
    plan_only: bool = False
    """Draw only the floor plan (no driving)."""


def main(argv=None):
    a = tyro.cli(with_field_help(Args), args=argv, prog="python -m envs.render")
    try:
        env = HallwayEnv(a.env)
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    if a.plan_only:
        plan_picture(env.world, a.out)
        print(f"wrote {a.out}")
        return
    tr = picture(env, a.steps, a.out, a.strip, a.seed)
    print(f"wrote {a.out}: {a.steps} steps, {int(tr.crash.sum())} crashes, "
          f"{float(tr.ep_distance[tr.done].sum() + tr.ep_distance[-1] * (not tr.done[-1])):.1f} m driven")


if __name__ == "__main__":
    main()
