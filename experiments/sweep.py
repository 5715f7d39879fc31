"""The D1–D7 design-decision sweep (the paper's appendix grid, SPEC §4), or any list of variants.

    python -m experiments.sweep --out runs/grid                       # all 28 cells A0..G3
    python -m experiments.sweep --cells F1 G1 D1 --out runs/grid -- --seeds=3 --total-steps=400000
    python -m experiments.sweep --cells collision_nobootstrap dql --out runs/base -- --preset=tiny

Each cell is one ``gcgjax.train`` run (its seeds in one compiled program) under ``OUT/<cell>``;
arguments after ``--`` go to every run. A cell whose run already finished is skipped, one that was
interrupted is resumed, so a sweep can be restarted after a kill. ``experiments.plot`` draws it.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gcgjax import variants
from gcgjax.train import main as train_main


def finished(run: Path) -> bool:
    """A run is finished when its final step has a checkpoint."""
    cfg = run / "config.json"
    if not cfg.is_file():
        return False
    total = json.loads(cfg.read_text())["config"]["train"]["total_steps"]
    return (run / "checkpoints" / str(total)).is_dir()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    extra: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    p = argparse.ArgumentParser(prog="python -m experiments.sweep", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cells", nargs="*", default=list(variants.design_grid()),
                   help="grid cells (A0..G3) or variant names; default: the whole grid")
    p.add_argument("--out", required=True, help="sweep directory")
    a = p.parse_args(argv)
    unknown = [c for c in a.cells if c not in variants.names()]
    if unknown:
        print(f"error: unknown cells/variants {unknown}; known: {variants.names()}", file=sys.stderr)
        return 2
    for cell in a.cells:
        run = Path(a.out) / cell
        if finished(run):
            print(f"sweep: {cell} finished already, skipped")
            continue
        resume = (run / "config.json").is_file()
        args = ["--resume", f"--out={run}"] if resume else [f"--variant={cell}", f"--out={run}", *extra]
        print(f"sweep: {cell} ({'resume' if resume else 'start'})", flush=True)
        code = train_main(args)
        if code != 0:
            print(f"sweep: {cell} failed with status {code}; stopping", file=sys.stderr)
            return code
    return 0


if __name__ == "__main__":
    sys.exit(main())
