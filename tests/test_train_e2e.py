"""train.residual / train.evaluate / train.agents: tiny end-to-end runs, reproducibility, zero-init exactness."""

import csv
import json

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")  # the rl extra: stable-baselines3, torch, pyyaml
pytest.importorskip("torch")
pytest.importorskip("yaml")

import yaml

import dolc_gym
from baselines import CheckpointError, RepetitiveLearningController, ZeroFeedforward, run_trials
from baselines.runner import flatten_metrics
from train.agents import FrozenLearner, ResidualPolicyAgent
from train.config import load_hyperparams
from train.evaluate import compare_baselines, evaluate
from train.residual import TrainArgs, make_model, make_training_env, parse_args, train_run
from train.warmup import last_policy_layer
from train.wrappers import make_residual_env

#: Small networks and short warm-ups: each run takes a few seconds.
TINY = {
    "sac": ["policy_kwargs.net_arch=[16,16]", "learning_starts=50", "batch_size=32", "gradient_steps=1",
            "buffer_size=2000"],
    "td3": ["policy_kwargs.net_arch=[16,16]", "learning_starts=50", "batch_size=32", "gradient_steps=1",
            "buffer_size=2000"],
    "ppo": ["policy_kwargs.net_arch=[16,16]", "n_steps=200", "batch_size=50", "n_epochs=2"],
    "tqc": ["policy_kwargs.net_arch=[16,16]", "learning_starts=50", "batch_size=32", "gradient_steps=1",
            "buffer_size=2000", "policy_kwargs.n_quantiles=5"],
    "crossq": ["policy_kwargs.net_arch={pi: [16, 16], qf: [16, 16]}", "learning_starts=50", "batch_size=32",
               "gradient_steps=1", "buffer_size=2000"],
}
RUN_TRIALS_COLUMNS = ["trial", "cartesian_rms_m", "cartesian_mean_m", "cartesian_max_m", "joint_rms_rad_1",
                      "joint_rms_rad_2", "torque_rms_nm_1", "torque_rms_nm_2", "torque_saturated_steps",
                      "ff_saturated_steps", "n_samples", "diverged", "memory_restored", "executions"]


def flat(metrics):
    """Trial metrics as comparable values, without the ledger's count (parallel envs are parallel plants)."""
    return [{k: v for k, v in flatten_metrics(m).items() if k != "executions"} for m in metrics]


def tiny_args(algo, tmp_path, **kw):
    kw.setdefault("trials", 2)
    override = TINY[algo] + kw.pop("override", [])
    return TrainArgs(algo=algo, runs_dir=str(tmp_path), progress=False, override=override, **kw)


def read_csv(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def env_of(run_dir):
    cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
    return gym.make(dolc_gym.ENV_ID, **cfg["env_kwargs"])


@pytest.fixture(scope="module")
def sac_run(tmp_path_factory):
    return train_run(tiny_args("sac", tmp_path_factory.mktemp("runs"), seed=3))


@pytest.mark.parametrize("algo", ["sac", "td3", "ppo", "tqc", "crossq"])
def test_tiny_run_writes_every_artifact(algo, tmp_path):
    res = train_run(tiny_args(algo, tmp_path, seed=1, eval_trials=2))
    d = res.run_dir
    assert d.parent == tmp_path and d.name.startswith(f"nominal__{algo}__fb_dob__1__")
    for name in ("config.yaml", "versions.json", "policy.pt", "agent.json", "base.npz", "train_metrics.csv",
                 "summary.json", "eval_metrics.csv", "eval_summary.json"):
        assert (d / name).is_file(), name
    assert not (d / "model.zip").exists()  # nothing in a run directory needs pickle
    cfg = yaml.safe_load((d / "config.yaml").read_text())
    assert cfg["seed"] == 1 and cfg["eval_seed"] == 10_001 and cfg["trials"] == 2
    assert cfg["steps_per_trial"] == 200 and cfg["control_dt_s"] == pytest.approx(0.01)
    assert cfg["hyperparams"]["policy_kwargs"]["net_arch"] in ([16, 16], {"pi": [16, 16], "qf": [16, 16]})
    v = json.loads((d / "versions.json").read_text())
    assert {"python", "numpy", "torch", "stable_baselines3", "gymnasium", "dolc_gym", "git"} <= set(v)
    assert v["torch_threads"] == 1
    rows = read_csv(d / "train_metrics.csv")
    assert [int(r["trial"]) for r in rows] == [1, 2]
    assert list(rows[0])[:len(RUN_TRIALS_COLUMNS)] == RUN_TRIALS_COLUMNS
    assert [int(r["env_steps"]) for r in rows] == [200, 400]
    assert res.model.num_timesteps == 400
    ev = read_csv(d / "eval_metrics.csv")
    assert list(ev[0]) == RUN_TRIALS_COLUMNS and len(ev) == 2
    s = json.loads((d / "summary.json").read_text())
    assert s["trials"] == 2 and len(s["cartesian_rms_mm"]) == 2 and len(s["greedy_cartesian_rms_mm"]) == 2
    assert cfg["base"] == {"agent": "ZeroFeedforward", "kwargs": {}}
    assert json.loads((d / "agent.json").read_text())["base"] == {"agent": "ZeroFeedforward", "kwargs": {},
                                                                    "file": "base.npz"}
    assert ResidualPolicyAgent.load(d).name == f"{algo}_residual_fb_dob"


def test_load_and_evaluate_reproduce_the_saved_policy_exactly(sac_run):
    """The in-memory policy stepped through the wrapper == the policy loaded from disk through the adapter."""
    d, model = sac_run.run_dir, sac_run.model
    cfg = yaml.safe_load((d / "config.yaml").read_text())
    env = make_residual_env(cfg["env_kwargs"], **cfg["hyperparams"]["wrapper"])
    actions, metrics = [], []
    for k in range(2):
        obs, _ = env.reset(seed=cfg["eval_seed"] if k == 0 else None)
        while True:
            a, _ = model.predict(obs, deterministic=True)
            obs, _, te, tr, info = env.step(a)
            actions.append(info["tau_applied"])
            if te or tr:
                metrics.append(info["trial_metrics"])
                break
    log = evaluate(d, 2, record_series=True)
    loaded = np.concatenate([s["tau_ff"][1::10] for s in log.series])  # the held torque of each 10 ms step
    np.testing.assert_array_equal(loaded, np.array(actions))
    assert np.any(loaded != 0.0)
    assert flat(log.metrics) == flat(metrics)
    rows = read_csv(d / "eval_metrics.csv")
    assert [float(r["cartesian_rms_m"]) for r in rows] == [m["cartesian_rms_m"] for m in metrics]


def test_same_seed_same_run(sac_run, tmp_path):
    again = train_run(tiny_args("sac", tmp_path, seed=3))
    assert flat(again.log.metrics) == flat(sac_run.log.metrics)
    a = read_csv(again.run_dir / "train_metrics.csv")
    b = read_csv(sac_run.run_dir / "train_metrics.csv")
    drop = ("wall_s",)
    assert [{k: v for k, v in r.items() if k not in drop} for r in a] == \
           [{k: v for k, v in r.items() if k not in drop} for r in b]


def untrained(algo, variant, tmp_path, seed=0):
    args = tiny_args(algo, tmp_path, variant=variant, seed=seed)
    cfg = load_hyperparams(algo, "nominal", args.override, variant=variant)
    return make_model(args, cfg, make_training_env(args, cfg)), cfg


@pytest.mark.parametrize("algo", ["sac", "td3", "ppo", "tqc", "crossq"])
def test_zero_init_policy_is_exactly_the_feedback_base(algo, tmp_path):
    """Deterministic zero-initialised policy, first trial: metrics identical to zero feed-forward."""
    model, cfg = untrained(algo, None, tmp_path)
    layer = last_policy_layer(model)
    assert not layer.weight.any() and not layer.bias.any()
    env_kw = {**cfg["env"], "scenario": "nominal"}
    got = run_trials(gym.make(dolc_gym.ENV_ID, **env_kw), ResidualPolicyAgent(model), 1, seed=0)
    ref = run_trials(gym.make(dolc_gym.ENV_ID, **env_kw), ZeroFeedforward(), 1, seed=0)
    assert flat(got.metrics) == flat(ref.metrics)


@pytest.mark.parametrize("algo", ["sac", "ppo"])
def test_zero_init_hybrid_is_exactly_the_learning_controller(algo, tmp_path):
    """The hybrid variant: trials 1 and 2 identical to its learning controller alone."""
    model, cfg = untrained(algo, "hybrid", tmp_path)
    env_kw = {**cfg["env"], "scenario": "nominal"}
    kw = cfg["base"]["kwargs"]
    agent = ResidualPolicyAgent(model, RepetitiveLearningController(**kw), freeze_base=False)
    got = run_trials(gym.make(dolc_gym.ENV_ID, **env_kw), agent, 2, seed=0)
    ref = run_trials(gym.make(dolc_gym.ENV_ID, **env_kw), RepetitiveLearningController(**kw), 2, seed=0)
    assert flat(got.metrics) == flat(ref.metrics)


def test_zero_init_wrapper_path_matches_base(tmp_path):
    """Through the training wrapper too: deterministic zero-init actions give the base's first trial."""
    model, cfg = untrained("td3", None, tmp_path)
    env = make_residual_env({**cfg["env"], "scenario": "nominal"}, base=cfg["base"], **cfg["wrapper"])
    obs, _ = env.reset(seed=0)
    while True:
        obs, _, te, tr, info = env.step(model.predict(obs, deterministic=True)[0])
        assert not info["tau_applied"].any()
        if te or tr:
            break
    ref = run_trials(gym.make(dolc_gym.ENV_ID, **cfg["env"]), ZeroFeedforward(), 1, seed=0)
    assert flat([info["trial_metrics"]]) == flat(ref.metrics)


def test_hybrid_run_saves_the_learning_controller_and_freezes_it(tmp_path):
    res = train_run(tiny_args("sac", tmp_path, variant="hybrid", trials=2, seed=0))
    d = res.run_dir
    assert d.name.startswith("nominal__sac__rlc__0__")
    rlc = RepetitiveLearningController.load(d / "base.npz")
    assert rlc.memory_filter_hz == 20.0
    assert rlc.trials_seen == 2 and rlc.memory.shape == (200, 2)
    log = evaluate(d, 3)  # nominal: identical trials; frozen base -> identical metrics
    rms = log.column("cartesian_rms_m")
    assert rms[0] == rms[1] == rms[2]
    log = evaluate(d, 3, freeze_base=False, write=False)  # the base keeps learning
    assert len(set(log.column("cartesian_rms_m").tolist())) == 3


def test_compare_writes_the_learning_controller_on_the_same_trials(sac_run):
    d = sac_run.run_dir
    logs = compare_baselines(d, 2, seed=10_003)
    env = env_of(d)
    ref = run_trials(env, RepetitiveLearningController(), 2, seed=3)
    assert flat(logs["rlc_train"].metrics) == flat(ref.metrics)
    for name in ("per_trial.csv", "table.md", "summary.json", "config.json"):  # the benchmark's layout
        assert (d / "compare" / name).is_file()
    table = (d / "compare" / "table.md").read_text()
    assert "rlc@100Hz" in table and "fb_dob@100Hz" in table and "sac_residual(fb_dob)@100Hz" in table
    assert "nominal, training trials" in table and "nominal, held-out" in table
    frozen = logs["rlc_eval"].column("cartesian_rms_m")
    assert frozen[0] == frozen[1]  # frozen after 2 trials, nominal trials identical


def test_ppo_two_envs_share_one_trial_sequence(tmp_path):
    res = train_run(tiny_args("ppo", tmp_path, trials=4, seed=2, override=["n_envs=2", "n_steps=200"],
                               scenario="nonrepeating"))
    rows = read_csv(res.run_dir / "train_metrics.csv")
    assert [int(r["trial"]) for r in rows] == [1, 2, 3, 4]
    assert res.model.num_timesteps == 800


def test_vec_env_seeding_gives_the_single_env_trials(tmp_path):
    """make_vec_env + SB3's VecEnv.seed(s) (env rank gets s + rank): global trial k == run_trials' trial k."""
    args = tiny_args("ppo", tmp_path, seed=7, scenario="nonrepeating+param_shift")
    cfg = load_hyperparams("ppo", args.scenario, args.override + ["n_envs=2"])
    vec = make_training_env(args, cfg)
    vec.seed(7)
    vec.reset()
    got = {}
    while len(got) < 4:
        _, _, _, infos = vec.step(np.zeros((2, 2), dtype=np.float32))
        got.update({i["trial"]: i["trial_metrics"] for i in infos if "trial_metrics" in i})
    ref = run_trials(gym.make(dolc_gym.ENV_ID, frame_skip=10, scenario=args.scenario), ZeroFeedforward(), 4, seed=7)
    assert flat([got[k] for k in range(4)]) == flat(ref.metrics)
    assert len({m["cartesian_rms_m"] for m in ref.metrics}) == 4  # the trials do differ


def test_rlc_base_refuses_parallel_envs(tmp_path):
    with pytest.raises(ValueError, match="n_envs=1"):
        train_run(tiny_args("ppo", tmp_path, variant="hybrid", override=["n_envs=2"]))


@pytest.mark.parametrize("kw, match", [({"algo": "dqn"}, "algo"), ({"scenario": "payload+bogus"}, "bogus"),
                                       ({"variant": "nope"}, "no variant"), ({"trials": 0}, "trials"),
                                       ({"eval_trials": -1}, "eval_trials"), ({"torch_threads": 0}, "torch_threads")])
def test_train_args_validate(kw, match, tmp_path):
    args = TrainArgs(**{"runs_dir": str(tmp_path), **kw})
    with pytest.raises(ValueError, match=match):
        train_run(args)
    assert not list(tmp_path.iterdir())


def test_cli_parsing():
    a = parse_args(["--algo", "ppo", "--scenario", "payload", "--variant", "hybrid", "--trials", "7", "--seed", "4",
                    "--override", "gamma=0.9", "n_epochs=3", "--no-progress"])
    assert (a.algo, a.scenario, a.variant, a.trials, a.seed, a.progress) == ("ppo", "payload", "hybrid", 7, 4, False)
    assert a.override == ["gamma=0.9", "n_epochs=3"]


def test_adapter_validates_and_load_errors(sac_run, tmp_path):
    with pytest.raises(ValueError, match="base must be a baselines Agent"):
        ResidualPolicyAgent(sac_run.model, "rlc")
    with pytest.raises(CheckpointError, match="agent.json"):
        ResidualPolicyAgent.load(tmp_path)


def test_frozen_learner_restores_state():
    env = gym.make(dolc_gym.ENV_ID, frame_skip=10)
    rlc = RepetitiveLearningController()
    run_trials(env, rlc, 2, seed=0)
    before = rlc.memory.copy()
    log = run_trials(env, FrozenLearner(rlc), 2, seed=0)
    assert log.metrics[0]["cartesian_rms_m"] == log.metrics[1]["cartesian_rms_m"]
    ref = run_trials(gym.make(dolc_gym.ENV_ID, frame_skip=10), RepetitiveLearningController(), 3, seed=0)
    assert log.metrics[0]["cartesian_rms_m"] == ref.metrics[2]["cartesian_rms_m"]
    np.testing.assert_array_equal(FrozenLearner(rlc)._state["memory"], rlc.memory)
    assert before.shape == rlc.memory.shape


@pytest.mark.parametrize("algo", ["sac", "tqc", "crossq", "ppo"])
def test_gsde_is_reachable_and_starts_at_the_base(algo, tmp_path):
    """use_sde: true (gSDE) trains; the zero-initialised greedy trial 1 is still feedback + DOB exactly."""
    res = train_run(tiny_args(algo, tmp_path, trials=1, override=["use_sde=true"]))
    ref = run_trials(gym.make(dolc_gym.ENV_ID, frame_skip=10), ZeroFeedforward(), 1, seed=0).metrics[0]
    assert res.log.metrics[0]["greedy_cartesian_rms_m"] == ref["cartesian_rms_m"]
    assert res.model.use_sde
