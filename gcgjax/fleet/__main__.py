"""The command line: ``python -m gcgjax.fleet --actors 4 [--ray ADDRESS] [flags]``.

Starts one learner and ``--actors`` cars as Ray actors (a local Ray instance, or the cluster at
``--ray``), runs until the learner has ``--total-steps`` transitions, restarting any car whose
process dies, then checkpoints and prints the final greedy evaluation. Rerun with the same
``--out`` to resume from the learner's checkpoint (and the same ``--outbox-dir``, if given, so
the cars resend the chunks that checkpoint lacks). Bad input: one message, exit status 2.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m gcgjax.fleet", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--variant", default="collision_nobootstrap", help="a gcgjax.variants name")
    p.add_argument("--preset", default="full", help="full or tiny")
    p.add_argument("--env", default=None, help="world, e.g. empty_hallway")
    p.add_argument("--actors", type=int, default=1, help="cars driving in parallel")
    p.add_argument("--chunk", type=int, default=25, help="control steps per chunk sent")
    p.add_argument("--pace", choices=["realtime", "free"], default="free",
                   help="realtime: one step per dt (4 Hz); free: as fast as the car computes")
    p.add_argument("--mode", choices=["async", "lockstep"], default="async",
                   help="lockstep: the learner trains each chunk's rounds before the car goes on")
    p.add_argument("--crash-signal", choices=["sim", "detector"], default="sim",
                   help="the simulator's crash flag, or the IMU/encoder detector")
    p.add_argument("--publish-every", type=int, default=10, help="update rounds per publish")
    p.add_argument("--total-steps", type=int, default=None, help="transitions to learn from")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="run directory (learner checkpoints, summary)")
    p.add_argument("--outbox-dir", default=None, metavar="DIR",
                   help="keep each car's unconfirmed chunks on disk in DIR/car_<id> (on the "
                        "car's machine; tied to this run), so a restarted car resends them "
                        "(default: in the car's memory only)")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="Ray cluster address (default: start a local instance)")
    return p


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    from gcgjax import presets, variants
    try:
        cfg = presets.apply(a.preset, variants.get(a.variant))
        t = cfg.train
        if a.env:
            t = dataclasses.replace(t, env=a.env)
        if a.total_steps:
            t = dataclasses.replace(t, total_steps=a.total_steps)
        # As gcgjax.train: the replay never needs more than the run's steps (+ a window a car).
        t = dataclasses.replace(t, replay_capacity=min(t.replay_capacity, t.total_steps + 1))
        cfg = dataclasses.replace(cfg, train=t)
        import envs
        envs.make(t.env, mode=t.env_mode, reward=cfg.output)
        if a.actors < 1 or a.chunk < 1 or a.publish_every < 1:
            raise ValueError("--actors, --chunk and --publish-every must be >= 1")
        outbox = None if a.outbox_dir is None else Path(a.outbox_dir)
        if outbox is not None:
            outbox.mkdir(parents=True, exist_ok=True)
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
    except (ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2

    import ray

    from gcgjax.fleet import cluster
    from gcgjax.fleet.evaluate import eval_distances
    ray.init(address=a.ray, include_dashboard=False)
    learner = cluster.start_learner(cfg, a.actors, a.chunk, out, a.seed, a.mode,
                                    a.publish_every)
    cars = {i: cluster.start_car(cfg, i, a.chunk, a.seed, a.pace, a.crash_signal,
                                 num_cpus=0.5, outbox_dir=outbox) for i in range(a.actors)}
    runs = {i: c.run.remote() for i, c in cars.items()}
    try:
        stats = cluster.supervise(cfg, cars, runs, learner, cfg.train.total_steps, a.chunk,
                                  a.seed, a.pace, a.crash_signal, car_cpus=0.5, outbox_dir=outbox)
    except cluster.CarFailed as e:  # e.g. --outbox-dir holding another run's chunks
        print(f"error: {e}", file=sys.stderr)
        ray.shutdown()
        return 2
    for c in cars.values():
        c.stop.remote()
    ray.get(learner.checkpoint.remote())
    import jax
    ev = eval_distances(cfg, ray.get(learner.params.remote()), jax.random.key(a.seed + 1))
    stats = ray.get(learner.stats.remote())
    stats.pop("received"), stats.pop("staleness")
    stats["eval_distance_m"] = float(ev.mean()) if ev.size else float("nan")
    (out / "fleet_summary.json").write_text(json.dumps(stats, indent=2, default=list))
    print(f"fleet: done - {stats['steps']:,} transitions from {a.actors} car(s), "
          f"{stats['n_updates']:,} updates in {stats['wall']:.1f} s; greedy eval "
          f"{stats['eval_distance_m']:.1f} m per episode -> {out / 'fleet_summary.json'}")
    ray.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
