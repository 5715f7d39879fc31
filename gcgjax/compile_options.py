"""XLA options for compiling a run's programs: none off a GPU (so CPU programs, and their
cached compiles, stay as they were).

On a GPU, ``train.cuda_graphs`` = "concurrent" sets XLA's command-buffer scheduling mode to
CONCURRENT: each CUDA graph's kernels are ordered by their data dependencies only, so kernels that
do not depend on each other may run at once. The kernels are the same; only their overlap changes.

``train.dot_merger`` = "off" (on any GPU target) keeps XLA's dot merger from joining products
that share an operand into one GEMM: it would join the planner's per-step heads back into one
product after a concatenation of all the steps' hidden states, and the plan's first conv with
the updates', so the plan waits for the updates' sampling. Off, each product stays where its
operands are ready (the same sums; only the GEMMs' shapes change). That pays where a step is
bound by its chain of dependent kernels (a few seeds) and costs a little where it is bound by
throughput, so "auto" (the default) turns the merger off only for a program of at most
``AUTO_OFF_LANES`` lanes a device.
"""
from __future__ import annotations

import os

import jax

from gcgjax import fused

SCHEDULING = "xla_gpu_command_buffer_scheduling_mode"
_MODES = {"concurrent": "CONCURRENT", "xla": None}
DOT_MERGER = "xla_gpu_dot_merger_threshold_mb"
AUTO_OFF_LANES = 8
"""The most lanes (seeds) a device for which dot_merger="auto" turns the merger off. H100,
c2f6f5e with the merger off and each Adam step behind its own barrier (learner.py), against
c2f6f5e: a step 7.3 % shorter at 3 seeds, 5.6 % at 8 (perf_h100_c2f6f5e). At 16 seeds the
merger pays again: f7a0ccc, 7.280 ms a step with XLA's merger against 7.319 off; at 3 seeds
2.110 against 1.935 (perf_h100_f7a0ccc)."""


def merger_off(cfg, lanes: int | None) -> bool:
    """Whether ``cfg``'s programs of ``lanes`` lanes a device (None: not known, as for the
    fleet's and offline learning's programs) compile with XLA's dot merger off."""
    mode = cfg.train.dot_merger
    return mode == "off" or (mode == "auto" and lanes is not None and lanes <= AUTO_OFF_LANES)


def passes(cfg, lanes: int | None = None) -> dict[str, str]:
    """The options of ``cfg`` that change what XLA compiles for a GPU (its kernels), not only how
    a CUDA graph orders them: also for a GPU target compiled on a CPU (``profile_step
    --static``). ``lanes``: as for ``merger_off``. A flag in ``XLA_FLAGS`` set by hand for this
    process wins over its option."""
    if merger_off(cfg, lanes) and DOT_MERGER not in os.environ.get("XLA_FLAGS", ""):
        return {DOT_MERGER: "0"}
    return {}


def for_run(cfg, lanes: int | None = None) -> dict[str, str]:
    """The compiler options of ``cfg``'s programs of ``lanes`` lanes a device ({} = XLA's
    defaults; always off a GPU)."""
    if not fused.on_gpu():
        return {}
    out = passes(cfg, lanes)
    mode = _MODES[cfg.train.cuda_graphs]
    if mode is not None and SCHEDULING not in os.environ.get("XLA_FLAGS", ""):
        out[SCHEDULING] = mode
    return out


def jit(cfg, fn, lanes: int | None = None, **kwargs):
    """``jax.jit(fn, **kwargs)`` compiled with ``cfg``'s options for ``lanes`` lanes a device,
    also through ``.lower(...).compile()``: every program of a run (the driver's chunk, the
    benches', the fleet's, offline learning's) is built by this."""
    return jax.jit(fn, compiler_options=for_run(cfg, lanes) or None, **kwargs)
