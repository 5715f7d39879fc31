"""Figures from run directories: learning curves (mean ± std over seeds) and the grid heatmap.

    python -m experiments.plot curves runs/a runs/b --out curves.png [--csv curves.csv]
    python -m experiments.plot grid runs/grid --out grid.png

Curves: evaluation distance before a crash (metres actually driven; ``--metric eval_steps`` for
steps survived) against hours of driving, a moving average over chunks, mean ± std over seeds.
Grid: hours of driving until the curve first reaches each threshold, and the final value, per cell.
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from gcgjax.logs import read_progress


def seed_curves(run: Path, metric: str, window: int):
    """(hours f64[T], values f64[S, T]) over the seeds of one run; chunks without an eval episode
    carry the last value forward, then a trailing moving average of ``window`` chunks."""
    curves, hours = [], None
    for d in sorted(run.glob("seed_*")):
        rows = read_progress(d / "progress.csv")
        if not rows:
            continue
        h = np.array([float(r["hours"]) for r in rows])
        v = np.array([float(r[metric]) if r[metric] else np.nan for r in rows])
        for i in range(1, len(v)):  # carry forward
            if np.isnan(v[i]):
                v[i] = v[i - 1]
        v = np.nan_to_num(v, nan=0.0)
        k = np.ones(window) / window
        v = np.convolve(np.concatenate([np.full(window - 1, v[0]), v]), k, mode="valid")
        n = len(v) if hours is None else min(len(v), len(hours))
        hours = h[:n]
        curves = [c[:n] for c in curves] + [v[:n]]
    if not curves:
        raise SystemExit(f"error: no progress.csv under {run}")
    return hours, np.stack(curves)


def curves(args) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    table = []
    for run in map(Path, args.runs):
        h, v = seed_curves(run, args.metric, args.window)
        m, s = v.mean(0), v.std(0)
        ax.plot(h, m, label=f"{run.name} ({v.shape[0]} seeds)")
        ax.fill_between(h, m - s, m + s, alpha=0.25)
        table += [dict(run=run.name, hours=f"{hh:.5f}", mean=f"{mm:.3f}", std=f"{ss:.3f}")
                  for hh, mm, ss in zip(h, m, s)]
    unit = "metres driven" if args.metric.endswith("_m") else "steps survived"
    ax.set(xlabel="hours of driving (steps × 0.25 s)", ylabel=f"{args.metric} ({unit})",
           title=args.title or "evaluation distance before a crash, mean ± std over seeds")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.out, dpi=130)
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.DictWriter(f, ["run", "hours", "mean", "std"])
            w.writeheader()
            w.writerows(table)
    print(f"wrote {args.out}" + (f" and {args.csv}" if args.csv else ""))


def grid(args) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, cols = "ABCDEFG", "0123"
    thresholds = args.thresholds
    data = np.full((len(thresholds) + 1, len(rows), len(cols)), np.nan)
    for i, r in enumerate(rows):
        for j, c in enumerate(cols):
            run = Path(args.sweep) / (r + c)
            if not run.is_dir():
                continue
            h, v = seed_curves(run, args.metric, args.window)
            m = v.mean(0)
            for k, t in enumerate(thresholds):
                hit = np.nonzero(m >= t)[0]
                data[k, i, j] = h[hit[0]] if len(hit) else np.nan
            data[-1, i, j] = m[-1]
    titles = [f"hours to reach {t:g}" for t in thresholds] + ["final"]
    fig, axes = plt.subplots(1, len(titles), figsize=(3 * len(titles), 3.6))
    for ax, d, title in zip(np.atleast_1d(axes), data, titles):
        im = ax.imshow(d, cmap="viridis")
        ax.set(title=title, xticks=range(4), xticklabels=["unif+clip", "unif+ext", "prio+clip",
                                                          "prio+ext"], yticks=range(7),
               yticklabels=list(rows))
        ax.tick_params(axis="x", rotation=60)
        fig.colorbar(im, ax=ax, shrink=0.7)
    fig.tight_layout()
    fig.savefig(args.out, dpi=130)
    print(f"wrote {args.out}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.plot", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("curves")
    c.add_argument("runs", nargs="+")
    c.add_argument("--title", default=None)
    g = sub.add_parser("grid")
    g.add_argument("sweep")
    g.add_argument("--thresholds", type=float, nargs="*", default=[250, 500, 750, 875])
    for s in (c, g):
        s.add_argument("--out", required=True)
        s.add_argument("--metric", default="eval_distance_m", choices=["eval_distance_m",
                                                                      "eval_steps"])
        s.add_argument("--window", type=int, default=10, help="moving average, in chunks")
    c.add_argument("--csv", default=None)
    a = p.parse_args(argv)
    (curves if a.cmd == "curves" else grid)(a)
    return 0


if __name__ == "__main__":
    sys.exit(main())
