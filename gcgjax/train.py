"""The command line: ``python -m gcgjax.train --variant=collision_nobootstrap [flags]``.

tyro parses ``RunOptions`` (``gcgjax.run_options``: --variant, --preset, --env, --mode, --seeds,
--seed-offset, --total-steps, --out, --resume, --max-minutes, --no-progress, --distributed) and
every ``Config`` field (``--horizon 8 --planner.num-samples 1024 --train.batch-size 64``) in one
parser; the variant and preset pick the Config's defaults, ``--resume`` the saved run's. ``--help``
lists every flag with its choices.

Exit status: 2 = bad input (one message, nothing written); 3 = a non-finite loss stopped the run
(the last good checkpoint is kept); 130 / 143 = stopped by SIGINT (Ctrl-C) / SIGTERM after the
current chunk, with a checkpoint to ``--resume`` from. Nothing imports this module.
"""
from __future__ import annotations

import contextlib
import dataclasses
import io
import os
import re
import sys
import time
import uuid
from pathlib import Path

PROG = "python -m gcgjax.train"
DESCRIPTION = ("Train a GCG variant (Kahn et al. 2018, Alg. 1) in a simulated hallway. "
               "Exit status: 2 bad input (nothing written), 3 non-finite loss (last good "
               "checkpoint kept), 130 / 143 stopped by SIGINT / SIGTERM after the current chunk (continue with "
               "--resume --out DIR).")


class UsageError(Exception):
    """Bad input from the user: one message, exit status 2 (empty: tyro printed it already)."""


def _quiet_optional_backends() -> None:
    """Import ``mujoco.mjx.warp`` with its two "Failed to import (mujoco_)warp: ..." lines dropped.

    It prints them to stdout whenever the optional warp-lang package is absent; gcgjax never uses
    warp (the camera is ``mjx.ray``), so that is noise. Anything else it prints is passed on.
    """
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            import mujoco.mjx.warp  # noqa: F401
    except ImportError:
        pass
    finally:
        noise = re.compile(r"^Failed to import (mujoco_)?warp: ")
        for line in buf.getvalue().splitlines():
            if not noise.match(line):
                print(line)


def _tyro(cls, argv: list[str], default, **kw):
    import tyro

    from envs.cli_help import with_field_help
    try:
        return tyro.cli(with_field_help(cls), args=argv, default=default, prog=PROG,
                        description=DESCRIPTION, **kw)
    except SystemExit as e:
        if e.code:  # tyro printed its message (unknown flag, bad value)
            raise UsageError("") from None
        raise  # --help
    except (ValueError, TypeError) as e:  # a dataclass refused the value
        raise UsageError(str(e)) from None


def _flag(path: str) -> str:
    return "--" + path.replace("_", "-")


def _first_difference(a, b, prefix: str = ""):
    """(dotted field path, value in a, value in b) of the first field where a and b differ."""
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if dataclasses.is_dataclass(x):
            d = _first_difference(x, y, f"{prefix}{f.name}.")
            if d:
                return d
        elif x != y:
            return f"{prefix}{f.name}", x, y
    return None


def resolve(argv: list[str]):
    """argv -> (RunOptions, Config). Raises UsageError on bad input; writes nothing."""
    import envs
    from gcgjax import budget, presets, variants
    from gcgjax.run_options import FIXED_ON_RESUME, CommandLine, RunOptions, load_run

    # Pass 1: only the run options, to know which Config the flags start from.
    pre, _ = _tyro(RunOptions, [a for a in argv if a not in ("-h", "--help")], RunOptions(),
                   return_unknown_args=True)
    if pre.resume:
        try:
            meta, base = load_run(Path(pre.out))
        except ValueError as e:
            raise UsageError(str(e)) from None
        # The saved values become the defaults (--resume and --out are in argv again).
        run_default = RunOptions(variant=meta["variant"], preset=meta.get("preset", pre.preset),
                                 seeds=meta["seeds"], seed_offset=meta["seed_offset"])
    else:
        try:
            base = presets.apply(pre.preset, variants.get(pre.variant))
        except ValueError as e:
            raise UsageError(str(e)) from None
        run_default = RunOptions()
    # Pass 2: everything, on those defaults (what --help shows).
    args = _tyro(CommandLine, argv, CommandLine(run_default, base))
    opts, cfg = args.run, args.config

    t = cfg.train
    name = opts.env if opts.env is not None else t.env
    world, fixed_mode = envs.split_name(name)
    if fixed_mode and opts.mode and opts.mode != fixed_mode:
        raise UsageError(f"--env={name} fixes the mode to {fixed_mode!r}, but --mode={opts.mode} "
                         f"was given; drop one of them")
    mode = fixed_mode or opts.mode or t.env_mode
    try:
        t = dataclasses.replace(t, env=world, env_mode=mode)
        if opts.total_steps is not None:
            t = dataclasses.replace(t, total_steps=opts.total_steps)
        if not opts.resume:  # the buffer never needs more than the run's steps
            t = dataclasses.replace(t, replay_capacity=min(
                t.replay_capacity, (t.total_steps + 1) * t.cars))
        cfg = dataclasses.replace(cfg, train=t)
        envs.make(world, mode=mode, reward=cfg.output)  # unknown world / bad mode -> ValueError
        budget.check_ranges(cfg)
    except (ValueError, TypeError) as e:
        raise UsageError(str(e)) from None

    if opts.resume:
        why = (f"--resume continues the run in {opts.out} as it was saved; only --total-steps and "
               f"--max-minutes may change (start a new run in another --out to change the rest)")
        for name in FIXED_ON_RESUME:
            if name in meta and getattr(opts, name) != meta[name]:
                raise UsageError(f"{_flag(name)}={getattr(opts, name)} differs from the saved "
                                 f"value {meta[name]!r}. {why}")
        saved = dataclasses.replace(base, train=dataclasses.replace(
            base.train, total_steps=cfg.train.total_steps))  # the one field that may change
        diff = _first_difference(cfg, saved)
        if diff:
            path, given, was = diff
            flag = {"train.env": "--env", "train.env_mode": "--mode"}.get(path, _flag(path))
            raise UsageError(f"{flag}={given} differs from the saved value {was!r}. {why}")
    return opts, cfg


def default_out(variant: str, when: float | None = None) -> Path:
    """runs/VARIANT-YYYYmmdd-HHMMSS of ``when`` (epoch seconds; default now, local time)."""
    return Path(f"runs/{variant}-{time.strftime('%Y%m%d-%H%M%S', time.localtime(when))}")


_PROBE = ".write-test"
"""The start of ``prepare_out``'s probe files' names (written and deleted at once)."""


def prepare_out(opts, when: float | None = None, lead: bool = True) -> Path:
    """Create/check the run folder (after every other check, before any compute). UsageError.
    ``when``: the time that names the default folder when no --out is given (default now);
    ``lead``: whether this process says which folder that is (one line for a whole run)."""
    if opts.out is None:
        out = default_out(opts.variant, when)
        if lead:
            print(f"gcgjax: no --out given: writing to {out}", flush=True)
    else:
        out = Path(opts.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a directory")
    if not opts.resume and out.is_dir():
        if (out / "config.json").exists():
            raise UsageError(f"--out {out}: holds a run already; pass --resume to continue it or "
                             f"choose another folder")
        if any(not p.name.startswith(_PROBE) for p in out.iterdir()):  # another process's probe
            raise UsageError(f"--out {out}: the folder holds other files (not a gcgjax run); "
                             f"choose a new or empty folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        # A name of this process's own: the processes of a multi-host run check one folder at
        # once, and with one name one process's unlink took the other's probe.
        probe = out / f"{_PROBE}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        probe.write_text("ok")
        probe.unlink()
    except OSError as e:
        raise UsageError(f"--out {out}: not writable ({e.strerror or e})") from None
    return out


def _agreed_now(opts) -> int:
    """Now, in epoch seconds; in a multi-process run the latest process's, so that every
    process names the same default run folder (each reading its own clock could straddle a
    second, and each would checkpoint to a folder of its own)."""
    now = int(time.time())
    if not opts.distributed:
        return now
    from gcgjax import driver
    return driver.across_processes(now)[0]


def prepare_run(opts, cfg) -> Path:
    """``check_device_memory`` then ``prepare_out``, on every process of a multi-process run
    (``--distributed``), which then agree: all go on, or all stop (UsageError, exit status 2)
    if any process's check failed, where one stopping alone would leave the others waiting in
    their first collective. Nothing is written to the run folder until every process has
    checked it (the lead writes config.json first thing after), so a slower process cannot
    find the faster one's run in it."""
    problem = out = None
    when = _agreed_now(opts) if opts.out is None else None  # a collective: before any check
    lead = True
    if opts.distributed:
        import jax
        lead = jax.process_index() == 0
    try:
        check_device_memory(opts, cfg)
        out = prepare_out(opts, when, lead)
    except UsageError as e:
        problem = e
    if opts.distributed:
        from gcgjax import driver
        (failed,) = driver.across_processes(int(problem is not None))  # also a barrier
        if failed and problem is None:
            raise UsageError("another process of this run stopped at its checks (its message "
                             "says why)")
    if problem is not None:
        raise problem
    return out


def check_device_memory(opts, cfg) -> None:
    """The size estimate of ``gcgjax.budget`` against this machine's free memory. UsageError."""
    import jax

    from gcgjax import budget, sharding
    mesh = sharding.seed_mesh(opts.seeds)
    per_device = opts.seeds // (mesh.size if mesh is not None else 1)
    try:
        budget.check_memory(cfg, per_device, jax.local_devices()[0])
    except ValueError as e:
        raise UsageError(str(e)) from None


def main(argv: list[str] | None = None) -> int:
    """Run the CLI on ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        _quiet_optional_backends()
        try:
            opts, cfg = resolve(argv)
            from gcgjax import driver
            driver.connect(opts)
            out = prepare_run(opts, cfg)
        except UsageError as e:
            if str(e):
                print(f"error: {e}", file=sys.stderr)
            return 2
        except SystemExit as e:  # --help
            return int(e.code or 0)
        return driver.run(cfg, out, opts, argv=argv)
    except KeyboardInterrupt:  # Ctrl-C before the driver's handler was installed
        print("\ngcgjax: interrupted before training started", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
