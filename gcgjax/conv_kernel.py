"""The encoder's convolutions as one Pallas kernel a layer (Triton backend): each program gathers
its image's patches as row loads, multiplies them by the taps' weights, adds the bias and applies
the ReLU, with no patch stack or layout kernel between the layers' products.

A layer reads its input as rows f32[B, R, C] (the input grid's positions row-major, then zero
rows up to R, a power of two) and writes its output the same way, f32[B, P, O] (the oh x ow
positions, then zero rows), so the next layer gathers from it as it is; the last layer writes
its oh x ow rows only (``exact``), which the FC layer after it reads with no slice between.
The padding of SAME convolutions reads the last row, which is zero. The backward stays in rows
too (gathers and products in XLA), so gradients are those of ``conv_impl="einsum"`` up to
rounding. On CPU the kernel runs in Pallas' interpret mode.

    geo = geometry(h, w, c, k, s, blocked, scale, precision)
    y_rows = conv_rows(x_rows, kernel, bias, geo)  # relu(conv * scale + b)
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from gcgjax import fused

WARPS = 4  # warps per program (one image)


def rows_for(n: int) -> int:
    """Rows that hold ``n`` positions and at least one zero row after them (a power of two >= 16,
    as Triton's loads and products want)."""
    return max(16, 1 << n.bit_length())


@dataclasses.dataclass(frozen=True)
class Geometry:
    """One layer's static shapes: its input grid (gh x gw rows, ``rows_in`` with the zero rows)
    read with taps (ti, tj) in ``taps`` at stride ``stride`` from offset (-p0, -q0); output oh x
    ow in ``rows_out`` rows (a power of two: a program's block), of which the output array holds
    all, or the oh x ow only where ``exact``; ``channels``: the input's channels as the conv's
    kernel sees them (C of [k, k, C, O]); ``scale`` multiplies the products' sum."""

    gh: int
    gw: int
    rows_in: int
    taps: tuple[tuple[int, int], ...]
    stride: int
    p0: int
    q0: int
    oh: int
    ow: int
    rows_out: int
    channels: int
    scale: float
    precision: jax.lax.Precision
    exact: bool = False

    @property
    def rows_stored(self) -> int:
        """The output array's rows: oh * ow where ``exact``, else rows_out."""
        return self.oh * self.ow if self.exact else self.rows_out

    def index(self) -> np.ndarray:
        """int32[rows_out, taps]: the input row each (output row, tap) reads (the zero row for
        padding and for the output's zero rows)."""
        zero = self.rows_in - 1
        idx = np.full((self.rows_out, len(self.taps)), zero, np.int32)
        for y in range(self.oh):
            for x in range(self.ow):
                for t, (ti, tj) in enumerate(self.taps):
                    r, c = y * self.stride + ti - self.p0, x * self.stride + tj - self.q0
                    if 0 <= r < self.gh and 0 <= c < self.gw:
                        idx[y * self.ow + x, t] = r * self.gw + c
        return idx

    def inverse(self) -> np.ndarray:
        """int32[rows_in, M]: for each input row of the grid, the flat (output position, tap)
        indices (p * taps + t, p < oh * ow) that read it, padded with oh * ow * taps (the index
        of a zero appended after the taps' products); the zero rows are read by no one."""
        idx = self.index()
        t = idx.shape[1]
        valid = self.oh * self.ow
        users = [[] for _ in range(self.rows_in)]
        for p in range(valid):
            for j in range(t):
                r = idx[p, j]
                if r < self.gh * self.gw:
                    users[r].append(p * t + j)
        m = max(1, max(len(u) for u in users))
        inv = np.full((self.rows_in, m), valid * t, np.int32)
        for r, u in enumerate(users):
            inv[r, :len(u)] = u
        return inv


def _kernel(idx_ref, x_ref, w_ref, b_ref, o_ref, *, taps, valid, tf32, exact):
    from jax.experimental.pallas import triton as pltriton
    prec = None if tf32 else jax.lax.Precision.HIGHEST
    acc = jnp.zeros(o_ref.shape, jnp.float32)
    for t in range(taps):  # each tap: its rows of the input, gathered, times its weights
        x = x_ref[idx_ref[:, t], :].astype(jnp.float32)
        acc += jnp.dot(x, w_ref[t], preferred_element_type=jnp.float32, precision=prec)
    rows = jax.lax.broadcasted_iota(jnp.int32, o_ref.shape, 0)
    y = jnp.maximum(acc + b_ref[...][None, :], 0.0)
    if exact:  # the block overhangs the array's oh * ow rows: store those only
        pltriton.store(o_ref, y, mask=rows < valid)
    else:
        o_ref[...] = jnp.where(rows < valid, y, 0.0)


def _forward(x_rows, w_taps, bias, geo: Geometry):
    from jax.experimental import pallas as pl
    b, r, c = x_rows.shape
    t, _, o = w_taps.shape
    interpret = not fused.on_gpu()
    extra = {}
    if not interpret:
        from jax.experimental.pallas import triton as pltriton
        extra["compiler_params"] = pltriton.CompilerParams(num_warps=WARPS, num_stages=1)
    kernel = functools.partial(_kernel, taps=t, valid=geo.oh * geo.ow,
                               tf32=geo.precision != jax.lax.Precision.HIGHEST, exact=geo.exact)
    whole = lambda shape: pl.BlockSpec(shape, lambda i, nd=len(shape): (0,) * nd)
    return pl.pallas_call(
        kernel, grid=(b,),
        in_specs=[whole((geo.rows_out, t)), pl.BlockSpec((None, r, c), lambda i: (i, 0, 0)),
                  whole((t, c, o)), whole((o,))],
        out_specs=pl.BlockSpec((None, geo.rows_out, o), lambda i: (i, 0, 0)),
        out_shape=jax.ShapeDtypeStruct((b, geo.rows_stored, o), jnp.float32),
        interpret=interpret, **extra)(jnp.asarray(geo.index()), x_rows, w_taps, bias)


def taps_weights(kernel, geo: Geometry):
    """kernel f32[k, k, C, O] -> f32[taps, C', O] in ``geo.taps``' order (C' = s*s*C where the
    input is cut into s x s blocks)."""
    k, _, c, o = kernel.shape
    q = int(round(len(geo.taps) ** 0.5))
    if q == k:
        return kernel.reshape(k * k, c, o)
    s = k // q
    return kernel.reshape(q, s, q, s, c, o).transpose(0, 2, 1, 3, 4, 5).reshape(q * q, s * s * c, o)


def taps_gradient(xg, g, geo: Geometry, kernel_shape):
    """The kernel's gradient f32[k, k, C, O] from the gathered rows xg [B, P, taps, C'] and the
    outputs' gradient g f32[B, P, O], as one product whose result is in the kernel's layout: the
    s x s blocks' dims are put in place in the gather's fusion, not by a transpose after it, and
    the scale multiplies g (in the ReLU gradient's fusion), not the product."""
    k, _, c, o = kernel_shape
    b, p, t, _ = xg.shape
    q = int(round(t ** 0.5))
    if q != k:  # taps (qi, qj), channels (si, sj, c) -> (qi, si, qj, sj, c)
        s = k // q
        xg = xg.reshape(b, p, q, q, s, s, c).transpose(0, 1, 2, 4, 3, 5, 6)
    if geo.scale != 1.0:
        g = g * geo.scale
    dk = jnp.einsum("bpf,bpo->fo", xg.reshape(b, p, k * k * c), g, precision=geo.precision,
                    preferred_element_type=jnp.float32)
    return dk.reshape(k, k, c, o)


@functools.partial(jax.custom_vjp, nondiff_argnums=(3,))
def conv_rows(x_rows, kernel, bias, geo: Geometry):
    """relu(sum over taps of gathered rows @ (kernel's taps * geo.scale) + bias) as rows.
    x_rows: [B, rows_in, C'] (f32, or bf16 values exact in it); kernel f32[k, k, C, O]; bias
    f32[O] -> f32[B, rows_out, O] (zero rows after oh x ow), or f32[B, oh * ow, O] where
    ``geo.exact``."""
    return _fwd(x_rows, kernel, bias, geo)[0]


def _fwd(x_rows, kernel, bias, geo):
    w_taps = taps_weights(kernel, geo) * geo.scale
    y = _forward(x_rows, w_taps, bias, geo)
    return y, (x_rows, w_taps, y, kernel)  # kernel: for its shape (alive anyway, as a param)


def _bwd(geo, res, dy):
    # In rows too, so no slice or layout kernel sits between the layers' products: the weights'
    # gradient from the input's rows gathered per tap (they are known from the forward on), the
    # input's from the taps' products gathered back to the rows that fed them. Only the oh * ow
    # real positions: the zero rows' gradient is zero, and XLA needs no power-of-two rows.
    x_rows, w_taps, y, kernel = res
    prec = geo.precision
    valid = geo.oh * geo.ow
    g = jnp.where(y > 0, dy, 0.0)[:, :valid]  # the ReLU's gradient
    xg = x_rows[:, geo.index()[:valid]]  # [B, oh * ow, taps, C]
    dk = taps_gradient(xg, g, geo, kernel.shape)
    gt = jnp.einsum("bpo,tco->bptc", g, w_taps, precision=prec)
    b, p, t, c = gt.shape
    flat = jnp.concatenate([gt.reshape(b, p * t, c), jnp.zeros((b, 1, c), gt.dtype)], axis=1)
    dx = flat[:, geo.inverse()].sum(axis=2).astype(x_rows.dtype)
    return dx, dk, g.sum((0, 1))


conv_rows.defvjp(_fwd, _bwd)


def image_rows(x, k: int, s: int):
    """An image batch [B, h, w, C] (any float dtype) as the first layer's rows [B, rows, C']:
    padded as SAME and cut into s x s blocks (C' = s*s*C) when s divides k, else as it is."""
    from gcgjax.graph import space_to_depth
    b, h, w, c = x.shape
    if k % s == 0 and s > 1:
        x = space_to_depth(x, k, s)
        h, w, c = x.shape[1], x.shape[2], s * s * c
    x = x.reshape(b, h * w, c)
    return jnp.pad(x, ((0, 0), (0, rows_for(h * w) - h * w), (0, 0)))


def geometry(h: int, w: int, c: int, k: int, s: int, blocked: bool, scale: float,
             precision, exact: bool = False) -> Geometry:
    """The Geometry of a SAME conv (k, s) on an [h, w, c] image, read as s x s blocks
    (``blocked``, from ``image_rows``) or as it is (from a previous layer's rows); ``exact``:
    its output holds the oh x ow rows only (no conv reads it)."""
    from gcgjax.graph import same_padding
    oh, ph0, _ = same_padding(h, k, s)
    ow, pw0, _ = same_padding(w, k, s)
    if blocked:
        q = k // s
        gh, gw = oh - 1 + q, ow - 1 + q
        taps = tuple((i, j) for i in range(q) for j in range(q))
        stride, p0, q0 = 1, 0, 0
    else:
        gh, gw = h, w
        taps = tuple((i, j) for i in range(k) for j in range(k))
        stride, p0, q0 = s, ph0, pw0
    return Geometry(gh, gw, rows_for(gh * gw), taps, stride, p0, q0, oh, ow,
                    rows_for(oh * ow), c, scale, precision, exact)


def supported(channels_in: int, channels: tuple[int, ...], kernels, strides) -> bool:
    """Triton's products want power-of-two widths >= 16: the first layer's s*s*C (blocked) and
    every layer's input and output channels."""
    pow2 = lambda n: n >= 16 and n & (n - 1) == 0
    k0, s0 = kernels[0], strides[0]
    first = s0 * s0 * channels_in if (k0 % s0 == 0 and s0 > 1) else channels_in
    return pow2(first) and all(pow2(c) for c in channels)
