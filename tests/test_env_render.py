"""The world-drawing and benchmark CLIs: one way to override (tyro over EnvConfig), bounds from the MJCF."""
import dataclasses

import numpy as np
import tyro

import envs
from envs import render
from envs.hallway import EnvConfig
from env_reference import c_crash


def test_cli_flags_are_envconfig_fields(tmp_path):
    a = tyro.cli(render.Args, args=["--world", "heldout_floor", "--mode", "reset", "--supersample", "2",
                                    "--strip", "4", "--out", str(tmp_path / "x.png")])
    assert a.env == EnvConfig(world="heldout_floor", mode="reset", supersample=2) and a.strip == 4
    from experiments import bench_env
    b = tyro.cli(bench_env.Args, args=["--world", str(tmp_path / "f.xml"), "--collision-backend", "mjx",
                                       "--batch", "16", "64", "--camera-backends", "analytic"])
    assert b.env == dataclasses.replace(EnvConfig(), world=str(tmp_path / "f.xml"), collision_backend="mjx")
    assert b.batch == (16, 64) and b.camera_backends == ("analytic",)


def test_help_gives_multi_line_docstrings_as_one_paragraph(capsys, monkeypatch):
    """EnvConfig's multi-line docstrings (a field's, and the class's as its group's description)
    read as one paragraph in ``python -m envs.render --help``, not broken where a source line
    ended before "(" or "``"."""
    monkeypatch.setenv("COLUMNS", "1000")  # wide enough that nothing below is wrapped
    try:
        render.main(["--help"])
    except SystemExit as e:
        assert e.code == 0
    lines = capsys.readouterr().out.splitlines()
    for paragraph in (
            "Settings of a world. ``envs.make(name, field=value)`` overrides every field but "
            "``world`` (the name gives it); a script's command line reaches them all through tyro.",
            '"analytic" (exact overlap tests against the static geoms) or "mjx" (mjx.kinematics + '
            "mjx.collision); both equal MuJoCo C contacts."):
        assert any(paragraph in line for line in lines), paragraph


def test_bounds_come_from_the_mjcf():
    # hand-computed from the MJCF: the outer walls' outer faces
    np.testing.assert_allclose(envs.make("cluttered_hallway", height=2, width=4).world.bounds, [[-23, -23], [23, 23]])
    np.testing.assert_allclose(envs.make("heldout_floor", height=2, width=4).world.bounds, [[-30.5, -20.5], [30.5, 20.5]])


def test_plan_only_picture(tmp_path):
    out = tmp_path / "plan.png"
    render.main(["--world", "heldout_floor", "--plan-only", "--out", str(out)])
    assert out.stat().st_size > 10_000


def test_free_poses_are_free_and_inside():
    env = envs.make("empty_hallway", height=2, width=4)
    poses = np.asarray(env.free_poses(24, seed=1))
    assert poses.shape == (24, 3)
    assert not any(c_crash(env.world, p) for p in poses)
    # the empty loop's free space is the 5 m corridor between the block (17.5) and the walls (22.5)
    r = np.abs(poses[:, :2]).max(1)
    assert np.all((r > 17.5) & (r < 22.5))
