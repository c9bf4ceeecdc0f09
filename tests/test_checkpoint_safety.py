"""Run directories load without un-pickling: weights in policy.pt, a JSON description, validated.

A crafted SB3 ``model.zip`` (whose loader un-pickles) is refused unless ``trust_pickle=True``; the
policy rebuilt from ``policy.pt`` + ``agent.json`` acts bit for bit as the trained model; tampered
files raise errors naming the file and field.
"""

import base64
import json
import pathlib
import pickle
import shutil
import zipfile

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")  # the rl extra
torch = pytest.importorskip("torch")
yaml = pytest.importorskip("yaml")

from rundir_edits import edit_json, edit_yaml, rehash  # noqa: E402

import dolc_gym  # noqa: E402
from baselines import CheckpointError, RepetitiveLearningController, run_trials  # noqa: E402
from train import evaluate as evaluate_mod  # noqa: E402
from train.agents import ResidualPolicyAgent, UnsafeCheckpointError  # noqa: E402
from train.residual import TrainArgs, train_run  # noqa: E402
from train.rundir import POLICY_FILE, write_manifest  # noqa: E402
from train.wrappers import policy_observation, residual_torque  # noqa: E402

TINY = {
    "sac": ["policy_kwargs.net_arch=[16,16]", "learning_starts=50", "batch_size=32", "gradient_steps=1",
            "buffer_size=2000"],
    "ppo": ["policy_kwargs.net_arch=[16,16]", "n_steps=200", "batch_size=50", "n_epochs=2"],
}


class _Touch:
    """Pickles to ``Path.touch(marker)``: un-pickling it creates the marker file."""

    def __init__(self, marker):
        self.marker = pathlib.Path(marker)

    def __reduce__(self):
        return pathlib.Path.touch, (self.marker,)


def _train(algo, runs_dir):
    return train_run(TrainArgs(algo=algo, trials=2, seed=5, runs_dir=str(runs_dir), progress=False,
                               override=TINY[algo], greedy=False))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    return {algo: _train(algo, root) for algo in ("ppo", "sac")}


def _copy(run, tmp_path, name="run"):
    return pathlib.Path(shutil.copytree(run.run_dir, tmp_path / name))


def _old_style_agent_json(run_dir):
    """agent.json as written before policy.pt existed (adapter settings only)."""
    cfg = json.loads((run_dir / "agent.json").read_text())
    return {k: cfg[k] for k in ("algo", "base", "residual_scale_nm", "include_reference", "normalize_obs")}


def _crafted_model_zip(path, marker):
    """An SB3-style archive whose ``data`` entry carries a pickle payload (SB3 cloudpickle-loads it)."""
    payload = base64.b64encode(pickle.dumps(_Touch(marker))).decode()
    data = {"policy_class": {":type:": "<class 'abc.ABCMeta'>", ":serialized:": payload}}
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("data", json.dumps(data))
        z.writestr("_stable_baselines3_version", "2.9.2")


def _obs_batch(n=512):
    rng = np.random.default_rng(0)
    return (3.0 * rng.standard_normal((n, 14))).astype(np.float32)


# -- (a) a crafted model.zip never runs -------------------------------------------------------------
def test_crafted_model_zip_is_refused_and_never_unpickled(runs, tmp_path):
    d = tmp_path / "old"
    d.mkdir()
    shutil.copy(runs["ppo"].run_dir / "config.yaml", d / "config.yaml")  # a valid config
    (d / "agent.json").write_text(json.dumps(_old_style_agent_json(runs["ppo"].run_dir)))
    marker = tmp_path / "pwned"
    _crafted_model_zip(d / "model.zip", marker)

    with pytest.raises(UnsafeCheckpointError, match=r"model\.zip.*trust_pickle=True.*--trust-pickle"):
        ResidualPolicyAgent.load(d)
    with pytest.raises(CheckpointError, match="un-pickling"):
        evaluate_mod.evaluate(d, 1, write=False)
    with pytest.raises(UnsafeCheckpointError):
        evaluate_mod.main([str(d), "--trials", "1", "--no-progress"])
    assert not marker.exists()

    # the payload is live: the old path (explicitly trusted) does run it
    with pytest.raises(Exception):
        ResidualPolicyAgent.load(d, trust_pickle=True)
    assert marker.exists()


def test_crafted_model_zip_beside_a_new_run_dir_is_never_read(runs, tmp_path):
    d = _copy(runs["ppo"], tmp_path)
    marker = tmp_path / "pwned"
    _crafted_model_zip(d / "model.zip", marker)
    for trust in (False, True):
        agent = ResidualPolicyAgent.load(d, trust_pickle=trust)
        assert agent.model is None
    assert not marker.exists()


# -- (b) old-style run directories: only with trust_pickle, and convertible -------------------------
def test_trust_pickle_loads_a_genuine_old_run_dir_and_converts_it(runs, tmp_path, capsys):
    run = runs["sac"]
    d = tmp_path / "old"
    d.mkdir()
    shutil.copy(run.run_dir / "config.yaml", d / "config.yaml")
    shutil.copy(run.run_dir / "train_metrics.csv", d / "train_metrics.csv")
    (d / "agent.json").write_text(json.dumps(_old_style_agent_json(run.run_dir)))
    run.model.save(d / "model.zip")

    with pytest.raises(UnsafeCheckpointError):
        ResidualPolicyAgent.load(d)
    obs = _obs_batch()
    want = run.model.predict(obs, deterministic=True)[0]
    old = ResidualPolicyAgent.load(d, trust_pickle=True)
    assert old.model is not None and old.name == "sac_residual_fb_dob"
    assert np.array_equal(old.policy.predict(obs, deterministic=True)[0], want)
    assert old.env_timing == {"frame_skip": 10, "sim_dt_s": pytest.approx(1e-3), "control_dt_s": 0.01,
                              "steps_per_trial": 200}

    evaluate_mod.main([str(d), "--trials", "1", "--no-progress", "--trust-pickle"])
    assert "evaluation Cartesian RMS" in capsys.readouterr().out
    from bench.cli import main as bench_main  # dolc-bench --trust-pickle too (issue 25 item 10)

    argv = ["--methods", "pretrained", "--pretrained", str(d), "--scenarios", "nominal", "--seeds", "1", "--trials",
            "1", "--workers", "1", "--quiet", "--no-plots", "--results-dir", str(tmp_path / "res")]
    assert bench_main([*argv, "--name", "refused"]) == 1
    assert bench_main([*argv, "--name", "trusted", "--trust-pickle"]) == 0
    assert (tmp_path / "res" / "trusted" / "per_trial.csv").read_text().count("pretrained@100Hz") == 1

    old.save(d)  # conversion: policy.pt + a full agent.json; model.zip is left but never read again
    (d / "model.zip").write_bytes(b"not a zip any more")
    new = ResidualPolicyAgent.load(d)
    assert new.model is None
    assert np.array_equal(new.policy.predict(obs, deterministic=True)[0], want)


# -- (c) bit-identical round trip ---------------------------------------------------------------------
@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_reloaded_policy_acts_bit_identically(runs, algo):
    run = runs[algo]
    d = run.run_dir
    names = {p.name for p in d.iterdir()}
    assert {"policy.pt", "agent.json", "config.yaml"} <= names and "model.zip" not in names
    assert not any(n.endswith((".pkl", ".pickle", ".zip")) for n in names)
    torch.load(d / POLICY_FILE, weights_only=True)  # tensors only

    rng_before = torch.get_rng_state()
    agent = ResidualPolicyAgent.load(d)
    assert torch.equal(torch.get_rng_state(), rng_before)  # rebuilding leaves the caller's RNG alone
    assert agent.model is None and agent.name == f"{algo}_residual_fb_dob"
    assert type(agent.policy) is type(run.model.policy)

    obs = _obs_batch()
    want = run.model.predict(obs, deterministic=True)[0]
    got = agent.policy.predict(obs, deterministic=True)[0]
    assert np.array_equal(got, want) and got.dtype == want.dtype
    assert np.any(want != 0.0) and len(np.unique(want[:, 0])) > 1  # trained, not the zero-init policy

    env = gym.make(dolc_gym.ENV_ID, frame_skip=10)
    env_obs, info = env.reset(seed=0)
    agent.begin_trial(info)
    for _ in range(20):
        tau = agent.act(env_obs, info)
        a = run.model.predict(policy_observation(env_obs), deterministic=True)[0]
        assert np.array_equal(tau, residual_torque(a, agent.residual_scale_nm)[0])
        env_obs, *_, info = env.step(tau)


# -- (d) tampered files -------------------------------------------------------------------------------
def _not_a_state_dict(d):
    torch.save([torch.zeros(3)], d / POLICY_FILE)
    rehash(d)


def _pickle_payload_in_policy_pt(d):
    torch.save({"x": _Touch(d.parent / "pwned_pt")}, d / POLICY_FILE)
    rehash(d)


def _missing_tensor(d):
    state = torch.load(d / POLICY_FILE, weights_only=True)
    state.pop("action_net.weight")
    torch.save(state, d / POLICY_FILE)
    rehash(d)


def _wrong_shape(d):
    state = torch.load(d / POLICY_FILE, weights_only=True)
    state["action_net.bias"] = torch.zeros(3)
    torch.save(state, d / POLICY_FILE)
    rehash(d)


def _appended_bytes(d):
    with open(d / POLICY_FILE, "ab") as fh:
        fh.write(b"\0")


def _agent(fn):
    return lambda d: edit_json(d / "agent.json", fn)


def _config(fn):
    return lambda d: edit_yaml(d / "config.yaml", fn)


TAMPER = {
    "policy_pt_not_a_state_dict": (_not_a_state_dict, r"policy\.pt: not a state dict"),
    "policy_pt_pickle_payload": (_pickle_payload_in_policy_pt, r"policy\.pt: not a weights-only torch file"),
    "policy_pt_missing_tensor": (_missing_tensor, r"policy\.pt: tensors do not match.*action_net\.weight"),
    "policy_pt_wrong_shape": (_wrong_shape, r"policy\.pt: tensor shapes.*action_net\.bias"),
    "policy_pt_hash": (_appended_bytes, r"policy\.pt: SHA-256 does not match agent\.json"),
    "missing_policy_pt": (lambda d: (d / POLICY_FILE).unlink(), r"no policy\.pt"),
    "policy_class": (_agent(lambda c: c["policy"].__setitem__("class", "builtins.eval")),
                     r"agent\.json policy\.class: 'builtins\.eval' is not an allowed ppo policy class"),
    "policy_class_of_other_algo": (_agent(lambda c: c["policy"].__setitem__("class", "SACPolicy")), r"policy\.class"),
    "activation_fn": (_agent(lambda c: c["policy"]["kwargs"].__setitem__("activation_fn", "os.system")),
                      r"policy\.kwargs\.activation_fn: 'os\.system' is not allowed"),
    "unknown_kwarg": (_agent(lambda c: c["policy"]["kwargs"].__setitem__("__class__", 1)), r"policy\.kwargs: unknown"),
    "observation_space": (_agent(lambda c: c["policy"]["observation_space"].__setitem__("shape", [10])),
                          r"observation_space\.low"),
    "action_space": (_agent(lambda c: c["policy"]["action_space"].__setitem__("high", [5.0, 5.0])), r"action_space"),
    "agent_frame_skip": (_agent(lambda c: c["env_timing"].__setitem__("frame_skip", 20)),
                         r"agent\.json env_timing: frame_skip=20"),
    "agent_frame_skip_and_dt": (_agent(lambda c: c["env_timing"].update(frame_skip=20, control_dt_s=0.02)),
                                r"agent\.json env_timing\.frame_skip=20 disagrees with config\.yaml env_kwargs\.frame_skip=10"),
    "config_frame_skip": (_config(lambda c: c["env_kwargs"].__setitem__("frame_skip", 5)),
                          r"env_timing\.frame_skip=10 disagrees with config\.yaml env_kwargs\.frame_skip=5"),
    "config_control_dt": (_config(lambda c: c.__setitem__("control_dt_s", 0.005)), r"config\.yaml control_dt_s=0\.005"),
    "agent_normalize_obs": (_agent(lambda c: c.__setitem__("normalize_obs", False)),
                            r"agent\.json: normalize_obs=False .*obs_scale"),
    "agent_normalize_obs_and_scale": (
        _agent(lambda c: c.update(normalize_obs=False, obs_scale=[1.0] * 14)),
        r"agent\.json normalize_obs=False disagrees with config\.yaml hyperparams\.wrapper\.normalize_obs=True"),
    "config_normalize_obs": (_config(lambda c: c["hyperparams"]["wrapper"].__setitem__("normalize_obs", False)),
                             r"config\.yaml hyperparams\.wrapper\.normalize_obs=False"),
    "normalize_obs_not_bool": (_agent(lambda c: c.__setitem__("normalize_obs", "yes")),
                               r"agent\.json: field 'normalize_obs' must be a bool"),
    "include_reference": (_agent(lambda c: c.__setitem__("include_reference", False)),
                          r"include_reference=False \(\(10,\)\)"),
    "config_residual_scale": (_config(lambda c: c["hyperparams"]["wrapper"].__setitem__("residual_scale_nm", [5, 5])),
                              r"residual_scale_nm"),
    "config_algo": (_config(lambda c: c.__setitem__("algo", "sac")), r"agent\.json algo='ppo' disagrees with config\.yaml"),
    "format_version": (_agent(lambda c: c.__setitem__("format_version", 99)), r"format_version 99"),
    "corrupt_agent_json": (lambda d: (d / "agent.json").write_text("{"), r"agent\.json: corrupt"),
}


@pytest.mark.parametrize("case", list(TAMPER))
def test_tampered_run_dir_raises_naming_the_field(runs, tmp_path, case):
    d = _copy(runs["ppo"], tmp_path)
    tamper, match = TAMPER[case]
    tamper(d)
    with pytest.raises(CheckpointError, match=r"(changed since the run wrote it|listed in manifest\.json but missing)"):
        ResidualPolicyAgent.load(d)  # the manifest names the file first
    write_manifest(d)  # re-bound, as a forger (or a directory without a manifest) would be: the field checks hold
    with pytest.raises(CheckpointError, match=match):
        ResidualPolicyAgent.load(d)
    assert not (tmp_path / "pwned_pt").exists()


def test_hybrid_base_memory_must_match_the_policy_timing(runs, tmp_path):
    d = _copy(runs["ppo"], tmp_path)
    rlc = RepetitiveLearningController()
    run_trials(gym.make(dolc_gym.ENV_ID, frame_skip=20), rlc, 1, seed=0)  # 100 steps per trial, not 200
    rlc.save(d / "base_rlc.npz")
    edit_json(d / "agent.json", lambda c: c.__setitem__("base", "rlc"))
    edit_yaml(d / "config.yaml", lambda c: c.__setitem__("base", "rlc"))
    write_manifest(d)
    with pytest.raises(CheckpointError, match=r"base_rlc\.npz holds a memory of 100 steps.*steps_per_trial is 200"):
        ResidualPolicyAgent.load(d)


def test_env_at_another_control_step_is_refused(runs):
    agent = ResidualPolicyAgent.load(runs["ppo"].run_dir)
    _, info = gym.make(dolc_gym.ENV_ID, frame_skip=5).reset(seed=0)
    with pytest.raises(CheckpointError, match="frame_skip=10"):
        agent.begin_trial(info)


def test_save_refuses_what_it_cannot_describe_without_pickle(runs, tmp_path):
    import torch.nn as nn

    agent = ResidualPolicyAgent.load(runs["ppo"].run_dir)
    agent.policy.activation_fn = type("MyAct", (nn.Module,), {})
    with pytest.raises(ValueError, match="activation_fn"):
        agent.save(tmp_path / "out")
    assert not (tmp_path / "out").exists()
