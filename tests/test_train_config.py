"""train.config: rl-baselines3-zoo-format files (env-id entry + variants) + key=value overrides, validation,
SB3 conversions."""

import pytest

pytest.importorskip("stable_baselines3")  # the rl extra: stable-baselines3, torch, pyyaml
pytest.importorskip("torch")
pytest.importorskip("yaml")

import torch.nn as nn
import yaml

from train.config import (
    ALGOS,
    ENV_ID,
    START_CALLBACK,
    WRAPPER_CALLABLE,
    ConfigError,
    LinearSchedule,
    load_hyperparams,
    parse_override,
    parse_value,
    read_entries,
    sb3_kwargs,
)

ZOO = {"n_timesteps", "policy", "normalize", "n_envs", "env_kwargs", "env_wrapper", "callback", "noise_type", "noise_std"}


@pytest.mark.parametrize("algo", ALGOS)
def test_default_files_load_and_convert(algo):
    cfg = load_hyperparams(algo, "nominal")
    assert cfg["env"]["frame_skip"] == 10
    assert cfg["start"]["zero_init"] is True
    assert cfg["base"] == {"agent": "ZeroFeedforward", "kwargs": {}}
    kw = sb3_kwargs(algo, cfg)
    assert not {"env", "wrapper", "base", "start", "n_envs", "n_timesteps", "scenario", "noise_type", "noise_std"} & set(kw)
    hybrid = load_hyperparams(algo, "nominal", variant="hybrid")
    assert hybrid["base"]["agent"] == "RepetitiveLearningController"


@pytest.mark.parametrize("algo", ALGOS)
def test_files_are_in_the_zoo_format(algo):
    """Keyed by the env id with the zoo's keys; every other key of the entry is a keyword of the algorithm."""
    import inspect

    from train.config import algo_class

    _, data = read_entries(algo)
    entry = data[ENV_ID]
    assert {"n_timesteps", "policy", "normalize", "env_kwargs", "env_wrapper"} <= set(entry)
    assert entry["normalize"] is False and entry["env_kwargs"]["frame_skip"] == 10
    assert [next(iter(w)) for w in entry["env_wrapper"]] == [WRAPPER_CALLABLE]
    assert [next(iter(c)) for c in entry["callback"]] == [START_CALLBACK]
    sb3 = set(inspect.signature(algo_class(algo).__init__).parameters)
    assert set(entry) - ZOO <= sb3
    assert isinstance(entry["n_timesteps"], int)


@pytest.mark.parametrize("text, value", [
    ("1e-3", 1e-3), ("3", 3), ("0.5", 0.5), ("true", True), ("null", None), ("[16, 16]", [16, 16]),
    ("[1e-3, 2]", [1e-3, 2]), ("auto_0.1", "auto_0.1"), ("{pi: [8], qf: [8]}", {"pi": [8], "qf": [8]}),
])
def test_parse_value(text, value):
    assert parse_value(text) == value


def test_a_mapping_override_reads_1e_style_numbers_as_floats_at_any_depth():
    """YAML 1.1 reads ``1e-5`` as a string; inside a mapping or a nested list it must be a float too
    (SB3 would get ``eps="1e-5"``)."""
    v = parse_value("{eps: 1e-5, betas: [9e-1, 2], name: adam, deep: {x: [[1e3]]}}")
    assert v == {"eps": 1e-05, "betas": [0.9, 2], "name": "adam", "deep": {"x": [[1000.0]]}}
    assert type(v["eps"]) is float and type(v["betas"][1]) is int
    cfg = load_hyperparams("sac", "nominal", ["policy_kwargs.optimizer_kwargs={eps: 1e-5}"])
    assert cfg["policy_kwargs"]["optimizer_kwargs"] == {"eps": 1e-05}


def test_overrides_nested_and_typed():
    cfg = load_hyperparams("sac", "nominal", ["learning_rate=1e-4", "policy_kwargs.net_arch=[16,16]",
                                              "env.frame_skip=20", "wrapper.reward_scale=1", "tau=0.01"])
    assert cfg["learning_rate"] == 1e-4
    assert cfg["policy_kwargs"]["net_arch"] == [16, 16]
    assert cfg["env"]["frame_skip"] == 20
    assert cfg["wrapper"]["reward_scale"] == 1.0 and isinstance(cfg["wrapper"]["reward_scale"], float)
    assert cfg["wrapper"]["residual_scale_nm"] == [50.0, 15.0]  # untouched siblings stay


def test_absent_but_valid_keys_are_accepted():
    cfg = load_hyperparams("td3", "nominal", ["policy_delay=3", "target_policy_noise=0.1"])
    assert cfg["policy_delay"] == 3


@pytest.mark.parametrize("item, match", [
    ("lerning_rate=1e-3", "unknown sac hyperparameter"),
    ("policy_kwargs.net_arc=[4]", "unknown policy_kwargs"),
    ("env.frame_skp=5", "unknown env"),
    ("env.scenario=payload", "--scenario"),
    ("wrapper.scale=3", "unknown wrapper"),
    ("rlc.gain=3", "unknown sac hyperparameter"),
    ("start.zero=1", "unknown start"),
    ("base.agent=Eval", "unknown base agent"),
    ("base={agent: RepetitiveLearningController, kwargs: {gain: 1}}", "unknown RepetitiveLearningController keyword"),
    ("batch_size=12.5", "expects an int"),
    ("start.zero_init=1", "expects a bool"),
    ("learning_rate", "key=value"),
    ("=3", "empty key"),
    ("n_envs=0", "n_envs"),
    ("learning_rate.x=3", "not a mapping"),
])
def test_bad_overrides_raise(item, match):
    with pytest.raises(ConfigError, match=match):
        load_hyperparams("sac", "nominal", [item])


def test_ppo_keys_are_not_sac_keys():
    with pytest.raises(ConfigError, match="unknown sac"):
        load_hyperparams("sac", "nominal", ["n_epochs=3"])
    with pytest.raises(ConfigError, match="unknown algo"):
        load_hyperparams("dqn", "nominal")


def _write(path, data):
    path.write_text(yaml.safe_dump(data))
    return path


def test_variant_merges_over_the_env_id_entry(tmp_path):
    f = _write(tmp_path / "sac.yml", {
        ENV_ID: {"learning_rate": 1e-3, "gamma": 0.9, "env_kwargs": {"frame_skip": 10, "scenario": "payload"},
                 "env_wrapper": [{WRAPPER_CALLABLE: {"reward_scale": 0.5, "normalize_obs": True,
                                                     "base": {"agent": "PDTypeILC", "kwargs": {"lead": 1}}}}]},
        "hybrid": {"gamma": 0.99, "env_wrapper": [{WRAPPER_CALLABLE: {
            "reward_scale": 0.1, "base": {"agent": "RepetitiveLearningController", "kwargs": {"kl": 5.0}}}}]}})
    base = load_hyperparams("sac", path=f)
    assert base == {"learning_rate": 1e-3, "gamma": 0.9, "env": {"frame_skip": 10}, "scenario": "payload",
                    "wrapper": {"reward_scale": 0.5, "normalize_obs": True},
                    "base": {"agent": "PDTypeILC", "kwargs": {"lead": 1}}}
    cfg = load_hyperparams("sac", "nominal", ["gamma=0.95"], path=f, variant="hybrid")
    assert cfg["gamma"] == 0.95 and cfg["learning_rate"] == 1e-3 and cfg["scenario"] == "nominal"
    assert cfg["wrapper"] == {"reward_scale": 0.1, "normalize_obs": True}
    assert cfg["base"] == {"agent": "RepetitiveLearningController", "kwargs": {"kl": 5.0}}  # replaced, not merged
    with pytest.raises(ConfigError, match="no variant 'nope'"):
        load_hyperparams("sac", path=f, variant="nope")


def test_malformed_files(tmp_path):
    f = tmp_path / "x.yml"
    f.write_text("nominal: {}\n")
    with pytest.raises(ConfigError, match="dolc_gym/TwoLinkDOB-v0"):
        load_hyperparams("sac", "nominal", path=f)
    with pytest.raises(ConfigError, match="no hyperparameter file"):
        load_hyperparams("sac", "nominal", path=tmp_path / "missing.yml")
    for entry, match in (({"foo": 1}, "foo"), ({"normalize": True}, "normalize must be false"),
                         ({"env_wrapper": ["gym.wrappers.TimeAwareObservation"]}, "not supported"),
                         ({"callback": ["rl_zoo3.callbacks.X"]}, "not supported"),
                         ({"env_wrapper": [{WRAPPER_CALLABLE: {"base": {"agent": "Nope"}}}]}, "unknown base agent")):
        _write(f, {ENV_ID: entry})
        with pytest.raises(ConfigError, match=match):
            load_hyperparams("sac", "nominal", path=f)


def test_unknown_key_names_the_closest_valid_one():
    with pytest.raises(ConfigError, match=r"\['learning_rat'\] \(did you mean 'learning_rate'\?\)"):
        load_hyperparams("tqc", "nominal", ["learning_rat=3e-4"])


def test_sb3_conversions():
    cfg = load_hyperparams("ppo", "nominal", ["learning_rate=lin_1e-3", "clip_range=lin_0.2",
                                              "policy_kwargs.activation_fn=tanh"])
    kw = sb3_kwargs("ppo", cfg)
    assert isinstance(kw["learning_rate"], LinearSchedule) and kw["learning_rate"](0.5) == pytest.approx(5e-4)
    assert kw["clip_range"](1.0) == pytest.approx(0.2)
    assert kw["policy_kwargs"]["activation_fn"] is nn.Tanh
    kw = sb3_kwargs("td3", load_hyperparams("td3", "nominal", ["train_freq=[1, episode]", "noise_std=[0.2, 0.1]"]))
    assert kw["train_freq"] == (1, "episode")
    assert kw["action_noise"]._sigma.tolist() == [0.2, 0.1]
    with pytest.raises(ConfigError, match="activation_fn"):
        sb3_kwargs("ppo", load_hyperparams("ppo", "nominal", ["policy_kwargs.activation_fn=swish"]))
    with pytest.raises(ConfigError, match="lin_"):
        sb3_kwargs("ppo", load_hyperparams("ppo", "nominal", ["learning_rate=fast"]))
    with pytest.raises(ConfigError, match="noise_type"):
        sb3_kwargs("td3", load_hyperparams("td3", "nominal", ["noise_type=pink"]))


def test_parse_override_splits_path():
    assert parse_override("policy_kwargs.net_arch=[4, 4]") == (["policy_kwargs", "net_arch"], [4, 4])
    assert parse_override("a=b=c") == (["a"], "b=c")


# Merge and override semantics (issue 23, item 8): expectations written out by hand from the files.


def test_dotted_override_reaches_the_nested_key_and_creates_missing_mappings():
    cfg = load_hyperparams("sac", "nominal", ["policy_kwargs.optimizer_kwargs.eps=1e-5", "env.frame_skip=20"])
    assert cfg["policy_kwargs"] == {"net_arch": [256, 256, 256], "optimizer_kwargs": {"eps": 1e-5}}
    assert isinstance(cfg["policy_kwargs"]["optimizer_kwargs"]["eps"], float)  # 1e-3 style: a float, not a string
    assert cfg["env"] == {"frame_skip": 20}


def test_an_int_for_a_float_key_comes_back_a_float():
    cfg = load_hyperparams("sac", "nominal", ["gamma=1", "learning_rate=1", "start.initial_std=1"])
    for value in (cfg["gamma"], cfg["learning_rate"], cfg["start"]["initial_std"]):
        assert value == 1.0 and type(value) is float
    assert type(load_hyperparams("sac", "nominal", ["batch_size=64"])["batch_size"]) is int


def test_a_list_override_replaces_the_whole_list():
    cfg = load_hyperparams("sac", "nominal", ["policy_kwargs.net_arch=[16]", "wrapper.residual_scale_nm=[10.0, 5.0]"])
    assert cfg["policy_kwargs"]["net_arch"] == [16]  # not [16, 256, 256]
    assert cfg["wrapper"]["residual_scale_nm"] == [10.0, 5.0]
    cfg = load_hyperparams("crossq", "nominal", ["policy_kwargs.net_arch=[64, 64]"])
    assert cfg["policy_kwargs"]["net_arch"] == [64, 64]  # a list over crossq.yml's {pi: ..., qf: ...}


def test_a_mapping_override_replaces_the_mapping_and_overrides_apply_in_order():
    cfg = load_hyperparams("sac", "nominal", ["base={agent: RepetitiveLearningController}"], variant="hybrid")
    assert cfg["base"] == {"agent": "RepetitiveLearningController"}  # hybrid's memory_filter_hz is gone
    cfg = load_hyperparams("sac", "nominal", ["wrapper.reward_scale=0.2", "wrapper={reward_scale: 0.3}",
                                              "learning_starts=100", "learning_starts=150"])
    assert cfg["wrapper"] == {"reward_scale": 0.3}
    assert cfg["learning_starts"] == 150
    cfg = load_hyperparams("sac", "nominal", ["env.task_kwargs={radius_m: 0.1}"])
    assert cfg["env"] == {"frame_skip": 10, "task_kwargs": {"radius_m": 0.1}}


def test_env_settings_are_set_after_the_overrides():
    cfg = load_hyperparams("sac", "nominal", ["env.frame_skip=20"],
                           env={"frame_skip": 5, "max_joint_error_rad": float("inf")})
    assert cfg["env"] == {"frame_skip": 5, "max_joint_error_rad": float("inf")}


def test_the_sac_hybrid_variant_resolves_to_its_hand_merged_form():
    cfg = load_hyperparams("sac", variant="hybrid")
    assert cfg["gradient_steps"] == 1 and cfg["policy_kwargs"] == {"net_arch": [256, 256]}
    assert cfg["wrapper"] == {"residual_scale_nm": [10.0, 5.0], "include_reference": True, "normalize_obs": True,
                              "reward_scale": 0.01, "base_learning": "separated", "residual_penalty": 0.5,
                              "residual_gate": "evidence"}
    assert cfg["base"] == {"agent": "RepetitiveLearningController", "kwargs": {"memory_filter_hz": 20.0}}
    assert cfg["start"] == {"zero_init": True, "initial_std": 0.041, "warmup": "policy"}
    assert cfg["env"] == {"frame_skip": 10} and cfg["scenario"] == "nominal"
    assert cfg["learning_rate"] == 1.76e-3 and cfg["gamma"] == 0.9 and cfg["tau"] == 0.005


def test_a_variant_merges_mappings_key_by_key_and_replaces_lists_and_the_base(tmp_path):
    f = _write(tmp_path / "sac.yml", {
        ENV_ID: {"policy_kwargs": {"net_arch": [8, 8], "n_critics": 3},
                 "env_wrapper": [{WRAPPER_CALLABLE: {"base": {"agent": "PDTypeILC", "kwargs": {"lead": 1}}}}]},
        "short": {"policy_kwargs": {"net_arch": [4]}},
        "split": {"policy_kwargs": {"net_arch": {"pi": [4], "qf": [16, 16]}}},
        "nobase": {"env_wrapper": [{WRAPPER_CALLABLE: {"base": None}}]},
        "plain": {"env_wrapper": [{WRAPPER_CALLABLE: {"base": {"agent": "ZeroFeedforward"}}}]}})
    assert load_hyperparams("sac", path=f, variant="short")["policy_kwargs"] == {"net_arch": [4], "n_critics": 3}
    assert load_hyperparams("sac", path=f, variant="split")["policy_kwargs"] == {
        "net_arch": {"pi": [4], "qf": [16, 16]}, "n_critics": 3}  # a mapping over a list: the variant's wins
    assert "base" not in load_hyperparams("sac", path=f, variant="nobase")
    assert load_hyperparams("sac", path=f, variant="plain")["base"] == {"agent": "ZeroFeedforward"}  # no lead: 1


@pytest.mark.parametrize("item, names", [
    ("wrapper.reward_scal=1", r"\['reward_scal'\] \(did you mean 'reward_scale'\?\)"),
    ("policy_kwargs.net_arc=[4]", r"\['net_arc'\] \(did you mean 'net_arch'\?\)"),
    ("env.frame_skp=5", r"\['frame_skp'\] \(did you mean 'frame_skip'\?\)"),
    ("policy_kwargs.net_arch[0]=32", r"\['net_arch\[0\]'\] \(did you mean 'net_arch'\?\)"),
    ("gamma=[1, 2", r"override 'gamma=\[1, 2': cannot parse value"),
    ("learning_rate", r"override 'learning_rate' must look like key=value"),
    ("a..b=1", r"override 'a..b=1' has an empty key"),
    ("policy_kwargs.net_arch.pi=[4]", r"policy_kwargs.net_arch is not a mapping; cannot set policy_kwargs.net_arch.pi"),
])
def test_errors_are_one_line_naming_the_field(item, names):
    with pytest.raises(ConfigError, match=names) as info:
        load_hyperparams("sac", "nominal", [item])
    assert "\n" not in str(info.value)
