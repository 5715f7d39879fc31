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

``model.planner_kernel`` = "auto" (the default) is resolved the same way, by ``with_lanes``
(``Trainer`` does it for the lanes it is built for): the fused planner kernel on a GPU for a program
of at least ``AUTO_KERNEL_LANES`` training cars a device, where the step is bound by throughput and
the kernel's on-chip recurrence writes a fraction of the array ops' bytes; the array ops (with the
action table) below, where the training car's plan is on the step's chain of dependent kernels and
XLA's many small kernels spread its few observations over the whole card.
"""
from __future__ import annotations

import dataclasses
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


AUTO_KERNEL_LANES = 8
"""The fewest training cars a device (lanes × ``train.cars``: the observations of the training cars'
plan) for which planner_kernel="auto" takes the fused kernel (128 sequences a program on 8 warps).
Timed only with one car a seed (below); with more cars a seed the training plan is larger for the
same lanes and the eval car's the same, so the count is taken as the rule there too. H100, a24fabe
(perf_h100_a24fabe), one machine: 3.893 ± 0.067 ms a step at 8 seeds against the array ops' 3.985 ±
0.022. H100, dd77958 (perf_h100_dd77958): 24.694 ms at 64 seeds against the array ops' 25.686; at 3
seeds 2.133 against 1.939, so the array ops below 8. 4 to 7 seeds were not timed with the kernel."""


def planner_kernel(cfg, lanes: int | None) -> str:
    """``cfg.model.planner_kernel`` for a program of ``lanes`` lanes a device: "pallas" or "xla"
    ("auto": "pallas" on a GPU from ``AUTO_KERNEL_LANES`` training cars a device, lanes ×
    ``train.cars``; "xla" off a GPU and where the lanes are not known, as for the fleet's and
    offline learning's programs)."""
    choice = cfg.model.planner_kernel
    if choice != "auto":
        return choice
    return ("pallas" if fused.on_gpu() and lanes is not None
            and lanes * cfg.train.cars >= AUTO_KERNEL_LANES else "xla")


def with_lanes(cfg, lanes: int | None):
    """``cfg`` with its "auto" choices that change the traced program resolved for ``lanes``
    lanes a device (``planner_kernel``); itself where there is none."""
    kernel = planner_kernel(cfg, lanes)
    if kernel == cfg.model.planner_kernel:
        return cfg
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, planner_kernel=kernel))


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
