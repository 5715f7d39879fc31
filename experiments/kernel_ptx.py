"""A fused kernel as a GPU would run it, read without a GPU: its PTX and ptxas' report.

    python -m experiments.kernel_ptx --target h100        # needs the CUDA plugin (.[aot])
    python -m experiments.kernel_ptx --block 64 --warps 8 # another launch shape
    python -m experiments.kernel_ptx --kernel lstm_forward # the training unroll's forward

Compiles ``fused.rollout_heads`` (the paper's K = 4096, H = 16; two observations), or with
``--kernel`` one update's training LSTM kernel, for the card with XLA's deviceless compile
(``gpu_targets``), dumps the kernel's PTX, assembles it with the CUDA plugin's ``ptxas -v`` and
prints: the instructions in the recurrence loop (a thread, an iteration: what one step
issues), counts of chosen opcodes in the whole kernel (the loop is nearly all of it),
registers and spills, and the shared memory a program asks for. What a candidate change to the
kernel does to these is known before a card times it (``experiments/candidates/``). A
benchmark aid, not a test; the card's jax may lower differently from the one installed here.
"""
from __future__ import annotations

import argparse
import glob
import os
import re
import shutil
import subprocess
import sys
import tempfile

OPCODES = ("wgmma.mma_async", "ld.global", "st.shared", "bar.sync", "fma.rn", "mul.rn", "add.rn",
           "ex2.approx", "rcp.approx", "div.full", "setp", "selp")
"""The opcodes counted (prefix matches: ``ld.global`` counts its ``.v2`` and ``.v4`` forms)."""

_INSTRUCTION = re.compile(r"^\s+(@!?%\w+\s+)?[a-z][\w.]*[\s;]")  # a PTX instruction line
_LABEL = re.compile(r"^(\$L__\w+):")


def _instructions(lines: list[str]) -> list[str]:
    """The instructions of PTX lines, each as its text. A line may hold several (inline asm:
    Triton's ``mov.u32 ...; ld.global ...;``, or a ``{ ...; ...; }`` block); ``.reg`` and other
    directives, labels and comments are left out."""
    out = []
    for ln in lines:
        s = ln.split("//", 1)[0].strip()
        if not s or not (s.startswith("{") or _INSTRUCTION.match(ln)):
            continue
        for stmt in s.split(";"):
            stmt = stmt.strip().lstrip("{").rstrip("}").strip()
            if stmt and not stmt.startswith(".") and not stmt.endswith(":"):
                out.append(stmt)
    return out


def loop_instructions(ptx: str) -> list[int]:
    """Instructions in each loop of a PTX function: the lines from a label to the last branch
    back to it that are instructions (directives such as ``.reg`` left out), outermost first."""
    lines = ptx.splitlines()
    counts = []
    for i, line in enumerate(lines):
        m = _LABEL.match(line)
        if not m:
            continue
        back = [j for j in range(i + 1, len(lines))
                if re.search(rf"\bbra(\.uni)?\s+{re.escape(m.group(1))};", lines[j])]
        if back:
            counts.append(len(_instructions(lines[i + 1:back[-1] + 1])))
    return sorted(counts, reverse=True)


def opcode_counts(ptx: str, opcodes=OPCODES) -> dict[str, int]:
    """How many instructions of the PTX start with each opcode."""
    ops = [ln.split()[1] if ln.startswith("@") else ln.split()[0]
           for ln in _instructions(ptx.splitlines())]
    return {op: sum(o == op or o.startswith(op + ".") for o in ops) for op in opcodes}


def ptxas_report(text: str) -> dict[str, int]:
    """Registers and spill bytes a thread from ``ptxas -v``'s output."""
    out = {}
    for key, pattern in (("registers", r"Used (\d+) registers"),
                         ("spill_stores", r"(\d+) bytes spill stores"),
                         ("spill_loads", r"(\d+) bytes spill loads")):
        m = re.search(pattern, text)
        if m:
            out[key] = int(m.group(1))
    return out


def shared_bytes(triton_llvm: str) -> int | None:
    """The shared memory a program asks for, from the Triton-to-LLVM dump (``ttg.shared``)."""
    m = re.search(r"ttg\.shared = (\d+)", triton_llvm)
    return int(m.group(1)) if m else None


def _ptxas() -> str | None:
    """The CUDA plugin's ptxas (its ``nvidia-cuda-nvcc`` wheel), else one on PATH, else None."""
    try:
        import nvidia.cuda_nvcc
        path = os.path.join(list(nvidia.cuda_nvcc.__path__)[0], "bin", "ptxas")
        if os.path.isfile(path):
            return path
    except ImportError:
        pass
    return shutil.which("ptxas")


KERNELS = ("planner", "lstm_forward", "lstm_backward")
"""What ``--kernel`` reads: the fused planner (``fused.rollout_heads``) or the training unroll's
forward or backward recurrence (``fused.lstm_forward`` / ``lstm_backward``) over one update's
batch of windows (the variant's batch size and horizon)."""


def _lstm_call(cfg, kernel: str):
    """(function, argument shapes) of one update's LSTM kernel: N = batch windows, T = H."""
    import jax
    import jax.numpy as jnp

    from gcgjax import fused
    from gcgjax.graph import FORGET_BIAS
    u, t, n = cfg.model.lstm_units, cfg.horizon, cfg.train.batch_size
    f32 = lambda *shape: jax.ShapeDtypeStruct(shape, jnp.float32)  # noqa: E731
    if kernel == "lstm_forward":
        fn = lambda c0, h0, wx, uu, al, b1, b2, bi: fused.lstm_forward(  # noqa: E731
            c0, h0, wx, uu, al, b1, b2, bi, squash=cfg.model.lstm_squash == "tanh",
            forget_bias=FORGET_BIAS, tf32=True, interpret=False)
        return fn, (f32(n, u), f32(n, u), f32(t, n, 4 * u), f32(u, 4 * u), f32(4 * u),
                    f32(4 * u), f32(4 * u), f32(4 * u))
    fn = lambda dhs, a, km, f, uu: fused.lstm_backward(  # noqa: E731
        dhs, a, km, f, uu, tf32=True, interpret=False)
    return fn, (f32(t, n, u), f32(t, n, u), f32(t, n, 4 * u), f32(t, n, u), f32(u, 4 * u))


def compile_kernel(card: str, variant: str, dump: str, block: int | None, warps: int | None,
                   kernel: str = "planner"):
    """Compile ``kernel`` (``KERNELS``) for ``card`` with XLA's dumps in ``dump``; returns the
    paths of its PTX and of the Triton-to-LLVM dump."""
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" --xla_dump_to={dump}"
                               " --xla_dump_emitter_re=.* --xla_dump_hlo_module_re=.*lambda.*")
    from experiments import gpu_targets
    dev = gpu_targets.device(card)  # before anything else touches jax's backends
    import jax
    import jax.numpy as jnp

    from gcgjax import fused, variants
    from gcgjax.graph import Graph
    planner = kernel == "planner"
    if block:  # the launch shape of the kernel read: the planner's, or the LSTM kernels'
        setattr(fused, "BLOCK" if planner else "ROWS", block)
    if warps:
        setattr(fused, "WARPS" if planner else "LSTM_WARPS", warps)
    cfg = variants.get(variant)
    if planner:
        params = jax.eval_shape(Graph(cfg).init, jax.random.key(0))
        u, h = cfg.model.lstm_units, cfg.horizon
        args = (params, jax.ShapeDtypeStruct((2, 2 * u), jnp.float32),
                jax.ShapeDtypeStruct((2, cfg.planner.num_samples, h, 1), jnp.float32))
        f = jax.jit(lambda p, z, a: fused.rollout_heads(cfg, p, z, a, interpret=False))
    else:
        fn, args = _lstm_call(cfg, kernel)
        f = jax.jit(fn)
    with gpu_targets.compiling_for(dev):
        f.lower(*gpu_targets.placed(args, dev)).compile()
    def is_kernel(path):
        text = open(path).read()
        return ".entry" in text and "_kernel" in text
    ptx = [p for p in sorted(glob.glob(os.path.join(dump, "*.ptx"))) if is_kernel(p)]
    llvm = sorted(glob.glob(os.path.join(dump, "*_kernel.triton-to-llvm.txt")))
    if not ptx:
        raise RuntimeError(f"no kernel PTX in {dump}")
    return ptx[0], (llvm[0] if llvm else None)


def main(argv=None) -> int:
    from experiments import gpu_targets
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--target", choices=sorted(gpu_targets.CARDS), default="h100")
    ap.add_argument("--variant", default="collision_nobootstrap")
    ap.add_argument("--kernel", choices=KERNELS, default="planner",
                    help="which fused kernel (default: the planner's)")
    ap.add_argument("--block", type=int, help="sequences a program (default fused.BLOCK; "
                    "for the LSTM kernels windows a program, fused.ROWS)")
    ap.add_argument("--warps", type=int, help="warps a program (default fused.WARPS; for the "
                    "LSTM kernels fused.LSTM_WARPS)")
    ap.add_argument("--dump", help="keep XLA's dumps here (default: a temporary folder)")
    ap.add_argument("--ptx", help="read this kernel PTX (a dump kept before) instead of compiling")
    a = ap.parse_args(argv)
    from gcgjax import variants
    try:
        variants.get(a.variant)
    except ValueError as e:
        print(f"kernel_ptx: {e}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        dump = a.dump or tmp
        if a.ptx:
            if not os.path.isfile(a.ptx):
                print(f"kernel_ptx: no such file {a.ptx}", file=sys.stderr)
                return 2
            ptx_path = a.ptx
            llvm = glob.glob(os.path.join(os.path.dirname(a.ptx), "*_kernel.triton-to-llvm.txt"))
            llvm_path = llvm[0] if llvm else None
        else:
            try:
                ptx_path, llvm_path = compile_kernel(a.target, a.variant, dump, a.block,
                                                     a.warps, a.kernel)
            except gpu_targets.NoPlugin as e:
                print(f"kernel_ptx: {e}", file=sys.stderr)
                return 2
        ptx = open(ptx_path).read()
        arch, ptxas = "sm_90a", _ptxas()  # both cards (H100, H200) are sm_90
        report = {}
        if ptxas:
            r = subprocess.run([ptxas, f"-arch={arch}", "-v", ptx_path, "-o",
                                os.path.join(tmp, "kernel.cubin")], capture_output=True,
                               text=True)
            report = ptxas_report(r.stdout + r.stderr)
        shared = shared_bytes(open(llvm_path).read()) if llvm_path else None
    loops = loop_instructions(ptx)
    print(f"kernel PTX read from {a.ptx}, assembled for {arch}" if a.ptx else
          f"{a.kernel} kernel of {a.variant}, compiled for {a.target} ({arch}) without a GPU")
    print(f"PTX lines {len(ptx.splitlines())}; instructions in its loops (a thread, an "
          f"iteration): {loops}")
    print("opcodes: " + ", ".join(f"{k} {v}" for k, v in opcode_counts(ptx).items()))
    print(f"ptxas: {report.get('registers')} registers, spills {report.get('spill_stores')} / "
          f"{report.get('spill_loads')} bytes a thread (stores / loads); shared memory a "
          f"program {shared} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
