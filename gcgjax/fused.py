"""A fused GPU kernel (Pallas, Triton backend) for the planner's rollout of the graph.

The planner scores K action sequences of H steps per observation. Written as array ops, each of the
H steps writes its [B, K, 4u] gate inputs (and the action branch's [B, K, 128]) to device memory
and reads them back: ~0.7 GB a plan at the paper's sizes, so planning is bound by memory traffic.
This kernel keeps a block of sequences on chip for all H steps — action branch, MI-LSTM step and
output heads — and writes only the per-step head outputs, f32[B, K, H].

    y, v = rollout_heads(cfg, params, z, actions)  # z f32[B, 2u], actions f32[B, K, H, 1]

returns the raw per-step head outputs (v: the value head, None for collision models); the graph
turns them into its outputs exactly as for the array-op path (``GCGNet.combine``). Forward only:
the planner needs no gradient. ``supported(cfg, K)`` says whether the kernel handles a config;
the graph falls back to array ops where it does not. On CPU the kernel runs in Pallas' interpret
mode (tests compare it with the array-op path there).
"""
from __future__ import annotations

import contextlib
import functools

import jax
import jax.numpy as jnp

from gcgjax import action_table
from gcgjax.config import Config

_FOR_GPU = False  # set while compiling_for_gpu() is active


def on_gpu() -> bool:
    """Whether the kernels lower for a GPU (else they run in Pallas' interpret mode): the default
    backend is one, or a deviceless compile for one is under way (``compiling_for_gpu``)."""
    return _FOR_GPU or jax.default_backend() == "gpu"


@contextlib.contextmanager
def compiling_for_gpu():
    """Trace the kernels (and ``model.*_kernel="auto"``) as for a GPU, on any machine: for XLA's
    deviceless compile, which has no GPU backend to ask. ``experiments.gpu_targets.compiling_for``
    enters this and also gives Pallas' Triton lowering the target card (jax 0.11 needs it)."""
    global _FOR_GPU
    old, _FOR_GPU = _FOR_GPU, True
    try:
        yield
    finally:
        _FOR_GPU = old


# Launch shapes, from a sweep of experiments/check_fused.py on an H100 (dd77958,
# experiments/results/perf_h100_dd77958): 128 sequences on 8 warps planned 6 observations in
# 1.30 ms and 128 in 13.2, against 2.55 and 40.5 at 32 on 4 (the shape before, chosen on an
# H200); 32 or 64 on 2, 64 on 4 or 8, 128 on 4 or 16, 256 on 8 or 16 were all slower. Two or more
# pipelining stages ask for 246,144 bytes of shared memory, over the 232,448 a program may have
# on an H100 (deviceless compile): they do not compile. With the gates computed where consumed,
# 64 on 4 warps again made a 64-seed step 7.3% longer (H200, 9a6bc61).
BLOCK = 128  # sequences per planner program
WARPS = 8    # warps per planner program
SMALL = (32, 4)  # (block, warps) where K is not a multiple of BLOCK


def launch(num_sequences: int) -> tuple[int, int]:
    """(sequences, warps) per planner program for K = ``num_sequences``."""
    return (BLOCK, WARPS) if num_sequences % BLOCK == 0 else SMALL


def _pow2(n: int) -> bool:
    return n >= 16 and n & (n - 1) == 0


def supported(cfg: Config, num_sequences: int) -> bool:
    """The kernel's shape contract: one action dimension, the paper's two-layer action branch and
    one hidden head layer, power-of-two widths >= 16, K a multiple of the smaller block."""
    m = cfg.model
    return (m.action_dim == 1 and len(m.action_fc) == 2 and len(m.head_fc) == 1
            and all(_pow2(w) for w in (*m.action_fc, *m.head_fc, m.lstm_units))
            and num_sequences % SMALL[0] == 0)


_LOG2E = 1.4426950408889634  # the interpret-mode formulas' constant (on chip: in the PTX)
# The recurrence's elementwise arithmetic in PTX written here, where Pallas-Triton's lowering
# gives jnp.exp, jnp.tanh and a division as libdevice's expf and tanhf and a div.full (~10
# instructions each; three sigmoids and two tanh per unit and step), and every a * b + c as a
# mul.rn and an add.rn, which ptxas may not contract. Here: sigmoid(x) = 1 / (1 + 2^(-x log2 e))
# in PTX's approximate ex2 and rcp (a few ulp each), tanh(x) = 2 sigmoid(2x) - 1, and fma.rn.
# (tanh.approx, one instruction, is good to 2^-11 only.)
_SIGMOID = ("{ .reg .f32 t; mul.f32 t, $1, 0fBFB8AA3B; ex2.approx.ftz.f32 t, t; "
            "add.f32 t, t, 0f3F800000; rcp.approx.ftz.f32 $0, t; }")
_TANH = ("{ .reg .f32 t; mul.f32 t, $1, 0fC038AA3B; ex2.approx.ftz.f32 t, t; "
         "add.f32 t, t, 0f3F800000; rcp.approx.ftz.f32 t, t; "
         "fma.rn.f32 $0, t, 0f40000000, 0fBF800000; }")
_FMA = "fma.rn.f32 $0, $1, $2, $3;"


def _asm(code: str, *args: jax.Array) -> jax.Array:
    from jax.experimental.pallas import triton as pltriton
    shape = jnp.broadcast_shapes(*(x.shape for x in args))
    args = [jnp.broadcast_to(x, shape) for x in args]
    n = len(args)
    [y] = pltriton.elementwise_inline_asm(
        code, args=args, constraints=",".join(["=f"] + ["f"] * n), pack=1,
        result_shape_dtypes=[jax.ShapeDtypeStruct(shape, jnp.float32)])
    return y


def sigmoid(x: jax.Array, on_chip: bool = False) -> jax.Array:
    """1 / (1 + e^-x), f32, elementwise; 0 and 1 at the ends. In interpret mode (the same formula
    in exact f32 functions) within 9e-8 of float64, as jax.nn.sigmoid (tests/test_fused.py); on
    chip a few ulp of ex2 and rcp more."""
    if on_chip:
        return _asm(_SIGMOID, x)
    return 1.0 / (1.0 + jnp.exp2(x * -_LOG2E))


def tanh(x: jax.Array, on_chip: bool = False) -> jax.Array:
    """tanh(x) as 2 sigmoid(2x) - 1, f32, elementwise; -1 and 1 at the ends. In interpret mode
    within 1.8e-7 of float64 (jnp.tanh: 2.6e-7). The bound is absolute: near 0 the relative
    error grows (what the LSTM adds up is absolute)."""
    if on_chip:
        return _asm(_TANH, x)
    return 2.0 / (1.0 + jnp.exp2(x * (-2.0 * _LOG2E))) - 1.0


def fma(a: jax.Array, b: jax.Array, c: jax.Array, on_chip: bool = False) -> jax.Array:
    """a * b + c, broadcast, f32: on chip one rounding (fma.rn), in interpret mode two."""
    return _asm(_FMA, a, b, c) if on_chip else a * b + c


def _pointwise(on_chip: bool):
    """(sigmoid, tanh, fma) for a kernel's body: the PTX forms on chip, the formulas otherwise."""
    return tuple(functools.partial(f, on_chip=on_chip) for f in (sigmoid, tanh, fma))


def _kernel(z_ref, a_ref, *refs, horizon, units, value, squash, forget_bias, tf32, bf16,
            table, on_chip):
    # W x from the action branch and W (table False), or looked up in the action table (True):
    # the step's pieces, then per gate a row of slopes and one of intercepts.
    if table:
        p_ref, sl_ref, ic_ref, *refs = refs
    else:
        w1_ref, b1_ref, w2_ref, b2_ref, wg_ref, *refs = refs
    ug_ref, al_ref, be1_ref, be2_ref, bias_ref, hw1_ref, hb1_ref, hw2_ref, hb2_ref, *rest = refs
    if value:
        vw1_ref, vb1_ref, vw2_ref, vb2_ref, y_ref, v_ref = rest
    else:
        y_ref, = rest
    mm = functools.partial(jnp.dot, preferred_element_type=jnp.float32,
                           precision=None if tf32 else jax.lax.Precision.HIGHEST)
    # bf16: the weights arrive in bf16; the left operand is rounded to match, products
    # accumulate in f32 and everything elementwise stays f32.
    dot = (lambda x, w: mm(x.astype(jnp.bfloat16), w)) if bf16 else mm
    sg, th, fm = _pointwise(on_chip)
    nblk = a_ref.shape[-1]
    c = jnp.broadcast_to(z_ref[0, :units][None, :], (nblk, units))
    h = jnp.broadcast_to(z_ref[0, units:][None, :], (nblk, units))

    def head(hh, w1, b1, w2, b2):
        hid = jnp.maximum(dot(hh, w1[...]) + b1[...][None, :], 0.0)
        return jnp.sum(hid * w2[...][None, :], axis=1) + b2[0]

    def step(t, ch):
        c, h = ch
        a = a_ref[0, t, :]                                            # [blk]
        if table:  # a * slope[p] + intercept[p], as action_table.apply
            p = p_ref[0, t, :]
            cols = lambda g: slice(g * units, (g + 1) * units)  # noqa: E731 (gate g's columns)
            wx_of = lambda g: fm(a[:, None], sl_ref[p, cols(g)],  # noqa: E731
                                 ic_ref[p, cols(g)])
        else:
            x = jnp.maximum(a[:, None] * w1_ref[...][None, :] + b1_ref[...][None, :], 0.0)
            x = jnp.maximum(dot(x, w2_ref[...]) + b2_ref[...][None, :], 0.0)   # [blk, D]
            wx_of = lambda g: dot(x, wg_ref[g])  # noqa: E731

        def gate(g):  # i, f, g, o = 0..3: one [blk, u] product each (no slicing on chip)
            wx = wx_of(g)
            uh = dot(h, ug_ref[g])
            pre = fm(fm(al_ref[g][None, :], wx, be1_ref[g][None, :]), uh,
                     fm(be2_ref[g][None, :], wx, bias_ref[g][None, :]))
            return th(pre) if squash else pre

        # Each gate is consumed where it is computed, so at most two [blk, u] gate values are
        # live at once: ptxas' spills 704 -> 392 bytes a thread at 255 registers, a 64-seed step
        # 0.9% shorter (H200, 9a6bc61; experiments/results/README.md). Same roundings as before.
        ig = sg(gate(0)) * th(gate(2))
        c = fm(sg(gate(1) + forget_bias), c, ig)
        h = sg(gate(3)) * th(c)
        y_ref[0, t, :] = head(h, hw1_ref, hb1_ref, hw2_ref, hb2_ref)
        if value:
            v_ref[0, t, :] = head(h, vw1_ref, vb1_ref, vw2_ref, vb2_ref)
        return c, h

    jax.lax.fori_loop(0, horizon, step, (c, h))


def _kernel_weights(cfg: Config, p: dict, table=None) -> list[jax.Array]:
    """The graph's parameters in the kernel's layout (gates as leading axis of 4); with ``table``
    (``action_table.Table``) its slopes and intercepts ([pieces, 4u], gate g in columns g*u to
    (g+1)*u) in place of the action branch and W."""
    u = cfg.model.lstm_units
    q = p["params"]
    lstm = q["lstm"]
    gate_cols = lambda w: jnp.moveaxis(w.reshape(w.shape[0], 4, u), 1, 0)  # [in, 4u] -> [4, in, u]
    af = q["action_fc"]
    if table is None:
        inputs = [af["Dense_0"]["kernel"][0], af["Dense_0"]["bias"], af["Dense_1"]["kernel"],
                  af["Dense_1"]["bias"], gate_cols(lstm["W"])]
    else:
        inputs = [table.slope, table.intercept]  # [pieces, 4u] each, as built (no copy)

    def head(name):
        d = q[name]
        return [d["Dense_0"]["kernel"], d["Dense_0"]["bias"], d["Dense_1"]["kernel"][:, 0],
                d["Dense_1"]["bias"]]

    ws = [*inputs, gate_cols(lstm["U"]), lstm["alpha"].reshape(4, u),
          lstm["beta1"].reshape(4, u), lstm["beta2"].reshape(4, u), lstm["bias"].reshape(4, u),
          *head("head")]
    if cfg.output == "value":
        ws += head("value_head")
    return ws


_MATMUL_WEIGHTS = (2, 4, 5, 10)  # indices in _kernel_weights of the right operands of products


def rollout_heads(cfg: Config, params: dict, z: jax.Array, actions: jax.Array, *,
                  squash: bool = False, forget_bias: float = 1.0, bf16: bool = False,
                  table=None, interpret: bool | None = None
                  ) -> tuple[jax.Array, jax.Array | None]:
    """Raw per-step head outputs of the graph for K sequences per observation, fused.

    z: f32[B, 2u]; actions: f32[B, K, H, 1] -> (y f32[B, K, H], v f32[B, K, H] or None).
    bf16: products in bf16 with f32 accumulation (``model.planner_dtype``). table: None (the
    kernel runs the action branch and W), or the ``action_table.Table`` of these params, whose
    rows it looks up instead (f32 only): the array ops' table path on chip, a third of the
    products.
    """
    if table is not None and bf16:
        raise ValueError("the kernel's table path is f32 only")
    from jax.experimental import pallas as pl

    b, k, horizon, _ = actions.shape
    block, warps = launch(k)
    # Triton blocks are powers of two: pad the horizon with zero actions at the end (the LSTM is
    # causal, so the first H outputs are unchanged) and drop the padded outputs.
    steps = 1 << (horizon - 1).bit_length()
    if steps != horizon:
        actions = jnp.pad(actions, ((0, 0), (0, 0), (0, steps - horizon), (0, 0)))
    u = cfg.model.lstm_units
    value = cfg.output == "value"
    if interpret is None:
        interpret = not on_gpu()
    weights = _kernel_weights(cfg, params, table)
    if bf16:
        mats = _MATMUL_WEIGHTS + ((14,) if value else ())
        weights = [w.astype(jnp.bfloat16) if i in mats else w for i, w in enumerate(weights)]
    acts = jnp.swapaxes(actions[..., 0], 1, 2)               # [B, H, K]: a step's row contiguous
    pieces = []
    if table is not None:
        acts, p = action_table.locate(table, acts)
        pieces = [p]

    def full(x):
        nd = x.ndim
        return pl.BlockSpec(x.shape, lambda i, j, nd=nd: (0,) * nd)

    row_spec = pl.BlockSpec((1, steps, block), lambda i, j: (i, 0, j))
    in_specs = ([pl.BlockSpec((1, 2 * u), lambda i, j: (i, 0)), row_spec]
                + [row_spec] * len(pieces) + [full(w) for w in weights])
    out_spec = pl.BlockSpec((1, steps, block), lambda i, j: (i, 0, j))
    out_shape = jax.ShapeDtypeStruct((b, steps, k), jnp.float32)
    tf32 = cfg.model.matmul_precision != "highest"
    kernel = functools.partial(_kernel, horizon=steps, units=u, value=value, squash=squash,
                               forget_bias=forget_bias, tf32=tf32, bf16=bf16,
                               table=table is not None, on_chip=not interpret)
    extra = {}
    if not interpret:
        from jax.experimental.pallas import triton as pltriton
        extra["compiler_params"] = pltriton.CompilerParams(num_warps=warps, num_stages=1)
    outs = pl.pallas_call(
        kernel, grid=(b, k // block), in_specs=in_specs,
        out_specs=[out_spec, out_spec] if value else out_spec,
        out_shape=[out_shape, out_shape] if value else out_shape,
        interpret=interpret, **extra)(z, acts, *pieces, *weights)
    back = lambda x: jnp.swapaxes(x, 1, 2)[:, :, :horizon]
    if value:
        return back(outs[0]), back(outs[1])
    return back(outs), None


# --------------------------------------------------------------------------- training recurrence
# The update's MI-LSTM unroll (H steps, a minibatch of windows) is a chain of small products: as
# array ops each step is a GEMM plus a fused elementwise kernel, forward and backward, ~4H kernel
# launches an update. These two kernels run the whole chain on chip, one launch each; the
# products over all steps (weight gradients, W x) stay big GEMMs outside (graph.mi_lstm_unroll).

# 16 windows a program, each step's loads issued a step ahead: 2.77 ms a 3-seed step against
# 2.98 at 32 windows loading in the step (H200, e6b341f, experiments/results/README.md).
ROWS = 16        # windows per LSTM program
LSTM_WARPS = 8   # warps per LSTM program (at 4 the forward spills registers: ptxas -v, sm_90a)


def _gate_major(x: jax.Array, units: int) -> jax.Array:
    """[T, N, 4u] -> [T, 4, N, u]."""
    t, n, _ = x.shape
    return jnp.moveaxis(x.reshape(t, n, 4, units), 2, 1)


def _gate_minor(x: jax.Array) -> jax.Array:
    """[T, 4, N, u] -> [T, N, 4u]."""
    t, _, n, u = x.shape
    return jnp.moveaxis(x, 1, 2).reshape(t, n, 4 * u)


# Both kernels read their loop-invariant operands (U, the gate vectors) once, before the loop, and
# store only the recurrence's own results (h, c; dc, dh): everything else is computed outside, for
# all steps at once. Triton moves each tile loaded or stored inside the loop between layouts through
# shared memory, two barriers each (from the PTX: 84 barriers a forward step before, 16 now).

def _lstm_fwd_kernel(c0_ref, h0_ref, wx_ref, ug_ref, al_ref, be1_ref, be2_ref, bias_ref,
                     hs_ref, cs_ref, *, steps, squash, forget_bias, tf32):
    dot = functools.partial(jnp.dot, preferred_element_type=jnp.float32,
                            precision=None if tf32 else jax.lax.Precision.HIGHEST)
    ug = [ug_ref[g] for g in range(4)]
    vec = lambda r: [r[g][None, :] for g in range(4)]
    al, be1, be2, bias = vec(al_ref), vec(be1_ref), vec(be2_ref), vec(bias_ref)
    cs_ref[0] = c0_ref[...]
    # Each gate's W x is a column block of wx, read in place: a gate-major copy made outside
    # would be a kernel of its own, on the update's chain after the W x product.
    u = ug_ref.shape[1]
    load_wx = lambda t: [wx_ref[t, :, g * u:(g + 1) * u] for g in range(4)]

    def step(t, carry):
        c, h, wx = carry
        # read next step, so its wait is off the chain (the last step's clamped load is unused)
        wx_next = load_wx(jnp.minimum(t + 1, steps - 1))
        gates = []
        for g in range(4):
            pre = (al[g] * wx[g] + be1[g]) * dot(h, ug[g]) + be2[g] * wx[g] + bias[g]
            gates.append(jnp.tanh(pre) if squash else pre)
        i, f, gg, o = gates
        c = jax.nn.sigmoid(f + forget_bias) * c + jax.nn.sigmoid(i) * jnp.tanh(gg)
        h = jax.nn.sigmoid(o) * jnp.tanh(c)
        hs_ref[t] = h
        cs_ref[t + 1] = c
        return c, h, wx_next

    jax.lax.fori_loop(0, steps, step, (c0_ref[...], h0_ref[...], load_wx(0)))


def _lstm_bwd_kernel(dhs_ref, a_ref, km_ref, f_ref, ut_ref, dc_ref, dh_ref, dc0_ref, dh0_ref, *,
                     steps, tf32):
    dot = functools.partial(jnp.dot, preferred_element_type=jnp.float32,
                            precision=None if tf32 else jax.lax.Precision.HIGHEST)
    ut = [ut_ref[g] for g in range(4)]
    load = lambda t: (dhs_ref[t], a_ref[t], [km_ref[t, g] for g in range(4)], f_ref[t])

    def step(j, carry):
        dh_next, dc_next, (dhs, a, km, f) = carry
        t = steps - 1 - j
        factors_next = load(jnp.maximum(t - 1, 0))  # read next step, as in the forward
        dh = dhs + dh_next
        dc = dc_next + dh * a
        dc_ref[t] = dc
        dh_ref[t] = dh
        dh_prev = dot(dh * km[3], ut[3])
        for g in range(3):  # i, f, g: their pre-activations' gradients are dc times a factor
            dh_prev = dh_prev + dot(dc * km[g], ut[g])
        return dh_prev, dc * f, factors_next

    zero = jnp.zeros(dc0_ref.shape, jnp.float32)
    dh0, dc0, _ = jax.lax.fori_loop(0, steps, step, (zero, zero, load(steps - 1)))
    dc0_ref[...] = dc0
    dh0_ref[...] = dh0


def _rows_padded(n: int) -> tuple[int, int]:
    """(padded row count, rows per program): powers of two, at least 16 (Triton's dot)."""
    blk = min(ROWS, max(16, 1 << (n - 1).bit_length()))
    return -(-n // blk) * blk, blk


def _call(kernel, grid_rows, blk, args, row_axes, out_shapes, out_row_axes, interpret):
    """pallas_call over row blocks: arrays with a row axis are cut along it, others whole."""
    from jax.experimental import pallas as pl

    def spec(shape, axis):
        if axis is None:
            return pl.BlockSpec(shape, lambda r, nd=len(shape): (0,) * nd)
        block = tuple(blk if d == axis else s for d, s in enumerate(shape))
        return pl.BlockSpec(block, lambda r, nd=len(shape), ax=axis:
                            tuple(r if d == ax else 0 for d in range(nd)))

    extra = {}
    if not interpret:
        from jax.experimental.pallas import triton as pltriton
        extra["compiler_params"] = pltriton.CompilerParams(num_warps=LSTM_WARPS, num_stages=1)
    return pl.pallas_call(
        kernel, grid=(grid_rows // blk,),
        in_specs=[spec(a.shape, ax) for a, ax in zip(args, row_axes)],
        out_specs=[spec(s.shape, ax) for s, ax in zip(out_shapes, out_row_axes)],
        out_shape=out_shapes, interpret=interpret, **extra)(*args)


def lstm_supported(units: int) -> bool:
    return _pow2(units)


def lstm_forward(c0, h0, wx, u, alpha, beta1, beta2, bias, *, squash: bool, forget_bias: float,
                 tf32: bool, interpret: bool | None = None):
    """The MI-LSTM unroll's forward recurrence, fused over the steps.

    c0, h0: f32[N, u]; wx: f32[T, N, 4u]; u: f32[u, 4u]; alpha, beta1, beta2, bias: f32[4u]
    (without the forget bias, which is added to the forget gate's input after the squash) ->
    hs f32[T, N, u], cs f32[T + 1, N, u] (c0 first). As ``graph._mi_step``.
    """
    interpret = not on_gpu() if interpret is None else interpret
    steps, n, g4 = wx.shape
    units = g4 // 4
    rows, blk = _rows_padded(n)
    pad = lambda x, ax: jnp.pad(x, [(0, rows - n) if d == ax else (0, 0) for d in range(x.ndim)])
    args = [pad(c0, 0), pad(h0, 0), pad(wx, 1), jnp.moveaxis(u.reshape(units, 4, units), 1, 0)]
    args += [x.reshape(4, units) for x in (alpha, beta1, beta2, bias)]
    f32 = jnp.float32
    outs = [jax.ShapeDtypeStruct((steps, rows, units), f32),
            jax.ShapeDtypeStruct((steps + 1, rows, units), f32)]
    kernel = functools.partial(_lstm_fwd_kernel, steps=steps, squash=squash,
                               forget_bias=forget_bias, tf32=tf32)
    hs, cs = _call(kernel, rows, blk, args, [0, 0, 1, None, None, None, None, None], outs, [1, 1],
                   interpret)
    return hs[:, :n], cs[:, :n]


def lstm_backward(dhs, a, km, f, u, *, tf32: bool, interpret: bool | None = None):
    """The sequential part of the unroll's backward, fused over the steps.

    dhs: f32[T, N, u] (the cotangent of hs); a, f: f32[T, N, u] and km: f32[T, N, 4u], the
    recurrence-free factors (``graph._bwd_coefficients``: dc_t = dc_{t+1} f_{t+1} + dh_t a_t, and
    the pre-activations' gradient times d pre / d (U h) is (dc, dc, dc, dh) * km per gate i, f, g,
    o); u: f32[u, 4u] -> dc f32[T, N, u], dh f32[T, N, u] (d loss / d c_t, d h_t, all paths),
    dc0 f32[N, u], dh0 f32[N, u].
    """
    interpret = not on_gpu() if interpret is None else interpret
    steps, n, units = dhs.shape
    rows, blk = _rows_padded(n)
    pad = lambda x, ax: jnp.pad(x, [(0, rows - n) if d == ax else (0, 0) for d in range(x.ndim)])
    ut = jnp.swapaxes(jnp.moveaxis(u.reshape(units, 4, units), 1, 0), 1, 2)  # [4, u, u]: U_g^T
    args = [pad(dhs, 1), pad(a, 1), pad(_gate_major(km, units), 2), pad(f, 1), ut]
    f32 = jnp.float32
    outs = [jax.ShapeDtypeStruct((steps, rows, units), f32),
            jax.ShapeDtypeStruct((steps, rows, units), f32),
            jax.ShapeDtypeStruct((rows, units), f32), jax.ShapeDtypeStruct((rows, units), f32)]
    kernel = functools.partial(_lstm_bwd_kernel, steps=steps, tf32=tf32)
    dc, dh, dc0, dh0 = _call(kernel, rows, blk, args, [1, 1, 2, 1, None], outs, [1, 1, 0, 0],
                             interpret)
    return dc[:, :n], dh[:, :n], dc0[:n], dh0[:n]
