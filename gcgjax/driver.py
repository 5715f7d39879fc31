"""The Python outer loop of a run: compile, run chunks of scanned steps, log, checkpoint, resume.

Only this file does I/O; the learning itself is ``gcgjax.loop.Trainer.run_chunk`` vmapped over
seeds (and sharded over devices when there are several).
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from gcgjax import sharding
from gcgjax.logs import ProgressLog
from gcgjax.loop import Trainer, seed_keys
from gcgjax.planner import schedule


def checkpoint_manager(out: Path):
    import orbax.checkpoint as ocp

    # Orbax writes each step to a temporary directory and renames it when complete, so a kill
    # during a save leaves the previous checkpoint as the latest usable one.
    opts = ocp.CheckpointManagerOptions(max_to_keep=2, enable_async_checkpointing=False)
    return ocp.CheckpointManager(out.resolve() / "checkpoints", options=opts)


def save(mngr, step: int, carry) -> None:
    import orbax.checkpoint as ocp
    mngr.save(step, args=ocp.args.StandardSave(carry))
    mngr.wait_until_finished()


def restore(mngr, step: int, template):
    import orbax.checkpoint as ocp
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, template)
    return mngr.restore(step, args=ocp.args.StandardRestore(abstract))


class Runner:
    """The compiled pieces of one run: init and one chunk function per chunk length."""

    def __init__(self, cfg, seeds: list[int], devices=None):
        self.cfg = cfg
        self.trainer = Trainer(cfg)
        self.mesh = sharding.seed_mesh(len(seeds), devices)
        self.sharding = sharding.seed_sharding(self.mesh)
        keys = np.asarray(seed_keys(seeds))
        self._init = jax.jit(lambda: jax.vmap(self.trainer.init)(keys), out_shardings=self.sharding)
        self._chunks = {}

    def init(self):
        return self._init()

    def compiled(self, carry, num_steps: int):
        """The chunk function for ``num_steps`` steps of every seed, compiled ahead of time once
        per length (so the driver times running, not compiling)."""
        if num_steps not in self._chunks:
            fn = jax.jit(jax.vmap(lambda c: self.trainer.run_chunk(c, num_steps)),
                         in_shardings=self.sharding, out_shardings=self.sharding,
                         donate_argnums=0)
            self._chunks[num_steps] = fn.lower(carry).compile()
        return self._chunks[num_steps]

    def chunk(self, carry, num_steps: int):
        """Run ``num_steps`` steps of every seed: (carry, StepLog of [seeds, num_steps])."""
        return self.compiled(carry, num_steps)(carry)


def run(cfg, out: Path, flags) -> int:
    """Train ``cfg`` for every seed, writing under ``out``. Returns the exit status."""
    if flags.distributed:
        jax.distributed.initialize()
    lead = jax.process_index() == 0
    seeds = list(range(flags.seed_offset, flags.seed_offset + flags.seeds))
    t = cfg.train
    runner = Runner(cfg, seeds)
    carry = runner.init()
    mngr = checkpoint_manager(out)
    start = 0
    if flags.resume and mngr.latest_step() is not None:
        start = int(mngr.latest_step())
        carry = restore(mngr, start, carry)
    elif lead:
        from gcgjax.train import config_to_dict
        meta = dict(variant=flags.variant, seeds=len(seeds), seed_offset=flags.seed_offset,
                    argv=sys.argv[1:], config=config_to_dict(cfg))
        (out / "config.json").write_text(json.dumps(meta, indent=2))

    backend = jax.default_backend()
    say = print if lead else (lambda *a, **k: None)
    say(f"gcgjax: variant={flags.variant} env={t.env} ({t.env_mode}) seeds={seeds} "
        f"steps={t.total_steps} on {len(jax.devices())}x {jax.devices()[0].device_kind}"
        + (f", seeds sharded over {runner.mesh.size} devices" if runner.mesh else ""))
    if backend == "cpu":
        say("gcgjax: no GPU found — running on CPU; the full run's time is estimated below.")
    log = ProgressLog(out, seeds, dt=runner.trainer.env.dt, resume_step=start) if lead else None

    bar = None
    if lead and not flags.no_progress:
        from tqdm import tqdm
        bar = tqdm(total=t.total_steps, initial=start, unit="step", dynamic_ncols=True,
                   file=sys.stdout)
    step, wall0, last_ckpt = start, time.perf_counter(), start
    try:
        while step < t.total_steps:
            n = min(t.chunk_steps, t.total_steps - step)
            chunk = runner.compiled(carry, n)
            t0 = time.perf_counter()
            new_carry, logs = chunk(carry)
            logs = sharding.gather(logs)
            dt = time.perf_counter() - t0
            if not (np.isfinite(logs.loss).all() and np.isfinite(logs.grad_norm).all()):
                bad = int(np.argmax(~np.isfinite(logs.loss).all(axis=0)))
                say(f"error: non-finite loss at env step {step + bad + 1}; stopping. The last good "
                    f"checkpoint (step {last_ckpt}) is kept in {out / 'checkpoints'}.",
                    file=sys.stderr)
                return 3
            carry, step = new_carry, step + n
            sps = n / max(dt, 1e-9)
            if lead:
                extra = dict(epsilon=float(schedule(cfg.explore.epsilon, step)),
                             sigma=float(schedule(cfg.explore.gaussian_sigma, step)))
                log.write(step, logs, extra, time.perf_counter() - wall0, sps)
                stuck = [s for s, c in zip(seeds, logs.crash.all(axis=1)) if c]
                if stuck and n > 1:  # a car that crashes on every step learns nothing new
                    say(f"gcgjax: warning: the training car of seed(s) {stuck} crashed on every "
                        f"step of the chunk ending at step {step}", file=sys.stderr)
                if bar is not None:
                    bar.update(n)
                    ev = np.nanmean(log.last_eval) if not np.isnan(log.last_eval).all() else float("nan")
                    bar.set_postfix_str(f"{sps:,.0f} env-steps/s/seed, eval {ev:.1f} m")
                if backend == "cpu" and step - start == n:
                    say(f"gcgjax: CPU speed {sps:,.1f} env-steps/s per seed: this run "
                        f"({t.total_steps:,} steps) takes ~{t.total_steps / sps / 3600:.2f} h; the "
                        f"paper's 800,000 steps with this config would take "
                        f"~{8e5 / sps / 3600:.1f} h here. A GPU is the place for full runs.")
            out_of_time = (flags.max_minutes is not None
                           and time.perf_counter() - wall0 > 60 * flags.max_minutes)
            crossed = step // t.checkpoint_every > (step - n) // t.checkpoint_every
            if crossed or step == t.total_steps or out_of_time:
                save(mngr, step, carry)
                last_ckpt = step
            if out_of_time:
                say(f"gcgjax: --max-minutes {flags.max_minutes} reached at step {step}; "
                    f"continue with --resume --out {out}")
                break
    finally:
        if bar is not None:
            bar.close()
        if log is not None:
            log.close()
    if lead:
        summary(log, seeds, time.perf_counter() - wall0, step - start)
    return 0


def summary(log: ProgressLog, seeds, wall: float, steps: int) -> None:
    from gcgjax.logs import read_progress
    print(f"\ngcgjax: done — {steps:,} env steps per seed × {len(seeds)} seeds in {wall:.1f} s "
          f"({steps * len(seeds) / max(wall, 1e-9):,.0f} env-steps/s in total)")
    for s, d in zip(seeds, log.dirs):
        rows = read_progress(d / "progress.csv")
        ev = [float(r["eval_distance_m"]) for r in rows if r["eval_distance_m"]]
        tail = ev[-10:]
        print(f"  seed {s}: episodes {rows[-1]['episodes'] if rows else 0}, eval distance "
              f"(mean of last {len(tail)} chunks) "
              f"{(np.mean(tail) if tail else float('nan')):.1f} m  -> {d / 'progress.csv'}")
