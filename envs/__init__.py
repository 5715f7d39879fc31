"""The simulated worlds: square-loop hallways in MuJoCo MJX (SPEC §5).

    import envs
    env = envs.make("cluttered_hallway", mode="lifelong", reward="collision", **overrides)
    env.obs_shape          # (36, 64, 4) = (h, w, frames)
    env.action_dim         # 1
    env.max_episode_steps  # 1000
    env.dt                 # 0.25
    s = env.reset(key)     # EnvState (envs.hallway)
    s = env.step(s, a)     # a: f32[1] steer in [-1, 1]

``reset`` and ``step`` are pure and jit-able; vmap them over cars. Names: ``empty_hallway`` and
``cluttered_hallway``, and the aliases ``<name>_lifelong`` / ``<name>_reset`` that fix the mode.
Overrides are the fields of ``envs.hallway.EnvConfig``.
"""
from __future__ import annotations

import dataclasses

from envs.hallway import EnvConfig, EnvState, HallwayEnv

WORLDS = {"empty_hallway": "empty", "cluttered_hallway": "cluttered"}
NAMES = tuple(WORLDS) + tuple(f"{n}_{m}" for n in WORLDS for m in ("lifelong", "reset"))

__all__ = ["make", "EnvConfig", "EnvState", "HallwayEnv", "NAMES"]


def make(name: str, **overrides) -> HallwayEnv:
    """The env called ``name`` with ``overrides`` applied to its ``EnvConfig``.

    Raises ValueError for an unknown name, an unknown override key or a bad value.
    """
    if name not in NAMES:
        raise ValueError(f"unknown env {name!r}: expected one of {NAMES}")
    base, _, mode = name.partition("_hallway")
    world = WORLDS[base + "_hallway"]
    fields = {f.name for f in dataclasses.fields(EnvConfig)} - {"world"}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown override(s) {unknown} for env {name!r}: expected keys from {sorted(fields)}")
    mode = mode.lstrip("_")
    if mode and overrides.get("mode", mode) != mode:
        raise ValueError(f"env {name!r} fixes mode={mode!r}, but mode={overrides['mode']!r} was given")
    if mode:
        overrides["mode"] = mode
    return HallwayEnv(EnvConfig(world=world, **overrides))
