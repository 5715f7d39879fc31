"""Offline learning: train a variant from a stored replay, with no environment interaction.

    python -m gcgjax.offline --from-replay runs/ours --variant dql --updates 100000 --out runs/dql_off
    python -m gcgjax.offline --from-replay runs/ours --variant dql --preset tiny --updates 200 \
        --out runs/off -- --train.batch-size 16          # Config overrides after --

The replay is the ``replay`` of one seed's ``Carry`` in the run's latest checkpoint (``--seed``, an
index into the run's seeds). ``learner.update`` runs on minibatches drawn from it, ``--chunk``
updates per scanned, compiled call; the target network is copied every
``train.target_update_every * train.updates_per_step`` updates (the online schedule's update count).
The same path serves real-robot logs once they are written as such a replay.

What carries over from the source run, and what must match:

- The buffer stores each env step once (frame, first, action, reward, crash, done); windows are cut
  at sampling time. So a target variant with any horizon H / label horizon N reads the same stored
  arrays through its own ``Replay`` view (its ``window = max(H, N)``): only windows that fit wholly
  in the stored steps are sampled, and a prioritized (D6) view uses the crash ring of the source.
  The frame size, frame stack, action size and capacity must equal the source's (checked).
- Rewards were stored in the source's convention (collision: 0, -1 on a crash; value: speed, 0 on a
  crash). They are rewritten for the target variant's from the stored crash flags and the source
  world's speed, so a value model (DQL) can learn from a collision model's data.

Writes ``OUT/params`` (the TrainState, orbax), ``OUT/offline.json`` (source, variant, updates) and
``OUT/progress.csv`` (mean loss per chunk). Bad input: one message, exit status 2.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gcgjax import compile_options, learner
from gcgjax.config import Config
from gcgjax.replay import Replay, ReplayState
from gcgjax.run_options import split_passthrough


def target_config(variant: str, preset: str, overrides: list[str], source: Config) -> Config:
    """The variant to train (preset and tyro overrides applied), on the source run's world."""
    import dataclasses

    import tyro

    from envs.cli_help import with_field_help
    from gcgjax import config as config_mod
    from gcgjax import presets, variants

    base = presets.apply(preset, variants.get(variant))
    base = dataclasses.replace(base, train=dataclasses.replace(
        base.train, env=source.train.env, env_mode=source.train.env_mode,
        replay_capacity=source.train.replay_capacity))
    if not overrides:
        return base
    try:
        return tyro.cli(with_field_help(config_mod.Config), default=base,
                        args=overrides, prog="gcgjax.offline")
    except SystemExit as e:
        raise ValueError(f"bad Config override(s) {overrides}") from e


def replay_view(cfg: Config, source: Config) -> Replay:
    """The target variant's window sizes over the source's stored arrays."""
    if tuple(cfg.model.obs_shape) != tuple(source.model.obs_shape):
        raise ValueError(f"observation {cfg.model.obs_shape} differs from the replay's "
                         f"{source.model.obs_shape}")
    if cfg.model.action_dim != source.model.action_dim:
        raise ValueError(f"action_dim {cfg.model.action_dim} differs from the replay's "
                         f"{source.model.action_dim}")
    h, w, f = source.model.obs_shape
    return Replay(capacity=source.train.replay_capacity, frame_shape=(h, w),
                  action_dim=source.model.action_dim, frame_stack=f, horizon=cfg.horizon,
                  label_horizon=cfg.label_steps, cars=source.train.cars)


def relabel(buf: ReplayState, output: str, speed: float) -> ReplayState:
    """Rewards in the target's convention, from the stored crash flags (the env's rule)."""
    crash = buf.crash.astype(jnp.float32)
    reward = -crash if output == "collision" else speed * (1.0 - crash)
    return buf._replace(rewards=reward.astype(jnp.float32))


def make_chunk(cfg: Config, view: Replay, num_updates: int):
    """A jitted fn (state, buf, key) -> (state, losses f32[num_updates]): scanned updates."""
    t = cfg.train
    period = t.target_update_every * t.updates_per_step

    def chunk(state, buf, key):
        def one(state, k):
            k_sample, k_update = jax.random.split(k)
            batch = view.sample(buf, k_sample, t.batch_size, cfg.obs_steps, cfg.prioritized)
            state, m = learner.update(cfg, state, batch, k_update)
            state = learner.follow_target(cfg, state, state.n_updates % period == 0)
            return state, m["loss"]

        return jax.lax.scan(one, state, jax.random.split(key, num_updates))

    return compile_options.jit(cfg, chunk)


def init_state(cfg: Config, key_seed: int) -> learner.TrainState:
    """The fresh TrainState an offline run of ``key_seed`` starts from."""
    k_init = jax.random.split(jax.random.key(key_seed))[0]
    return jax.jit(lambda k: learner.init(cfg, k))(k_init)  # jitted: eager init is slow on CPU


def train_offline(run_dir: Path, variant: str, updates: int, out: Path, *, seed_index: int = 0,
                  preset: str = "full", overrides: list[str] = (), chunk: int = 1000,
                  key_seed: int = 0, say=print) -> dict:
    """Train ``variant`` for ``updates`` gradient steps on the replay of seed ``seed_index`` of
    ``run_dir``; save under ``out``. Returns offline.json's content. Raises ValueError."""
    import envs
    from gcgjax.driver import save
    from gcgjax.runs import load, seed_slice

    if updates < 1 or chunk < 1:
        raise ValueError(f"--updates and --chunk must be >= 1, got {updates}, {chunk}")
    run = load(Path(run_dir))
    if not 0 <= seed_index < run.meta["seeds"]:
        raise ValueError(f"--seed {seed_index}: the run has {run.meta['seeds']} seed(s)")
    cfg = target_config(variant, preset, list(overrides), run.cfg)
    view = replay_view(cfg, run.cfg)
    speed = envs.make(run.cfg.train.env, mode=run.cfg.train.env_mode).cfg.speed
    buf = relabel(seed_slice(run.carry.replay, seed_index), cfg.output, speed)
    if not bool(view.can_sample(buf)):
        raise ValueError(f"{run_dir}: the replay holds {int(buf.count)} steps, fewer than one "
                         f"window of {view.window + 1}")
    state = init_state(cfg, key_seed)
    key = jax.random.split(jax.random.key(key_seed))[1]
    init_params = state.params
    rows, done = [], 0
    fns = {}
    while done < updates:
        n = min(chunk, updates - done)
        if n not in fns:
            fns[n] = make_chunk(cfg, view, n)
        key, k = jax.random.split(key)
        state, losses = fns[n](state, buf, k)
        losses = np.asarray(losses)
        if not np.isfinite(losses).all():
            raise FloatingPointError(f"non-finite loss after {done} updates; nothing saved")
        done += n
        rows.append(dict(updates=done, loss=float(losses.mean())))
        say(f"offline: {done}/{updates} updates, mean loss {rows[-1]['loss']:.5g}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    save(_params_manager(out), done, state)
    with open(out / "progress.csv", "w", newline="") as f:
        w = csv.DictWriter(f, ["updates", "loss"])
        w.writeheader()
        w.writerows(rows)
    from gcgjax.config import config_to_dict
    meta = dict(source=str(run_dir), source_step=run.step, source_variant=run.meta["variant"],
                seed_index=seed_index, variant=variant, preset=preset, overrides=list(overrides),
                updates=done, replay_steps=int(buf.count), config=config_to_dict(cfg))
    (out / "offline.json").write_text(json.dumps(meta, indent=2))
    changed = any(bool(jnp.any(a != b)) for a, b in zip(jax.tree.leaves(init_params),
                                                        jax.tree.leaves(state.params)))
    say(f"offline: saved {out / 'params'} (params changed: {changed})")
    return meta


def load_params(out: Path):
    """(cfg, params) of an offline run saved by ``train_offline``."""
    from gcgjax.driver import restore
    from gcgjax.config import config_from_dict

    meta = json.loads((Path(out) / "offline.json").read_text())
    cfg = config_from_dict(meta["config"])
    template = jax.eval_shape(lambda k: learner.init(cfg, k), jax.random.key(0))
    mngr = _params_manager(Path(out))
    state = restore(mngr, mngr.latest_step(), template)
    return cfg, state.params


def _params_manager(out: Path):
    import orbax.checkpoint as ocp
    opts = ocp.CheckpointManagerOptions(max_to_keep=1, enable_async_checkpointing=False)
    return ocp.CheckpointManager(out.resolve() / "params", options=opts)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    argv, overrides = split_passthrough(argv)
    p = argparse.ArgumentParser(prog="python -m gcgjax.offline", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--from-replay", required=True, metavar="RUN_DIR",
                   help="a run directory with a checkpoint (its replay is the data)")
    p.add_argument("--variant", default="dql", help="the variant to train (gcgjax.variants)")
    p.add_argument("--preset", default="full", help="full or tiny (batch size, planner samples)")
    p.add_argument("--updates", type=int, required=True, help="gradient steps")
    p.add_argument("--out", required=True, help="directory for params, progress.csv, offline.json")
    p.add_argument("--seed", type=int, default=0, help="which of the run's seeds' replay to use")
    p.add_argument("--chunk", type=int, default=1000, help="updates per compiled scan call")
    a = p.parse_args(argv)
    out = Path(a.out)
    if out.exists() and (not out.is_dir() or (out / "offline.json").exists()):
        print(f"error: --out {out}: exists and is not an empty directory for a new run",
              file=sys.stderr)
        return 2
    try:
        train_offline(Path(a.from_replay), a.variant, a.updates, out, seed_index=a.seed,
                      preset=a.preset, overrides=overrides, chunk=a.chunk)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except FloatingPointError as e:
        print(f"error: {e}", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
