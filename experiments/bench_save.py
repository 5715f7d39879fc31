"""What a checkpoint costs a run: the seeds' whole carry (params, optimizer, replay, cars) saved as
the driver saves it, at the paper's sizes.

    python -m experiments.bench_save --seeds 3                 # on a GPU: the paper's 3-seed run
    python -m experiments.bench_save --preset tiny --seeds 1   # quick, on CPU

After ``--warmup`` untimed saves of each kind, prints, for each of ``--repeats`` saves: the seconds ``driver.save(..., wait=False)`` holds the
run (the copy to the host; what the run pays since saves are async), the seconds until the files
are complete (written in the background), and a synchronous save's seconds for comparison, then a
JSON line (prefix ``json:``). Writes under ``--dir`` (a temporary folder by default) and removes
it. A benchmark, not a test.
"""
from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import jax

from gcgjax import driver, presets, variants


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--variant", default="collision_nobootstrap")
    p.add_argument("--preset", choices=("full", "tiny"), default="full")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--warmup", type=int, default=1,
                   help="untimed saves of each kind first (the first copy to the host allocates "
                        "its buffers and starts orbax's threads)")
    p.add_argument("--dir", type=Path, default=None, help="where to write (removed after)")
    a = p.parse_args(argv)
    cfg = variants.get(a.variant)
    cfg = presets.tiny(cfg) if a.preset == "tiny" else cfg
    carry = driver.Runner(cfg, list(range(a.seeds))).init()
    jax.block_until_ready(carry)
    size = sum(x.nbytes for x in jax.tree.leaves(carry))
    root = Path(tempfile.mkdtemp(dir=a.dir))
    rows = []
    try:
        mngr = driver.checkpoint_manager(root / "async")
        sync = driver.checkpoint_manager(root / "sync", background=False)
        for i in range(a.warmup):
            driver.save(mngr, i, carry)
            driver.save(sync, i, carry)
        for i in range(a.warmup, a.warmup + a.repeats):  # the two kinds in turn, each warm
            t0 = time.perf_counter()
            driver.save(mngr, i, carry, wait=False)
            held = time.perf_counter() - t0
            mngr.wait_until_finished()
            row = dict(held_s=held, files_s=time.perf_counter() - t0)
            t0 = time.perf_counter()
            driver.save(sync, i, carry)
            rows.append(dict(row, sync_s=time.perf_counter() - t0))
        mngr.close()
        sync.close()
    finally:
        shutil.rmtree(root, ignore_errors=True)
    dev = jax.devices()[0].device_kind
    print(f"{a.variant} ({a.preset}), {a.seeds} seeds, carry {size / 1e9:.2f} GB on {dev}:")
    for i, r in enumerate(rows):
        print(f"  save {i}: holds the run {r['held_s']:.2f} s; files complete after "
              f"{r['files_s']:.2f} s; a synchronous save {r['sync_s']:.2f} s")
    med = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
    print("json:", json.dumps(dict(variant=a.variant, preset=a.preset, seeds=a.seeds,
                                   carry_bytes=size, device=dev, **med)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
