"""A residual on any base agent: zero residual == the base bit for bit (every base), base checkpoints through
the Agent protocol, the policy warm-up (never uniform torques), greedy base learning, and the hybrid not worse
than its base on a short run (slow)."""

import copy
import json

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")  # the rl extra
pytest.importorskip("torch")
pytest.importorskip("yaml")

import dolc_gym
from baselines import CheckpointError, RepetitiveLearningController, ZeroFeedforward, run_trials
from baselines.runner import flatten_metrics
from train.agents import ResidualPolicyAgent
from train.bases import BASE_AGENTS, BaseSpecError, load_base, make_base, normalize_spec, save_base
from train.config import load_hyperparams
from train.evaluate import evaluate
from train.residual import TrainArgs, make_model, make_training_env, train_run
from train.rundir import write_manifest
from train.wrappers import ResidualWrapper, make_residual_env

FS = 10
SCEN = "payload+coulomb"  # drawn per seed: the oracle must read the realisation
#: every base of the allow-list (and the two learning-controller variants); ILC at 100 Hz: lead 1 step
BASES = {
    "fb_dob": None,
    "rlc": {"agent": "RepetitiveLearningController", "kwargs": {}},
    "rlc_filtered": {"agent": "RepetitiveLearningController", "kwargs": {"memory_filter_hz": 20.0}},
    "ilc_pd_q": {"agent": "PDTypeILC", "kwargs": {"lead": 1}},
    "ilc_d": {"agent": "DTypeILC", "kwargs": {}},
    "ilc_norm_opt": {"agent": "NormOptimalILC", "kwargs": {}},
    "ilc_gradient": {"agent": "GradientILC", "kwargs": {}},
    "ilc_constrained": {"agent": "ConstrainedILC", "kwargs": {}},
    "ilc_datadriven": {"agent": "DataDrivenILC", "kwargs": {}},
    "oracle": {"agent": "OracleFeedforward", "kwargs": {}},
    "nominal_ff": {"agent": "NominalFeedforward", "kwargs": {}},
}
TINY_PPO = ["policy_kwargs.net_arch=[16,16]", "n_steps=200", "batch_size=50", "n_epochs=1"]


def env_(**kw):
    return gym.make(dolc_gym.ENV_ID, frame_skip=FS, scenario=kw.pop("scenario", SCEN), **kw)


def flat(metrics):
    """Trial metrics as comparable values, without the agent's rollback flag and the plant's ledger count."""
    return [{k: v for k, v in flatten_metrics(m).items() if k not in ("memory_restored", "executions")}
            for m in metrics]


def base_alone(name, n, seed=3):
    env = env_()
    return run_trials(env, make_base(BASES[name], env), n, seed=seed).metrics


def test_every_allow_listed_base_is_covered():
    assert {normalize_spec(s)["agent"] for s in BASES.values()} == set(BASE_AGENTS)


@pytest.mark.parametrize("name", list(BASES))
def test_zero_residual_through_the_wrapper_is_the_base_bit_for_bit(name):
    """Three trials of the wrapper with a zero action == run_trials of the base alone (learning bases keep learning)."""
    env = ResidualWrapper(env_(), base=BASES[name])
    got = []
    for k in range(3):
        env.reset(seed=3 if k == 0 else None)
        while True:
            *_, te, tr, info = env.step(np.zeros(2))
            if te or tr:
                got.append(info["trial_metrics"])
                break
    assert flat(got) == flat(base_alone(name, 3))
    assert env.base == (name if name not in ("rlc_filtered",) else "rlc")


@pytest.mark.parametrize("name", list(BASES))
def test_untrained_residual_policy_is_its_base_bit_for_bit(name, tmp_path):
    """A zero-initialised TQC policy over each base, as an Agent on the bare env, == the base alone."""
    args = TrainArgs(algo="tqc", runs_dir=str(tmp_path), progress=False,
                     override=["policy_kwargs.net_arch=[16,16]", "policy_kwargs.n_quantiles=5",
                               f"base={json.dumps(BASES[name])}"])
    cfg = load_hyperparams("tqc", SCEN, args.override)
    model = make_model(args, cfg, make_training_env(args, cfg))
    env = env_()
    agent = ResidualPolicyAgent(model, make_base(BASES[name], env), freeze_base=False)
    assert flat(run_trials(env, agent, 2, seed=3).metrics) == flat(base_alone(name, 2))


@pytest.mark.parametrize("name", list(BASES))
def test_residual_on_each_base_trains_and_checkpoints_the_base(name, tmp_path):
    """A (tiny) PPO residual over each base: base.npz is the base's Agent checkpoint, reloaded by its class."""
    res = train_run(TrainArgs(algo="ppo", scenario=SCEN, trials=2, seed=1, runs_dir=str(tmp_path), progress=False,
                              override=TINY_PPO + [f"base={json.dumps(BASES[name])}"],
                              protocol="sim" if name == "oracle" else "hardware"))  # the oracle reads the plant
    d = res.run_dir
    spec = normalize_spec(BASES[name])
    doc = json.loads((d / "agent.json").read_text())
    assert doc["base"]["agent"] == spec["agent"] and doc["base"]["file"] == "base.npz"
    env = env_()
    base = load_base(d / "base.npz", {k: v for k, v in doc["base"].items() if k != "file"}, env)
    assert type(base).__name__ == spec["agent"] and base.trials_seen == 2
    if hasattr(base, "memory"):
        assert base.memory.shape == (200, 2)
    agent = ResidualPolicyAgent.load(d, env=env)
    assert type(agent.base_controller).__name__ == spec["agent"]
    log = evaluate(d, 2, write=False)  # builds the env and hands it to env-bound bases
    assert len(log.metrics) == 2 and not log.diverged


def test_base_checkpoint_errors():
    with pytest.raises(BaseSpecError, match="with the env"):
        make_base({"agent": "OracleFeedforward"})
    with pytest.raises(BaseSpecError, match="must be one of"):
        save_base(type("Mine", (ZeroFeedforward,), {})(), "x.npz")


def test_env_bound_base_needs_the_env_to_load(tmp_path):
    res = train_run(TrainArgs(algo="ppo", scenario=SCEN, trials=1, seed=1, runs_dir=str(tmp_path), progress=False,
                              override=TINY_PPO + ['base={"agent": "OracleFeedforward"}'], protocol="sim"))
    with pytest.raises(CheckpointError, match="env="):
        ResidualPolicyAgent.load(res.run_dir)
    assert ResidualPolicyAgent.load(res.run_dir, env=env_()).base == "oracle"


def test_base_spec_in_agent_json_must_match_the_checkpoint(tmp_path):
    res = train_run(TrainArgs(algo="ppo", trials=1, seed=1, runs_dir=str(tmp_path), progress=False, variant="hybrid",
                              override=TINY_PPO))
    d = res.run_dir
    doc = json.loads((d / "agent.json").read_text())
    doc["base"]["kwargs"]["memory_filter_hz"] = 5.0
    (d / "agent.json").write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match=r"agent\.json: changed since the run wrote it"):
        ResidualPolicyAgent.load(d)  # the manifest first
    write_manifest(d)  # re-bound, as a forger would: the base checks still hold
    with pytest.raises(CheckpointError, match="memory_filter_hz"):
        ResidualPolicyAgent.load(d)
    doc["base"]["agent"] = "PDTypeILC"
    (d / "agent.json").write_text(json.dumps(doc))
    write_manifest(d)
    with pytest.raises(CheckpointError, match="PDTypeILC"):
        ResidualPolicyAgent.load(d)


# -- the warm-up acts with the base policy -------------------------------------------------------------
def _run(algo, tmp_path, trials, override, variant=None, scenario="nominal"):
    tiny = {"td3": ["policy_kwargs.net_arch=[16,16]", "batch_size=32", "gradient_steps=1", "buffer_size=5000"],
            "sac": ["policy_kwargs.net_arch=[16,16]", "batch_size=32", "gradient_steps=1", "buffer_size=5000"]}[algo]
    return train_run(TrainArgs(algo=algo, scenario=scenario, trials=trials, seed=0, runs_dir=str(tmp_path),
                               progress=False, variant=variant, override=tiny + list(override))).log.metrics


@pytest.mark.parametrize("variant", [None, "hybrid"])
def test_warmup_trial_1_is_the_base_trial_1(variant, tmp_path):
    """Noise-free warm-up (TD3 without action noise, learning_starts = the first trial): online trial 1 == the
    base's trial 1 bit for bit; its greedy shadow too."""
    m = _run("td3", tmp_path, 2, ["noise_type=null", "learning_starts=200"], variant)
    cfg = load_hyperparams("td3", "nominal", variant=variant)
    env = gym.make(dolc_gym.ENV_ID, frame_skip=FS)
    ref = run_trials(env, make_base(cfg["base"], env), 1, seed=0).metrics[0]
    assert m[0]["cartesian_rms_m"] == ref["cartesian_rms_m"]
    assert m[0]["greedy_cartesian_rms_m"] == ref["cartesian_rms_m"]


def test_warmup_explores_with_small_gaussian_noise_not_uniform_torques(tmp_path):
    """SAC's warm-up trial 1 with the policy (std 0.05 of the scale) stays within a few % of feedback + DOB;
    SB3's uniform warm-up (full-scale random residuals) is far worse."""
    ref = run_trials(gym.make(dolc_gym.ENV_ID, frame_skip=FS), ZeroFeedforward(), 1, seed=0).metrics[0]["cartesian_rms_m"]
    policy = _run("sac", tmp_path / "p", 1, ["learning_starts=200", "start.initial_std=0.05"])[0]
    uniform = _run("sac", tmp_path / "u", 1, ["learning_starts=200", "start.warmup=uniform"])[0]
    assert policy["greedy_cartesian_rms_m"] == ref
    assert abs(policy["cartesian_rms_m"] / ref - 1) < 0.05
    assert uniform["cartesian_rms_m"] > 1.15 * ref


def test_greedy_base_learning_ignores_the_exploration(tmp_path):
    """base_learning=greedy: with a policy that never updates (learning_starts beyond the run) the base's
    memory evolves exactly as the learning controller alone, although the trials are explored;
    base_learning=online integrates the exploration noise."""
    over = ["noise_type=normal", "noise_std=0.2", "learning_starts=100000"]
    greedy = _run("td3", tmp_path / "g", 3, over + ["wrapper.base_learning=greedy", "wrapper.residual_gate=none"],
                  "hybrid")
    online = _run("td3", tmp_path / "o", 3, over + ["wrapper.base_learning=online", "wrapper.residual_gate=none"], "hybrid")
    cfg = load_hyperparams("td3", "nominal", variant="hybrid")
    ref = run_trials(gym.make(dolc_gym.ENV_ID, frame_skip=FS), RepetitiveLearningController(**cfg["base"]["kwargs"]),
                     3, seed=0).metrics
    assert [m["greedy_cartesian_rms_m"] for m in greedy] == [m["cartesian_rms_m"] for m in ref]
    assert [m["greedy_cartesian_rms_m"] for m in online][:1] == [ref[0]["cartesian_rms_m"]]
    assert [m["greedy_cartesian_rms_m"] for m in online][1:] != [m["cartesian_rms_m"] for m in ref][1:]
    assert greedy[1]["cartesian_rms_m"] != ref[1]["cartesian_rms_m"]  # the online trials do explore


def test_greedy_base_learning_needs_a_policy():
    env = make_residual_env(base=BASES["rlc"], base_learning="greedy")
    env.reset(seed=0)
    with pytest.raises(RuntimeError, match="attach_policy"):
        for _ in range(200):
            env.step(np.zeros(2))


# -- the hybrid is not worse than its base --------------------------------------------------------------
@pytest.mark.slow
def test_replay_hybrid_is_not_worse_than_its_base_on_a_short_run(tmp_path):
    """14 trials on nominal, seed 0, under sim (privileged replays): the replay hybrid of sac.yml is, as a greedy
    evaluation, at or below its learning controller alone at every trial, equal at trials 1-2 and better at trials 5
    and 10; it used 4-5 executions per reported trial for it."""
    cfg = load_hyperparams("sac", "nominal", variant="hybrid_replay")
    res = train_run(TrainArgs(algo="sac", variant="hybrid_replay", trials=14, seed=0, runs_dir=str(tmp_path),
                              progress=False, protocol="sim"))
    env = gym.make(dolc_gym.ENV_ID, frame_skip=FS)
    ref = [m["cartesian_rms_m"] for m in run_trials(env, make_base(cfg["base"], env), 14, seed=0).metrics]
    g = [m["greedy_cartesian_rms_m"] for m in res.log.metrics]
    assert g[:2] == ref[:2]
    assert all(x <= r for x, r in zip(g, ref)), [(k + 1, x, r) for k, (x, r) in enumerate(zip(g, ref)) if x > r]
    assert g[4] < 0.95 * ref[4] and g[9] < 0.95 * ref[9]
    execs = [m["executions"] for m in res.log.metrics]
    assert all(4 <= b - a <= 5 for a, b in zip([0] + execs, execs))


@pytest.mark.slow
def test_hardware_hybrid_stays_near_its_base_on_executions_only(tmp_path):
    """14 trials on nominal, seed 0, hardware protocol: the separated hybrid with the evidence gate uses one execution
    per trial and its *executed* trials stay within 5 % of the learning controller alone's at every trial."""
    cfg = load_hyperparams("sac", "nominal", variant="hybrid")
    res = train_run(TrainArgs(algo="sac", variant="hybrid", trials=14, seed=0, runs_dir=str(tmp_path), progress=False))
    env = gym.make(dolc_gym.ENV_ID, frame_skip=FS, protocol="hardware")
    ref = [m["cartesian_rms_m"] for m in run_trials(env, make_base(cfg["base"], env), 14, seed=0).metrics]
    executed = [m["cartesian_rms_m"] for m in res.log.metrics]
    assert [m["executions"] for m in res.log.metrics] == list(range(1, 15))
    assert all(x <= 1.05 * r for x, r in zip(executed, ref)), [(k + 1, x / r) for k, (x, r) in
                                                               enumerate(zip(executed, ref)) if x > 1.05 * r]


def test_residual_gate_switches_a_harmful_residual_off():
    """A residual that only hurts (a constant +0.5 action) is gated off after trial 1: the deployed controller,
    and the base's learning, are then exactly the learning controller alone."""
    spec = BASES["rlc"]
    env = make_residual_env(base=spec, base_learning="greedy", residual_gate=True, residual_scale_nm=[10.0, 5.0])
    env.attach_policy(lambda obs: np.array([0.5, 0.5]))
    gates, replays = [], []
    for k in range(3):
        env.reset(seed=0 if k == 0 else None)
        while True:
            *_, te, tr, info = env.step(np.array([0.5, 0.5]))
            if te or tr:
                gates.append(env.gate)
                replays.append(info["replay_trial_metrics"])
                break
    ref = run_trials(gym.make(dolc_gym.ENV_ID, frame_skip=FS), make_base(spec), 3, seed=0).metrics
    assert gates == [0.0, 0.0, 0.0]
    assert [r["cartesian_rms_m"] for r in replays] == [m["cartesian_rms_m"] for m in ref]
    with pytest.raises(ValueError, match="residual_gate='base' needs base_learning='greedy'"):
        make_residual_env(base=spec, residual_gate=True)


class _ConstantPolicy:
    """A stand-in for the deterministic policy: a constant normalised action that the test changes between
    trials; ``freeze`` returns a copy of the current constant (the snapshot)."""

    def __init__(self) -> None:
        self.action = np.zeros(2, np.float32)
        self.frozen = 0

    def __call__(self, obs):
        return self.action.copy()

    def freeze(self):
        self.frozen += 1
        value = self.action.copy()
        return lambda obs: value.copy()


class _BasePlusConstant(RepetitiveLearningController):
    """The learning controller plus a fixed feed-forward (N m): what the snapshot gate deploys once a
    constant residual has won."""

    def __init__(self, extra_nm, **kw) -> None:
        super().__init__(**kw)
        self.extra_nm = np.asarray(extra_nm, dtype=np.float64)

    def act(self, obs, info):
        return super().act(obs, info) + self.extra_nm


def test_snapshot_gate_deploys_a_frozen_winner_and_keeps_it_while_newer_policies_lose():
    """Trial 1: a helpful residual (+2 N m on joint 1 beats the base alone: 10.9 vs 11.7 mm) wins and is
    frozen; trials 2-4: a harmful live policy (+0.5 on both joints) loses to the snapshot every time, so the
    deployed controller stays the frozen +2 N m and the base learns exactly as the learning controller with
    that fixed feed-forward added (run independently through run_trials); the greedy shadow plays it too."""
    from train.callbacks import _play_greedy

    scale = np.array([10.0, 5.0])
    env = make_residual_env(base=BASES["rlc"], base_learning="greedy", residual_gate="snapshot",
                            residual_scale_nm=scale)
    policy = _ConstantPolicy()
    env.attach_policy(policy, policy.freeze)
    assert env.gate == 0.0 and env.snapshot is None
    helpful, harmful = np.array([0.2, 0.0], np.float32), np.array([0.5, 0.5], np.float32)
    replays, gates, snap_trials = [], [], []
    for k in range(4):
        policy.action = helpful if k == 0 else harmful
        env.reset(seed=0 if k == 0 else None)
        if k == 3:  # the deployed controller of trial 4, played on a shadow copy as the callback does
            class _Model:
                def predict(self, obs, deterministic=True):
                    return policy(obs), None
            shadow = _play_greedy(_Model(), copy.deepcopy(env))
        while True:
            *_, te, tr, info = env.step(policy.action)
            if te or tr:
                replays.append(info["replay_trial_metrics"])
                gates.append(env.gate)
                snap_trials.append(env.snapshot_trial)
                break
    extra = scale * helpful.astype(np.float64)  # the frozen residual's torque (N m)
    ref = run_trials(gym.make(dolc_gym.ENV_ID, frame_skip=FS), _BasePlusConstant(extra), 4, seed=0).metrics
    alone = run_trials(gym.make(dolc_gym.ENV_ID, frame_skip=FS), make_base(BASES["rlc"]), 1, seed=0).metrics
    assert ref[0]["cartesian_rms_m"] < 0.95 * alone[0]["cartesian_rms_m"]  # the premise: +2 N m helps trial 1
    assert gates == [1.0, 1.0, 1.0, 1.0] and snap_trials == [0, 0, 0, 0] and policy.frozen == 1
    assert [r["cartesian_rms_m"] for r in replays] == [m["cartesian_rms_m"] for m in ref]
    assert [r["residual_snapshot_trial"] for r in replays] == [1, 1, 1, 1]
    assert shadow["cartesian_rms_m"] == ref[3]["cartesian_rms_m"]
    np.testing.assert_array_equal(env.deployed_action(np.zeros(14, np.float32), policy), helpful)


def test_residual_gate_names():
    spec = BASES["rlc"]
    assert make_residual_env(base=spec, base_learning="greedy", residual_gate=True).residual_gate == "base"
    assert make_residual_env(base=spec, residual_gate=False).residual_gate == "none"
    with pytest.raises(ValueError, match="residual_gate must be one of"):
        make_residual_env(base=spec, base_learning="greedy", residual_gate="snapshots")
    env = make_residual_env(base=spec, base_learning="greedy", residual_gate="snapshot")
    env.attach_policy(lambda obs: np.zeros(2, np.float32))  # no freeze
    env.reset(seed=0)
    with pytest.raises(RuntimeError, match="needs attach_policy\\(predict, freeze\\)"):
        for _ in range(200):
            env.step(np.zeros(2, np.float32))


def test_alone_base_learning_keeps_the_base_memory_of_the_base_alone_and_adds_the_deployed_residual():
    """base_learning='alone' with the snapshot gate: the base learns from replays without the residual, so every
    replay it learns from equals the learning controller alone (run_trials), bit for bit, while a residual that
    won (+2 N m on joint 1 at trial 1) is deployed on top: the greedy trial 4 is the learning controller's memory
    after 3 trials alone plus that fixed feed-forward."""
    from train.callbacks import _play_greedy

    scale = np.array([10.0, 5.0])
    env = make_residual_env(base=BASES["rlc"], base_learning="alone", residual_gate="snapshot",
                            residual_scale_nm=scale)
    policy = _ConstantPolicy()
    env.attach_policy(policy, policy.freeze)
    helpful, harmful = np.array([0.2, 0.0], np.float32), np.array([0.5, 0.5], np.float32)
    replays, deployed = [], []

    class _Model:
        def predict(self, obs, deterministic=True):
            return policy(obs), None

    for k in range(4):
        policy.action = helpful if k == 0 else harmful
        env.reset(seed=0 if k == 0 else None)
        if k == 3:
            shadow = _play_greedy(_Model(), copy.deepcopy(env))
            break
        while True:
            *_, te, tr, info = env.step(policy.action)
            if te or tr:
                replays.append(info["replay_trial_metrics"])
                deployed.append(info["replay_trial_metrics"]["deployed_replay_cartesian_rms_m"])
                break
    rlc_env = gym.make(dolc_gym.ENV_ID, frame_skip=FS)
    rlc = make_base(BASES["rlc"])
    alone = run_trials(rlc_env, rlc, 3, seed=0).metrics
    assert [r["cartesian_rms_m"] for r in replays] == [m["cartesian_rms_m"] for m in alone]
    plus = _BasePlusConstant(scale * helpful.astype(np.float64))
    plus.__dict__.update({k: v for k, v in copy.deepcopy(rlc.__dict__).items()})  # the memory after 3 trials alone
    plus.extra_nm = scale * helpful.astype(np.float64)
    trial4 = run_trials(rlc_env, plus, 1, seed=None).metrics[0]
    assert shadow["cartesian_rms_m"] == trial4["cartesian_rms_m"]
    assert env.snapshot_trial == 0 and policy.frozen == 1
    # the gate judged the next trial's controller on this trial's conditions: for nominal (repeating), the next
    # trial of the base alone is the "no residual" candidate, which the deployed one beat
    nxt = run_trials(gym.make(dolc_gym.ENV_ID, frame_skip=FS), make_base(BASES["rlc"]), 4, seed=0).metrics[1:]
    assert deployed[0] < 0.95 * nxt[0]["cartesian_rms_m"]
    assert all(d <= m["cartesian_rms_m"] for d, m in zip(deployed, nxt))


def test_snapshot_gate_drops_a_snapshot_that_the_base_has_outgrown():
    """+2 N m on joint 1 helps the learning controller's next trials while its memory is young (judged after
    trials 1-3) but not after trial 4: the snapshot of trial 1 is dropped then (the harmful live policy never
    wins), and from then on the deployed controller is the base alone, whose next trial the gate's replay is
    exactly (nominal repeats)."""
    env = make_residual_env(base=BASES["rlc"], base_learning="alone", residual_gate="snapshot",
                            residual_scale_nm=[10.0, 5.0])
    policy = _ConstantPolicy()
    env.attach_policy(policy, policy.freeze)
    snaps, deployed = [], []
    for k in range(5):
        policy.action = np.array([0.2, 0.0] if k == 0 else [0.5, 0.5], np.float32)
        env.reset(seed=0 if k == 0 else None)
        while True:
            *_, te, tr, info = env.step(policy.action)
            if te or tr:
                snaps.append(env.snapshot_trial)
                deployed.append(info["replay_trial_metrics"]["deployed_replay_cartesian_rms_m"])
                break
    alone = run_trials(gym.make(dolc_gym.ENV_ID, frame_skip=FS), make_base(BASES["rlc"]), 6, seed=0).metrics
    assert snaps == [0, 0, 0, None, None] and env.gate == 0.0
    assert all(d < m["cartesian_rms_m"] for d, m in zip(deployed[:3], alone[1:4]))
    # the gate judges by the reward's (here noise-free, so equal) tip error: the same RMS summed another way
    assert deployed[3:] == pytest.approx([m["cartesian_rms_m"] for m in alone[4:6]], rel=1e-12)


def test_a_deployed_snapshot_is_what_the_saved_agent_acts_with(tmp_path):
    """The snapshot gate's deployed policy is a frozen copy: later training does not change it, and a
    ResidualPolicyAgent built from it saves and reloads (pickle-free) acting exactly as the snapshot."""
    import torch

    from train.warmup import FrozenPolicy

    args = TrainArgs(algo="sac", runs_dir=str(tmp_path), progress=False, override=["policy_kwargs.net_arch=[16,16]"])
    cfg = load_hyperparams("sac", "nominal", args.override)
    model = make_model(args, cfg, make_training_env(args, cfg))
    with torch.no_grad():
        for p in model.policy.actor.parameters():
            p.add_(0.05)
    snap = FrozenPolicy(model.policy)
    with torch.no_grad():  # "training" goes on: the live policy changes, the snapshot must not
        for p in model.policy.actor.parameters():
            p.add_(0.05)
    env = gym.make(dolc_gym.ENV_ID, frame_skip=FS)
    in_memory = run_trials(env, ResidualPolicyAgent(snap.policy, algo="sac"), 1, seed=0).metrics
    live = run_trials(env, ResidualPolicyAgent(model), 1, seed=0).metrics
    ResidualPolicyAgent(snap.policy, algo="sac").save(tmp_path / "run")
    loaded = run_trials(env, ResidualPolicyAgent.load(tmp_path / "run", env=env), 1, seed=0).metrics
    assert flat(loaded) == flat(in_memory)
    assert in_memory[0]["cartesian_rms_m"] != live[0]["cartesian_rms_m"]
    assert copy.deepcopy(snap) is snap
