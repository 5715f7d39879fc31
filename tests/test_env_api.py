"""envs.make: names, aliases, overrides and their errors."""
import jax
import pytest

import envs


def test_names_and_aliases():
    assert {"empty_hallway", "cluttered_hallway", "empty_hallway_reset", "cluttered_hallway_lifelong"} <= set(envs.NAMES)
    env = envs.make("empty_hallway_reset", reward="value", height=18, width=32, frames=2, supersample=2)
    assert env.cfg.mode == "reset" and env.cfg.world == "empty_hallway"
    assert env.obs_shape == (18, 32, 2)
    s = env.reset(jax.random.PRNGKey(0))
    assert s.obs.shape == (18, 32, 2) and s.frame.shape == (18, 32)
    assert len(env.world.static) == 6 and len(envs.make("cluttered_hallway").world.static) > 30


@pytest.mark.parametrize("name, kw, match", [
    ("hallway", {}, "unknown env 'hallway'"),
    ("heldout_floor_reset", {"mode": "lifelong"}, "fixes mode='reset'"),
    ("cluttered_hallway", {"speeed": 2.0}, "unknown override.*speeed"),
    ("cluttered_hallway", {"world": "empty"}, "unknown override.*world"),
    ("cluttered_hallway", {"mode": "forever"}, "'forever' for 'mode'"),
    ("cluttered_hallway", {"reward": "distance"}, "'distance' for 'reward'"),
    ("cluttered_hallway", {"camera_backend": "opengl"}, "'opengl' for 'camera_backend'"),
    ("cluttered_hallway", {"collision_backend": "gjk"}, "'gjk' for 'collision_backend'"),
    ("cluttered_hallway", {"height": 0}, "0 for 'height'"),
    ("cluttered_hallway", {"width": 6.5}, "6.5 for 'width'"),
    ("cluttered_hallway", {"substeps": True}, "True for 'substeps'"),
    ("cluttered_hallway", {"dt": -0.1}, "'dt'"),
    ("cluttered_hallway", {"hfov": 200.0}, "'hfov'"),
    ("cluttered_hallway_reset", {"mode": "lifelong"}, "fixes mode='reset'"),
])
def test_bad_make_raises(name, kw, match):
    with pytest.raises(ValueError, match=match):
        envs.make(name, **kw)
