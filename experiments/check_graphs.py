"""Does ``train.cuda_graphs`` change what a chunk computes? The same chunk, from the same carry,
compiled with XLA's default kernel order and with the run's compile options
(``gcgjax.compile_options``): every output leaf compared, against a control (the default program
run twice, which shows how far the card itself repeats a result).

    python -m experiments.check_graphs [--seeds 3] [--chunk 50] [--preset full]

Prints, for the control and for the option, the number of leaves that differ and the largest
|difference|, then one JSON line (prefix ``json:``). On a CPU the option is not applied
(``for_run`` gives none), so both rows read 0. A check, not a test.
"""
from __future__ import annotations

import json

import jax
import numpy as np

from gcgjax import compile_options, presets, variants
from gcgjax.loop import Trainer, seed_keys
from experiments.bench_step import parser, sized


def _compiled(tr: Trainer, carry, chunk: int, options: dict):
    """The chunk compiled with ``options``, returning host arrays (no donation: the carry is
    used again)."""
    fn = jax.jit(lambda c: tr.run_lanes(c, chunk)).lower(carry).compile(options or None)
    return lambda c: jax.device_get(fn(c))


def differences(a, b) -> tuple[int, float]:
    """(leaves that differ, largest |a - b| over all leaves) of two pytrees of arrays."""
    n, worst = 0, 0.0
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        x, y = np.asarray(x), np.asarray(y)
        if x.dtype.kind not in "fiub":  # key data and the like: compared as bytes
            x, y = x.view(np.uint8), y.view(np.uint8)
        if not np.array_equal(x, y, equal_nan=True):
            n += 1
            worst = max(worst, float(np.nanmax(np.abs(x.astype(np.float64) - y))))
    return n, worst


def check(cfg, seeds: int, chunk: int) -> dict:
    """Control and option rows for ``cfg`` at ``seeds`` seeds after one chunk of filling."""
    tr = Trainer(cfg, seeds)
    carry = jax.jit(jax.vmap(tr.init))(seed_keys(range(seeds)))
    default = _compiled(tr, carry, chunk, {})
    carry, _ = default(carry)  # fills the replay, then skip learning-starts
    carry = carry._replace(step=carry.step + cfg.train.learning_starts)
    options = compile_options.for_run(cfg, seeds)
    plain, again = default(carry), default(carry)  # the control: one program run twice
    with_options = _compiled(tr, carry, chunk, options)(carry)
    return dict(options=options, control=differences(plain, again),
                option=differences(plain, with_options))


def main(argv=None) -> None:
    p = parser(__doc__)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--chunk", type=int, default=50)
    a = p.parse_args(argv)
    cfg = sized(presets.apply(a.preset, variants.get(a.variant)), a.env, a.chunk)
    r = check(cfg, a.seeds, a.chunk)
    print(f"device: {jax.devices()[0].device_kind}, options {r['options'] or 'none'}")
    for name in ("control", "option"):
        n, worst = r[name]
        print(f"{name:>8}: {n} leaves differ, largest |diff| {worst:.3g}", flush=True)
    print("json: " + json.dumps(dict(r, device=jax.devices()[0].device_kind, seeds=a.seeds,
                                     chunk=a.chunk, variant=a.variant)), flush=True)


if __name__ == "__main__":
    main()
