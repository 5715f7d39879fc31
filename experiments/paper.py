"""Reproduce the paper's simulation results: each figure and the table from one command.

    python -m experiments.paper comparisons --out runs/paper               # Fig.: ours vs baselines
    python -m experiments.paper prioritized --out runs/paper               # the same + --prioritized (D6)
    python -m experiments.paper design --out runs/paper                    # the A–G × 0–3 grid
    python -m experiments.paper table --out runs/paper                     # distance before a crash
    python -m experiments.paper pictures --out runs/paper                  # via experiments.video
    python -m experiments.paper comparisons --out runs/smoke --budget short    # CPU smoke, minutes
    python -m experiments.paper design --out runs/p --cells F1 D1 -- --train.chunk-steps=1000

Each FIGURE trains what it needs (``gcgjax.train.main``; a finished run is skipped, an interrupted
one resumed, so a killed command can simply be run again), then writes under ``OUT/<figure>/`` its
PNG and CSV, and replaces its own section of the results page (``--paper-md``; default
experiments/results/PAPER.md for ``--budget paper``, OUT/PAPER.md for ``--budget short``), leaving
the other sections as they are. Arguments after ``--`` go to every training run.

Budgets: ``paper`` is the paper's (3 seeds, full preset, 2e5/4e5/4e5/8e5 env steps for
empty-reset / empty-lifelong / cluttered-reset / cluttered-lifelong). ``short`` runs the same
pipeline with the tiny preset, one seed, a few hundred steps and one setting: a smoke test of the
pipeline, whose numbers say nothing about the paper's claims (its sections say so).

Curves and the grid read ``eval_steps`` (steps survived before a crash, up to 1000): the paper's axis
"Distance (m)" is that quantity (the reference plotted eval return / 2); metres driven are 0.5 m a
step. Numbers are mean ± std over seeds, as in the paper, with the interquartile mean and a 95%
bootstrap interval of the mean over seeds (few seeds make that interval crude).
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from experiments import plot
from experiments.sweep import finished
from gcgjax.run_options import split_passthrough
from gcgjax.train import main as train_main

FIGURES = ("comparisons", "prioritized", "design", "table", "pictures")
SETTINGS = {  # name: (world, training mode, the paper's x-axis in env steps)
    "empty_reset": ("empty_hallway", "reset", 200_000),
    "empty_lifelong": ("empty_hallway", "lifelong", 400_000),
    "cluttered_reset": ("cluttered_hallway", "reset", 400_000),
    "cluttered_lifelong": ("cluttered_hallway", "lifelong", 800_000),
}
METHODS = {"ours": "collision_nobootstrap", "dql": "dql", "nstep_dql": "nstep_dql",
           "nstep_dql10": "nstep_dql10", "maql5": "maql5", "maql10": "maql10"}
# Design-grid extras the paper's conclusions need but the grid lacks (collision rows are all H=16
# without bootstrap): (run name, variant, extra flags).
DESIGN_EXTRAS = (("F1_H5", "F1", ("--horizon=5",)), ("F1_bootstrap", "collision_bootstrap", ()))
GRID_CELLS = [r + c for r in plot.GRID_ROWS for c in plot.GRID_COLS]
THRESHOLDS = (250, 500, 750, 875)  # steps survived, the paper's heatmap
PAPER_TABLE = {"random": 3.4, "dql_offline": 7.2, "ours": 52.4}  # metres, real car, the paper
METRIC = "eval_steps"
RESULTS_MD = Path(__file__).parent / "results" / "PAPER.md"


@dataclasses.dataclass(frozen=True)
class Budget:
    name: str
    preset: str
    seeds: int
    steps: dict  # setting -> env steps per seed
    settings: tuple  # default settings
    methods: tuple  # default methods of comparisons / prioritized
    cells: tuple  # default design cells
    extras: bool  # run DESIGN_EXTRAS
    window: int  # moving average, in progress rows
    offline_updates: int
    table_setting: str
    eval_episodes: int
    eval_max_steps: int | None  # None: the world's 1000
    label: str  # how sections name this budget


BUDGETS = {
    "paper": Budget("paper", "full", 3, {s: v[2] for s, v in SETTINGS.items()}, tuple(SETTINGS),
                    tuple(METHODS), tuple(GRID_CELLS), True, 10, 800_000, "cluttered_lifelong",
                    50, None, "the paper's budget"),
    "short": Budget("short", "tiny", 1, {s: 200 for s in SETTINGS}, ("empty_lifelong",),
                    ("ours", "dql"), ("F1", "D1"), False, 1, 40, "empty_lifelong", 50, 60,
                    "short budget, CPU smoke — NOT the paper's budget; says nothing about its "
                    "claims"),
}


# ------------------------------------------------------------------ statistics
def stats(values) -> dict:
    """Mean ± std over seeds (population std, as numpy), interquartile mean, 95% bootstrap
    interval of the mean (2,000 resamples of the seeds, fixed generator)."""
    v = np.asarray(values, float)
    q1, q3 = np.percentile(v, [25, 75])
    mid = v[(v >= q1) & (v <= q3)]
    boot = np.random.default_rng(0).choice(v, (2000, len(v))).mean(1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return dict(n=len(v), mean=float(v.mean()), std=float(v.std()), iqm=float(mid.mean()),
                ci_lo=float(lo), ci_hi=float(hi))


def fmt(s: dict) -> str:
    return (f"{s['mean']:.1f} ± {s['std']:.1f} (IQM {s['iqm']:.1f}, 95% CI "
            f"[{s['ci_lo']:.1f}, {s['ci_hi']:.1f}], n={s['n']})")


def compare(better, worse) -> tuple[str, str]:
    """Verdict that ``better`` (per-seed values) beats ``worse``: holds when a 95% bootstrap
    interval of the difference of means is above 0, partly when only the mean is, else does not
    hold. Returns (verdict, the numbers in words)."""
    a, b = np.asarray(better, float), np.asarray(worse, float)
    if len(a) == 0 or len(b) == 0:
        return "not run", "runs missing"
    rng = np.random.default_rng(1)
    d = rng.choice(a, (2000, len(a))).mean(1) - rng.choice(b, (2000, len(b))).mean(1)
    lo, hi = np.percentile(d, [2.5, 97.5])
    diff = a.mean() - b.mean()
    verdict = "holds" if lo > 0 else ("partly" if diff > 0 else "does not hold")
    if min(len(a), len(b)) < 2:  # one seed: the interval is a point, so never "holds"
        verdict = "partly" if diff > 0 else "does not hold"
    return verdict, (f"{a.mean():.1f} vs {b.mean():.1f} (difference {diff:+.1f}, 95% bootstrap "
                     f"CI [{lo:+.1f}, {hi:+.1f}]; n = {len(a)} vs {len(b)} seed values)")


def seed_drops(run: Path, metric: str = METRIC, window: int = 10) -> list[float]:
    """Each seed's peak minus final of its moving-average curve: how much it unlearned (a
    stability measure; 0 = never fell below its best)."""
    _, v = plot.seed_curves(run, metric, window)
    return [float(x) for x in v.max(1) - v[:, -1]]


def seed_finals(run: Path, metric: str = METRIC, window: int = 10) -> list[float]:
    """Each seed's final moving-average value of ``metric``."""
    _, v = plot.seed_curves(run, metric, window)
    return [float(x) for x in v[:, -1]]


# ------------------------------------------------------------------ running
def ensure_run(run: Path, variant: str, flags: list[str]) -> None:
    """Train ``variant`` into ``run`` unless finished; resume an interrupted run."""
    if finished(run):
        print(f"paper: {run} finished already, skipped")
        return
    if (run / "config.json").is_file():  # a resume keeps the saved config; a time limit carries
        i = next((k for k, f in enumerate(flags) if f.startswith("--max-minutes")), None)
        limit = [] if i is None else flags[i:i + (1 if "=" in flags[i] else 2)]
        args = ["--resume", f"--out={run}", "--no-progress", *limit]
    else:
        args = [f"--variant={variant}", f"--out={run}", *flags]
    print(f"paper: train {run} ({' '.join(args)})", flush=True)
    code = train_main(args)
    if code != 0:
        raise SystemExit(f"error: training {run} failed with status {code}")


def train_flags(b: Budget, setting: str, extra: list[str]) -> list[str]:
    world, mode, _ = SETTINGS[setting]
    return [f"--preset={b.preset}", f"--env={world}", f"--mode={mode}", f"--seeds={b.seeds}",
            f"--total-steps={b.steps[setting]}", "--no-progress", *extra]


def budget_run(runs: list[Path]) -> str:
    """What was actually run: planned and reached env steps and seeds, read from the run files."""
    parts = set()
    for run in runs:
        meta = json.loads((run / "config.json").read_text())
        reached = []
        for d in sorted(run.glob("seed_*")):
            rows = plot.read_progress(d / "progress.csv")
            reached.append(int(rows[-1]["step"]) if rows else 0)
        c = meta["config"]
        parts.add(f"{min(reached) if reached else 0:,}/{c['train']['total_steps']:,} env steps × "
                  f"{meta['seeds']} seeds, K={c['planner']['num_samples']}, batch "
                  f"{c['train']['batch_size']}, {c['train']['updates_per_step']} updates/step")
    return "; ".join(sorted(parts))


def provenance() -> dict:
    import jax
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, cwd=Path(__file__).parent).stdout.strip() or "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain"], capture_output=True, text=True,
                               cwd=Path(__file__).parent).stdout.strip()
    except OSError:
        commit, dirty = "unknown", ""
    d = jax.devices()[0]
    return dict(card=f"{len(jax.devices())}x {d.device_kind} ({jax.default_backend()})",
                commit=commit + ("+uncommitted changes" if dirty else ""))


# ------------------------------------------------------------------ PAPER.md
def replace_section(path: Path, name: str, body: str) -> None:
    """Put ``body`` between this section's markers in ``path`` (appended when absent)."""
    begin, end = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
    block = f"{begin}\n{body.rstrip()}\n{end}"
    text = path.read_text() if path.exists() else HEADER
    pat = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    text = pat.sub(lambda _: block, text) if pat.search(text) else text.rstrip() + "\n\n" + block + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


HEADER = """# The paper's simulation results, reproduced

Kahn et al., "Self-supervised Deep RL with Generalized Computation Graphs for Robot Navigation"
(ICRA 2018). Each section is written by `python -m experiments.paper FIGURE` from the files of its
runs: the paper's statement, our figure, the numbers (mean ± std over seeds as the paper, with the
interquartile mean and a 95% bootstrap interval), the budget actually run, card, command, commit and
a verdict (holds / does not hold / partly / not run). Distances are steps survived before a crash
(the paper's axis "Distance (m)" is that quantity) unless a column says metres. Short-budget CPU
smoke runs (`--budget short`) write their sections to OUT/PAPER.md, not here, and title them so.
"""


def section(figure: str, b: Budget, claim: str, lines: list[str], command: str,
            runs: list[Path], prov: dict) -> str:
    head = f"## {figure}" + ("" if b.name == "paper" else f" — {b.label}")
    return "\n".join([
        head, "", f"**The paper:** {claim}", "",
        *lines, "",
        f"- Budget run: {budget_run(runs) if runs else 'none'}",
        f"- Card (of the process that wrote this section; runs it skipped as finished were "
        f"trained earlier): {prov['card']}; commit {prov['commit']}",
        f"- Command: `{command}`",
    ])


# ------------------------------------------------------------------ figures
CLAIMS = {
    "comparisons": "ours (collision probabilities, cross-entropy, H=16, no bootstrap) learns a "
                   "better final policy than double Q-learning, 5- and 10-step double Q-learning "
                   "and 5- and 10-step multi-action Q-learning in the empty and cluttered hallway, "
                   "reset and lifelong (in the cluttered hallway about 50% better than the best "
                   "Q-learning baseline), and learns more stably.",
    "prioritized": "the comparison holds with prioritized replay too (half of each minibatch "
                   "from windows that end in a crash).",
    "design": "collision outputs beat value outputs; cross-entropy beats MSE; a longer horizon "
              "helps collision models; value models need bootstrapping while collision models do "
              "best without it; and the handling of windows that cross an episode end (extend vs "
              "clip) matters.",
    "table": "on the real car, mean distance before a crash: random 3.4 m, DQL trained "
             "off-policy on ours' data 7.2 m, ours 52.4 m.",
    "pictures": "the learned policy drives the hallway (the paper's pictures of the car).",
}


def fig_comparisons(a, b: Budget, extra: list[str], figure: str) -> tuple[list[str], list[Path]]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(a.out) / figure
    flags_extra = [*extra, "--prioritized"] if figure == "prioritized" else extra
    settings, methods = a.settings or b.settings, a.methods or b.methods
    runs, curves_rows, summary = [], [], []
    for s in settings:
        for m in methods:
            run = out / s / m
            ensure_run(run, METHODS[m], train_flags(b, s, flags_extra))
            runs.append(run)
    fig, axes = plt.subplots(1, len(settings), figsize=(max(7, 5.5 * len(settings)), 4.4),
                             squeeze=False)
    lines, verdicts = [], []
    for ax, s in zip(axes[0], settings):
        rows = plot.curves_figure([(m, out / s / m) for m in methods], METRIC, b.window, None,
                                  title=f"{s} ({b.steps[s]:,} steps)", ax=ax)
        curves_rows += [dict(setting=s, **r) for r in rows]
        finals = {m: seed_finals(out / s / m, METRIC, b.window) for m in methods}
        metres = {m: seed_finals(out / s / m, "eval_distance_m", b.window) for m in methods}
        drops = {m: seed_drops(out / s / m, METRIC, b.window) for m in methods}
        for m in methods:
            st, sm, sd = stats(finals[m]), stats(metres[m]), stats(drops[m])
            summary.append(dict(setting=s, method=m, **{f"steps_{k}": v for k, v in st.items()},
                                metres_mean=sm["mean"], metres_std=sm["std"],
                                drop_mean=sd["mean"], drop_std=sd["std"]))
            lines.append(f"| {s} | {m} | {fmt(st)} | {sm['mean']:.1f} ± {sm['std']:.1f} | "
                         f"{sd['mean']:.1f} ± {sd['std']:.1f} |")
        others = [m for m in methods if m != "ours"]
        if "ours" in finals and others:
            best = max(others, key=lambda m: np.mean(finals[m]))
            v, words = compare(finals["ours"], finals[best])
            ratio = np.mean(finals["ours"]) / max(np.mean(finals[best]), 1e-9)
            verdicts.append((s, v, f"ours vs best baseline {best}: {words}; ours / {best} = "
                                   f"{ratio:.2f}"))
            # stability: ours unlearns less than the baselines on average (lower drop is better)
            vs, ws = compare([-x for x in drops["ours"]],
                             [-x for m in others for x in drops[m]])
            verdicts.append((s + " (stability)", vs, "peak − final, negated (higher = more "
                             "stable), ours vs all baselines pooled: " + ws))
    fig.suptitle(f"{figure}: eval steps survived before a crash vs hours of driving, mean ± std "
                 f"over seeds\n({b.label})", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / f"{figure}.png", dpi=120)
    plt.close(fig)
    _write_csv(out / f"{figure}_curves.csv", curves_rows)
    _write_csv(out / f"{figure}.csv", summary)
    table = ["| setting | method | final steps survived: mean ± std (IQM, CI) | final metres | "
             "peak − final (steps) |", "|---|---|---|---|---|", *lines]
    overall = _overall([v for _, v, _ in verdicts])
    body = [f"Figure: `{out / (figure + '.png')}`; numbers: `{out / (figure + '.csv')}` "
            f"(curves: `{figure}_curves.csv`). Final = last value of a {b.window}-row moving "
            "average; peak − final = how far each seed fell from its best (stability).", "",
            *table, "", *[f"- {s}: **{v}** — {w}" for s, v, w in verdicts], "",
            f"**Verdict: {overall}**{_smoke(b)}"]
    return body, runs


def fig_design(a, b: Budget, extra: list[str], figure: str = "design"):
    out = Path(a.out) / figure
    settings, cells = a.settings or b.settings, a.cells or b.cells
    runs, body = [], ["Thresholds in steps survived (eval_steps); the paper's 750/875 cannot be "
                      "reached in metres (an episode is at most 500 m). " + plot.CLIP_NOTE, ""]
    verdicts = []
    for s in settings:
        for c in cells:
            ensure_run(out / s / c, c, train_flags(b, s, extra))
            runs.append(out / s / c)
        extras = DESIGN_EXTRAS if (b.extras and not a.cells) or a.extras else ()
        for name, variant, fl in extras:
            ensure_run(out / s / name, variant, train_flags(b, s, [*extra, *fl]))
            runs.append(out / s / name)
        table = plot.grid_table(out / s, METRIC, b.window, THRESHOLDS)
        png, csv_path = out / f"design_{s}.png", out / f"design_{s}.csv"
        plot.grid_figure(table, THRESHOLDS, METRIC, png,
                         title=f"design grid, {s} ({b.steps[s]:,} steps), thresholds in steps "
                               f"survived\n({b.label})")
        plot.write_grid_csv(table, THRESHOLDS, csv_path)
        body += [f"### {s}", f"Heatmap `{png}`; numbers `{csv_path}`.", "",
                 "| cell | " + " | ".join(f"h to {t}" for t in THRESHOLDS) + " | final (steps) |",
                 "|---|" + "---|" * (len(THRESHOLDS) + 1)]
        for cell, d in table.items():
            hours = " | ".join("never" if np.isnan(h) else f"{h:.3f}" for h in d["hours"])
            body.append(f"| {cell} | {hours} | {fmt(stats(d['seed_final']))} |")
        for name, _, _ in DESIGN_EXTRAS:
            if (out / s / name).is_dir():
                final = fmt(stats(seed_finals(out / s / name, METRIC, b.window)))
                body.append(f"| {name} | (extra run) |" + " |" * (len(THRESHOLDS) - 1)
                            + f" {final} |")
        body.append("")
        for claim, v, words in conclusions(out / s, table, b.window):
            verdicts.append(v)
            body.append(f"- {claim}: **{v}** — {words}")
        body.append("")
    body.append(f"**Verdict: {_overall(verdicts)}**{_smoke(b)}")
    return body, runs


def conclusions(sweep: Path, table: dict, window: int) -> list[tuple[str, str, str]]:
    """The paper's design conclusions, each checked from the per-seed final values."""
    def pool(rows, cols="0123"):
        return [x for r in rows for c in cols for x in table.get(r + c, {}).get("seed_final", [])]

    def extra(name):
        run = sweep / name
        return seed_finals(run, METRIC, window) if run.is_dir() else []

    out = [("collision outputs beat value outputs (rows D–G vs A–C)",
            *compare(pool("DEFG"), pool("ABC"))),
           ("cross-entropy beats MSE (rows F, G vs D, E)", *compare(pool("FG"), pool("DE"))),
           ("a longer horizon helps collision models (F1, H=16 vs the extra run F1_H5, H=5)",
            *compare(pool("F", "1"), extra("F1_H5")))]
    v1, w1 = compare(pool("B"), pool("C"))
    v2, w2 = compare(pool("F", "1"), extra("F1_bootstrap"))
    both = _overall([v1, v2])
    out.append(("value models need bootstrapping (B vs C), collision models do best without "
                "(F1 vs F1_bootstrap)", both, f"value: {v1}, {w1}; collision: {v2}, {w2}"))
    out.append(("extend beats clip for collision models (columns 1, 3 vs 0, 2 of rows D–G)",
                *compare(pool("DEFG", "13"), pool("DEFG", "02"))))
    return out


def fig_table(a, b: Budget, extra: list[str], figure: str = "table"):
    import jax
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import envs
    from gcgjax import evaluate, offline
    from gcgjax.runs import load, seed_slice

    out = Path(a.out) / figure
    setting = (a.settings or (b.table_setting,))[0]
    world = a.eval_env or (evaluate.DEFAULT_WORLD if b.name == "paper"
                           or evaluate.DEFAULT_WORLD in envs.NAMES else SETTINGS[setting][0])
    over = {} if b.eval_max_steps is None else dict(max_episode_steps=b.eval_max_steps)
    evaluate.make_world(world, "collision", **over)  # an unknown world fails before training
    ours = out / "ours"
    ensure_run(ours, METHODS["ours"], train_flags(b, setting, extra))
    dql = out / "dql_offline"
    if not (dql / "offline.json").is_file():
        offline.train_offline(ours, "dql", a.offline_updates or b.offline_updates, dql,
                              preset=b.preset)
    run = load(ours)
    dql_cfg, dql_params = offline.load_params(dql)
    policies = {"random": ("collision", evaluate.random_policy()),
                "dql_offline": ("value", evaluate.planner_policy(dql_cfg, dql_params)),
                "ours": ("collision", evaluate.planner_policy(
                    run.cfg, seed_slice(run.carry.train.params, 0)))}
    rows, lines = [], []
    for i, (name, (reward, pol)) in enumerate(policies.items()):
        env = evaluate.make_world(world, reward, **over)
        ep = evaluate.run_episodes(env, pol, b.eval_episodes, jax.random.key(100 + i))
        evaluate.write_csv(ep, out / f"episodes_{name}.csv")
        s = evaluate.summary(ep)
        rows.append(dict(policy=name, **s, paper_mean_m=PAPER_TABLE[name]))
        lines.append(f"| {name} | {s['episodes']} | {s['mean_m']:.2f} | {s['median_m']:.2f} | "
                     f"{s['max_m']:.2f} | {s['mean_steps']:.1f} | {100 * s['crash_frac']:.0f}% | "
                     f"{PAPER_TABLE[name]} |")
    _write_csv(out / "table.csv", rows)
    fig, ax = plt.subplots(figsize=(6, 4))
    x = np.arange(len(rows))
    for k, (key, lab) in enumerate([("mean_m", "mean"), ("median_m", "median"), ("max_m", "max")]):
        ax.bar(x + (k - 1) * 0.25, [r[key] for r in rows], 0.25, label=f"simulation {lab}")
    ax.scatter(x, [r["paper_mean_m"] for r in rows], color="k", marker="x", zorder=3,
               label="paper mean (real car)")
    ax.set(xticks=x, xticklabels=[r["policy"] for r in rows], ylabel="metres before a crash",
           title=f"{world} (reset mode), {b.eval_episodes} greedy episodes per policy\n"
                 f"({b.label})")
    ax.title.set_fontsize(8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "table.png", dpi=120)
    plt.close(fig)
    mean = {r["policy"]: r["mean_m"] for r in rows}
    order_holds = mean["random"] < mean["dql_offline"] < mean["ours"]
    v = "holds" if order_holds else ("partly" if mean["ours"] > max(mean["random"],
                                                                   mean["dql_offline"]) else
                                     "does not hold")
    src = json.loads((dql / "offline.json").read_text())
    body = [f"The paper's numbers are a real RC car; ours are simulation, in the world "
            f"`{world}` (reset mode), {b.eval_episodes} greedy episodes per policy"
            + ("" if b.eval_max_steps is None else f", capped at {b.eval_max_steps} steps")
            + f". ours = seed 0 of `{ours}`; dql_offline = DQL trained offline for "
            f"{src['updates']:,} updates on that seed's replay ({src['replay_steps']:,} steps). "
            f"Figure `{out / 'table.png'}`, numbers `{out / 'table.csv'}`, episodes "
            "`episodes_*.csv`.", "",
            "| policy | episodes | mean m | median m | max m | mean steps | crashed | "
            "paper mean m (real car) |", "|---|---|---|---|---|---|---|---|", *lines, "",
            f"**Verdict (the ordering random < DQL-offline < ours): {v}**{_smoke(b)}"]
    return body, [ours]


def fig_pictures(a, b: Budget, extra: list[str], figure: str = "pictures"):
    out = Path(a.out) / figure
    ours = Path(a.out) / "table" / "ours"
    setting = (a.settings or (b.table_setting,))[0]
    ensure_run(ours, METHODS["ours"], train_flags(b, setting, extra))
    out.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "experiments.video", *(a.video_args or [
        str(ours), "--out", str(out / "policy.mp4"), "--gif", str(out / "policy.gif")])]
    print(f"paper: {' '.join(cmd)}", flush=True)
    code = subprocess.run(cmd).returncode
    if code != 0:
        return [f"**Verdict: not run** — `{' '.join(cmd[1:])}` failed with status {code}."], [ours]
    files = sorted(p.name for p in out.iterdir())
    return [f"Pictures of seed 0 of `{ours}` by `{' '.join(cmd[1:])}`: {', '.join(files)} in "
            f"`{out}`.", "", "**Verdict: not judged** (pictures show, they do not test a claim)"], [ours]


def _smoke(b: Budget) -> str:
    return "" if b.name == "paper" else " (smoke run: not evidence)"


def _overall(vs: list[str]) -> str:
    vs = [v for v in vs if v != "not run"]
    if not vs:
        return "not run"
    if all(v == "holds" for v in vs):
        return "holds"
    if all(v == "does not hold" for v in vs):
        return "does not hold"
    return "partly"


def _write_csv(path: Path, rows: list[dict]) -> None:
    if not rows:
        return
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, list(rows[0]))
        w.writeheader()
        w.writerows(rows)


RUNNERS = {"comparisons": fig_comparisons, "prioritized": fig_comparisons, "design": fig_design,
           "table": fig_table, "pictures": fig_pictures}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    command = "python -m experiments.paper " + " ".join(argv)
    argv, extra = split_passthrough(argv)
    p = argparse.ArgumentParser(prog="python -m experiments.paper", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("figure", choices=FIGURES)
    p.add_argument("--out", required=True, help="directory of the runs and figures")
    p.add_argument("--budget", choices=list(BUDGETS), default="paper")
    p.add_argument("--settings", nargs="+", choices=list(SETTINGS), default=None,
                   help="settings to run (default: the budget's)")
    p.add_argument("--methods", nargs="+", choices=list(METHODS), default=None)
    p.add_argument("--cells", nargs="+", choices=GRID_CELLS, default=None,
                   help="design cells (default: the budget's); with --cells the extras run "
                        "only with --extras")
    p.add_argument("--extras", action="store_true",
                   help="design: also run F1_H5 and F1_bootstrap (on by default for the paper)")
    p.add_argument("--offline-updates", type=int, default=None, help="table: DQL offline updates")
    p.add_argument("--eval-env", default=None,
                   help="table: held-out world (default heldout_floor; for the short budget the "
                        "training world when heldout_floor is not registered)")
    p.add_argument("--video-args", nargs="*", default=None,
                   help="pictures: arguments for python -m experiments.video")
    p.add_argument("--paper-md", default=None, help="results page to update")
    a = p.parse_args(argv)
    b = BUDGETS[a.budget]
    out = Path(a.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / a.figure).mkdir(exist_ok=True)
    except OSError as e:
        print(f"error: --out {out}: {e.strerror or e}", file=sys.stderr)
        return 2
    md = Path(a.paper_md) if a.paper_md else (RESULTS_MD if b.name == "paper" else out / "PAPER.md")
    try:
        body, runs = RUNNERS[a.figure](a, b, extra, a.figure)
    except ValueError as e:  # e.g. an unknown evaluation world
        print(f"error: {e}", file=sys.stderr)
        return 2
    if md.resolve() == RESULTS_MD.resolve():  # the figures go into the repo beside the page
        import shutil
        keep = RESULTS_MD.parent / "paper" / a.figure
        keep.mkdir(parents=True, exist_ok=True)
        for f in sorted((out / a.figure).glob("*.png")) + sorted((out / a.figure).glob("*.csv")):
            shutil.copy2(f, keep / f.name)
        body.append(f"\nPNG and CSV copied to `experiments/results/paper/{a.figure}/`.")
    replace_section(md, a.figure, section(a.figure, b, CLAIMS[a.figure], body, command, runs,
                                          provenance()))
    print(f"paper: {a.figure} written under {out / a.figure}; section '{a.figure}' of {md}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
