"""The generalized computation graph for navigation (the paper's Fig. 3), in Flax linen.

    graph = Graph(cfg)
    params = graph.init(key)
    out = graph.apply(params, obs, actions)   # uint8[B, h, w, F], f32[B, K, H, A] -> f32[B, K, H]
    z = graph.encode(params, obs)             # f32[B, 2 * lstm_units], once per observation
    out = graph.predict(params, z, actions)   # the K sequences share z

``out[b, k, h]`` is, for ``output="collision"``, the raw output for "collision at or before step
h": a logit under cross-entropy, the regressed value itself under the reference's MSE (see
``gcgjax.targets.collision_prob``). With ``increasing`` it is non-decreasing in h:
``increasing_form="relu_sum"`` (default, the reference code) out_h = l_0 + sum_{1<=i<=h} relu(l_i);
"hazard": the logit of 1 - prod_{i<=h} (1 - sigmoid(l_i)). For ``output="value"`` it is the h-step
Q estimate Q_h = sum_{i<=h} gamma^i r_i + gamma^(h+1) V_h from the reward head r and the value
head V. J and the losses are built on it in ``gcgjax.targets``; ``docs/design.md`` says which form
is whose.

Speed choices (measure with experiments/bench_graph.py): the encoder runs on B observations only;
the output heads (and with ``lstm_inputs="precompute"`` the action branch and the input
projection W x) run on all K*H steps at once as big GEMMs, so the unrolled (static Python loop)
recurrence holds only h @ U and the fused gates ("per_step" computes the inputs inside the loop:
more kernels, but no [H, B, K, 4u] intermediate — maybe better for big K: measure); the
recurrence has a hand-written backward (``mi_lstm_unroll``: per step one fused op + one GEMM;
the weight gradients as one GEMM/reduction over all steps); convolutions are patch extraction +
one einsum (a batched GEMM under a seed vmap, where a ``lax.conv`` would become a slow grouped
convolution: 5.7x slower vmapped updates on CPU). With the action table (``planner_inputs``), the
planner's rollout reads W x of its scalar actions from an exact piecewise-affine table
(``gcgjax.action_table``) instead of running the action branch and W over all K*H actions.
"""
from __future__ import annotations

import dataclasses
import math
from functools import partial
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from gcgjax import action_table, conv_kernel, fused, lanes
from gcgjax.config import Config, ModelConfig

_PRECISION = {"default": jax.lax.Precision.DEFAULT, "high": jax.lax.Precision.HIGH,
              "highest": jax.lax.Precision.HIGHEST}

xavier = nn.initializers.xavier_uniform()


def kernel_on(choice: str) -> bool:
    """A ``model.lstm_kernel`` choice resolved: "auto" = the Pallas kernel on a GPU, else array
    ops (``model.planner_kernel``'s "auto" depends on a program's lanes: ``compile_options``)."""
    if choice == "auto":
        return fused.on_gpu()
    return choice == "pallas"


def precision_of(model: ModelConfig) -> jax.lax.Precision:
    """The pinned matmul precision of a model config."""
    return _PRECISION[model.matmul_precision]


def same_padding(n: int, k: int, s: int) -> tuple[int, int, int]:
    """TF/XLA "SAME" padding of one spatial dim: (out, pad_lo, pad_hi)."""
    out = -(-n // s)
    total = max((out - 1) * s + k - n, 0)
    return out, total // 2, total - total // 2


def space_to_depth(x: jax.Array, k: int, s: int) -> jax.Array:
    """x [B, h, w, C] padded as a SAME conv (k, stride s, s dividing k) needs and cut into s x s
    blocks -> [B, hb, wb, s, s, C], hb = oh - 1 + k/s blocks (wb alike)."""
    b, h, w, c = x.shape
    oh, ph0, _ = same_padding(h, k, s)
    ow, pw0, _ = same_padding(w, k, s)
    hb, wb = oh - 1 + k // s, ow - 1 + k // s
    x = jnp.pad(x, ((0, 0), (ph0, hb * s - h - ph0), (pw0, wb * s - w - pw0), (0, 0)))
    return x.reshape(b, hb, s, wb, s, c).transpose(0, 1, 3, 2, 4, 5)


def conv_patches_einsum(x: jax.Array, kernel: jax.Array, stride: int,
                        precision: jax.lax.Precision) -> jax.Array:
    """SAME convolution as patch extraction + one GEMM.

    x: f32[B, h, w, C]; kernel: f32[k, k, C, O] -> f32[B, oh, ow, O]. When k is a multiple of the
    stride s, the padded image is cut into s×s blocks (space-to-depth) and only (k/s)^2 shifted
    slices are needed; otherwise k^2 strided slices. In the first case x may also be bf16: its
    patches stay bf16 in memory, converted to f32 inside the GEMM (the result is f32).
    """
    k, _, c, o = kernel.shape
    b, h, w, _ = x.shape
    oh, ph0, ph1 = same_padding(h, k, stride)
    ow, pw0, pw1 = same_padding(w, k, stride)
    if k % stride == 0:
        q = k // stride
        x = space_to_depth(x, k, stride)  # b, hb, wb, s, s, c
        cols = [x[:, i:i + oh, j:j + ow] for i in range(q) for j in range(q)]
        # Patches [b, oh, ow, i, u, j, v, c]: the kernel's own order (row = i s + u, column =
        # j s + v), so the kernel enters the GEMM as a reshape, and no operand needs a transpose
        # kernel of its own to agree with the other's contraction order.
        p = jnp.stack(cols, axis=3).reshape(b, oh, ow, q, q, stride, stride, c)
        p = p.transpose(0, 1, 2, 3, 5, 4, 6, 7)
        kr = kernel.reshape(q, stride, q, stride, c, o)
        return jax.lax.dot_general(p, kr, (((3, 4, 5, 6, 7), (0, 1, 2, 3, 4)), ((), ())),
                                   precision=precision, preferred_element_type=jnp.float32)
    x = jnp.pad(x, ((0, 0), (ph0, ph1), (pw0, pw1), (0, 0)))
    cols = [x[:, i:i + stride * (oh - 1) + 1:stride, j:j + stride * (ow - 1) + 1:stride]
            for i in range(k) for j in range(k)]
    p = jnp.stack(cols, axis=3).reshape(b, oh, ow, k, k, c)
    return jnp.einsum("bhwijc,ijco->bhwo", p, kernel, precision=precision)


class Conv(nn.Module):
    """SAME conv + bias, Xavier init, computed per ``impl`` ("einsum" or "lax"; "pallas" is the
    encoder's, ``GCGNet._encode_rows``, which calls this with ``geo``)."""

    features: int
    kernel_size: int
    stride: int
    impl: str
    precision: jax.lax.Precision

    @nn.compact
    def __call__(self, x: jax.Array, scale: float | None = None,
                 geo: conv_kernel.Geometry | None = None) -> jax.Array:
        """x: [B, h, w, C] (f32; bf16 patches with the einsum impl) -> f32[B, oh, ow, O] =
        conv(x) * scale + bias (scale None: 1). With ``geo``, x is the Pallas kernel's rows
        [B, rows_in, C'] and the result relu(conv(x) * geo.scale + bias) as rows
        (``gcgjax.conv_kernel``)."""
        k = self.kernel_size
        c = x.shape[-1] if geo is None else geo.channels
        kernel = self.param("kernel", xavier, (k, k, c, self.features))
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        if geo is not None:
            return conv_kernel.conv_rows(x, kernel, bias, geo)
        if self.impl != "lax":  # "pallas" where its kernel does not apply: the einsum path
            y = conv_patches_einsum(x, kernel, self.stride, self.precision)
        else:
            y = jax.lax.conv_general_dilated(x, kernel, (self.stride, self.stride), "SAME",
                                             dimension_numbers=("NHWC", "HWIO", "NHWC"),
                                             precision=self.precision)
        return (y if scale is None else y * scale) + bias


FORGET_BIAS = 1.0
"""Added to the forget gate's (squashed) pre-activation: the cell starts out remembering."""


def _mi_step(c, h, wx, u, alpha, beta1, beta2, bias, precision, squash):
    """One MI-LSTM step; also returns the gate inputs s and U h (residuals of the backward).

    pre = alpha*(W x)*(U h) + beta1*(U h) + beta2*(W x) + bias; s = tanh(pre) if ``squash`` else
    pre; gates (i, f, g, o) = (sigmoid(s_i), sigmoid(s_f + FORGET_BIAS), tanh(s_g), sigmoid(s_o)).
    """
    # Products in U's dtype with f32 results, gate arithmetic in f32: the same ops in f32 (training),
    # and bf16 operands with f32 accumulation and state for bf16 planning (model.planner_dtype).
    uh = jnp.einsum("...u,ug->...g", h.astype(u.dtype), u, precision=precision,
                    preferred_element_type=jnp.float32)
    wx = wx.astype(jnp.float32)
    pre = (alpha * wx + beta1) * uh + (beta2 * wx + bias)
    s = jnp.tanh(pre) if squash else pre
    i, f, g, o = jnp.split(s, 4, axis=-1)
    c = jax.nn.sigmoid(f + FORGET_BIAS) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
    h = jax.nn.sigmoid(o) * jnp.tanh(c)
    return c, h, s, uh


def mi_lstm_unroll_reference(c0, h0, wx, u, alpha, beta1, beta2, bias, precision, squash):
    """Plain unrolled MI-LSTM (autodiff through the loop). wx: f32[T, ..., 4u] -> hs f32[T, ..., u].

    ``bias`` excludes the forget bias (``FORGET_BIAS``, added after the squash). The reference for
    ``mi_lstm_unroll``."""
    c, h, hs = c0, h0, []
    for t in range(wx.shape[0]):
        c, h, _, _ = _mi_step(c, h, wx[t], u, alpha, beta1, beta2, bias, precision, squash)
        hs.append(h)
    return jnp.stack(hs)


@partial(jax.custom_vjp, nondiff_argnums=(8, 9, 10))
def mi_lstm_unroll(c0, h0, wx, u, alpha, beta1, beta2, bias, precision, squash, kernel=False):
    """Same as ``mi_lstm_unroll_reference``, with a hand-written backward pass.

    The backward runs only what is sequential inside the loop: per step a few products (one
    fused op, no transcendentals: the gates' derivatives come from one fusion over all steps
    before it, ``_bwd_coefficients``) and one GEMM by U^T. The gradients of U, alpha, beta1,
    beta2, bias and W x are then one GEMM / one fused reduction over all steps, instead of a few
    small kernels per step (autodiff of the unrolled loop). Fewer, shorter kernels on the chain. ``kernel``: run the two
    sequential loops (forward, and the backward's) as one fused Pallas kernel each
    (``gcgjax.fused.lstm_forward/lstm_backward``): one launch instead of ~2 per step.
    """
    return mi_lstm_unroll_reference(c0, h0, wx, u, alpha, beta1, beta2, bias, precision, squash)


def _rows(x, lead):
    """[lead..., *batch, d] -> [lead..., N, d] (the kernels take one batch axis)."""
    return x.reshape(x.shape[:lead] + (-1, x.shape[-1]))


def _h_before(h0, hs):
    """The hidden state each step starts from: h0, then hs[:-1] ([T, ..., u])."""
    return jnp.concatenate([h0[None], hs[:-1]], axis=0)


def _unroll_fwd(c0, h0, wx, u, alpha, beta1, beta2, bias, precision, squash, kernel):
    if kernel:
        hs, cs = fused.lstm_forward(
            _rows(c0, 0), _rows(h0, 0), _rows(wx, 1), u, alpha, beta1, beta2, bias,
            squash=squash, forget_bias=FORGET_BIAS, tf32=precision != jax.lax.Precision.HIGHEST)
        back = lambda x: x.reshape(x.shape[:1] + c0.shape[:-1] + x.shape[-1:])
        hs, cs = back(hs), back(cs)
        # U h and the gate inputs again, for all steps at once: one GEMM and one fusion here cost
        # less than the kernel storing them step by step.
        uhs = jnp.einsum("t...u,ug->t...g", _h_before(h0, hs), u, precision=precision)
        pre = (alpha * wx + beta1) * uhs + (beta2 * wx + bias)
        ss = jnp.tanh(pre) if squash else pre
        return hs, (h0, hs, cs, ss, uhs, wx, u, alpha, beta1, beta2)
    c, h, hs, cs, ss, uhs = c0, h0, [], [c0], [], []
    for t in range(wx.shape[0]):
        c, h, s, uh = _mi_step(c, h, wx[t], u, alpha, beta1, beta2, bias, precision, squash)
        hs.append(h), cs.append(c), ss.append(s), uhs.append(uh)
    hs = jnp.stack(hs)
    res = (h0, hs, jnp.stack(cs), jnp.stack(ss), jnp.stack(uhs), wx, u, alpha, beta1, beta2)
    return hs, res


def _unroll_bwd(precision, squash, kernel, res, dhs):
    h0, hs, cs, ss, uhs, wx, u, alpha, beta1, beta2 = res
    # What does not depend on the recurrence, for all steps at once: the gates' derivatives as
    # factors, so that a step of the backward is a few products and one GEMM.
    a, k, f = _bwd_coefficients(ss, cs, squash)
    mul = alpha * wx + beta1                      # d pre / d (U h)
    km = k * mul
    if kernel:
        dc, dh, dc_next, dh_next = fused.lstm_backward(
            _rows(dhs, 1), _rows(a, 1), _rows(km, 1), _rows(f, 1), u,
            tf32=precision != jax.lax.Precision.HIGHEST)
        dc, dh = dc.reshape(dhs.shape), dh.reshape(dhs.shape)
        dc_next, dh_next = dc_next.reshape(h0.shape), dh_next.reshape(h0.shape)
    else:
        dh_next = jnp.zeros_like(h0)
        dc_next = jnp.zeros_like(h0)
        dc_at, dh_at = [None] * wx.shape[0], [None] * wx.shape[0]
        for t in reversed(range(wx.shape[0])):
            dh = dhs[t] + dh_next
            dc = dc_next + dh * a[t]
            dc_at[t], dh_at[t] = dc, dh
            dch = jnp.concatenate([dc, dc, dc, dh], axis=-1)
            dh_next = jnp.einsum("...g,ug->...u", dch * km[t], u, precision=precision)
            dc_next = dc * f[t]
        dc, dh = jnp.stack(dc_at), jnp.stack(dh_at)
    dpre = jnp.concatenate([dc, dc, dc, dh], axis=-1) * k    # d loss / d pre, all steps
    return _unroll_grads(h0, hs, uhs, wx, alpha, beta2, mul, dpre, dc_next, dh_next, precision)


def _bwd_coefficients(ss, cs, squash):
    """The recurrence-free factors of the backward, all steps at once.

    ss: f32[T, ..., 4u] the gate inputs, cs: f32[T + 1, ..., u] (c0 first) -> (a, k, f): a f32[T,
    ..., u] = d c_t / d h_t through the output gate; k f32[T, ..., 4u] with d loss / d pre =
    (dc, dc, dc, dh) * k for the gates (i, f, g, o); f f32[T, ..., u] the forget gates
    (d c_{t-1} gets dc_t * f_t). dc, dh: d loss / d c_t, d h_t along all paths."""
    i, f, g, o = jnp.split(ss, 4, axis=-1)
    i, f = jax.nn.sigmoid(i), jax.nn.sigmoid(f + FORGET_BIAS)
    g, o = jnp.tanh(g), jax.nn.sigmoid(o)
    tc = jnp.tanh(cs[1:])
    k = jnp.concatenate([g * i * (1.0 - i), cs[:-1] * f * (1.0 - f), i * (1.0 - g * g),
                         tc * o * (1.0 - o)], axis=-1)
    if squash:  # d tanh(pre) / d pre, from the stored s = tanh(pre)
        k = k * (1.0 - ss * ss)
    return o * (1.0 - tc * tc), k, f


def _unroll_grads(h0, hs, uhs, wx, alpha, beta2, mul, dpre, dc_next, dh_next, precision):
    """The backward's products over all steps, from dpre f32[T, ..., 4u] (d loss / d pre)."""
    duh = dpre * mul
    du = jnp.einsum("t...u,t...g->ug", _h_before(h0, hs), duh, precision=precision)
    dwx = dpre * (alpha * uhs + beta2)
    # The four vectors' sums as one reduction of one stacked product: as four sums XLA made
    # five kernels of them an update (rows, then steps, in two passes).
    factors = jnp.stack([wx * uhs, uhs, wx, jnp.ones_like(wx)])
    dalpha, dbeta1, dbeta2, dbias = jnp.sum(dpre * factors, axis=tuple(range(1, dpre.ndim)))
    return dc_next, dh_next, dwx, du, dalpha, dbeta1, dbeta2, dbias


mi_lstm_unroll.defvjp(_unroll_fwd, _unroll_bwd)


class MILSTM(nn.Module):
    """Multiplicative-integration LSTM cell (Wu et al. 2016).

    pre = alpha*(W x)*(U h) + beta1*(U h) + beta2*(W x) + b; with ``squash`` the gates read
    tanh(pre) (the reference code's cell), else pre; gates (i, f, g, o); forget bias 1 added after
    the squash. ``project`` computes W x (for one step or for all steps at once), ``step`` the rest.
    """

    units: int
    in_features: int
    precision: jax.lax.Precision
    squash: bool
    kernel: bool = False  # the unroll's loops as fused Pallas kernels (mi_lstm_unroll)

    def setup(self) -> None:
        u4 = 4 * self.units
        self.W = self.param("W", xavier, (self.in_features, u4))
        self.U = self.param("U", xavier, (self.units, u4))
        self.alpha = self.param("alpha", lambda k, s: 1.0 + 0.1 * jax.random.normal(k, s), (u4,))
        self.beta1 = self.param("beta1", lambda k, s: 0.5 + 0.1 * jax.random.normal(k, s), (u4,))
        self.beta2 = self.param("beta2", lambda k, s: 0.5 + 0.1 * jax.random.normal(k, s), (u4,))
        self.bias = self.param("bias", nn.initializers.zeros, (u4,))

    def project(self, x: jax.Array) -> jax.Array:
        """x: f32[..., D] -> W x: f32[..., 4u]."""
        return jnp.einsum("...d,dg->...g", x, self.W, precision=self.precision)

    def step(self, c: jax.Array, h: jax.Array, wx: jax.Array) -> tuple[jax.Array, jax.Array]:
        """One step from (c, h) f32[..., u] and W x f32[..., 4u] -> new (c, h)."""
        c, h, _, _ = _mi_step(c, h, wx, self.U, self.alpha, self.beta1, self.beta2, self.bias,
                              self.precision, self.squash)
        return c, h

    def __call__(self, c, h, wx):
        return self.step(c, h, wx)

    def unroll(self, c: jax.Array, h: jax.Array, wx: jax.Array) -> jax.Array:
        """All steps from precomputed W x f32[T, ..., 4u] -> hs f32[T, ..., u] (custom backward)."""
        return mi_lstm_unroll(c, h, wx, self.U, self.alpha, self.beta1, self.beta2, self.bias,
                              self.precision, self.squash, self.kernel)


class MLP(nn.Module):
    """Dense layers, ReLU after each (``final_relu``) or after all but the last."""

    widths: Sequence[int]
    precision: jax.lax.Precision
    final_relu: bool = True

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i, n in enumerate(self.widths):
            x = nn.Dense(n, kernel_init=xavier, precision=self.precision)(x)
            if self.final_relu or i < len(self.widths) - 1:
                x = nn.relu(x)
        return x


class GCGNet(nn.Module):
    """Encoder, action branch, MI-LSTM, per-step heads (the paper's Fig. 3)."""

    cfg: Config

    def setup(self) -> None:
        m = self.cfg.model
        prec = precision_of(m)
        self.convs = [Conv(ch, k, s, m.conv_impl, prec)
                      for ch, k, s in zip(m.conv_channels, m.conv_kernels, m.conv_strides)]
        self.obs_fc = MLP(tuple(m.obs_fc) + (2 * m.lstm_units,), prec)
        self.action_fc = MLP(tuple(m.action_fc), prec)
        self.lstm = MILSTM(m.lstm_units, m.action_fc[-1], prec, squash=m.lstm_squash == "tanh",
                           kernel=kernel_on(m.lstm_kernel) and fused.lstm_supported(m.lstm_units))
        self.head = MLP(tuple(m.head_fc) + (1,), prec, final_relu=False)
        if self.cfg.output == "value":
            self.value_head = MLP(tuple(m.head_fc) + (1,), prec, final_relu=False)

    def encode(self, obs: jax.Array) -> jax.Array:
        """obs: uint8[B, h, w, F] -> z f32[B, 2u] (the LSTM's initial (c, h))."""
        convs, first = self.convs, self.convs[0]
        m = self.cfg.model
        if (m.conv_impl == "pallas" and obs.dtype == jnp.uint8
                and conv_kernel.supported(obs.shape[-1], m.conv_channels, m.conv_kernels,
                                          m.conv_strides)):
            return self.obs_fc(self._encode_rows(obs))
        if (obs.dtype == jnp.uint8 and first.impl != "lax"
                and first.kernel_size % first.stride == 0):
            # The first conv's patches in bf16, 2 bytes each, not 4: obs - 127.5 is a
            # half-integer below 128 in size, exact in bf16 (and 0 pads as before), and the
            # 1/255 scales the GEMM's output. The same sum up to f32 rounding; one stack serves
            # the forward and the backward.
            x = nn.relu(first(obs.astype(jnp.bfloat16) - jnp.bfloat16(127.5), scale=1 / 255.0))
            convs = convs[1:]
        else:
            x = (obs.astype(jnp.float32) - 127.5) / 255.0
        for conv in convs:
            x = nn.relu(conv(x))
        return self.obs_fc(x.reshape(x.shape[0], -1))

    def _encode_rows(self, obs: jax.Array) -> jax.Array:
        """The convs as Pallas kernels (``gcgjax.conv_kernel``), each reading the one before's
        rows: uint8[B, h, w, F] -> f32[B, oh * ow * O] in the einsum path's order (the last
        conv writes its oh x ow rows only, so this is a reshape, not a slice)."""
        first, prec = self.convs[0], precision_of(self.cfg.model)
        b, h, w, f = obs.shape
        k, s = first.kernel_size, first.stride
        # obs - 127.5 is a half-integer below 128: exact in bf16 (half the bytes the backward's
        # gathers read) and in TF32; the 1/255 scales the products' sum.
        rows = conv_kernel.image_rows(obs.astype(jnp.bfloat16) - jnp.bfloat16(127.5), k, s)
        geo = conv_kernel.geometry(h, w, f, k, s, k % s == 0 and s > 1, 1 / 255.0, prec,
                                   exact=len(self.convs) == 1)
        y = first(rows, geo=geo)
        for i, conv in enumerate(self.convs[1:], 2):
            geo = conv_kernel.geometry(geo.oh, geo.ow, y.shape[-1], conv.kernel_size,
                                       conv.stride, False, 1.0, prec,
                                       exact=i == len(self.convs))
            y = conv(y, geo=geo)
        return y.reshape(b, -1)

    def predict(self, z: jax.Array, actions: jax.Array) -> jax.Array:
        """z: f32[B, 2u]; actions: f32[B, K, H, A] -> out f32[B, K, H]."""
        return combine(self.cfg, *self.heads(z, actions))

    def heads(self, z: jax.Array, actions: jax.Array, table: action_table.Table | None = None,
              dtype: jnp.dtype = jnp.float32) -> tuple[jax.Array, jax.Array | None]:
        """The raw per-step heads (y, v) [B, K, H] in ``dtype`` (v: value models only, else None).

        z: [B, 2u], the LSTM's initial state; actions: f32[B, K, H, A]. table: the planner's
        ``action_table`` of this network's action branch and W, or None (the branch and W run
        here). dtype: of the big K x H intermediates (the action branch, W x without the table,
        the hidden states): bf16 for the direct path's bf16 planning."""
        b, k, horizon, _ = actions.shape
        u = self.cfg.model.lstm_units
        c0 = jnp.broadcast_to(z[:, None, :u], (b, k, u))
        h0 = jnp.broadcast_to(z[:, None, u:], (b, k, u))
        acts = jnp.moveaxis(actions, 2, 0)                   # [H, B, K, A] time-major
        if table is None:
            acts = acts.astype(dtype)

        def outputs(hs):  # the heads of hidden states [..., u] (in dtype) -> (y, v) [...]
            hs = hs.astype(dtype)                            # bf16 planning: the heads in bf16
            v = self.value_head(hs)[..., 0] if self.cfg.output == "value" else None
            return self.head(hs)[..., 0], v

        if table is None and self.cfg.model.lstm_inputs == "precompute":  # one GEMM each
            wx = self.lstm.project(self.action_fc(acts))     # [H, B, K, 4u]
            hs = self.lstm.unroll(c0, h0, wx)                # [H, B, K, u]
        else:
            # W x step by step: from the table (each lookup then fuses into its step's gate
            # arithmetic, so W x never goes to memory whole and stays f32 at no memory cost, also
            # in bf16 planning: looked up at the f32 actions), or the branch and W per step.
            wx_at = ((lambda a: action_table.apply(table, a)) if table is not None
                     else (lambda a: self.lstm.project(self.action_fc(a))))
            # The heads run on each step's h as it comes: stacking the hidden states first
            # writes the whole [H, B, K, u] once more (a transpose into the heads' GEMM, 2 x 1.4
            # ms of a 27 ms step at 64 seeds on an H200), where the heads' outputs are [B, K].
            c, h, steps = c0, h0, []
            for t in range(horizon):                         # static unroll: H small and fixed
                c, h = self.lstm(c, h, wx_at(acts[t]))
                steps.append(outputs(h))
            ys, vs = zip(*steps)
            return jnp.stack(ys, -1), (None if vs[0] is None else jnp.stack(vs, -1))  # [B, K, H]
        y, v = outputs(hs)                                   # [H, B, K]
        last = lambda x: None if x is None else jnp.moveaxis(x, 0, -1)
        return last(y), last(v)                              # [B, K, H]

    def __call__(self, obs: jax.Array, actions: jax.Array) -> jax.Array:
        return self.predict(self.encode(obs), actions)


def combine(cfg: Config, y: jax.Array, v: jax.Array | None) -> jax.Array:
    """The graph's outputs f32[..., H] from its raw per-step heads: y (collision output / reward
    head) and v (value head, value models only), both f32[..., H] (also the fused kernel's)."""
    if cfg.output == "value":
        disc = cfg.gamma ** jnp.arange(y.shape[-1], dtype=jnp.float32)
        return jnp.cumsum(disc * y, axis=-1) + cfg.gamma * disc * v
    # D5 (``lanes.where``: a Python choice for a Config, a select in a packed lane)
    inc = lanes.where(lanes.is_(cfg, "increasing_form", "relu_sum"), increasing_sum(y),
                      increasing_logits(y))
    return lanes.where(lanes.is_(cfg, "increasing", True), inc, y)


def increasing_sum(step_outputs: jax.Array) -> jax.Array:
    """out_h = l_0 + sum_{1<=i<=h} relu(l_i) along the last axis: non-decreasing in h (the
    reference code's D5, applied to the raw outputs whatever the loss)."""
    inc = jnp.concatenate([step_outputs[..., :1], jax.nn.relu(step_outputs[..., 1:])], axis=-1)
    return jnp.cumsum(inc, axis=-1)


def increasing_logits(step_logits: jax.Array) -> jax.Array:
    """Logits of the cumulative hazard 1 - prod_{i<=h} (1 - sigmoid(l_i)) along the last axis.

    Computed in log space: S_h = sum_{i<=h} log(1 - p_i) = sum log_sigmoid(-l_i) (<= 0,
    non-increasing), logit = log(1 - e^S) - S = log(-expm1(S)) - S, non-decreasing in h. S is kept
    <= -1e-30 so the logit stays finite (about -69) when every p_i underflows.
    """
    s = jnp.cumsum(jax.nn.log_sigmoid(-step_logits), axis=-1)
    s = jnp.minimum(s, -1e-30)
    return jnp.log(-jnp.expm1(s)) - s


@dataclasses.dataclass(frozen=True)
class Graph:
    """The graph of one config: a hashable, static object (close over it or mark it static).

    All methods are pure functions of ``params`` (a Flax variables dict) and work under jit/vmap.
    ``cfg`` may be a ``gcgjax.lanes.Lane`` (a packed sweep): the network is that of its static
    config, and ``combine`` selects the lane's D5 form.
    """

    cfg: Config

    @property
    def net(self) -> GCGNet:
        return GCGNet(lanes.static(self.cfg))

    def init(self, key: jax.Array) -> dict:
        """Parameters from dummy inputs of ``cfg.model`` shapes."""
        m = self.cfg.model
        obs = jnp.zeros((1,) + tuple(m.obs_shape), jnp.uint8)
        actions = jnp.zeros((1, 1, self.cfg.horizon, m.action_dim), jnp.float32)
        return self.net.init(key, obs, actions)

    def encode(self, params: dict, obs: jax.Array) -> jax.Array:
        """obs: uint8[B, h, w, F] -> z: f32[B, 2 * lstm_units]."""
        return self.net.apply(params, obs, method=GCGNet.encode)

    def predict(self, params: dict, z: jax.Array, actions: jax.Array) -> jax.Array:
        """z: f32[B, 2u], actions: f32[B, K, H, A] -> f32[B, K, H] (see module docstring)."""
        return combine(self.cfg, *self.net.apply(params, z, actions, method=GCGNet.heads))

    def uses_kernel(self, num_sequences: int) -> bool:
        """Whether ``rollout`` runs the fused Pallas kernel (``model.planner_kernel`` "pallas";
        "auto" is resolved for a program's lanes by ``compile_options.with_lanes``, which the
        ``Trainer`` applies: left unresolved, it plans with array ops)."""
        return self.cfg.model.planner_kernel == "pallas" and fused.supported(
            lanes.static(self.cfg), num_sequences)

    def uses_table(self, num_actions: int) -> bool:
        """Whether ``rollout`` takes the LSTM inputs from ``gcgjax.action_table``
        (``model.planner_inputs``), for a rollout of ``num_actions`` actions (B x K x H) on one
        set of params. The array ops look them up; the fused kernel does so only for
        ``planner_inputs="table"`` in f32, and otherwise runs the action branch and W itself."""
        m = self.cfg.model
        if m.planner_inputs == "direct" or not action_table.supported(m.action_dim, m.action_fc):
            return False
        return m.planner_inputs == "table" or action_table.pays_off(m.action_fc, num_actions)

    def rollout(self, params: dict, z: jax.Array, actions: jax.Array) -> jax.Array:
        """``predict`` without gradient, for the planner: f32[B, 2u], f32[B, K, H, A] -> f32[B, K, H].

        Runs the fused kernel (gcgjax.fused) where ``uses_kernel``, else ``predict``; either takes
        the LSTM inputs from the action table where ``uses_table`` (the kernel: see there)."""
        m = self.cfg.model
        bf16 = m.planner_dtype == "bfloat16"
        if not self.uses_kernel(actions.shape[1]):
            table = None
            if self.uses_table(math.prod(actions.shape[:3])):  # from f32 params, also for bf16
                q = params["params"]
                table = action_table.build(q["action_fc"], q["lstm"]["W"])
            if not bf16:
                return combine(self.cfg, *self.net.apply(params, z, actions, table,
                                                         method=GCGNet.heads))
            if table is not None:
                # Only U h in bf16 (the rollout's one big product per step; f32 accumulation): W x
                # (the table's, exact), z, the hidden states, the heads and every vector stay f32.
                # Each of those in bf16 costs agreement with f32 (experiments/results/README.md,
                # "bf16 planning on 256 frames"); none but the hidden states (~34 MB a plan) goes
                # to memory K x H wide.
                q = params["params"]
                lstm = dict(q["lstm"], U=q["lstm"]["U"].astype(jnp.bfloat16))
                y, v = self.net.apply({**params, "params": dict(q, lstm=lstm)}, z, actions, table,
                                      method=GCGNet.heads)
                return combine(self.cfg, y, v)
            # The direct path's bf16: every weight, z and the big intermediates (action branch,
            # W x, hidden states) in bf16, for half their memory traffic (fails the agreement bar).
            low = lambda x: x.astype(jnp.bfloat16) if jnp.issubdtype(x.dtype, jnp.floating) else x
            y, v = self.net.apply(jax.tree.map(low, params), low(z), actions, None, jnp.bfloat16,
                                  method=GCGNet.heads)
            f32 = lambda x: None if x is None else x.astype(jnp.float32)
            return combine(self.cfg, f32(y), f32(v))  # D5's cumulative sum in f32
        table = None
        # "table" only, not "auto": on an H100 (7dc2b76) the kernel's lookups, with the two
        # table builds a step, were 41% slower than its own branch and W products at 64 seeds,
        # and at 3 seeds 12% slower than the array ops' table path
        # (experiments/results/perf_h100_7dc2b76).
        n = math.prod(actions.shape[:3])
        if not bf16 and m.planner_inputs == "table" and self.uses_table(n):
            q = params["params"]  # the kernel looks W x up as the array ops' table path does
            table = action_table.build(q["action_fc"], q["lstm"]["W"])
        y, v = fused.rollout_heads(lanes.static(self.cfg), params, z, actions,
                                   squash=m.lstm_squash == "tanh", forget_bias=FORGET_BIAS,
                                   bf16=bf16, table=table)
        return combine(self.cfg, y, v)

    def apply(self, params: dict, obs: jax.Array, actions: jax.Array) -> jax.Array:
        """obs: uint8[B, h, w, F], actions: f32[B, K, H, A] -> f32[B, K, H]; encoder B times."""
        return self.predict(params, self.encode(params, obs), actions)


def num_params(params: dict) -> int:
    return sum(x.size for x in jax.tree.leaves(params))
