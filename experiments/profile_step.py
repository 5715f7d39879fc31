"""Where one training step's device time goes: a jax.profiler trace of one timed chunk, summed
by the part of Alg. 1 each kernel belongs to (plan / env / replay / learn / other).

    python -m experiments.profile_step --seeds 3 --out prof.txt        # on a GPU
    python -m experiments.profile_step --preset tiny --seeds 1 --chunk 5  # on CPU, a smoke run
    python -m experiments.profile_step --static --seeds 3   # no run: instructions per part
    python -m experiments.profile_step --static --target h100 --seeds 3   # no GPU needed
    python -m experiments.profile_step --static --target h100 --learn-only  # the updates alone

``--static`` compiles only and counts the program's top-level instructions (kernels, outside
fusions) by part, per env step (those inside the chunk's loop, whose body is one step) and per
chunk (the rest). On a GPU backend, or compiled for one with ``--target`` (``gpu_targets``: XLA's
deviceless compile, on any machine with the CUDA plugin), that is the kernels a step launches;
on CPU a proxy for how the step splits into launches. (An H100's trace at ac0f0de had 931
kernels a step: learn 749, plan 76, env 35, replay 7; the same deviceless compile of that commit
has 932 in the loop body: learn 772, plan 80, env 36, replay 7.)

Both also give the step's longest chain of dependent kernels (``critical_path``): counted in
kernels by ``--static``, timed by the trace's kernel times in a profile. Where independent
kernels overlap (CONCURRENT CUDA graphs), it is the least a step can take; the gap to the step's
measured time is what overlap has not yet won; ``--static --chain`` lists the chain's kernels
(what orders them: an update that waits for the plan shows there). ``--static`` also sums the
bytes a step's kernels write (``written_bytes``, from their result shapes) and lists the largest
results: where a step is bound by memory traffic (many seeds), those are the copies to remove,
found without a GPU.

Each device event of the trace names its HLO instruction (``hlo_op``); the compiled program's
text maps that instruction to its ``op_name`` metadata, whose path holds the ``jax.named_scope``
of ``Trainer.step`` (``plan``, ``env``, ``replay``, ``learn``). Prints, per env step: device busy
time by part, the number of kernels, the wall time, and the top instructions. A benchmark aid,
not a test. Command buffers are turned off for the trace (``--keep-command-buffers`` keeps them):
kernels then launch one by one, so the wall time is longer than the step's; the device busy time
is the figure to compare.
"""
from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import glob
import gzip
import json
import os
import re
import tempfile
import time

import jax

from experiments import gpu_targets
from experiments.bench_step import (DOT_MERGERS, EVAL_PLANS, LEARN_REPLAYS, add_model_flags,
                                    build, sized, with_model_flags)
from gcgjax import compile_options, presets, variants
from gcgjax.loop import Trainer, seed_keys

PARTS = ("plan", "env", "replay", "learn", "eval_params")
# A scope naming a part: "/plan/" (or at the end), or wrapped by transforms, "/vmap(plan)/".
_PART = re.compile(r"/(?:[\w.]+\()*(" + "|".join(PARTS) + r")\)*(?=/|$)")
_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=.*?op_name=\"([^\"]*)\"")


def scope_map(hlo_text: str) -> dict[str, str]:
    """HLO instruction name -> its op_name metadata (fusions: their root's), from compiled text.
    A fusion with no metadata of its own (XLA leaves a few without: four pad fusions in a compile
    of the step for an H100) gets the op_name of the last instruction that has one in the
    computation it calls, its root's first."""
    out = {}
    for line in hlo_text.splitlines():
        m = _INSTR.match(line)
        if m:
            out.setdefault(m.group(1), m.group(2))
    comps, _ = _computations(hlo_text)
    for lines in comps.values():
        for line in lines:
            n = _NAME.match(line)
            if n and n.group(1) not in out and (callee := _called(line, "calls")):
                inner = (m.group(2) for x in reversed(comps.get(callee, []))
                         if (m := _INSTR.match(x)))
                if (scope := next(inner, None)) is not None:
                    out[n.group(1)] = scope
    return out


def shape_map(hlo_text: str) -> dict[str, str]:
    """HLO instruction name -> its result shape without layouts (``f32[3,16,4096,64]``), to tell
    apart a profile's kernels that have no scope."""
    out = {}
    for line in hlo_text.splitlines():
        m = _TOP.match(line)
        if m:
            out.setdefault(m.group("name"), _no_layout(m.group("shape")))
    return out


_NO_KERNEL = {"parameter", "get-tuple-element", "tuple", "constant", "bitcast", "copy-start",
              "copy-done", "after-all", "partition-id", "replica-id"}
# name = SHAPE opcode(...): the opcode is the first lower-case word before "(" (tuple shapes hold
# spaces and parentheses, but no such word).
_TOP = re.compile(r"^\s*(?:ROOT\s+)?%?(?P<name>[\w.\-]+)\s*=\s*(?P<shape>.*?)\s"
                  r"(?P<op>[a-z][\w\-]*)\(")


def _computation(header: str) -> str | None:
    """The name a computation's header line ("[ENTRY] %name (...) -> ... {") declares."""
    words = header.replace("ENTRY", "").split()
    return words[0].lstrip("%") if words else None


def static_counts(hlo_text: str, where: str = "all") -> collections.Counter:
    """Instructions that run as their own kernel (fusions, dots, copies, custom calls ...), by
    part of Alg. 1. Skipped: tuples, parameters and the like, and the insides of computations
    that run inside another instruction (fusions' ``calls=``, reducers' ``to_apply=``).

    ``where``: "all", "loop" (outside the entry computation: a chunk's loop body and what it
    calls, i.e. once per step; a loop nested in the step counts once, not per trip) or "entry"
    (once per call)."""
    inner = set(re.findall(r"(?:calls|to_apply)=%?([\w.\-]+)", hlo_text))
    for group in re.findall(r"calls=\{([^}]*)\}", hlo_text):
        inner.update(n.strip().lstrip("%") for n in group.split(","))
    # An async call's computation (``call-start``, e.g. a stream-annotated one) launches kernels
    # of its own, on its stream: they count.
    inner -= set(re.findall(r"\scall-start\(.*?to_apply=%?([\w.\-]+)", hlo_text))
    out, skip = collections.Counter(), False
    for line in hlo_text.splitlines():
        if line and not line[0].isspace():  # a computation's header: "[ENTRY] %name (...) -> ..."
            entry = line.startswith("ENTRY")
            skip = (_computation(line) in inner
                    or where == "loop" and entry or where == "entry" and not entry)
            continue
        m = _TOP.match(line)
        if skip or not m or m.group("op") in _NO_KERNEL:
            continue
        nm = re.search(r'op_name="([^"]*)"', line)
        out[part_of(nm.group(1)) if nm else "other"] += 1
    return out


_NAME = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=")
_OPERAND = re.compile(r"%([\w.\-]+)")
_TRIPS = re.compile(r'"known_trip_count":\{"n":"(\d+)"')


def _called(line: str, key: str) -> str | None:
    """The computation an instruction names by ``key`` (body, condition, to_apply), if any."""
    m = re.search(key + r"=%?([\w.\-]+)", line)
    return m.group(1) if m else None


def _branches(line: str) -> list[str]:
    """The branch computations a ``conditional`` names (indexed, or true / false)."""
    m = re.search(r"branch_computations=\{([^}]*)\}", line)
    if m:
        return [b.strip().lstrip("%") for b in m.group(1).split(",")]
    return re.findall(r"(?:true|false)_computation=%?([\w.\-]+)", line)


def _no_layout(shape: str) -> str:
    """An HLO shape without its layouts: ``f32[3,16]{1,0}`` -> ``f32[3,16]``."""
    return re.sub(r"\{[^}]*\}", "", shape)


def _trips(line: str, unknown: int) -> int:
    """A ``while``'s known trip count (XLA's backend config), else ``unknown``."""
    m = _TRIPS.search(line)
    return int(m.group(1)) if m else unknown


def async_overlap(hlo_text: str) -> list[tuple[int, int]]:
    """For each async call (``call-start`` ... ``call-done``, e.g. stream-annotated) that launches
    kernels: (its computation's kernels, its caller's kernels scheduled between start and done,
    i.e. what it can run beside; 0 = it runs alone). Calls that launch nothing (the tuple-element
    forwards XLA adds around a stream call's results) are left out."""
    inner = set(re.findall(r"calls=%?([\w.\-]+)", hlo_text))
    own, name = collections.Counter(), None  # kernels each computation launches itself
    for line in hlo_text.splitlines():
        if line and not line[0].isspace():
            name = _computation(line)
        elif (m := _TOP.match(line)) and m.group("op") not in _NO_KERNEL:
            own[name] += 1
    out, pending, skip = [], {}, False
    for line in hlo_text.splitlines():
        if line and not line[0].isspace():  # a computation's header
            skip, pending = _computation(line) in inner, {}
            continue
        m = _TOP.match(line)
        if skip or not m:
            continue
        if m.group("op") == "call-start":
            callee = _called(line, "to_apply")
            pending[_NAME.match(line).group(1)] = [own[callee] if callee else 0, 0]
        elif m.group("op") == "call-done":
            start = re.search(r"call-done\(%?([\w.\-]+)", line).group(1)
            inside, beside = pending.pop(start, (0, 0))
            if inside:
                out.append((inside, beside))
        elif m.group("op") not in _NO_KERNEL:
            for k in pending:
                pending[k][1] += 1
    return out


def _computations(hlo_text: str) -> tuple[dict[str, list[str]], str | None]:
    """(computation name -> its instruction lines, in the text's definition-before-use order;
    the entry computation's name)."""
    out, name, entry = {}, None, None
    for line in hlo_text.splitlines():
        if line and not line[0].isspace():
            name = _computation(line) if line.rstrip().endswith("{") else None
            if name:
                out[name] = []
                entry = name if line.startswith("ENTRY") else entry
        elif name and _NAME.match(line):
            out[name].append(line)
    return out, entry


def critical_path(hlo_text: str, computation: str, cost: dict[str, float] | None = None,
                  path: list | None = None) -> tuple[float, collections.Counter]:
    """The longest chain of kernels in ``computation`` that must run one after another (each
    waits for an operand from the one before): (its length, its length by part).

    Where independent kernels may overlap (CONCURRENT CUDA graphs), this chain, not the sum of
    all kernels, is the least a step can take. A fusion, dot, copy or custom call (a Pallas
    kernel, a cuBLAS GEMM) is one kernel; tuples, parameters and the like none; a ``while`` is
    its condition's and body's chains times its known trip count (once if unknown); a ``call``
    (also an async ``call-start``) its callee's chain; a ``conditional`` its longest branch's.
    ``cost``: instruction name -> time of one run (from a profile; a kernel not in it costs 0);
    without it each kernel costs 1, so the length is a count of kernels. ``path``: a list to fill
    with the chain's instructions in ``computation``, first to last, each as (name, its length on
    the chain, its part; a loop, call or branch as one entry), to tell what orders them."""
    comps, _ = _computations(hlo_text)
    memo: dict[str, tuple[float, collections.Counter]] = {}
    came = {}   # the top computation's instructions: (the operand its chain comes through, own)

    def chain(comp: str) -> tuple[float, collections.Counter]:
        if comp in memo:
            return memo[comp]
        memo[comp] = (0, collections.Counter())   # a cycle (none in HLO) ends here
        best: dict[str, tuple[float, collections.Counter]] = {}
        for line in comps.get(comp, []):
            name = _NAME.match(line).group(1)
            op = m.group("op") if (m := _TOP.match(line)) else "parameter"
            rhs = line.split("=", 1)[1]
            deps = [(best[n], n) for n in _OPERAND.findall(rhs) if n in best and n != name]
            (length, parts), prev = max(deps, key=lambda d: d[0][0],
                                        default=((0, collections.Counter()), None))
            own = (0, collections.Counter())
            if op == "while":
                trips, n, by = _trips(line, 1), 0, collections.Counter()
                for sub in filter(None, (_called(line, "condition"), _called(line, "body"))):
                    sub_n, sub_by = chain(sub)
                    n, by = n + sub_n, by + sub_by
                own = (trips * n, collections.Counter({k: trips * v for k, v in by.items()}))
            elif op in ("call", "call-start"):
                own = chain(callee) if (callee := _called(line, "to_apply")) else own
            elif op == "conditional":
                own = max((chain(b) for b in _branches(line)), key=lambda d: d[0], default=own)
            elif op not in _NO_KERNEL and op != "call-done":
                nm = re.search(r'op_name="([^"]*)"', line)
                c = 1 if cost is None else cost.get(name, 0.0)
                own = (c, collections.Counter({part_of(nm.group(1)) if nm else "other": c}))
            best[name] = (length + own[0], parts + own[1])
            if comp == computation:
                came[name] = (prev, own)
        memo[comp] = max(best.values(), key=lambda d: d[0], default=(0, collections.Counter()))
        if comp == computation and path is not None and best:
            name = max(best, key=lambda n: best[n][0])
            while name is not None:
                prev, (n, by) = came[name]
                if n:
                    path.append((name, n, by.most_common(1)[0][0] if by else "other"))
                name = prev
            path.reverse()
        return memo[comp]

    return chain(computation)


_BYTES = {"pred": 1, "s8": 1, "u8": 1, "bf16": 2, "f16": 2, "s16": 2, "u16": 2, "f32": 4,
          "s32": 4, "u32": 4, "f64": 8, "s64": 8, "u64": 8}


def shape_bytes(shape: str) -> int:
    """Bytes of an HLO result shape (a tuple's: all its arrays), ``f32[3,16]{1,0}`` -> 192."""
    total = 0
    for dtype, dims in re.findall(r"\b([a-z]+\d*)\[([\d,]*)\]", shape):
        n = 1
        for d in filter(None, dims.split(",")):
            n *= int(d)
        total += n * _BYTES.get(dtype, 0)
    return total


def written_bytes(hlo_text: str, computation: str
                  ) -> tuple[collections.Counter, list[tuple[int, str, str, str]]]:
    """What ``computation``'s kernels write, read from their result shapes: (bytes by part, and
    each kernel's (bytes, name, shape, scope), largest first).

    A deviceless view of memory traffic, where a step is bound by it: without a GPU, the largest
    results are the copies to look at. A ``while`` counts its body's times its known trips; a
    ``call`` (also ``call-start``) its callee's; a ``conditional`` its largest branch's. An
    in-place update (a dynamic-update-slice, also fused) writes a slice of its result, not all
    of it, and is left out."""
    comps, _ = _computations(hlo_text)
    scopes = scope_map(hlo_text)

    def walk(comp: str, times: int, out: collections.Counter, rows: list, seen: set) -> None:
        if comp in seen:
            return
        for line in comps.get(comp, []):
            if not (m := _TOP.match(line)):
                continue
            op, name = m.group("op"), m.group("name")
            if op == "while":
                for sub in filter(None, (_called(line, "condition"), _called(line, "body"))):
                    walk(sub, times * _trips(line, 1), out, rows, seen | {comp})
            elif op in ("call", "call-start"):
                if callee := _called(line, "to_apply"):
                    walk(callee, times, out, rows, seen | {comp})
            elif op == "conditional":
                best = None
                for b in _branches(line):
                    sub, sub_rows = collections.Counter(), []
                    walk(b, times, sub, sub_rows, seen | {comp})
                    if best is None or sum(sub.values()) > sum(best[0].values()):
                        best = (sub, sub_rows)
                if best:
                    out.update(best[0])
                    rows.extend(best[1])
            elif op not in _NO_KERNEL and op != "call-done" and not re.search(
                    r"dynamic[-_]update[-_]slice", name):
                n = times * shape_bytes(m.group("shape"))
                scope = scopes.get(name, "")
                out[part_of(scope) if scope else "other"] += n
                rows.append((n, name, _no_layout(m.group("shape")), scope))

    by, rows = collections.Counter(), []
    walk(computation, 1, by, rows, set())
    return by, sorted(rows, key=lambda r: -r[0])


def chain_parts(by: collections.Counter, unit: str) -> str:
    """"learn 132, plan 55 kernels" from a chain's length by part."""
    return ", ".join(f"{p} {v:.0f}" for p, v in by.most_common()) + f" {unit}"


def step_body(hlo_text: str) -> str | None:
    """The chunk loop's body (one env step): the entry's ``while`` with the most known trips."""
    comps, entry = _computations(hlo_text)
    loops = [(_trips(line, 0), _called(line, "body")) for line in comps.get(entry, [])
             if (m := _TOP.match(line)) and m.group("op") == "while"]
    return max(loops)[1] if loops else None


def part_of(op_name: str) -> str:
    """The Alg. 1 part a scope path names: its first scope that is a part, bare ("/plan/") or
    under transforms ("/vmap(plan)/", as the lanes' vmap inside the chunk's scan names it)."""
    m = _PART.search(op_name)
    return m.group(1) if m else "other"


def device_events(trace: dict) -> list[dict]:
    """Kernel events: 'X' events on a GPU process if the trace has one, else XLA ops on the host."""
    ev = trace["traceEvents"]
    names = {e["pid"]: e["args"]["name"] for e in ev
             if e.get("ph") == "M" and e.get("name") == "process_name"}
    gpu = {pid for pid, n in names.items() if "GPU" in n or "gpu" in n}
    xs = [e for e in ev if e.get("ph") == "X" and "hlo_op" in e.get("args", {})]
    if gpu:
        xs = [e for e in xs if e["pid"] in gpu]
    return xs


def busy_us(events: list[dict]) -> float:
    """Union of the events' [ts, ts + dur) intervals, in µs (overlapping streams count once)."""
    spans = sorted((e["ts"], e["ts"] + e["dur"]) for e in events)
    total, end = 0.0, -1e30
    for s, t in spans:
        if t <= end:
            continue
        total += t - max(s, end)
        end = t
    return total


def summarize(trace: dict, scopes: dict[str, str], steps: int, wall_s: float,
              top: int = 25, hlo_text: str | None = None) -> str:
    """The trace's device time per env step by part, and its top instructions; with the
    compiled ``hlo_text``, also the step's longest chain of dependent kernels timed by the trace
    (``critical_path``)."""
    xs = device_events(trace)
    by_part, by_op, count = collections.Counter(), collections.Counter(), collections.Counter()
    runs, spent = collections.Counter(), collections.Counter()   # per instruction
    for e in xs:
        op = e["args"]["hlo_op"]
        part = part_of(scopes.get(op, ""))
        by_part[part] += e["dur"]
        by_op[(part, op)] += e["dur"]
        count[part] += 1
        runs[op] += 1
        spent[op] += e["dur"]
    span = (max(e["ts"] + e["dur"] for e in xs) - min(e["ts"] for e in xs)) if xs else 0.0
    busy = busy_us(xs)
    lines = [f"per env step ({steps} steps traced): wall {1e6 * wall_s / steps:.1f} µs, device "
             f"span {span / steps:.1f} µs, device busy {busy / steps:.1f} µs "
             f"({100 * busy / max(span, 1e-9):.0f}% of span), {len(xs) / steps:.0f} kernels",
             f"{'part':<12} {'µs/step':>9} {'share':>6} {'kernels/step':>13}"]
    tot = sum(by_part.values()) or 1.0
    for p, d in by_part.most_common():
        lines.append(f"{p:<12} {d / steps:>9.1f} {100 * d / tot:>5.1f}% {count[p] / steps:>13.1f}")
    if hlo_text and (body := step_body(hlo_text)):
        length, by = critical_path(hlo_text, body, {op: spent[op] / runs[op] for op in runs})
        lines.append(f"longest chain of dependent kernels in a step (the least it can take if "
                     f"all else ran beside it): {length:.1f} µs; " + chain_parts(by, "µs"))
    shapes = shape_map(hlo_text) if hlo_text else {}
    lines.append(f"top {top} instructions (µs/step, part, name, shape, scope):")
    for (p, op), d in by_op.most_common(top):
        lines.append(f"  {d / steps:>8.1f}  {p:<11} {op:<40} {shapes.get(op, '-')[:32]:<32} "
                     f"{scopes.get(op, '')[-80:]}")
    return "\n".join(lines)


def static_report(cfg, a) -> str:
    """Compile one chunk (for ``a.target`` if set) and count its kernels by part (``--static``)."""
    dev = gpu_targets.device(a.target) if a.target else jax.devices()[0]
    where = dev.device_kind + (" (deviceless compile)" if a.target else "")
    # For a target, the "auto" choices resolve and Pallas kernels lower as for its GPU (not
    # interpret mode, as on this CPU).
    with gpu_targets.compiling_for(dev) if a.target else contextlib.nullcontext():
        tr = Trainer(cfg, a.seeds)
        carry = gpu_targets.placed(jax.eval_shape(jax.vmap(tr.init), seed_keys(range(a.seeds))),
                                   dev)

        def learn_alone(c):  # one step's sampling and updates, out of the step: a faster compile
            with jax.named_scope("learn"):
                return jax.vmap(lambda cc: tr.learn(cc, cc.replay, cc.key)[0])(c)

        program = learn_alone if a.learn_only else (lambda c: tr.run_lanes(c, a.chunk))
        # The options that change the kernels (not the CUDA graphs' order, left out here).
        text = jax.jit(program, compiler_options=compile_options.passes(cfg, a.seeds) or None
                       ).lower(carry).compile().as_text()
    if a.dump:
        with open(a.dump, "w") as f:
            f.write(text)
    show = lambda n: ", ".join(f"{p} {c}" for p, c in n.most_common()) + f"; total {sum(n.values())}"
    out = (f"device: {where}, jax {jax.__version__}, {a.variant}, preset {a.preset}, seeds "
           f"{a.seeds}, planner_kernel {tr.cfg.model.planner_kernel}, planner_inputs "
           f"{cfg.model.planner_inputs}, planner_dtype "
           f"{cfg.model.planner_dtype}, eval_plan {cfg.train.eval_plan}, learn_replay "
           f"{cfg.train.learn_replay}, dot_merger {cfg.train.dot_merger}, conv_impl "
           f"{cfg.model.conv_impl}\n")
    if a.learn_only:
        out += f"kernels of one step's updates, compiled alone: {show(static_counts(text))}"
        body = _computations(text)[1]
    else:
        out += (f"kernels per env step (the chunk loop's body): {show(static_counts(text, 'loop'))}"
                f"\nkernels per chunk call, outside the loop: {show(static_counts(text, 'entry'))}")
        body = step_body(text)
    what, whose = (("one step's updates", "the updates'") if a.learn_only
                   else ("an env step", "an env step's"))
    if body:
        path: list = []
        length, by = critical_path(text, body, path=path)
        out += (f"\nlongest chain of dependent kernels in {what}: {length:.0f} kernels; "
                + chain_parts(by, "kernels"))
        if a.chain:
            scopes = scope_map(text)
            out += "\nthe chain, first to last (kernels, part, name, scope):"
            for name, n, part in path:
                out += f"\n  {n:>4.0f}  {part:<11} {name[:36]:<36} {scopes.get(name, '')[-80:]}"
        by, rows = written_bytes(text, body)
        out += (f"\nbytes {whose} kernels write (their results; in-place updates left out): "
                + ", ".join(f"{p} {v / 1e6:,.0f}" for p, v in by.most_common())
                + f"; total {sum(by.values()) / 1e6:,.0f} MB\nlargest results (MB, part, name, "
                "shape, scope):")
        for n, name, shape, scope in rows[:a.top]:
            out += (f"\n  {n / 1e6:>8.1f}  {part_of(scope) if scope else 'other':<11} "
                    f"{name[:36]:<36} {shape[:40]:<40} {scope[-70:]}")
    if overlap := async_overlap(text):
        out += ("\nasync calls that launch kernels (each: its kernels, the caller's kernels "
                f"scheduled between its start and done; 0 = it runs alone): {overlap}")
    if a.out:
        with open(a.out, "w") as f:
            f.write(out + "\n")
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variant", default="collision_nobootstrap")
    ap.add_argument("--preset", default="full")
    ap.add_argument("--env", default="cluttered_hallway")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--chunk", type=int, default=20)
    ap.add_argument("--replay-capacity", type=int, default=None,
                    help="transitions the replay holds a car (default: 4 chunks)")
    add_model_flags(ap)
    ap.add_argument("--eval-plan", choices=EVAL_PLANS, default=None,
                    help="how the eval car's plan is launched (train.eval_plan)")
    ap.add_argument("--dot-merger", choices=DOT_MERGERS, default=None,
                    help="whether XLA joins products sharing an operand (train.dot_merger)")
    ap.add_argument("--learn-replay", choices=LEARN_REPLAYS, default=None,
                    help="which replay the updates sample (train.learn_replay)")
    ap.add_argument("--out", default=None, help="also write the summary to this file")
    ap.add_argument("--static", action="store_true",
                    help="compile only: count the step's top-level instructions by part")
    ap.add_argument("--target", choices=sorted(gpu_targets.CARDS), default=None,
                    help="with --static: compile for this GPU without one (needs the CUDA "
                         "plugin, the 'aot' extra)")
    ap.add_argument("--keep-command-buffers", action="store_true",
                    help="profile with XLA's command buffers (CUDA graphs) as configured; by "
                         "default they are turned off, since a trace sees a graph as one event")
    ap.add_argument("--dump", default=None, help="with --static: write the compiled HLO here")
    ap.add_argument("--chain", action="store_true",
                    help="with --static: list the kernels of the step's longest chain")
    ap.add_argument("--learn-only", action="store_true",
                    help="with --static: compile one step's updates (sampling included) alone")
    ap.add_argument("--top", type=int, default=15,
                    help="with --static: how many of the largest kernel results to list")
    a = ap.parse_args(argv)
    if a.target and not a.static:
        ap.error("--target needs --static (nothing runs on a target without its device)")
    if a.learn_only and not a.static:
        ap.error("--learn-only needs --static")
    if not (a.keep_command_buffers or a.static):
        # jax 0.11 on GPU runs most of the step as a few CUDA graphs, which a trace shows as
        # single "command_buffer" events with no scope: the per-part split needs them off.
        # (XLA_FLAGS is read when the backend starts, which is after this point.)
        flags = os.environ.get("XLA_FLAGS", "")
        if "xla_gpu_enable_command_buffer" not in flags:
            os.environ["XLA_FLAGS"] = (flags + " --xla_gpu_enable_command_buffer=").strip()
    try:
        cfg = sized(with_model_flags(presets.apply(a.preset, variants.get(a.variant)), a), a.env,
                    a.chunk, a.replay_capacity)
    except ValueError as e:
        ap.error(str(e))  # exit code 2
    if a.eval_plan:
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, eval_plan=a.eval_plan))
    if a.learn_replay:
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train,
                                                                 learn_replay=a.learn_replay))
    if a.dot_merger:
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train,
                                                                 dot_merger=a.dot_merger))
    if a.static:
        try:
            print(static_report(cfg, a), flush=True)
        except (ValueError, gpu_targets.NoPlugin) as e:
            ap.error(str(e))
        return
    compiled, carry, _ = build(cfg, a.seeds, a.chunk)
    carry, logs = compiled(carry)
    jax.block_until_ready(logs)
    with tempfile.TemporaryDirectory() as d:
        jax.profiler.start_trace(d, create_perfetto_trace=True)
        t0 = time.perf_counter()
        carry, logs = compiled(carry)
        jax.block_until_ready((carry, logs))
        wall = time.perf_counter() - t0
        jax.profiler.stop_trace()
        path = glob.glob(os.path.join(d, "**", "perfetto_trace.json.gz"), recursive=True)[0]
        with gzip.open(path) as f:
            trace = json.load(f)
    head = (f"device: {jax.devices()[0].device_kind}, jax {jax.__version__}, variant {a.variant}, "
            f"preset {a.preset}, seeds {a.seeds}, chunk {a.chunk}, planner_kernel "
            f"{compile_options.planner_kernel(cfg, a.seeds)}, lstm_kernel {cfg.model.lstm_kernel}, "
            f"planner_dtype {cfg.model.planner_dtype}, planner_inputs {cfg.model.planner_inputs}")
    hlo = compiled.as_text()
    text = head + "\n" + summarize(trace, scope_map(hlo), a.chunk, wall, hlo_text=hlo)
    print(text, flush=True)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
