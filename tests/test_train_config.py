"""train.config: YAML default + scenario override + key=value overrides, validation, SB3 conversions."""

import pytest

pytest.importorskip("stable_baselines3")  # the rl extra: stable-baselines3, torch, pyyaml
pytest.importorskip("torch")
pytest.importorskip("yaml")

import torch.nn as nn

from train.config import ALGOS, ConfigError, LinearSchedule, load_hyperparams, parse_override, parse_value, sb3_kwargs


@pytest.mark.parametrize("algo", ALGOS)
def test_default_files_load_and_convert(algo):
    cfg = load_hyperparams(algo, "nominal")
    assert cfg["env"]["frame_skip"] == 10
    assert cfg["zero_init"] is True
    kw = sb3_kwargs(algo, cfg)
    assert not {"env", "wrapper", "rlc", "n_envs", "zero_init", "noise_type", "noise_std"} & set(kw)


@pytest.mark.parametrize("text, value", [
    ("1e-3", 1e-3), ("3", 3), ("0.5", 0.5), ("true", True), ("null", None), ("[16, 16]", [16, 16]),
    ("[1e-3, 2]", [1e-3, 2]), ("auto_0.1", "auto_0.1"), ("{pi: [8], qf: [8]}", {"pi": [8], "qf": [8]}),
])
def test_parse_value(text, value):
    assert parse_value(text) == value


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
    ("rlc.gain=3", "unknown rlc"),
    ("batch_size=12.5", "expects an int"),
    ("zero_init=1", "expects a bool"),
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


def test_scenario_entry_merges_over_default(tmp_path):
    f = tmp_path / "sac.yml"
    f.write_text("default:\n  learning_rate: 1.0e-3\n  gamma: 0.9\n  wrapper: {reward_scale: 0.5, normalize_obs: true}\n"
                 "payload+coulomb:\n  gamma: 0.99\n  wrapper: {reward_scale: 0.1}\n")
    base = load_hyperparams("sac", "nominal", path=f)
    assert base == {"learning_rate": 1e-3, "gamma": 0.9, "wrapper": {"reward_scale": 0.5, "normalize_obs": True}}
    cfg = load_hyperparams("sac", "payload+coulomb", ["gamma=0.95"], path=f)
    assert cfg["gamma"] == 0.95 and cfg["learning_rate"] == 1e-3
    assert cfg["wrapper"] == {"reward_scale": 0.1, "normalize_obs": True}


def test_malformed_files(tmp_path):
    f = tmp_path / "x.yml"
    f.write_text("nominal: {}\n")
    with pytest.raises(ConfigError, match="default"):
        load_hyperparams("sac", "nominal", path=f)
    with pytest.raises(ConfigError, match="no hyperparameter file"):
        load_hyperparams("sac", "nominal", path=tmp_path / "missing.yml")
    f.write_text("default:\n  foo: 1\n")
    with pytest.raises(ConfigError, match="foo"):
        load_hyperparams("sac", "nominal", path=f)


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


def test_base_rlc_sections_apply_only_to_the_hybrid(tmp_path):
    f = tmp_path / "sac.yml"
    f.write_text("default:\n  gamma: 0.9\n  wrapper: {reward_scale: 0.5}\n"
                 "  base_rlc: {wrapper: {reward_scale: 0.2}, rlc: {kl: 10.0}}\n"
                 "payload:\n  gamma: 0.8\n  base_rlc: {gamma: 0.7}\n")
    assert load_hyperparams("sac", "payload", path=f) == {"gamma": 0.8, "wrapper": {"reward_scale": 0.5}}
    assert load_hyperparams("sac", "payload", path=f, base="rlc") == {
        "gamma": 0.7, "wrapper": {"reward_scale": 0.2}, "rlc": {"kl": 10.0}}
    assert load_hyperparams("sac", "payload", ["gamma=0.5"], path=f, base="rlc")["gamma"] == 0.5
    f.write_text("default:\n  base_rlc: {wrapper: {scale: 1.0}}\n")
    with pytest.raises(ConfigError, match="unknown wrapper"):
        load_hyperparams("sac", "nominal", path=f)  # checked even without --base rlc


def test_shipped_hybrid_defaults():
    cfg = load_hyperparams("sac", "nominal", base="rlc")
    assert cfg["wrapper"]["residual_scale_nm"] == [10.0, 5.0]
    assert cfg["rlc"] == {"memory_filter_hz": 20.0}
    assert load_hyperparams("sac", "nominal")["rlc"] == {}
