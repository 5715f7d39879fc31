"""The Python outer loop of a run: compile, run chunks of scanned steps, log, checkpoint, resume.

Only this file does I/O; the learning itself is ``gcgjax.loop.Trainer.run_lanes`` (``run_chunk``
vmapped over seeds), sharded over devices when there are several. ``run`` takes a ``Config`` and the run's
``RunOptions``; it never parses flags. ``run_packed`` runs several runs whose configs differ only
in the decisions of ``gcgjax.lanes.TRACED`` as one program: lanes = (run, seed) pairs vmapped
together, each run writing its own folder exactly as ``run`` would (config.json, seed_<s>/,
checkpoints/ of its own seeds).

A log row is written every ``train.chunk_steps`` env steps and a checkpoint every
``train.checkpoint_every``. The device runs the next row while the host writes a row's logs (the
next call is started first, except after a row that saves: its carry is copied to the host, then
donated); a checkpoint's files are written in the background. The first row of a
process is run as a few short calls of the same scanned step, so a rate and an ETA appear seconds
after compiling (the full-size chunk compiles next, in the foreground: a compile thread would delay
or abort a prompt exit); the row's numbers are those of one full chunk (the same step repeated).
"""
from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gcgjax import compile_options, lanes, sharding
from gcgjax.logs import ProgressLog
from gcgjax.loop import Trainer, seed_keys
from gcgjax.planner import schedule
from gcgjax.run_options import RunOptions, run_record

PAPER_STEPS = 800_000
FIRST_CALL_MAX = 10  # env steps of the first call: a rate within seconds of compiling
GPU_INSTALL = 'pip install -U "jax[cuda12]"'


def checkpoint_manager(out: Path, background: bool = True):
    """The orbax manager of ``out/checkpoints`` (the last two kept). background: saves are async
    (``save(..., wait=False)`` waits only for the copy to the host; the files are written while
    the run goes on); False: every save writes its files before it returns."""
    import orbax.checkpoint as ocp

    # Orbax writes each step to a temporary directory and renames it when complete, so a kill
    # during a save leaves the previous checkpoint as the latest usable one.
    opts = ocp.CheckpointManagerOptions(max_to_keep=2, enable_async_checkpointing=background)
    return ocp.CheckpointManager(out.resolve() / "checkpoints", options=opts)


def save(mngr, step: int, carry, wait: bool = True) -> None:
    """Checkpoint ``carry`` at ``step``. wait=False returns once it is copied to the host (the
    carry may then be donated); ``mngr.wait_until_finished()`` waits for the files."""
    import orbax.checkpoint as ocp
    mngr.save(step, args=ocp.args.StandardSave(carry))
    if wait:
        mngr.wait_until_finished()


def restore(mngr, step: int, template):
    import orbax.checkpoint as ocp
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, template)
    return mngr.restore(step, args=ocp.args.StandardRestore(abstract))


class Runner:
    """The compiled pieces of one run: init and one chunk function per chunk length.

    seeds: one per lane. values: None (every lane runs ``cfg``), or the packed lanes' decisions
    ({name: i32[L]}, ``gcgjax.lanes.stack``; L = len(seeds)), ``cfg`` the group's static config.
    """

    def __init__(self, cfg, seeds: list[int], devices=None, values=None):
        self.cfg = cfg
        self.mesh = sharding.seed_mesh(len(seeds), devices)
        self.sharding = sharding.seed_sharding(self.mesh)
        # What a device's program runs: the compile options and the traced program may depend
        # on it (dot_merger and planner_kernel "auto").
        self.lanes_per_device = len(seeds) // (1 if self.mesh is None else self.mesh.size)
        self.trainer = Trainer(cfg, self.lanes_per_device)
        keys = np.asarray(seed_keys(seeds))
        self.values = {k: np.asarray(v) for k, v in (values or {}).items()}
        if any(v.shape != (len(seeds),) for v in self.values.values()):
            raise ValueError(f"lane values need one entry per seed ({len(seeds)})")
        self._init = jax.jit(lambda: jax.vmap(self.trainer.init)(keys), out_shardings=self.sharding)
        self._chunks: dict[int, object] = {}

    def init(self):
        return self._init()

    def _compile(self, spec, num_steps: int):
        values = self.values

        def chunk(c):
            return self.trainer.run_lanes(c, num_steps, values)

        fn = compile_options.jit(self.cfg, chunk, self.lanes_per_device,
                                 in_shardings=self.sharding,
                                 out_shardings=self.sharding, donate_argnums=0)
        return fn.lower(spec).compile()

    @staticmethod
    def _spec(carry):
        return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype,
                                                           sharding=getattr(x, "sharding", None)),
                            carry)

    def compiled(self, carry, num_steps: int):
        """The chunk function for ``num_steps`` steps of every seed, compiled ahead of time once
        per length (so the driver times running, not compiling)."""
        if num_steps not in self._chunks:
            self._chunks[num_steps] = self._compile(self._spec(carry), num_steps)
        return self._chunks[num_steps]

    def has_compiled(self, num_steps: int) -> bool:
        return num_steps in self._chunks

    def chunk(self, carry, num_steps: int):
        """Run ``num_steps`` steps of every seed: (carry, StepLog of [seeds, num_steps])."""
        return self.compiled(carry, num_steps)(carry)


class StopRequest:
    """SIGINT (Ctrl-C) / SIGTERM (a job scheduler): the first asks the loop to stop after the
    current chunk with a checkpoint; a second one gets the default action (terminate at once)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)
    NAMES = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM"}

    def __init__(self):
        self.signum: int | None = None
        self._old: dict = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():  # signals reach only it
            for s in self.SIGNALS:
                self._old[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)

    def _handle(self, signum, frame):
        self.signum = signum
        for s in self.SIGNALS:  # the next one is not caught: it ends the process at once
            signal.signal(s, signal.SIG_DFL)
        name = self.NAMES.get(signum, f"signal {signum}")
        sys.stderr.write(f"\ngcgjax: {name}: stopping after the current chunk, with a checkpoint "
                         f"({name} again stops at once, without one)\n")
        sys.stderr.flush()


def across_processes(*values: int) -> tuple[int, ...]:
    """Each of ``values``' max over the processes of a multi-process run (``--distributed``); the
    values themselves in a one-process run. The time cap and a stop signal reach each process on
    its own: decided alone, one process would save and stop while another started the next row,
    and both would then wait forever in their next collective."""
    if jax.process_count() == 1:
        return values
    from jax.experimental import multihost_utils
    got = np.asarray(multihost_utils.process_allgather(np.asarray(values, np.int32)))
    return tuple(int(v) for v in got.reshape(-1, len(values)).max(axis=0))


_connected = False


def connect(opts: RunOptions) -> None:
    """``jax.distributed.initialize()`` once when ``opts.distributed`` (before any device use)."""
    global _connected
    if opts.distributed and not _connected:
        jax.distributed.initialize()
        _connected = True


def first_call_steps(n: int) -> int:
    """Steps of the first call of a row of ``n``: the largest divisor of n up to
    FIRST_CALL_MAX (a divisor, so the row is a whole number of such calls)."""
    return max(d for d in range(1, min(FIRST_CALL_MAX, n) + 1) if n % d == 0)


def duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 2 * 3600:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def write_record(out: Path, opts: RunOptions, cfg, argv) -> None:
    """config.json (atomically: a kill never leaves half a file). On resume the first command
    line is kept and the config updated (only train.total_steps may have changed)."""
    path = out / "config.json"
    record = run_record(opts, cfg, argv)
    if opts.resume and path.is_file():
        old = json.loads(path.read_text())
        record["argv"] = old.get("argv", [])
        record["resumed_argv"] = old.get("resumed_argv", []) + [list(argv)]
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=2))
    os.replace(tmp, path)


def _concat(parts):
    """StepLogs of [S, n_i] -> one StepLog of [S, sum n_i]."""
    if len(parts) == 1:
        return parts[0]
    return type(parts[0])(*(np.concatenate(xs, axis=1) for xs in zip(*parts)))


@dataclass(frozen=True)
class Member:
    """One run of a packed group: its config, folder, options and command line (as recorded in its
    config.json, so ``gcgjax.train --resume --out OUT`` can continue it on its own)."""

    cfg: object
    out: Path
    opts: RunOptions
    argv: tuple = ()


def run(cfg, out: Path, opts: RunOptions, argv=()) -> int:
    """Train ``cfg`` for every seed of ``opts``, writing under ``out`` (checked by the caller).
    Returns the exit status: 0 done, 3 non-finite loss, 128 + signal number when stopped."""
    return run_packed([Member(cfg, out, opts, tuple(argv))])


def resume_step(member: Member):
    """The step a member continues from: its latest checkpoint under --resume, else None."""
    if not member.opts.resume:
        return None
    return checkpoint_manager(member.out).latest_step()


def run_packed(members: list[Member]) -> int:
    """Train several runs as ONE program: lanes = (member, seed) pairs, vmapped together.

    The members' configs must share ``gcgjax.lanes.group_key`` (they may differ only in the
    decisions of ``lanes.TRACED``) and continue from the same step (all fresh, or all resumed
    from equal checkpoints); ValueError otherwise. The first member's run options (time cap,
    progress bar) drive the loop. Returns the exit status as ``run``.
    """
    opts = members[0].opts
    connect(opts)
    lead = jax.process_index() == 0
    cfg = members[0].cfg  # the group's static config; the lanes carry what differs
    member_of_lane = [i for i, m in enumerate(members) for _ in m.opts.seed_values]
    seeds = [s for m in members for s in m.opts.seed_values]
    values = lanes.stack([m.cfg for m in members], member_of_lane) if len(members) > 1 else None
    bounds = np.cumsum([0] + [m.opts.seeds for m in members])
    parts_of = [slice(int(lo), int(hi)) for lo, hi in zip(bounds[:-1], bounds[1:])]
    mngrs = [checkpoint_manager(m.out) for m in members]
    starts = {mg.latest_step() if m.opts.resume else None for m, mg in zip(members, mngrs)}
    if len(starts) != 1:
        raise ValueError(f"packed runs must continue from one step, got {sorted(map(str, starts))}")
    t = cfg.train
    bar = None

    def say(*a, file=sys.stdout):
        if not lead:
            return
        if bar is not None:  # keep messages off the progress bar's line
            bar.write(" ".join(map(str, a)), file=file)
        else:
            print(*a, file=file, flush=True)

    resuming = starts != {None}
    if lead:
        for m in members:
            write_record(m.out, m.opts, m.cfg, m.argv)
    backend = jax.default_backend()
    names = ",".join(m.opts.variant for m in members)
    dest = members[0].out if len(members) == 1 else members[0].out.parent
    say(f"gcgjax: variant={names} env={t.env} ({t.env_mode}) seeds={members[0].opts.seed_values} "
        f"steps={t.total_steps:,} on {len(jax.devices())}x {jax.devices()[0].device_kind} "
        f"-> {dest}")
    if values:
        say(f"gcgjax: {len(members)} runs packed in one program, {len(seeds)} lanes; per-lane "
            f"decisions: {', '.join(values)}")
    say("gcgjax: compiling the training step (Alg. 1 as one XLA program; about a minute on a CPU, "
        "less with a warm XLA cache) ...")
    t_compile = time.perf_counter()
    runner = Runner(cfg, seeds, values=values)
    carry = runner.init()
    start = 0
    if resuming:
        start = int(next(iter(starts)))
        pieces = [restore(mg, start, jax.tree.map(lambda x, sl=sl: x[sl], carry))
                  for mg, sl in zip(mngrs, parts_of)]
        carry = pieces[0] if len(pieces) == 1 else jax.device_put(
            jax.tree.map(lambda *xs: jnp.concatenate(xs), *pieces), runner.sharding)
    first_row = min(t.chunk_steps, t.total_steps - start)
    # On a CPU the first row runs as short calls so a rate shows within seconds of compiling (a
    # second compile, of the full chunk, follows). An accelerator runs a whole row in seconds:
    # one compile only, which a run of a few minutes notices.
    first = first_row if backend != "cpu" else first_call_steps(first_row) if first_row > 0 else 0
    if first:
        runner.compiled(carry, first)
    say(f"gcgjax: compiled in {duration(time.perf_counter() - t_compile)}"
        + (f"; seeds sharded over {runner.mesh.size} devices" if runner.mesh else ""))
    logs_of = ([ProgressLog(m.out, m.opts.seed_values, dt=runner.trainer.env.dt,
                            resume_step=start, cars=t.cars) for m in members] if lead else None)

    def save_all(step):
        if len(members) == 1:  # the whole carry: no sliced copy of its replay
            return save(mngrs[0], step, carry, wait=False)
        for mg, sl in zip(mngrs, parts_of):
            save(mg, step, jax.tree.map(lambda x: x[sl], carry), wait=False)

    def launch(carry, k):
        """Start ``k`` steps from ``carry`` (donated); nothing waits: (carry, logs, start time)."""
        if not runner.has_compiled(k):
            say(f"gcgjax: compiling the {k}-step chunk ...")
        fn = runner.compiled(carry, k)
        t0 = time.perf_counter()
        return (*fn(carry), t0)

    def finish(launched, done_before):
        """Wait for a launched call: (carry, host logs, seconds), or None when a loss is not
        finite (said, with the step and the last good checkpoint)."""
        new_carry, logs, t0 = launched
        logs = sharding.gather(logs)
        seconds = time.perf_counter() - t0
        if not (np.isfinite(logs.loss).all() and np.isfinite(logs.grad_norm).all()):
            bad = int(np.argmax(~np.isfinite(logs.loss).all(axis=0)))
            where = ", ".join(str(m.out / "checkpoints") for m in members)
            say(f"error: non-finite loss at env step {done_before + bad + 1}; stopping. The last "
                f"good checkpoint (step {last_ckpt}) is kept in {where}.", file=sys.stderr)
            return None
        return new_carry, logs, seconds

    step, wall0, last_ckpt = start, time.perf_counter(), start
    ahead = None  # the next row's call, started before this row's logs are written
    ev = float("nan")  # the eval distance a checkpoint line shows (the lead process's logs)
    try:
        with StopRequest() as stop:
            while step < t.total_steps:
                n = min(t.chunk_steps, t.total_steps - step)
                calls = [first] * (n // first) if step == start and first < n else [n]
                parts, run_s = [], 0.0
                for i, k in enumerate(calls):
                    got = finish(ahead or launch(carry, k), step + sum(calls[:i]))
                    ahead = None
                    if got is None:
                        return 3
                    carry, logs, seconds = got
                    run_s += seconds
                    parts.append(logs)
                    if step == start and i == 0:
                        _first_rate(say, backend, k, run_s, t.total_steps - start - k,
                                    tiny=opts.preset == "tiny")
                        if lead and not opts.no_progress and bar is None:
                            from tqdm import tqdm
                            bar = tqdm(total=t.total_steps, initial=start, unit="step",
                                       dynamic_ncols=True, file=sys.stdout)
                logs = _concat(parts)
                step += n
                sps = n / max(run_s, 1e-9)
                late, signum = across_processes(
                    int(opts.max_minutes is not None
                        and time.perf_counter() - wall0 > 60 * opts.max_minutes),
                    stop.signum or 0)
                out_of_time, stopping = bool(late), signum > 0
                crossed = step // t.checkpoint_every > (step - n) // t.checkpoint_every
                saving = crossed or step == t.total_steps or out_of_time or stopping
                if not saving:  # the device runs the next row while the host logs this one
                    ahead = launch(carry, min(t.chunk_steps, t.total_steps - step))
                if lead:  # host work only: a device op would queue behind the next row's call
                    clock = runner.trainer.clock(step, np)
                    extra = dict(epsilon=float(schedule(cfg.explore.epsilon, clock, np)),
                                 sigma=float(schedule(cfg.explore.gaussian_sigma, clock, np)))
                    wall = time.perf_counter() - wall0
                    for log, sl in zip(logs_of, parts_of):
                        log.write(step, type(logs)(*(x[sl] for x in logs)), extra, wall, sps)
                    lane_names = [f"{members[j].opts.variant}/{s}" if values else str(s)
                                  for j, s in zip(member_of_lane, seeds)]
                    # a lane is stuck when one of its cars crashed on every step of the chunk
                    every = logs.crash.reshape(len(seeds), n, -1).all(axis=1).any(axis=-1)
                    stuck = [nm for nm, c in zip(lane_names, every) if c]
                    if stuck and n > 1:  # a car that crashes on every step learns nothing new
                        say(f"gcgjax: warning: the training car of seed(s) {stuck} crashed on "
                            f"every step of the chunk ending at step {step}", file=sys.stderr)
                    last = [e for log in logs_of for e in log.last_eval]
                    ev = np.nanmean(last) if not np.isnan(last).all() else float("nan")
                    if bar is not None:
                        bar.update(n)
                        bar.set_postfix_str(f"{sps:,.0f} env-steps/s/seed, eval {ev:.1f} m")
                if saving:
                    save_all(step)
                    last_ckpt = step
                    if bar is None:
                        say(f"gcgjax: step {step:,}/{t.total_steps:,}, {sps:,.1f} env-steps/s "
                            f"per seed, eval {ev:.1f} m, checkpoint saved")
                resume_hint = (f"python -m gcgjax.train --resume --out {members[0].out}"
                               if len(members) == 1 else "the same sweep command again")
                if stopping:
                    by = StopRequest.NAMES.get(signum, "a signal") + (
                        "" if stop.signum == signum else " (in another process)")
                    say(f"gcgjax: stopped by {by} at step {step:,} (checkpoint saved); continue "
                        f"with: {resume_hint}", file=sys.stderr)
                    return 128 + signum
                if out_of_time:
                    say(f"gcgjax: --max-minutes {opts.max_minutes} reached at step {step:,} "
                        f"(checkpoint saved); continue with: {resume_hint}")
                    break
    finally:
        for mg in mngrs:  # the last save's files complete, whatever ended the run
            mg.wait_until_finished()
        if bar is not None:
            bar.close()
            bar = None
        for log in logs_of or ():
            log.close()
    if lead:
        for m, log in zip(members, logs_of):
            summary(log, m.opts.seed_values, time.perf_counter() - wall0, step - start)
    return 0


def _first_rate(say, backend: str, steps: int, seconds: float, remaining: int,
                tiny: bool) -> None:
    """The rate of the first short call and what it means for this run, on a line of its own."""
    sps = steps / max(seconds, 1e-9)
    say(f"gcgjax: first {steps} env steps: {sps:,.1f} env-steps/s per seed -> the remaining "
        f"{remaining:,} steps take ~{duration(remaining / sps)} at this rate")
    if backend == "cpu":
        say(f"gcgjax: no GPU found, running on CPU: the paper's {PAPER_STEPS:,} steps with this "
            f"config would take ~{duration(PAPER_STEPS / sps)} here. "
            + ("" if tiny else "A quick look: --preset=tiny; ")
            + f"a time cap: --max-minutes=N (stops with a checkpoint; --resume continues); an "
            f"NVIDIA GPU: {GPU_INSTALL}")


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
