"""Where a run's wall time goes outside its compiled chunks, from its ``progress.csv``.

Each row has ``wall_s`` (seconds since the run started) and ``steps_per_s`` (the row's env steps
over the seconds its calls took, launch to logs on the host). So a row's call time is
steps / steps_per_s, and the rest of the time between two rows (logging, checkpoints, the host
loop) is the gap: what a run loses to its Python outer loop.

    python -m experiments.run_gaps RUN_DIR/seed_0/progress.csv [...]

Prints, per file: rows, env steps, wall seconds, seconds in calls, the gaps' sum and median, the
largest gaps (a checkpoint's save shows in the gap of the row after it: a row's wall_s is read
before it saves), and the end-to-end rate (env steps per second per seed over the wall time)
against the calls' rate. A reading of a log, not a benchmark.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from gcgjax.logs import read_progress


def gaps(rows: list[dict]) -> dict:
    """rows: a progress.csv's rows (strings). Returns the figures named in the module doc."""
    step = np.array([int(r["step"]) for r in rows], np.int64)
    wall = np.array([float(r["wall_s"]) for r in rows])
    sps = np.array([float(r["steps_per_s"]) for r in rows])
    # The first row starts where the run (or its resume) did: one row's steps before it.
    start = step[0] - (step[1] - step[0] if len(step) > 1 else step[0])
    call = np.diff(step, prepend=start) / sps
    gap = np.diff(wall, prepend=0.0) - call
    total = int(step[-1] - start)
    return dict(rows=len(rows), steps=total, wall_s=float(wall[-1]), call_s=float(call.sum()),
                gap_s=float(gap.sum()), gap_median_ms=float(np.median(gap) * 1e3),
                largest=[(int(step[i]), float(gap[i])) for i in np.argsort(gap)[::-1][:3]],
                end_to_end=total / float(wall[-1]), in_calls=total / float(call.sum()))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("progress", nargs="+", type=Path, help="progress.csv files")
    for path in p.parse_args(argv).progress:
        rows = read_progress(path)
        if not rows:
            print(f"{path}: no rows yet")
            continue
        g = gaps(rows)
        big = ", ".join(f"step {s:,}: {v:.2f} s" for s, v in g["largest"])
        print(f"{path}: {g['rows']} rows, {g['steps']:,} env steps in {g['wall_s']:.1f} s; calls "
              f"{g['call_s']:.1f} s, gaps {g['gap_s']:.1f} s ({g['gap_s'] / g['wall_s']:.1%}; "
              f"median {g['gap_median_ms']:.1f} ms a row; largest {big}); "
              f"{g['end_to_end']:.1f} env-steps/s per seed end to end, {g['in_calls']:.1f} in calls")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
