"""A picture of a world: floor plan, a driven trajectory, camera frames along it.

    python -m envs.render --env cluttered_hallway --steps 300 --out hallway.png

The floor plan is drawn from the compiled MJCF's geoms (box footprints, capsules, restart poses).
The car drives in the env's own mode with a simple pure-pursuit rule towards the corridor's centre
line (counter-clockwise), so in the cluttered world it also crashes and (lifelong) backs up now and
then; crashes are marked with red crosses. Numbered dots mark where the strip's frames were taken.
"""
from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402

import envs  # noqa: E402
from envs.hallway import HallwayEnv  # noqa: E402


def centreline_steer(env: HallwayEnv, pose, lookahead: float = 4.0, half: float = 20.0):
    """Pure pursuit towards a point ``lookahead`` m further counter-clockwise on the square |x|,|y| = half."""
    x, y, yaw = pose[0], pose[1], pose[2]
    # the point on the square loop nearest the car, as an arc-length coordinate u in [0, 8 half)
    ang = jnp.arctan2(y, x)
    on = jnp.stack([jnp.clip(x, -half, half), jnp.clip(y, -half, half)])
    side = jnp.argmax(jnp.abs(jnp.stack([x, y])))  # 0: east/west side, 1: north/south
    on = jnp.where(side == 0, jnp.stack([jnp.sign(x) * half, on[1]]), jnp.stack([on[0], jnp.sign(y) * half]))

    def to_u(p):  # counter-clockwise perimeter coordinate starting at (half, -half)
        px, py = p[0], p[1]
        return jnp.select([(px >= half - 1e-6), (py >= half - 1e-6), (px <= -half + 1e-6)],
                          [py + half, 2 * half + (half - px), 4 * half + (half - py)], 6 * half + (px + half))

    def from_u(u):
        u = u % (8 * half)
        return jnp.select([u < 2 * half, u < 4 * half, u < 6 * half],
                          [jnp.stack([half, u - half]), jnp.stack([3 * half - u, half]),
                           jnp.stack([-half, 5 * half - u])], jnp.stack([u - 7 * half, -half]))

    del ang
    target = from_u(to_u(on) + lookahead)
    dx, dy = target[0] - x, target[1] - y
    alpha = jnp.arctan2(dy, dx) - yaw
    alpha = jnp.arctan2(jnp.sin(alpha), jnp.cos(alpha))
    delta = jnp.arctan2(2 * env.world.wheelbase * jnp.sin(alpha), jnp.hypot(dx, dy))
    return jnp.clip(delta / np.radians(env.cfg.max_steer), -1.0, 1.0)[None]


def drive(env: HallwayEnv, steps: int, seed: int = 0, start: int = 0):
    """Drive ``steps`` steps from restart pose ``start``; returns the stacked states (numpy)."""
    s = env.reset(jax.random.PRNGKey(seed))
    s = s.replace(pose=env.restarts[start], restart=jnp.array(start, jnp.int32))
    s = s.replace(obs=s.obs.at[..., -1].set(env.render(s.pose)), frame=env.render(s.pose))

    def body(s, _):
        s = env.step(s, centreline_steer(env, s.pose))
        return s, s

    _, traj = jax.jit(lambda s: jax.lax.scan(body, s, None, length=steps))(s)
    return jax.device_get(s), jax.tree.map(np.asarray, traj)


def draw_plan(ax, world):
    m = world.model
    for g in world.static:
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g.id) or ""
        colour = (0.55, 0.55, 0.6) if name.startswith(("wall", "block")) else (0.75, 0.45, 0.25)
        if g.type == int(mujoco.mjtGeom.mjGEOM_BOX):
            corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * g.size
            pts = (corners @ g.mat.T + g.pos)[:, :2]
            # the footprint is the convex hull of the projected corners
            c = pts.mean(0)
            pts = pts[np.argsort(np.arctan2(pts[:, 1] - c[1], pts[:, 0] - c[0]))]
            ax.add_patch(Polygon(pts, closed=True, fc=colour, ec="k", lw=0.3, alpha=0.9, zorder=2))
        elif g.type == int(mujoco.mjtGeom.mjGEOM_CAPSULE):
            ax.add_patch(Circle(g.pos[:2], g.size[0], fc=colour, ec="k", lw=0.3, zorder=3))
    for i, (x, y, yaw) in enumerate(world.restarts):
        ax.annotate("", (x + 2 * np.cos(yaw), y + 2 * np.sin(yaw)), (x, y),
                    arrowprops=dict(arrowstyle="->", color="tab:green", lw=1.2), zorder=4)
        ax.text(x + 0.5, y - 1.2, f"R{i}", color="tab:green", fontsize=7, zorder=4)
    ax.set_xlim(-23.5, 23.5)
    ax.set_ylim(-23.5, 23.5)
    ax.set_aspect("equal")
    ax.set_xticks([-22.5, -17.5, 0, 17.5, 22.5])
    ax.set_yticks([-22.5, -17.5, 0, 17.5, 22.5])
    ax.tick_params(labelsize=7)


def picture(env: HallwayEnv, steps: int, out: str, n_frames: int = 8, seed: int = 0, title: str = ""):
    s0, tr = drive(env, steps, seed)
    poses = np.concatenate([np.asarray(s0.pose)[None], tr.pose])
    fig = plt.figure(figsize=(10, 11.5))
    ax = fig.add_axes([0.08, 0.36, 0.84, 0.6])
    draw_plan(ax, env.world)
    # trajectory, broken at teleports / backups (any jump longer than a step's path)
    jump = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1) > 0.51
    seg = np.split(np.arange(len(poses)), np.nonzero(jump)[0] + 1)
    for idx in seg:
        ax.plot(poses[idx, 0], poses[idx, 1], "-", color="tab:blue", lw=1.2, zorder=5)
    crash_t = np.nonzero(tr.crash)[0]
    # where the car hit: the pose one step earlier plus this step's collision-free distance
    for t in crash_t:
        prev = poses[t]
        ax.plot(prev[0], prev[1], "x", color="red", ms=7, mew=2, zorder=6)
    picks = np.linspace(0, steps - 1, n_frames).astype(int)
    for k, t in enumerate(picks):
        x, y, yaw = tr.pose[t]
        ax.plot(x, y, "o", color="k", ms=4, zorder=7)
        ax.text(x + 0.4, y + 0.4, str(k + 1), fontsize=8, weight="bold", zorder=7)
    ax.set_title(title or f"{env.cfg.world} hallway, {env.cfg.mode} mode: {steps} steps "
                 f"({steps * env.dt:.0f} s), {len(crash_t)} crashes (x), frames 1-{n_frames} below", fontsize=10)
    cols = n_frames // 2 if n_frames > 4 else n_frames
    rows = int(np.ceil(n_frames / cols))
    for k, t in enumerate(picks):
        r, c = divmod(k, cols)
        fax = fig.add_axes([0.03 + c * (0.94 / cols), 0.18 - r * 0.165, 0.94 / cols - 0.01, 0.15])
        fax.imshow(tr.frame[t], cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        fax.set_xticks([])
        fax.set_yticks([])
        fax.set_title(f"{k + 1}: step {t + 1}" + (" (crash)" if tr.crash[t] else ""), fontsize=8)
    del rows
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return tr


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="cluttered_hallway", choices=envs.NAMES)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--frames", type=int, default=8, help="camera frames in the strip")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="hallway.png")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                   help="env overrides, e.g. supersample=2 mode=reset")
    a = p.parse_args(argv)
    overrides = {}
    for kv in a.set:
        k, v = kv.split("=", 1)
        for cast in (int, float):
            try:
                v = cast(v)
                break
            except ValueError:
                pass
        overrides[k] = v
    env = envs.make(a.env, **overrides)
    tr = picture(env, a.steps, a.out, a.frames, a.seed)
    print(f"wrote {a.out}: {a.steps} steps, {int(tr.crash.sum())} crashes, "
          f"{float(tr.ep_distance[tr.done].sum() + tr.ep_distance[-1] * (not tr.done[-1])):.1f} m driven")


if __name__ == "__main__":
    main()
