"""The command line: ``python -m gcgjax.train --variant=collision_nobootstrap [flags]``.

Flags of its own: --variant, --preset, --env, --mode, --seeds, --seed-offset, --total-steps,
--out, --resume, --no-progress, --distributed. Every ``Config`` field is overridable too (tyro), e.g.
``--horizon 8 --planner.num-samples 1024 --train.batch-size 64``. ``--help`` lists them all.

Bad input (unknown variant/env/field, bad value, unusable --out) prints one message and exits with
status 2 before anything is written. A NaN loss stops the run (status 3), keeping the last good
checkpoint.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np


class UsageError(Exception):
    """Bad input from the user: one message, exit status 2."""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m gcgjax.train", add_help=False,
        description="Train a GCG variant (Kahn et al. 2018, Alg. 1) on a simulated hallway.")
    p.add_argument("-h", "--help", action="store_true")
    p.add_argument("--variant", default="collision_nobootstrap",
                   help="a name from gcgjax.variants (the paper's baselines or a grid cell, e.g. F1)")
    p.add_argument("--preset", default="full", help="full (SPEC budget) or tiny (CPU smoke run)")
    p.add_argument("--env", default=None, help="world name, e.g. cluttered_hallway, empty_hallway")
    p.add_argument("--mode", default=None, choices=["lifelong", "reset"], help="training world mode")
    p.add_argument("--seeds", type=int, default=1, help="seeds run in parallel (one program)")
    p.add_argument("--seed-offset", type=int, default=0, help="first seed value")
    p.add_argument("--total-steps", type=int, default=None, help="env steps per seed")
    p.add_argument("--out", default=None, help="run directory (default runs/<variant>-<time>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="stop (with a checkpoint) after the chunk that passes this wall time")
    p.add_argument("--distributed", action="store_true",
                   help="jax.distributed.initialize() first: shard seeds over every host's GPUs")
    return p


def resolve(argv: list[str]):
    """argv -> (flags, Config). Raises UsageError on bad input; writes nothing."""
    import tyro

    from gcgjax import config as config_mod
    from gcgjax import presets, variants

    flags, rest = _parser().parse_known_args(argv)
    if flags.help:
        _parser().print_help()
        print("\nConfig fields (override any):")
        tyro.cli(config_mod.Config, args=["--help"], prog="python -m gcgjax.train [flags]")
    if flags.seeds < 1:
        raise UsageError(f"--seeds must be >= 1, got {flags.seeds}")
    if flags.resume:
        if not flags.out:
            raise UsageError("--resume needs --out DIR of the run to continue")
        saved = Path(flags.out) / "config.json"
        if not saved.is_file():
            raise UsageError(f"--resume: no run to continue in {flags.out} (no config.json)")
        meta = json.loads(saved.read_text())
        cfg = config_from_dict(meta["config"])
        if rest or flags.env or flags.mode:
            raise UsageError("--resume continues the saved config; only --total-steps may change")
        flags.seeds, flags.seed_offset, flags.variant = meta["seeds"], meta["seed_offset"], meta["variant"]
    else:
        try:
            base = variants.get(flags.variant)
            base = presets.apply(flags.preset, base)
        except ValueError as e:
            raise UsageError(str(e)) from None
        train = base.train
        if flags.env:
            train = dataclasses.replace(train, env=flags.env)
        if flags.mode:
            train = dataclasses.replace(train, env_mode=flags.mode)
        base = dataclasses.replace(base, train=train)
        try:
            cfg = tyro.cli(config_mod.Config, default=base, args=rest, prog="python -m gcgjax.train")
        except SystemExit as e:  # tyro already printed what was wrong
            if e.code:  # tyro has printed its one message (bad flag, or the config's ValueError)
                raise UsageError("") from None
            raise
    try:
        t = cfg.train
        if flags.total_steps is not None:
            t = dataclasses.replace(t, total_steps=flags.total_steps)
        # The buffer never needs more than the run's steps (SPEC §6: 1e6 never fills).
        if not flags.resume:
            t = dataclasses.replace(t, replay_capacity=min(t.replay_capacity, t.total_steps + 1))
        import envs
        name, mode = t.env, t.env_mode
        for m in ("lifelong", "reset"):  # an alias such as cluttered_hallway_reset fixes the mode
            if name.endswith("_" + m) and name in envs.NAMES:
                name, mode = name[: -len(m) - 1], m
        t = dataclasses.replace(t, env=name, env_mode=mode)
        cfg = dataclasses.replace(cfg, train=t)
        envs.make(name, mode=mode, reward=cfg.output)  # unknown world / bad mode -> ValueError
    except (ValueError, TypeError) as e:
        raise UsageError(str(e)) from None
    return flags, cfg


def config_to_dict(cfg) -> dict:
    return dataclasses.asdict(cfg)


def config_from_dict(d: dict):
    """Inverse of ``config_to_dict`` (JSON lists back to tuples, sections back to dataclasses)."""
    from gcgjax.config import Config

    def build(cls, values):
        kw = {}
        for f in dataclasses.fields(cls):
            if f.name in values:
                v = values[f.name]
                if isinstance(v, dict) and f.default_factory is not dataclasses.MISSING:
                    v = build(type(f.default_factory()), v)
                kw[f.name] = _tuples(v)
        return cls(**kw)

    return build(Config, d)


def _tuples(v):
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


def prepare_out(flags) -> Path:
    """Create/check the run directory before any compute. Raises UsageError."""
    out = Path(flags.out or f"runs/{flags.variant}-{time.strftime('%Y%m%d-%H%M%S')}")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a directory")
    if not flags.resume and (out / "config.json").exists():
        raise UsageError(f"--out {out}: holds a run already; pass --resume or choose another dir")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("ok")
        probe.unlink()
    except OSError as e:
        raise UsageError(f"--out {out}: not writable ({e.strerror or e})") from None
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:
        flags, cfg = resolve(argv)
        out = prepare_out(flags)
    except UsageError as e:
        if str(e):
            print(f"error: {e}", file=sys.stderr)
        return 2
    from gcgjax.driver import run

    return run(cfg, out, flags)


if __name__ == "__main__":
    sys.exit(main())
