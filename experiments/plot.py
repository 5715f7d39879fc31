"""Figures from run directories: learning curves (mean ± std over seeds) and the grid heatmap.

    python -m experiments.plot curves runs/a runs/b --out curves.png [--csv curves.csv]
    python -m experiments.plot grid runs/grid --out grid.png
    python -m experiments.plot rates runs/a runs/b [--csv rates.csv]

Rates: hours of driving per wall-minute of each run (its first seed's log; the clock starts after
the compile), over the whole run and after its first row, with the last eval distance of the
moving average.

Curves: evaluation distance before a crash (metres actually driven; ``--metric eval_steps`` for
steps survived) against hours of driving, a moving average over chunks, mean ± std over seeds.
Grid: hours of driving until the seed-mean curve first reaches each threshold, and the final value,
per cell. Its thresholds (the paper's 250/500/750/875) are in steps survived (``eval_steps``): the
reference's axis "Distance (m)" is eval return / 2 = steps, and at 0.5 m a step an episode capped at
1000 steps covers at most 500 m, so 750/875 metres could never be reached.
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from gcgjax.logs import read_progress

UNITS = {"eval_steps": "steps survived", "eval_distance_m": "metres driven"}


def seed_logs(run: Path):
    """The progress.csv rows of each seed of ``run`` that has any, in seed-folder order."""
    for d in sorted(run.glob("seed_*")):
        if rows := read_progress(d / "progress.csv"):
            yield rows


def seed_curves(run: Path, metric: str, window: int):
    """(hours f64[T], values f64[S, T]) over the seeds of one run; chunks without an eval episode
    carry the last value forward, then a trailing moving average of ``window`` chunks."""
    curves, hours = [], None
    for rows in seed_logs(run):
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


def curves_figure(runs, metric: str, window: int, out, csv_path=None, title=None, ax=None):
    """Draw mean ± std over seeds of each run. runs: [(label, run dir)]. With ``ax`` draws into
    it (a panel of a bigger figure) and saves nothing. Returns the CSV rows."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(7, 4.2))
    table = []
    for label, run in runs:
        h, v = seed_curves(Path(run), metric, window)
        m, s = v.mean(0), v.std(0)
        ax.plot(h, m, label=f"{label} ({v.shape[0]} seeds)")
        ax.fill_between(h, m - s, m + s, alpha=0.25)
        table += [dict(run=label, hours=f"{hh:.5f}", mean=f"{mm:.3f}", std=f"{ss:.3f}")
                  for hh, mm, ss in zip(h, m, s)]
    ax.set(xlabel="hours of driving (steps × 0.25 s)", ylabel=f"{metric} ({UNITS[metric]})",
           title=title or "evaluation distance before a crash, mean ± std over seeds")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    if own:
        fig.tight_layout()
        fig.savefig(out, dpi=130)
        plt.close(fig)
    if csv_path:
        with open(csv_path, "w", newline="") as f:
            w = csv.DictWriter(f, ["run", "hours", "mean", "std"])
            w.writeheader()
            w.writerows(table)
    return table


def curves(args) -> None:
    curves_figure([(Path(r).name, r) for r in args.runs], args.metric, args.window, args.out,
                  args.csv, args.title)
    print(f"wrote {args.out}" + (f" and {args.csv}" if args.csv else ""))


def run_rates(run: Path, window: int = 10) -> dict:
    """One run's driving rate from its first seed's progress.csv (the seeds of a run share one
    clock): hours and wall seconds (from the end of the compile) at its last row, hours per
    wall-minute over the run and after the first row (steady state), and that seed's last
    moving-average eval distance (metres)."""
    _, curve = seed_curves(run, "eval_distance_m", window)  # fails clearly without a log
    rows = next(seed_logs(run))  # the seed of curve[0]
    h = [float(r["hours"]) for r in rows]
    w = [float(r["wall_s"]) for r in rows]
    steady = 60 * (h[-1] - h[0]) / (w[-1] - w[0]) if len(rows) > 1 and w[-1] > w[0] else float("nan")
    return dict(run=run.name, steps=int(rows[-1]["step"]), hours=h[-1], wall_s=w[-1],
                hours_per_min=60 * h[-1] / w[-1], steady_hours_per_min=steady,
                eval_distance_m=float(curve[0, -1]))


def rates(args) -> None:
    table = [run_rates(Path(r), args.window) for r in args.runs]
    cols = list(table[0])
    print("| " + " | ".join(cols) + " |\n|" + "---|" * len(cols))
    for t in table:
        print("| " + " | ".join(f"{v:.4g}" if isinstance(v, float) else str(v)
                                for v in t.values()) + " |")
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=cols)
            w.writeheader()
            w.writerows(table)


GRID_ROWS, GRID_COLS = "ABCDEFG", "0123"
COLUMN_NAMES = ("unif+clip", "unif+ext", "prio+clip", "prio+ext")
CLIP_NOTE = ("Paper's clip cells D0/D2 ... G0/G2 probably reflect a reference bug: its D7 'clip' "
             "trained only h=0 for collision models without a target network.")


def threshold_hours(hours: np.ndarray, curve: np.ndarray, thresholds) -> list[float]:
    """Hours at the first row where ``curve`` (f64[T]) reaches each threshold (nan if never)."""
    out = []
    for t in thresholds:
        hit = np.nonzero(curve >= t)[0]
        out.append(float(hours[hit[0]]) if len(hit) else float("nan"))
    return out


def grid_table(sweep: Path, metric: str, window: int, thresholds) -> dict[str, dict]:
    """Per present cell "A0".."G3": hours to reach each threshold and the final value of the
    seed-mean curve, plus the per-seed final values (``seed_final``)."""
    table = {}
    for r in GRID_ROWS:
        for c in GRID_COLS:
            run = Path(sweep) / (r + c)
            if not run.is_dir():
                continue
            h, v = seed_curves(run, metric, window)
            m = v.mean(0)
            table[r + c] = dict(hours=threshold_hours(h, m, thresholds), final=float(m[-1]),
                                seed_final=[float(x) for x in v[:, -1]], seeds=v.shape[0])
    return table


def grid_figure(table: dict, thresholds, metric: str, out, note: str = CLIP_NOTE,
                title: str | None = None) -> None:
    """The heatmap: one panel per threshold (hours of driving to reach it) and one of the final
    value; cells never reaching a threshold are blank."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    unit = UNITS[metric]
    data = np.full((len(thresholds) + 1, len(GRID_ROWS), len(GRID_COLS)), np.nan)
    for cell, d in table.items():
        i, j = GRID_ROWS.index(cell[0]), GRID_COLS.index(cell[1])
        data[:-1, i, j] = d["hours"]
        data[-1, i, j] = d["final"]
    titles = [f"hours to reach\n{t:g} {unit}" for t in thresholds] + \
             [f"final performance\n({unit})"]
    fig, axes = plt.subplots(1, len(titles), figsize=(3 * len(titles), 4.2))
    for ax, d, name in zip(np.atleast_1d(axes), data, titles):
        im = ax.imshow(d, cmap="viridis")
        for (i, j), x in np.ndenumerate(d):
            if np.isfinite(x):
                ax.text(j, i, f"{x:.3g}", ha="center", va="center", fontsize=6, color="r")
        ax.set(title=name, xticks=range(len(GRID_COLS)), xticklabels=COLUMN_NAMES,
               yticks=range(len(GRID_ROWS)), yticklabels=list(GRID_ROWS))
        ax.tick_params(axis="x", rotation=60)
        fig.colorbar(im, ax=ax, shrink=0.7)
    fig.suptitle(title or f"design grid: thresholds in {unit} ({metric}); blank = never reached",
                 fontsize=10)
    if note:
        fig.text(0.5, 0.01, note, ha="center", fontsize=7, style="italic", wrap=True)
    fig.tight_layout(rect=(0, 0.05, 1, 0.95))
    fig.savefig(out, dpi=130)
    plt.close(fig)


def write_grid_csv(table: dict, thresholds, path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["cell", *[f"hours_to_{t:g}" for t in thresholds], "final", "seeds"])
        for cell, d in table.items():
            w.writerow([cell, *[f"{x:.5f}" for x in d["hours"]], f"{d['final']:.3f}", d["seeds"]])


def grid(args) -> None:
    table = grid_table(Path(args.sweep), args.metric, args.window, args.thresholds)
    if not table:
        raise SystemExit(f"error: no grid cell (A0..G3) with runs under {args.sweep}")
    grid_figure(table, args.thresholds, args.metric, args.out)
    if args.csv:
        write_grid_csv(table, args.thresholds, args.csv)
    print(f"wrote {args.out}" + (f" and {args.csv}" if args.csv else ""))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.plot", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("curves")
    c.add_argument("runs", nargs="+")
    c.add_argument("--title", default=None)
    g = sub.add_parser("grid")
    g.add_argument("sweep")
    g.add_argument("--thresholds", type=float, nargs="*", default=[250, 500, 750, 875],
                   help="in the unit of --metric (the paper's are steps survived)")
    c.add_argument("--metric", default="eval_distance_m", choices=list(UNITS))
    # The paper's thresholds are in the reference's "Distance (m)" = steps survived (an episode
    # is capped at 1000 steps = 500 m here), so the grid reads steps by default.
    g.add_argument("--metric", default="eval_steps", choices=list(UNITS))
    r = sub.add_parser("rates")
    r.add_argument("runs", nargs="+")
    for s in (c, g):
        s.add_argument("--out", required=True)
    for s in (c, g, r):
        s.add_argument("--window", type=int, default=10, help="moving average, in chunks")
        s.add_argument("--csv", default=None)
    a = p.parse_args(argv)
    dict(curves=curves, grid=grid, rates=rates)[a.cmd](a)
    return 0


if __name__ == "__main__":
    sys.exit(main())
