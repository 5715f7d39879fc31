"""Pictures of a policy driving: an MP4 (and a GIF) of the car's camera beside the floor plan.

    python -m experiments.video runs/ours --out policy.mp4 --gif policy.gif --steps 200
    python -m experiments.video runs/ours --env heldout_floor --out heldout.mp4   # a world it never saw
    python -m experiments.video --random --env cluttered_hallway --out random.mp4

Each frame: the first-person camera (the 64x36 gray frame the policy sees, upscaled) on the left;
on the right the top-down floor plan with the trajectory so far, crashes marked with red crosses
and the car's current pose. The policy is the run's (RUN_DIR/config.json and the latest checkpoint
in RUN_DIR/checkpoints; the params of one seed) planning greedily with ``gcgjax.planner.plan``:
no exploration, as the evaluation car drives. The car drives in reset mode (a crash or time limit
teleports it to the next restart pose). ``--random`` draws a uniform random policy instead (no run
needed). N steps give N + 1 frames (the start, then one per step).
"""
from __future__ import annotations

import dataclasses
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Annotated

import jax
import jax.numpy as jnp
import matplotlib
import numpy as np
import tyro

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import envs  # noqa: E402
from envs.render import draw_plan  # noqa: E402
from envs.cli_help import with_field_help  # noqa: E402


@dataclasses.dataclass(frozen=True)
class Args:
    """Video of a trained (or random) policy driving: camera view beside the floor plan."""

    run_dir: Annotated[str | None, tyro.conf.Positional] = None
    """Run directory written by ``python -m gcgjax.train`` (config.json, checkpoints/)."""
    out: str = "policy.mp4"
    """MP4 to write (needs imageio-ffmpeg; pass an empty string for none)."""
    gif: str | None = None
    """Also write a GIF here (for the README)."""
    steps: int = 200
    """Env steps driven (frames = steps + 1)."""
    seed: int | None = None
    """Which of the run's seeds drives (its value, e.g. 0); default the run's first. Also seeds
    the planner's samples."""
    env: str | None = None
    """World to drive in: a built-in name (an alias's mode is ignored) or an MJCF path; default the
    run's world (or cluttered_hallway with --random)."""
    start: int = 0
    """Index of the restart pose the car starts from."""
    random: bool = False
    """A uniform random policy (no run directory needed)."""
    fps: float = 8.0
    """Frames per second (the env steps at 4 per second: 8 is twice real time)."""
    gif_scale: float = 0.5
    """The GIF's size relative to the MP4's (GIFs grow fast)."""


class UsageError(Exception):
    """Bad input: one message, exit status 2."""


# ---------------------------------------------------------------- the policy
def load_run(run_dir: Path, seed: int | None):
    """(Config, params of one seed) from a run directory. Raises UsageError."""
    from gcgjax import driver, learner
    from gcgjax.config import config_from_dict

    saved = run_dir / "config.json"
    if not saved.is_file():
        raise UsageError(f"no run in {run_dir}: no config.json")
    meta = json.loads(saved.read_text())
    cfg = config_from_dict(meta["config"])
    offset, n = int(meta.get("seed_offset", 0)), int(meta.get("seeds", 1))
    seed = offset if seed is None else seed
    if not offset <= seed < offset + n:
        raise UsageError(f"--seed {seed}: the run has seeds {offset}..{offset + n - 1}")
    mngr = driver.checkpoint_manager(run_dir)
    step = mngr.latest_step()
    if step is None:
        raise UsageError(f"no checkpoint in {run_dir / 'checkpoints'}")
    # Restore only the params (the checkpoint's Carry also holds the replay: gigabytes in a full run).
    import orbax.checkpoint as ocp
    one = jax.eval_shape(lambda k: learner.init(cfg, k).params, jax.random.PRNGKey(0))
    item = {"train": {"params": jax.tree.map(lambda x: jax.ShapeDtypeStruct((n,) + x.shape, x.dtype), one)}}
    restored = mngr.restore(step, args=ocp.args.PyTreeRestore(
        item=item, restore_args=ocp.checkpoint_utils.construct_restore_args(item), partial_restore=True))
    params = jax.tree.map(lambda x: jnp.asarray(x)[seed - offset], restored["train"]["params"])
    print(f"video: {run_dir} step {step}, seed {seed}, variant {meta.get('variant')}")
    return cfg, params


def rollout(env, steps: int, key, start: int, act):
    """Drive ``steps`` steps from restart ``start``; ``act(obs uint8[h, w, F], key) -> f32[A]``.

    Returns numpy arrays: pose f32[T+1, 3], frame uint8[T+1, h, w], crash bool[T+1] (the step
    that ended at this frame crashed), done bool[T+1]."""
    k_reset, key = jax.random.split(key)
    s = env.reset(k_reset)
    s = s.replace(pose=env.restarts[start], restart=jnp.array(start, jnp.int32))
    frame = env.render(s.pose)
    s = s.replace(obs=jnp.zeros_like(s.obs).at[..., -1].set(frame), frame=frame)

    def body(s, k):
        s = env.step(s, act(s.obs, k))
        return s, (s.pose, s.frame, s.crash, s.done)

    _, (pose, frames, crash, done) = jax.jit(
        lambda s, keys: jax.lax.scan(body, s, keys))(s, jax.random.split(key, steps))
    f = np.asarray
    return (np.concatenate([f(s.pose)[None], f(pose)]), np.concatenate([f(s.frame)[None], f(frames)]),
            np.concatenate([[False], f(crash)]), np.concatenate([[False], f(done)]))


# ---------------------------------------------------------------- the pictures
def frames(env, pose, frame, crash, done, title: str):
    """RGB frames uint8[T, 400, 960, 3], one per pose (sizes are multiples of 16 for H.264)."""
    fig = plt.figure(figsize=(9.6, 4.0), dpi=100)
    cam = fig.add_axes([0.01, 0.12, 0.44, 0.44 * 9.6 / 4.0 * 36 / 64])
    h, w = frame.shape[1:]
    img = cam.imshow(frame[0], cmap="gray", vmin=0, vmax=255, interpolation="nearest")
    cam.set_xticks([])
    cam.set_yticks([])
    cam.set_title(f"camera ({w}x{h}, what the policy sees)", fontsize=9)
    ax = fig.add_axes([0.49, 0.05, 0.5, 0.88])
    draw_plan(ax, env.world, restarts=False)
    ax.set_xticks([])
    ax.set_yticks([])
    path, = ax.plot([], [], "-", color="tab:blue", lw=1.2, zorder=5)
    hits, = ax.plot([], [], "x", color="red", ms=7, mew=2, zorder=6)
    car, = ax.plot([], [], marker=(3, 0, 0), color="k", ms=9, zorder=7)
    text = fig.text(0.01, 0.95, "", fontsize=10, va="top")
    # a jump longer than a step (a teleport after an episode end) breaks the drawn path
    xy = pose[:, :2].copy()
    broken = np.zeros(len(pose), bool)
    broken[1:] = done[1:]
    crash_at = [t - 1 for t in np.nonzero(crash)[0]]  # marked where the crashing step started
    out = []
    for t in range(len(pose)):
        seg = np.insert(xy[: t + 1], np.nonzero(broken[1: t + 1])[0] + 1, np.nan, axis=0)
        path.set_data(seg[:, 0], seg[:, 1])
        ct = [c for c in crash_at if c < t]
        hits.set_data(xy[ct, 0], xy[ct, 1])
        car.set_data([xy[t, 0]], [xy[t, 1]])
        car.set_marker((3, 0, np.degrees(pose[t, 2]) - 90))
        img.set_data(frame[t])
        text.set_text(f"{title}\nstep {t}/{len(pose) - 1}   crashes {len(ct)}")
        fig.canvas.draw()
        out.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
    plt.close(fig)
    return np.stack(out)


def _atomic_write(path: str, write):
    """Write through a temporary file in the same folder, renamed when complete."""
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=folder, suffix=os.path.splitext(path)[1])
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_mp4(path: str, rgb, fps: float):
    import imageio.v2 as imageio

    def w(tmp):
        with imageio.get_writer(tmp, format="FFMPEG", fps=fps, codec="libx264", quality=7,
                                macro_block_size=16) as wr:
            for f in rgb:
                wr.append_data(f)
    _atomic_write(path, w)


def write_gif(path: str, rgb, fps: float, scale: float):
    import imageio.v3 as iio
    from PIL import Image
    if scale != 1:
        size = (max(1, round(rgb.shape[2] * scale)), max(1, round(rgb.shape[1] * scale)))
        rgb = np.stack([np.asarray(Image.fromarray(f).resize(size, Image.LANCZOS)) for f in rgb])
    _atomic_write(path, lambda tmp: iio.imwrite(tmp, rgb, extension=".gif", duration=1000 / fps, loop=0))


# ---------------------------------------------------------------- the command
def _check_out(path: str | None):
    if path:
        folder = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(folder) or not os.access(folder, os.W_OK):
            raise UsageError(f"cannot write {path}: no writable folder {folder}")


def run(a: Args) -> int:
    if a.random == (a.run_dir is not None):
        raise UsageError("give a RUN_DIR or --random (not both)")
    if a.steps < 1 or a.fps <= 0 or a.gif_scale <= 0:
        raise UsageError("--steps, --fps and --gif-scale must be positive")
    if not a.out and not a.gif:
        raise UsageError("nothing to write: give --out and/or --gif")
    _check_out(a.out)
    _check_out(a.gif)
    from gcgjax import planner
    from gcgjax.graph import Graph

    key = jax.random.PRNGKey(0 if a.seed is None else a.seed)
    if a.random:
        world = a.env or "cluttered_hallway"
        env = envs.make(envs.split_name(world)[0], mode="reset")

        def act(obs, k):
            return jax.random.uniform(k, (env.action_dim,), minval=-1.0, maxval=1.0)
        title = f"random policy, {env.cfg.world}"
    else:
        cfg, params = load_run(Path(a.run_dir), a.seed)
        world = envs.split_name(a.env or cfg.train.env)[0]
        env = envs.make(world, mode="reset", reward=cfg.output)
        if tuple(env.obs_shape) != tuple(cfg.model.obs_shape):
            raise UsageError(f"world {world!r} observes {env.obs_shape}, the run's model {cfg.model.obs_shape}")
        graph = Graph(cfg)

        def act(obs, k):  # greedy: the planner's best first action, no exploration
            return planner.plan(cfg, graph, params, obs[None], k).action[0]
        title = f"{Path(a.run_dir).resolve().name}, {env.cfg.world}"
    if not 0 <= a.start < len(env.world.restarts):
        raise UsageError(f"--start {a.start}: the world has restart poses 0..{len(env.world.restarts) - 1}")
    pose, frame, crash, done = rollout(env, a.steps, key, a.start, act)
    rgb = frames(env, pose, frame, crash, done, title)
    if a.out:
        write_mp4(a.out, rgb, a.fps)
        print(f"wrote {a.out}: {len(rgb)} frames")
    if a.gif:
        write_gif(a.gif, rgb, a.fps, a.gif_scale)
        print(f"wrote {a.gif}: {len(rgb)} frames")
    print(f"video: {a.steps} steps, {int(crash.sum())} crashes, {int(done.sum())} episode ends")
    return 0


def main(argv=None) -> int:
    a = tyro.cli(with_field_help(Args), args=argv, prog="python -m experiments.video")
    try:
        return run(a)
    except (UsageError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
