"""XLA options for compiling a run's programs: none off a GPU (so CPU programs, and their
cached compiles, stay as they were).

On a GPU, ``train.cuda_graphs`` = "concurrent" sets XLA's command-buffer scheduling mode to
CONCURRENT: each CUDA graph's kernels are ordered by their data dependencies only, so kernels that
do not depend on each other may run at once. The kernels are the same; only their overlap changes.
"""
from __future__ import annotations

import os

import jax

from gcgjax import fused

SCHEDULING = "xla_gpu_command_buffer_scheduling_mode"
_MODES = {"concurrent": "CONCURRENT", "xla": None}


def for_run(cfg) -> dict[str, str]:
    """The compiler options of ``cfg``'s programs ({} = XLA's defaults)."""
    mode = _MODES[cfg.train.cuda_graphs]
    if mode is None or not fused.on_gpu():
        return {}
    if SCHEDULING in os.environ.get("XLA_FLAGS", ""):  # set by hand for this process: it wins
        return {}
    return {SCHEDULING: mode}


def jit(cfg, fn, **kwargs):
    """``jax.jit(fn, **kwargs)`` compiled with ``cfg``'s options, also through ``.lower(...)
    .compile()``: every program of a run (the driver's chunk, the benches', the fleet's,
    offline learning's) is built by this."""
    return jax.jit(fn, compiler_options=for_run(cfg) or None, **kwargs)
