"""Config validation, flag parsing (tyro), the config.json round trip, variants and the grid."""
import dataclasses

import pytest

from gcgjax import variants
from gcgjax.config import (Config, ExploreConfig, ModelConfig, OptimConfig, PlannerConfig,
                           TrainConfig, config_from_dict, config_to_dict, parse_args)


def test_defaults_are_the_papers_method():
    c = Config()
    assert (c.output, c.horizon, c.bootstrap, c.loss, c.window_end) == ("collision", 16, False,
                                                                        "ce", "extend")
    assert c.label_steps == 16 and c.obs_steps == 1
    assert c.planner.num_samples == 4096 and c.planner.target_samples == 100
    assert c.optim.lr == 1e-4 and c.optim.adam_eps == 1e-4 and c.optim.clip_norm == 10.0
    assert c.train.updates_per_step == 4 and c.train.target_update_every == 5000


def test_derived_sizes():
    c = Config(output="value", loss="mse", horizon=1, label_horizon=5, bootstrap=True)
    assert c.label_steps == 5 and c.obs_steps == 6
    assert Config(horizon=7).label_steps == 7


@pytest.mark.parametrize("kw, field", [
    (dict(output="value", loss="ce"), "`loss`"),
    (dict(increasing=True, output="value", loss="mse"), "`increasing`"),
    (dict(horizon=0), "`horizon`"),
    (dict(horizon=4, label_horizon=8), "`label_horizon`"),
    (dict(horizon=1, label_horizon=5), "`label_horizon`"),            # N > H needs value+bootstrap
    (dict(label_horizon=0), "`label_horizon`"),
    (dict(nstep_average=True), "`nstep_average`"),
    (dict(gamma=1.5), "`gamma`"),
    (dict(output="banana"), "`output`"),
    (dict(explore=ExploreConfig(epsilon=((0, 1.0), (0, 0.5)))), "`explore.epsilon`"),
    (dict(explore=ExploreConfig(epsilon=((0, 2.0),))), "`explore.epsilon`"),
    (dict(explore=ExploreConfig(gaussian_sigma=())), "`explore.gaussian_sigma`"),
    (dict(train=TrainConfig(batch_size=0)), "`train.batch_size`"),
    (dict(train=TrainConfig(learning_starts=-1)), "`train.learning_starts`"),
    (dict(train=TrainConfig(schedule_clock="hours")), "`train.schedule_clock`"),
    (dict(train=TrainConfig(eval_every=0)), "`train.eval_every`"),
    (dict(planner=PlannerConfig(cem_elites=300)), "`planner.cem_elites`"),
    (dict(planner=PlannerConfig(num_samples=0)), "`planner.num_samples`"),
    (dict(planner=PlannerConfig(kind="mppi")), "`planner.kind`"),
    (dict(increasing_form="log"), "`increasing_form`"),
    (dict(increasing=True, increasing_form="hazard", loss="mse"), "`increasing_form`"),
    (dict(collision_mse_on="tanh"), "`collision_mse_on`"),
    (dict(value_estimate="final"), "`value_estimate`"),                  # collision model
    (dict(output="value", loss="mse", value_estimate="max"), "`value_estimate`"),
    (dict(output="value", loss="mse", target_horizon=4), "`target_horizon`"),   # no bootstrap
    (dict(bootstrap=True, target_horizon=4), "`target_horizon`"),        # collision model
    (dict(output="value", loss="mse", bootstrap=True, horizon=4, target_horizon=5),
     "`target_horizon`"),
    (dict(model=ModelConfig(lstm_squash="relu")), "`model.lstm_squash`"),
    (dict(model=ModelConfig(planner_inputs="lut")), "`model.planner_inputs`"),
    (dict(optim=OptimConfig(clip="layer")), "`optim.clip`"),
    (dict(optim=OptimConfig(decay_on="biases")), "`optim.decay_on`"),
])
def test_bad_configs_name_the_field(kw, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        Config(**kw)


def test_h1_without_bootstrap_is_allowed():
    Config(output="value", loss="mse", horizon=1, bootstrap=False)


def test_parse_args_overrides_nested_fields_on_a_default():
    base = variants.get("dql")
    c = parse_args(["--planner.num-samples=256", "--horizon", "4", "--train.batch-size=8"], base)
    assert (c.planner.num_samples, c.horizon, c.train.batch_size) == (256, 4, 8)
    assert c.output == "value" and c.planner.cem_elites == base.planner.cem_elites
    for bad in (["--planner.nope=1"], ["--nope=1"], ["--horizon=abc"]):
        with pytest.raises(ValueError, match="bad config flags"):
            parse_args(bad)
    with pytest.raises(ValueError, match="bad config flags"):  # tyro prints the field's message
        parse_args(["--train.batch-size=-3"])


def test_config_json_round_trip_and_strictness():
    import json
    c = variants.get("nstep_dql").replace(horizon=1)
    d = json.loads(json.dumps(config_to_dict(c)))  # lists where the config holds tuples
    assert isinstance(d["explore"]["epsilon"], list)
    assert config_from_dict(d) == c
    old = {k: v for k, v in d.items() if k != "gamma"}  # written before a field existed
    assert config_from_dict(old).gamma == Config().gamma
    with pytest.raises(ValueError, match="unknown config field.*planner.nope"):
        config_from_dict({**d, "planner": {**d["planner"], "nope": 1}})
    with pytest.raises(ValueError, match="unknown config field.*colour"):
        config_from_dict({**d, "colour": "red"})
    with pytest.raises(ValueError, match="section `train`"):
        config_from_dict({**d, "train": 5})
    with pytest.raises(ValueError, match="horizon"):
        config_from_dict({**d, "horizon": 0})


def test_frozen_and_replace():
    c = Config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.horizon = 3  # type: ignore[misc]
    assert c.replace(horizon=3).horizon == 3
    assert hash(c) == hash(Config())  # hashable: usable as a jit static argument


def test_variants_build_and_validate():
    for name in variants.names():
        c = variants.get(name)
        assert isinstance(c, Config)
        Config(**{f.name: getattr(c, f.name) for f in dataclasses.fields(c)})  # re-validates
    v = variants.VARIANTS
    assert v["dql"].horizon == 1 and v["dql"].label_steps == 1 and v["dql"].bootstrap
    assert v["nstep_dql"].label_steps == 5 and v["nstep_dql"].nstep_average
    assert v["nstep_dql10"].label_steps == 10
    assert v["maql5"].horizon == 5 and v["maql10"].horizon == 10 and v["maql5"].output == "value"
    assert v["random"].policy == "random"
    assert v["collision_bootstrap"].bootstrap and not v["collision_nobootstrap"].bootstrap


def test_design_grid():
    g = variants.design_grid()
    assert len(g) == 28 and set(g) == {r + c for r in "ABCDEFG" for c in "0123"}
    assert g["F1"] == variants.get("collision_nobootstrap")
    assert g["A2"].horizon == 5 and g["A2"].prioritized and g["A2"].window_end == "clip"
    assert g["G3"].increasing and g["G3"].loss == "ce" and g["G3"].window_end == "extend"
    assert g["E0"].loss == "mse" and g["E0"].output == "collision"
    assert not g["C1"].bootstrap and g["B1"].bootstrap
    # reference forms in every cell; row B's shorter target horizon
    assert all(c.value_estimate == "mean" and c.collision_mse_on == "raw"
               and c.increasing_form == "relu_sum" and c.optim.clip == "per_tensor"
               and c.optim.decay_on == "kernels" for c in g.values())
    assert g["B1"].target_horizon == variants.ROW_B_TARGET_HORIZON < g["B1"].horizon
    assert all(g[r + "1"].target_horizon is None for r in "ACDEFG")


def test_unknown_variant_lists_names():
    with pytest.raises(ValueError, match="collision_nobootstrap"):
        variants.get("ourz")


def test_tyro_parses_config():
    tyro = pytest.importorskip("tyro")
    c = tyro.cli(Config, args=["--horizon", "4", "--planner.num-samples", "64",
                               "--output", "value", "--loss", "mse"])
    assert (c.horizon, c.planner.num_samples, c.output) == (4, 64, "value")


def test_every_choice_field_rejects_a_value_outside_its_choices():
    """The Literal annotations are the one list of choices: each such field, at the top level or
    in a sub-config, refuses a value outside it and names itself."""
    import dataclasses
    import typing
    base = Config()
    checked = 0
    for sub in [None] + [f.name for f in dataclasses.fields(base)
                         if dataclasses.is_dataclass(getattr(base, f.name))]:
        obj = base if sub is None else getattr(base, sub)
        for f, hint in typing.get_type_hints(type(obj)).items():
            if typing.get_origin(hint) is not typing.Literal:
                continue
            # a sub-config is checked as part of its Config, not on its own
            kw = {f: "nonsense"} if sub is None else {
                sub: dataclasses.replace(obj, **{f: "nonsense"})}
            name = f if sub is None else f"{sub}.{f}"
            with pytest.raises(ValueError, match=rf"`{name}`: must be one of"):
                Config(**kw)
            checked += 1
    assert checked == 24
