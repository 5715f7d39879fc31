"""Packed sweeps: several grid cells as one vmapped program equal their separate runs."""
import dataclasses

import jax
import numpy as np
import pytest

from gcgjax import lanes, presets, variants
from gcgjax.driver import Runner

STEPS = 40
CALL = 10  # steps per compiled call (= train.chunk_steps)


def small(cell: str):
    """A grid cell shrunk to a fast CPU check (the same decisions, small nets and budget)."""
    cfg = presets.tiny(variants.get(cell))
    m = dataclasses.replace(cfg.model, conv_channels=(4, 4, 4), obs_fc=(16,), action_fc=(8,),
                            lstm_units=8, head_fc=(8,))
    t = dataclasses.replace(cfg.train, env="empty_hallway", total_steps=STEPS, random_steps=10,
                            learning_starts=12, batch_size=8, replay_capacity=STEPS + 1,
                            chunk_steps=CALL, checkpoint_every=CALL)
    p = dataclasses.replace(cfg.planner, num_samples=16)
    # Every step explores a little and nothing is greedy-random: lanes must pick the same argmax.
    return dataclasses.replace(cfg, horizon=4, model=m, train=t, planner=p)


def test_grid_groups_split_on_shapes_only():
    grid = variants.design_grid()
    keys = {}
    for name, cfg in grid.items():
        keys.setdefault(lanes.group_key(cfg), []).append(name)
    groups = sorted(sorted(v) for v in keys.values())
    assert groups == [[r + c for c in "0123"] for r in "ABC"] + \
        [sorted(r + c for r in "DEFG" for c in "0123")]
    assert lanes.varying([grid[c] for c in ("D0", "G3")]) == ("loss", "increasing", "prioritized",
                                                              "window_end")
    with pytest.raises(ValueError, match="shape-setting"):
        lanes.stack([grid["A0"], grid["F1"]], [0, 1])


def test_lane_refuses_a_traced_string_read_as_a_plain_attribute():
    cfg = variants.get("F1")
    view = lanes.Lane(cfg, {"loss": np.int32(1), "prioritized": np.int32(1)})
    assert bool(view.prioritized) and view.horizon == cfg.horizon
    assert bool(lanes.is_(view, "loss", "mse")) and lanes.is_(view, "window_end", "extend")
    with pytest.raises(AttributeError, match="lanes.is_"):
        _ = view.loss


SMALL_FLAGS = ["--preset=tiny", "--env=empty_hallway", "--horizon=4", "--no-progress",
               "--model.conv-channels", "4", "4", "4", "--model.obs-fc", "16",
               "--model.action-fc", "8", "--model.lstm-units", "8", "--model.head-fc", "8",
               "--planner.num-samples=16", "--train.random-steps=10", "--train.learning-starts=12",
               "--train.batch-size=8", f"--train.chunk-steps={CALL}",
               f"--train.checkpoint-every={CALL}"]
"""``small(cell)`` as command-line flags."""


def test_packed_sweep_equals_separate_runs_and_resumes(tmp_path):
    """D0 (MSE, uniform, clip) and G3 (CE, increasing, prioritized, extend) differ in every
    decision the D-G group traces. ``sweep --packed`` runs them as one program of 2 lanes; each
    cell's folder then holds what its own run writes, and its checkpoint equals the cell run on
    its own (same seed): actions and crashes exactly, params and losses to rounding. A group
    interrupted after a checkpoint resumes to the same logs; finished cells are skipped."""
    import shutil

    from experiments import sweep
    from gcgjax.driver import checkpoint_manager, restore
    from gcgjax.logs import read_progress
    from gcgjax.run_options import load_run

    out = tmp_path / "grid"
    argv = ["--packed", "--cells", "D0", "G3", "--out", str(out), "--", *SMALL_FLAGS,
            f"--total-steps={STEPS}", "--seeds=1", "--seed-offset=1"]
    assert sweep.main(argv) == 0
    rows = {}
    for cell in ("D0", "G3"):
        cfg, run = small(cell), out / cell
        meta, saved = load_run(run)
        assert meta["variant"] == cell and meta["seed_offset"] == 1 and saved == cfg
        rows[cell] = read_progress(run / "seed_1" / "progress.csv")
        assert [int(r["step"]) for r in rows[cell]] == list(range(CALL, STEPS + 1, CALL))
        # the cell on its own, as `gcgjax.train --variant=<cell>` runs it
        alone = Runner(cfg, [1])
        c1, logs = alone.init(), []
        for _ in range(STEPS // CALL):
            c1, lg = alone.chunk(c1, CALL)
            logs.append(jax.device_get(lg))
        packed = restore(checkpoint_manager(run), STEPS, c1)
        assert float(np.concatenate([lg.updated for lg in logs], 1).sum()) > 0
        assert float(c1.replay.crash.sum()) > 0  # crashes reached the replay (D6, D7 matter)
        np.testing.assert_array_equal(packed.replay.crash, c1.replay.crash)
        np.testing.assert_array_equal(packed.car.ep_steps, c1.car.ep_steps)
        np.testing.assert_allclose(packed.replay.actions, c1.replay.actions, rtol=1e-5, atol=1e-6)
        for a, b in zip(jax.tree.leaves(packed.train.params), jax.tree.leaves(c1.train.params)):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6, err_msg=cell)
        loss = np.concatenate([lg.loss for lg in logs], 1)[0]
        upd = np.concatenate([lg.updated for lg in logs], 1)[0]
        np.testing.assert_allclose([float(r["loss"] or "nan") for r in rows[cell]],
                                   [loss[i:i + CALL][upd[i:i + CALL]].mean()
                                    if upd[i:i + CALL].any() else np.nan
                                    for i in range(0, STEPS, CALL)], rtol=1e-4)
    assert rows["D0"] != rows["G3"]
    for cell in rows:  # interrupted after the previous checkpoint
        shutil.rmtree(out / cell / "checkpoints" / str(STEPS))
    assert sweep.main(argv) == 0
    keep = ("step", "episodes", "crashes", "reward", "loss", "grad_norm", "pred_mean")
    for cell, before in rows.items():
        again = read_progress(out / cell / "seed_1" / "progress.csv")
        assert [{k: r[k] for k in keep} for r in again] == [{k: r[k] for k in keep} for r in before]
    assert sweep.main(argv) == 0  # both finished: skipped


@pytest.mark.parametrize("cells", [("B0", "B1", "B2", "B3"), ("D0", "E1", "F2", "G3")])
def test_packed_lanes_trace_with_the_fused_planner_kernel(cells):
    """From 16 lanes a device a GPU's packed program plans with the fused kernel ("auto"): with
    the cells' decisions traced per lane (and B's bootstrap targets planned too), the paper-size
    step still traces through it. Shapes only: a check that it builds, not of its numbers
    (``tests/test_fused.py`` holds the kernel against the array ops)."""
    from gcgjax.loop import Trainer, seed_keys

    cfgs = [variants.get(c) for c in cells]
    cfgs = [c.replace(model=dataclasses.replace(c.model, planner_kernel="pallas")) for c in cfgs]
    values = lanes.stack(cfgs, list(range(len(cfgs))))
    tr = Trainer(cfgs[0])
    carry = jax.eval_shape(jax.vmap(tr.init), seed_keys(range(len(cfgs))))
    jaxpr = jax.make_jaxpr(lambda c, v: tr.run_lanes(c, 2, v))(carry, values)
    assert "pallas_call" in str(jaxpr)
