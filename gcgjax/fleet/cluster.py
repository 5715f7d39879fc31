"""Starting a fleet on a Ray cluster: the named learner actor and N car actors, and supervision.

    learner = start_learner(cfg, cars=4, chunk=25, out=Path("runs/fleet"))
    handles = [start_car(cfg, i, chunk=25) for i in range(4)]
    runs = {i: h.run.remote() for i, h in enumerate(handles)}
    supervise(...)   # restarts a car whose process died; it resumes its sequence numbers

With ``outbox_dir`` each car also keeps its unconfirmed chunks on disk (``outbox_dir/car_<id>``),
so a car restarted after its process died resends them even if the learner restarted too.

A learner started with the same ``out`` resumes from ``out/learner`` (its orbax checkpoints).
"""
from __future__ import annotations

import time
from pathlib import Path

from gcgjax.config import Config
from gcgjax.fleet.actor import CarServer
from gcgjax.fleet.learner import FleetSizes, LearnerServer, per_car_capacity

LEARNER_NAME = "gcgjax-learner"


class CarFailed(RuntimeError):
    """A car's run raised (not a dead process, which ``supervise`` restarts): restarting it would
    raise again, e.g. an outbox holding another run's chunks."""


def start_learner(cfg: Config, cars: int, chunk: int, out: Path | None, seed: int = 0,
                  mode: str = "async", publish_every: int = 1, rounds_per_call: int = 1,
                  checkpoint_every: int | None = None, name: str = LEARNER_NAME,
                  num_gpus: float | None = None, num_cpus: float = 1):
    """The learner as a named Ray actor (on a GPU when the cluster has one)."""
    import ray
    if num_gpus is None:
        num_gpus = 1 if ray.cluster_resources().get("GPU", 0) >= 1 else 0
    sizes = FleetSizes(cars=cars, chunk=chunk, capacity=per_car_capacity(cfg, cars))
    ckpt = None if out is None else str(Path(out).resolve() / "learner")
    cls = ray.remote(max_concurrency=8, num_cpus=num_cpus, num_gpus=num_gpus)(LearnerServer)
    return cls.options(name=name).remote(cfg, sizes, seed, ckpt, mode, publish_every,
                                         rounds_per_call, checkpoint_every)


def start_car(cfg: Config, actor_id: int, chunk: int, seed: int = 0, pace: str = "free",
              crash_signal: str = "sim", name: str = LEARNER_NAME,
              num_cpus: float = 1, outbox_dir: Path | None = None):
    """Car ``actor_id`` as a Ray actor; call ``.run.remote(num_chunks)`` to drive.

    outbox_dir: keep the car's unconfirmed chunks on disk in ``outbox_dir/car_<actor_id>`` (a
    path on the car's machine), so a car started again after a crash resends them."""
    import ray
    cls = ray.remote(max_concurrency=2, num_cpus=num_cpus)(CarServer)
    own = None if outbox_dir is None else str(Path(outbox_dir).resolve() / f"car_{actor_id}")
    return cls.remote(cfg, actor_id, chunk, seed, name, pace, crash_signal, own)


def supervise(cfg: Config, cars: dict, runs: dict, learner, total_steps: int, chunk: int,
              seed: int = 0, pace: str = "free", crash_signal: str = "sim",
              car_cpus: float = 1, outbox_dir: Path | None = None, report=print,
              every: float = 5.0) -> dict:
    """Wait until the learner has ``total_steps`` transitions; restart any car that died (on
    its ``outbox_dir``, so it resends what the dead one had not seen checkpointed)."""
    import ray
    last = time.perf_counter()
    restarts = {i: 0 for i in cars}
    while True:
        stats = ray.get(learner.stats.remote())
        if stats["steps"] >= total_steps:
            return stats
        done, _ = ray.wait(list(runs.values()), timeout=0.5, num_returns=1)
        for ref in done:
            i = next(k for k, v in runs.items() if v == ref)
            try:
                ray.get(ref)
            except ray.exceptions.RayActorError:
                report(f"fleet: car {i} died; restarting it")
            except ray.exceptions.RayTaskError as e:
                cause = getattr(e, "cause", None) or e
                raise CarFailed(f"car {i} stopped: {type(cause).__name__}: {cause}") from e
            restarts[i] += 1  # a fresh key stream: the restarted car does not replay its past
            cars[i] = start_car(cfg, i, chunk, seed + 1_000_003 * restarts[i], pace, crash_signal,
                                num_cpus=car_cpus, outbox_dir=outbox_dir)
            runs[i] = cars[i].run.remote()
        if time.perf_counter() - last > every:
            last = time.perf_counter()
            report(f"fleet: {stats['steps']:,} transitions, {stats['n_updates']:,} updates, "
                   f"version {stats['version']}, staleness {stats['staleness_mean']:.2f}")
