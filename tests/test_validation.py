"""Input validation (issue 11, point 7): bad settings, actions, masks and checkpoints raise clear
``ValueError``s (``CheckpointError`` for checkpoints) naming the field, at construction or load."""

import io
import json
import math
import os
import re
import struct
import zipfile

import gymnasium as gym
import numpy as np
import pytest

import dolc_gym
from baselines import RepetitiveLearningController, ZeroFeedforward, run_trials
from baselines.agent import CheckpointError
from baselines.ilc import NormOptimalILC, PDTypeILC
from dolc_gym.control import DOBConfig, FeedbackGains, design_dob
from dolc_gym.envs import TwoLinkDOBEnv
from dolc_gym.envs.two_link_dob_vector import TwoLinkDOBVectorEnv
from dolc_gym.physics import ArmParams
from dolc_gym.scenarios import make_scenario
from dolc_gym.sim import SimSettings
from dolc_gym.task import CircleTask

FS = 10  # frame_skip of the short checkpoint runs: 200 agent steps per trial


# ------------------------------------------------------------------------------------------------
# 1. bools, strings and None given for numbers
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, field", [
    ({"period_s": True}, "period_s"),
    ({"period_s": "2"}, "period_s"),
    ({"period_s": None}, "period_s"),
    ({"radius_m": True}, "radius_m"),
    ({"radius_m": "0.25"}, "radius_m"),
    ({"centre_m": (True, 0.4)}, "centre_m"),
    ({"centre_m": 0.4}, "centre_m"),
    ({"direction": True}, "direction"),
    ({"direction": 1.0}, "direction"),
    ({"direction": 2}, "direction"),
    ({"time_law": None}, "time_law"),
    ({"record": "no"}, "record"),
    ({"record": 0}, "record"),
    ({"frame_skip": True}, "frame_skip"),
    ({"frame_skip": 10.0}, "frame_skip"),
    ({"rk4_substeps": True}, "rk4_substeps"),
    ({"sim_dt": True}, "sim_dt"),
    ({"sim_dt": "1e-3"}, "sim_dt"),
    ({"divergence_penalty": True}, "divergence_penalty"),
    ({"divergence_penalty": "big"}, "divergence_penalty"),
    ({"reset_mode": ["identical"]}, "reset_mode"),
    ({"scenario": None}, "scenario"),
    ({"scenario": 3}, "scenario"),
    ({"scenario_params": ["payload"]}, "scenario_params"),
    ({"scenario": "payload", "scenario_params": {"payload": {"mass_kg_range": (True, 2.0)}}}, "mass_kg_range"),
    ({"scenario": "sensor_noise", "scenario_params": {"sensor_noise": {"q_std_rad": True}}}, "q_std_rad"),
    ({"scenario": "external", "scenario_params": {"external": {"harmonics": True}}}, "harmonics"),
    ({"params": {"m1": True}}, "m1"),
    ({"params": {"lg2": "0.2"}}, "lg2"),
    ({"dob": {"cutoff_hz": True}}, "cutoff_hz"),
    ({"dob": {"cutoff_hz": "100"}}, "cutoff_hz"),
    ({"dob": {"q_order": True}}, "q_order"),
    ({"dob": {"zeta": True}}, "zeta"),
    ({"dob": {"nominal_inertia": True}}, "nominal_inertia"),
    ({"dob": {"nominal_damping": (1.0, False)}}, "nominal_damping"),
    ({"dob": {"enabled": 1}}, "enabled"),
    ({"gains": {"kp": True}}, "kp"),
    ({"gains": {"kv": (20.0, True)}}, "kv"),
    ({"gains": {"kp": "300"}}, "kp"),
])
def test_bools_strings_none_for_settings_raise_value_error_naming_field(kwargs, field):
    """A bool, string or None where a number (or a real bool) is needed: ValueError naming the field."""
    with pytest.raises(ValueError, match=field):
        TwoLinkDOBEnv(**kwargs)
    with pytest.raises(ValueError, match=field):
        SimSettings.build(**kwargs)


def test_messages_say_what_is_accepted_and_what_was_given():
    """The message gives the accepted values and the bad value with its type."""
    with pytest.raises(ValueError, match=r"period_s must be a positive finite number of seconds \(float\), "
                                         r"got True \(bool\)"):
        CircleTask(period_s=True)
    with pytest.raises(ValueError, match=r"direction must be \+1 .* or -1 \(int\), got True \(bool\)"):
        CircleTask(direction=True)
    with pytest.raises(ValueError, match=r"record must be True or False \(bool\), got 'no' \(str\)"):
        SimSettings.build(record="no")
    with pytest.raises(ValueError, match=r"scenario must be a name such as 'payload\+coulomb'.*got None"):
        make_scenario(None)


def test_type_errors_are_also_type_errors():
    """A wrong type is a ValueError that is also a TypeError (callers catching TypeError still work)."""
    for build in (lambda: ArmParams(m1=True), lambda: CircleTask(period_s="2"), lambda: FeedbackGains(kp=True)):
        with pytest.raises(ValueError):
            build()
        with pytest.raises(TypeError):
            build()


def test_vector_env_validates_like_the_single_env():
    """The vector env goes through the same checks (record and the rest)."""
    for kwargs, field in (({"record": "yes"}, "record"), ({"period_s": True}, "period_s"),
                          ({"frame_skip": True}, "frame_skip")):
        with pytest.raises(ValueError, match=field):
            TwoLinkDOBVectorEnv(2, **kwargs)


# ------------------------------------------------------------------------------------------------
# 2. feedback gains
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("field, value", [
    ("kp", -1.0), ("kp", (300.0, -300.0)), ("kv", -0.1), ("kp", math.nan), ("kv", math.inf),
    ("kv", (20.0, -math.inf)), ("kp", (1.0, 2.0, 3.0)), ("kp", "300"),
])
def test_negative_or_non_finite_gains_raise(field, value):
    """Negative, NaN or infinite feedback gains raise ValueError naming kp/kv, also through the env."""
    with pytest.raises(ValueError, match=field):
        FeedbackGains(**{field: value})
    with pytest.raises(ValueError, match=field):
        TwoLinkDOBEnv(gains={field: value})


def test_zero_gains_are_allowed():
    """Zero gains (no feedback, used to provoke divergence) stay valid."""
    assert FeedbackGains(kp=0.0, kv=0.0).kp == (0.0, 0.0)


# ------------------------------------------------------------------------------------------------
# 3. arm parameters
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("changes, field", [
    ({"lg1": 0.6}, "lg1"), ({"lg2": 0.51}, "lg2"), ({"lg1": -0.1}, "lg1"), ({"lg2": -1e-9}, "lg2"),
    ({"l2": 0.1}, "lg2"),  # lg2 = 0.2 now beyond the shorter link
    ({"m1": -1.0}, "m1"), ({"m2": 0.0}, "m2"), ({"I1": -0.2}, "I1"), ({"I2": 0.0}, "I2"),
    ({"l1": -0.5}, "l1"), ({"l2": 0.0}, "l2"),
])
def test_bad_arm_parameters_raise(changes, field):
    """A centre of mass off its link, or non-positive masses, inertias, lengths: ValueError naming it."""
    with pytest.raises(ValueError, match=field):
        ArmParams(**changes)


def test_centre_of_mass_at_the_tip_is_allowed():
    """lg = l (all mass at the tip) is valid, also after adding a tip payload."""
    p = ArmParams(lg2=0.5)
    assert p.with_tip_payload(2.0).lg2 == pytest.approx(0.5)
    assert ArmParams(lg1=0.0).lg1 == 0.0


# ------------------------------------------------------------------------------------------------
# 4. cutoffs at or above Nyquist are caught at construction
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, field", [
    ({"dob": {"cutoff_hz": 500.0}}, "cutoff_hz"),
    ({"dob": {"cutoff_hz": 600.0, "q_order": 2}}, "cutoff_hz"),
    ({"sim_dt": 5e-3}, "cutoff_hz"),  # default 100 Hz cutoff, Nyquist 100 Hz
    ({"scenario": "sensor_noise", "scenario_params": {"sensor_noise": {"velocity_cutoff_hz": 500.0}}},
     "velocity_cutoff_hz"),
    ({"scenario": "nonrepeating", "scenario_params": {"nonrepeating": {"bandwidth_hz": 800.0}}}, "bandwidth_hz"),
])
def test_cutoffs_at_or_above_nyquist_raise_at_construction(kwargs, field):
    """The DOB Q-filter cutoff and the scenario filter cutoffs must be below 0.5 / sim_dt."""
    with pytest.raises(ValueError, match=field):
        SimSettings.build(**kwargs)
    with pytest.raises(ValueError, match="Nyquist"):
        gym.make(dolc_gym.ENV_ID, **kwargs)


def test_cutoff_checks_in_design_and_with_dob_off():
    """design_dob refuses too high a cutoff; a disabled observer's cutoff is not checked."""
    with pytest.raises(ValueError, match="cutoff_hz"):
        design_dob(DOBConfig(cutoff_hz=500.0), 1e-3)
    design_dob(DOBConfig(cutoff_hz=499.0), 1e-3)
    TwoLinkDOBEnv(dob={"enabled": False, "cutoff_hz": 600.0}).reset(seed=0)
    TwoLinkDOBEnv(dob=False, sim_dt=5e-3).reset(seed=0)


# ------------------------------------------------------------------------------------------------
# 5. actions
# ------------------------------------------------------------------------------------------------

BAD_ACTIONS = [
    np.array([1 + 2j, 0j]), [1j, 0.0], np.array(["1", "2"]), ["1.0", "2.0"], np.array([True, False]),
    [True, False], np.array([1.0, None], dtype=object), [[1.0], [2.0, 3.0]],
]


@pytest.mark.parametrize("action", BAD_ACTIONS, ids=[f"bad{i}" for i in range(len(BAD_ACTIONS))])
def test_non_real_actions_raise_in_single_env(action):
    """Complex, string, bool and object actions raise ValueError naming action (no silent coercion)."""
    env = TwoLinkDOBEnv(frame_skip=FS)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


@pytest.mark.parametrize("action", BAD_ACTIONS, ids=[f"bad{i}" for i in range(len(BAD_ACTIONS))])
def test_non_real_actions_raise_in_vector_env(action):
    """The same for the native vector env (one row per sub-env)."""
    venv = TwoLinkDOBVectorEnv(2, frame_skip=FS)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        venv.step([action, action])


def test_real_actions_of_any_numeric_type_are_equivalent():
    """float64, float32, int arrays and lists give the same trial (float32 values exactly representable)."""
    results = []
    for make in (lambda: np.array([1.0, -2.0]), lambda: np.array([1.0, -2.0], dtype=np.float32),
                 lambda: np.array([1, -2]), lambda: [1.0, -2.0], lambda: (1, -2)):
        env = TwoLinkDOBEnv(frame_skip=FS)
        env.reset(seed=0)
        for _ in range(5):
            obs, *_ = env.step(make())
        results.append(obs)
    for r in results[1:]:
        np.testing.assert_array_equal(r, results[0])
    venv = TwoLinkDOBVectorEnv(2, frame_skip=FS)
    venv.reset(seed=0)
    for a in (np.ones((2, 2)), np.ones((2, 2), dtype=np.float32), [[1, 1], [1, 1]]):
        venv.step(a)


# ------------------------------------------------------------------------------------------------
# 6. reset_mask
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("mask", [[0, 2, 1], np.array([1, 0, 1]), [1.0, 0.0, 1.0], np.array(["a", "b", "c"]),
                                  [True, False], np.ones((3, 1), dtype=bool)])
def test_reset_mask_must_be_bool_array_of_num_envs(mask):
    """A reset mask that is not a boolean (num_envs,) array raises ValueError naming reset_mask."""
    venv = TwoLinkDOBVectorEnv(3, frame_skip=FS)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"reset_mask must be a boolean array of shape \(3,\)"):
        venv.reset(options={"reset_mask": mask})


def test_bool_reset_mask_resets_only_selected():
    """A boolean list or array selects the sub-envs to reset."""
    venv = TwoLinkDOBVectorEnv(3, frame_skip=FS)
    venv.reset(seed=0)
    for _ in range(3):
        venv.step(np.zeros((3, 2)))
    venv.reset(options={"reset_mask": [True, False, True]})
    np.testing.assert_array_equal(venv.sim.sample_index, [0, 3 * FS, 0])
    venv.reset(options={"reset_mask": np.array([False, True, False])})
    np.testing.assert_array_equal(venv.sim.sample_index, [0, 0, 0])


# ------------------------------------------------------------------------------------------------
# 7. checkpoints carry and enforce the settings they were learnt under
# ------------------------------------------------------------------------------------------------

def test_reset_info_reports_learning_settings():
    """Single and vector env reset infos carry time law, sim_dt, frame_skip, gains and DOB settings."""
    _, info = TwoLinkDOBEnv(frame_skip=FS, time_law="constant", gains={"kp": 100.0}).reset(seed=0)
    assert info["time_law"] == "constant" and info["frame_skip"] == FS and info["sim_dt_s"] == 1e-3
    assert info["gains"] == {"kp": [100.0, 100.0], "kv": [20.0, 20.0]}
    assert info["dob"]["cutoff_hz"] == 100.0 and info["dob"]["enabled"] is True
    json.dumps({k: info[k] for k in ("time_law", "sim_dt_s", "frame_skip", "gains", "dob")})
    _, vinfo = TwoLinkDOBVectorEnv(2, frame_skip=FS, time_law="constant", gains={"kp": 100.0}).reset(seed=0)
    for k in ("time_law", "sim_dt_s", "frame_skip", "gains", "dob", "period_s", "control_dt_s", "reset_mode"):
        assert vinfo[k] == info[k], k


@pytest.fixture(scope="module")
def rlc_checkpoint(tmp_path_factory):
    """An RLC checkpoint after one trial of the default env at frame_skip 10."""
    agent = RepetitiveLearningController()
    run_trials(gym.make(dolc_gym.ENV_ID, frame_skip=FS), agent, 1)
    return agent.save(tmp_path_factory.mktemp("ckpt") / "rlc.npz")


def test_checkpoint_records_its_settings(rlc_checkpoint):
    """The metadata holds the timing, reset mode and the env's learning settings."""
    with zipfile.ZipFile(rlc_checkpoint) as zf:
        meta = json.loads(np.lib.format.read_array(zf.open("__meta_json__.npy")).tobytes())
    sc = meta["scalars"]
    assert (sc["steps_per_trial"], sc["period_s"], sc["reset_mode"]) == (200, 2.0, "identical")
    assert sc["control_dt_s"] == pytest.approx(0.01)
    env_settings = sc["env_settings"]
    assert env_settings["time_law"] == "smooth" and env_settings["frame_skip"] == FS
    assert env_settings["gains"] == {"kp": [300.0, 300.0], "kv": [20.0, 20.0]}
    assert env_settings["dob"]["nominal_inertia"] == [1.0, 0.4]
    assert meta["shapes"] == {"memory": [200, 2]} and meta["dtypes"] == {"memory": "<f8"}


@pytest.mark.parametrize("env_kwargs, setting", [
    ({"gains": {"kp": 200.0}}, "gains"),
    ({"gains": {"kv": (20.0, 10.0)}}, "gains"),
    ({"time_law": "constant"}, "time_law"),
    ({"dob": {"cutoff_hz": 50.0}}, "dob"),
    ({"dob": False}, "dob"),
    ({"reset_mode": "continuous"}, "reset_mode"),
    ({"frame_skip": 1}, "steps_per_trial"),
    ({"period_s": 1.0, "frame_skip": 5}, "period_s"),  # also 200 steps
    ({"sim_dt": 2e-3, "frame_skip": 5}, "sim_dt_s"),  # same control_dt, other simulation step
])
def test_loaded_memory_refuses_env_with_other_settings(rlc_checkpoint, env_kwargs, setting):
    """At the first begin_trial after a load, any mismatching setting raises CheckpointError naming it."""
    loaded = RepetitiveLearningController.load(rlc_checkpoint)
    env = gym.make(dolc_gym.ENV_ID, **{"frame_skip": FS, **env_kwargs})
    with pytest.raises(CheckpointError, match=setting):
        run_trials(env, loaded, 1)


def test_loaded_memory_runs_in_the_same_env_and_frozen_learner_reloads(rlc_checkpoint):
    """The same settings pass (the check is at every begin_trial after a load_state_dict)."""
    loaded = RepetitiveLearningController.load(rlc_checkpoint)
    env = gym.make(dolc_gym.ENV_ID, frame_skip=FS, scenario="payload")  # the scenario may differ
    log = run_trials(env, loaded, 2)
    assert not log.diverged
    state = loaded.state_dict()
    loaded.load_state_dict(state)
    with pytest.raises(CheckpointError, match="gains"):
        loaded.begin_trial(TwoLinkDOBEnv(frame_skip=FS, gains={"kp": 1.0}).reset(seed=0)[1])


def test_online_memory_refuses_other_settings_with_value_error():
    """Without a checkpoint, a learner moved to an env with other settings raises ValueError."""
    agent = PDTypeILC(lead=1)
    run_trials(gym.make(dolc_gym.ENV_ID, frame_skip=FS), agent, 1)
    with pytest.raises(ValueError, match="gains") as exc:
        run_trials(gym.make(dolc_gym.ENV_ID, frame_skip=FS, gains={"kp": 100.0}), agent, 1)
    assert not isinstance(exc.value, CheckpointError)


def test_ilc_checkpoint_refuses_other_settings(tmp_path):
    """ILC checkpoints carry the same settings."""
    agent = PDTypeILC(lead=1)
    run_trials(gym.make(dolc_gym.ENV_ID, frame_skip=FS), agent, 1)
    loaded = PDTypeILC.load(agent.save(tmp_path / "pd.npz"))
    with pytest.raises(CheckpointError, match="time_law"):
        run_trials(gym.make(dolc_gym.ENV_ID, frame_skip=FS, time_law="constant"), loaded, 1)


# ------------------------------------------------------------------------------------------------
# 8. NormOptimalILC size check
# ------------------------------------------------------------------------------------------------

def test_norm_optimal_ilc_refuses_huge_lifted_model_before_allocating():
    """T = 20 s at 1 kHz: the lifted model would need ~15 GiB and is refused naming the size and
    max_lifted_bytes, fast; the update itself needs O(n) (a Riccati solve) and accepts the trial."""
    agent = NormOptimalILC()
    with pytest.raises(ValueError, match=r"max_lifted_bytes.*") as exc:
        agent.lifted_model(20000, 1e-3)
    assert "16000000000 bytes" in str(exc.value) and "n = 20000" in str(exc.value)
    assert NormOptimalILC.lifted_bytes(2000) == 160_000_000
    info = {"steps_per_trial": 20000, "control_dt_s": 1e-3, "period_s": 20.0, "reset_mode": "identical"}
    agent.begin_trial(info)
    assert agent.memory.shape == (20000, 2)


def test_norm_optimal_ilc_max_lifted_bytes_setting():
    """The limit is a constructor setting (validated) of the lifted model only; the learner's numbers
    do not depend on it."""
    env = gym.make(dolc_gym.ENV_ID, frame_skip=FS)
    for bad in (True, 0, -1, 1.5e9, "2GiB"):
        with pytest.raises(ValueError, match="max_lifted_bytes"):
            NormOptimalILC(max_lifted_bytes=bad)
    with pytest.raises(ValueError, match="max_lifted_bytes"):
        NormOptimalILC(max_lifted_bytes=10**6).lifted_model(200, 1e-2)  # n = 200 needs 1.6 MB
    a = run_trials(env, NormOptimalILC(max_lifted_bytes=10**6), 2).column("cartesian_rms_m")
    b = run_trials(env, NormOptimalILC(), 2).column("cartesian_rms_m")
    assert a.tobytes() == b.tobytes()
    assert "max_lifted_bytes" not in NormOptimalILC().config()


# ------------------------------------------------------------------------------------------------
# 9. checkpoint loading: zip bombs, unexpected members, dtypes, shapes
# ------------------------------------------------------------------------------------------------

def _members(path):
    with zipfile.ZipFile(path) as zf:
        return {i.filename: zf.read(i) for i in zf.infolist()}


def _write_zip(path, members, compression=zipfile.ZIP_STORED):
    with zipfile.ZipFile(path, "w", compression=compression) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return path


def _npy(array=None, header=None, data=b""):
    """Raw .npy bytes of ``array``, or a hand-made ``header`` dict followed by ``data``."""
    buf = io.BytesIO()
    if array is not None:
        np.lib.format.write_array(buf, array, allow_pickle=True)
    else:
        np.lib.format.write_array_header_1_0(buf, header)
        buf.write(data)
    return buf.getvalue()


def _with_meta(members, edit):
    meta = json.loads(np.lib.format.read_array(io.BytesIO(members["__meta_json__.npy"])).tobytes())
    edit(meta)
    return {**members, "__meta_json__.npy": _npy(np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))}


def test_zip_bomb_refused_before_decompression(rlc_checkpoint, tmp_path, monkeypatch):
    """A member declaring 4 GB (in a small file) is refused from the zip directory, before numpy reads."""
    members = _members(rlc_checkpoint)
    bomb = _write_zip(tmp_path / "bomb.npz", members, zipfile.ZIP_DEFLATED)
    raw = bytearray(bomb.read_bytes())
    cd = raw.find(b"PK\x01\x02")  # patch every central-directory entry's declared size to 4e9 bytes
    while cd != -1:
        raw[cd + 24:cd + 28] = struct.pack("<I", 4_000_000_000)
        cd = raw.find(b"PK\x01\x02", cd + 4)
    bomb.write_bytes(bytes(raw))
    read = []
    monkeypatch.setattr(np.lib.format, "read_array", lambda *a, **k: read.append(1))
    with pytest.raises(CheckpointError, match=r"declares 4000000000 bytes uncompressed.*max_bytes"):
        RepetitiveLearningController.load(bomb)
    assert not read and os.path.getsize(bomb) < 2_000_000


def test_high_compression_ratio_and_total_size_refused(rlc_checkpoint, tmp_path):
    """A truthful but 1000x-compressed member, and more bytes in total than max_bytes, are refused."""
    members = _members(rlc_checkpoint)
    zeros = _with_meta({**members, "memory.npy": _npy(np.zeros((2_000_000, 2)))},
                       lambda m: m["shapes"].__setitem__("memory", [2_000_000, 2]))
    with pytest.raises(CheckpointError, match="compression ratio"):
        RepetitiveLearningController.load(_write_zip(tmp_path / "ratio.npz", zeros, zipfile.ZIP_DEFLATED))
    with pytest.raises(CheckpointError, match="max_bytes"):
        RepetitiveLearningController.load(rlc_checkpoint, max_bytes=1000)
    assert RepetitiveLearningController.load(rlc_checkpoint).memory.shape == (200, 2)


@pytest.mark.parametrize("change, match", [
    (lambda m: {**m, "notes.txt": b"hello"}, "unexpected member 'notes.txt'"),
    (lambda m: {**m, "../evil.npy": _npy(np.zeros(2))}, "unexpected member"),
    (lambda m: {**m, "extra.npy": _npy(np.zeros(2))}, "do not match the metadata"),
    (lambda m: {k: v for k, v in m.items() if k != "memory.npy"}, "do not match the metadata"),
    (lambda m: {**m, "memory.npy": _npy(np.array([[1.0, None]] * 200, dtype=object))}, "dtype object"),
    (lambda m: {**m, "memory.npy": _npy(np.zeros((200, 2), dtype=complex))}, "dtype complex128"),
    (lambda m: {**m, "memory.npy": _npy(np.zeros((200, 2), dtype="<U3"))}, "dtype <U3"),
    (lambda m: {**m, "memory.npy": _npy(header={"descr": "<f8", "fortran_order": False, "shape": (10**8, 2)},
                                       data=b"\0" * 3200)}, r"declares shape \(100000000, 2\)"),
    (lambda m: {**m, "__meta_json__.npy": _npy(np.zeros(3))}, "corrupt metadata"),
    (lambda m: _with_meta(m, lambda meta: meta["shapes"].__setitem__("memory", [100, 4])),
     r"shape \[200, 2\], the metadata records \[100, 4\]"),
    (lambda m: _with_meta(m, lambda meta: meta["dtypes"].__setitem__("memory", "<f4")), "dtype <f8"),
    (lambda m: _with_meta(m, lambda meta: meta["scalars"].__setitem__("env_settings", {"colour": 1})),
     "env_settings"),
    (lambda m: _with_meta(m, lambda meta: meta["scalars"].__setitem__("steps_per_trial", 100)), "steps_per_trial"),
])
def test_malformed_checkpoints_refused(rlc_checkpoint, tmp_path, change, match):
    """Unexpected or missing members, object/complex/string dtypes and inconsistent shapes: CheckpointError."""
    path = _write_zip(tmp_path / "bad.npz", change(_members(rlc_checkpoint)))
    with pytest.raises(CheckpointError, match=match):
        RepetitiveLearningController.load(path)


# ------------------------------------------------------------------------------------------------
# 10. saving: directories and failures leave nothing behind
# ------------------------------------------------------------------------------------------------

def test_save_to_directory_is_a_clear_error_and_leaves_no_file(tmp_path):
    """Agent.save to a directory raises CheckpointError naming the path; no temporary file is left."""
    agent = ZeroFeedforward()
    with pytest.raises(CheckpointError, match=f"{re.escape(str(tmp_path))}: it is a directory"):
        agent.save(tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_failed_save_leaves_no_temporary_file(tmp_path, monkeypatch):
    """A failure while writing (here: np.savez raising) removes the temporary file; the old file stays."""
    agent = ZeroFeedforward()
    target = agent.save(tmp_path / "z.npz")
    before = target.read_bytes()

    def boom(*args, **kwargs):
        args[0].write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(OSError, match="disk full"):
        agent.save(target)
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["z.npz"] and target.read_bytes() == before
    with pytest.raises(FileNotFoundError):
        agent.save(tmp_path / "missing" / "z.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["z.npz"]


# ------------------------------------------------------------------------------------------------
# 11. scenario aliases
# ------------------------------------------------------------------------------------------------

def test_scenario_aliases_canonicalise_and_duplicates_raise():
    """Component order does not matter (one canonical name); a component listed twice raises naming it."""
    assert make_scenario("payload+coulomb").name == make_scenario("coulomb+payload").name == "payload+coulomb"
    assert make_scenario(" coulomb + payload ").name == "payload+coulomb"
    assert make_scenario(["sensor_noise", "nonrepeating"]).name == "nonrepeating+sensor_noise"
    assert make_scenario("nominal+payload").name == "payload"
    a = TwoLinkDOBEnv(scenario="coulomb+payload").reset(seed=0)[1]
    b = TwoLinkDOBEnv(scenario="payload+coulomb").reset(seed=0)[1]
    assert a["scenario"] == b["scenario"] == "payload+coulomb" and a["drawn"] == b["drawn"]
    for spec in ("payload+payload", "coulomb+payload+coulomb", ["payload", "payload"]):
        with pytest.raises(ValueError, match=r"component '(payload|coulomb)' more than once"):
            make_scenario(spec)


# ------------------------------------------------------------------------------------------------
# 12. corrupt config.yaml of a run directory
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("text", ["env_kwargs: {frame_skip: 10\n", "- just\n- a list\n", "seed: 1\n", "\x00\x01"])
def test_corrupt_run_config_names_the_file(tmp_path, text):
    """load_run_config raises CheckpointError (a ValueError) naming config.yaml."""
    pytest.importorskip("yaml")
    from train.evaluate import load_run_config

    (tmp_path / "config.yaml").write_text(text)
    with pytest.raises(CheckpointError, match=r"config\.yaml"):
        load_run_config(tmp_path)
    (tmp_path / "config.yaml").write_text("env_kwargs: {frame_skip: 10}\nseed: 1\n")
    assert load_run_config(tmp_path)["env_kwargs"] == {"frame_skip": 10}


# ------------------------------------------------------------------------------------------------
# valid inputs still work, unchanged
# ------------------------------------------------------------------------------------------------

def test_valid_inputs_of_numpy_and_python_types_work_identically():
    """NumPy scalars and Python ints/floats are accepted and give bitwise the same trial as the defaults."""
    ref = TwoLinkDOBEnv(frame_skip=FS, scenario="payload")
    alt = TwoLinkDOBEnv(frame_skip=np.int64(FS), period_s=np.float64(2.0), radius_m=0.25, centre_m=np.array([0.4, 0.4]),
                        direction=np.int64(1), sim_dt=np.float64(1e-3), rk4_substeps=np.int32(1), record=np.bool_(True),
                        divergence_penalty=10_000, scenario="payload",
                        params={"m1": np.float32(10.0), "lg2": 0.2, "m2": 10},
                        dob={"enabled": np.bool_(True), "cutoff_hz": 100, "nominal_inertia": [1, np.float64(0.4)]},
                        gains={"kp": np.array([300.0, 300.0]), "kv": 20})
    assert alt.settings.to_dict() == ref.settings.to_dict()
    for env in (ref, alt):
        env.reset(seed=3)
    for _ in range(ref.steps_per_trial):
        o1, r1, *_ = ref.step(np.full(2, 0.5))
        o2, r2, *_ = alt.step(np.full(2, 0.5))
    np.testing.assert_array_equal(o1, o2)
    assert r1 == r2
    assert isinstance(alt.task.period_s, float) and type(alt.task.direction) is int
    SimSettings.build(dob=DOBConfig(cutoff_hz=499.0), scenario="sensor_noise+nonrepeating",
                      scenario_params={"sensor_noise": {"velocity_cutoff_hz": 499.0}})


@pytest.mark.parametrize("build, field", [
    (lambda v: SimSettings.build(action_limit_nm=v), "action_limit_nm"),
    (lambda v: SimSettings.build(torque_limit_nm=v), "torque_limit_nm"),
    (lambda v: PDTypeILC(lp=v), "lp"),
    (lambda v: NormOptimalILC(nominal_inertia=v), "nominal_inertia"),
    (lambda v: RepetitiveLearningController(kl=v), "kl"),
    (lambda v: RepetitiveLearningController(kl=[[1.0, 2.0], v if isinstance(v, tuple) else (v, 1.0)]), r"kl\[1\]"),
])
@pytest.mark.parametrize("value", [True, "10", (1.0, True), (1.0, 2.0, 3.0), math.nan])
def test_per_joint_pairs_share_one_validator(build, field, value):
    """Every per-joint pair goes through ``_checks.real_pair``: bools, strings, wrong lengths and NaN
    raise ValueError naming the field (limits, ILC gains, the RLC gain and its per-arm rows)."""
    with pytest.raises(ValueError, match=field):
        build(value)


# -- dolc-bench: values that used to be accepted in silence (issue 25 item 10) -----------------------
@pytest.mark.parametrize("argv, match", [
    (["--methods", ","], "a comma list of names, got ','"),
    (["--scenarios", ""], "a comma list of names, got ''"),
    (["--methods", "rlc,,ilc_d"], "a comma list of names"),
    (["--methods", "rlc@"], "nothing after '@'"),
    (["--methods", "rlc", "--pretrained", "/tmp"], "used only by the method 'pretrained'"),
])
def test_bench_refuses_what_it_used_to_accept_in_silence(argv, match, tmp_path, capsys):
    from bench.cli import main

    assert main([*argv, "--results-dir", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert match in err and len(err.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir())


# -- seeds and vector-env flags that used to pass or fail obscurely (issue 25 items 9-10) ----------------
@pytest.mark.parametrize("seed", [True, 1.5, -1, "0"])
def test_single_env_reset_refuses_a_seed_that_is_not_a_non_negative_integer(seed):
    env = gym.make(dolc_gym.ENV_ID)
    with pytest.raises(ValueError, match=r"seed must be None or a non-negative integer"):
        env.reset(seed=seed)


@pytest.mark.parametrize("seed, match", [(1.5, r"^seed must"), (np.array(5), r"^seed must"), ("0", r"^seed must"),
                                         ([0, True], r"^seed\[1\] must")])
def test_vector_env_reset_refuses_bad_seeds_naming_them(seed, match):
    venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=2, vectorization_mode="vector_entry_point")
    with pytest.raises(ValueError, match=match):
        venv.reset(seed=seed)
    obs, _ = venv.reset(seed=np.array([3, 4]))  # a 1-D integer array is a list of seeds
    assert obs.shape[0] == 2


@pytest.mark.parametrize("kw, match", [({"num_envs": True}, "num_envs must be a positive integer"),
                                       ({"num_envs": 2, "full_info": "no"}, "full_info must be True or False")])
def test_vector_env_flags_are_checked_at_construction(kw, match):
    with pytest.raises(ValueError, match=match):
        gym.make_vec(dolc_gym.ENV_ID, vectorization_mode="vector_entry_point", **kw)


def test_param_shift_fields_must_be_a_list_of_names():
    with pytest.raises(ValueError, match=r"fields must be a non-empty list of distinct names .* got 'm1'"):
        make_scenario("param_shift", params={"param_shift": {"fields": "m1"}})


def test_a_huge_seed_count_is_refused_before_the_list_is_built(tmp_path, capsys):
    from bench.cli import main

    assert main(["--seeds", "300000000", "--results-dir", str(tmp_path), "--quiet"]) == 2
    assert "more than 100000 seeds" in capsys.readouterr().err


def test_a_first_masked_reset_must_reset_every_sub_env():
    """Issue 25 item 10: arms a first masked reset leaves out would be stepped from a state no reset made."""
    venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=3, vectorization_mode="vector_entry_point")
    with pytest.raises(ValueError, match=r"leaves sub-envs \[1\] without any reset"):
        venv.reset(seed=0, options={"reset_mask": np.array([True, False, True])})
    venv.reset(seed=0)
    venv.reset(options={"reset_mask": np.array([False, True, False])})  # later: any mask


@pytest.mark.parametrize("edit, match", [
    (lambda c: c.pop("eval_seed"), r"eval_seed must be a non-negative integer, got None \(missing\)"),
    (lambda c: c.update(eval_seed="x"), r"eval_seed must be a non-negative integer, got 'x'"),
    (lambda c: c.update(eval_seed=-3), r"eval_seed must be a non-negative integer, got -3")])
def test_a_bad_or_missing_eval_seed_is_one_line_naming_it(tmp_path, capsys, edit, match):
    """Issue 25 item 9: python -m train.evaluate on a config.yaml without (or with a bad) eval_seed: exit 2, one line."""
    pytest.importorskip("stable_baselines3")
    import yaml

    from train import evaluate as evaluate_mod

    d = tmp_path / "run"
    d.mkdir()
    cfg = {"seed": 1, "eval_seed": 10_001, "env_kwargs": {"frame_skip": 10}, "trials": 1}
    edit(cfg)
    (d / "config.yaml").write_text(yaml.safe_dump(cfg))
    assert evaluate_mod.main([str(d), "--trials", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert re.search(match, err) and len(err.strip().splitlines()) == 1


def test_address_of_no_cluster_is_one_line(tmp_path, capsys):
    """Issue 25 item 9: --backend ray --address auto with no cluster running: exit 2, one line."""
    pytest.importorskip("ray")
    from bench.cli import main

    status = main(["--methods", "fb_dob", "--seeds", "1", "--trials", "1", "--backend", "ray", "--address",
                   "auto", "--quiet", "--results-dir", str(tmp_path), "--name", "r"])
    err = capsys.readouterr().err
    assert status == 2 and "cannot connect to a Ray cluster" in err and len(err.strip().splitlines()) == 1


def test_sensor_noise_of_a_thousand_radians_is_refused_naming_q_std_rad():
    """Issue 25 item 10: a measurement-noise std of 1e3 rad (hundreds of turns: the measured angle carries no
    information) is refused at construction, naming q_std_rad; the bound: q_std_rad <= 0.1 rad, a tenth
    of the benchmark's 1 rad joint-error stop and some 200 times the quantisation noise of a 12-bit encoder."""
    with pytest.raises(ValueError, match="q_std_rad"):
        gym.make(dolc_gym.ENV_ID, scenario="sensor_noise", scenario_params={"sensor_noise": {"q_std_rad": 1e3}})
    with pytest.raises(ValueError, match="q_std_rad"):
        make_scenario("sensor_noise", {"sensor_noise": {"q_std_rad": 0.5}})
    assert make_scenario("sensor_noise", {"sensor_noise": {"q_std_rad": 0.1}}).components[0].q_std_rad == 0.1


@pytest.mark.parametrize("edit, match", [
    (lambda c: c.update(trials="x"), r"config\.yaml: trials must be a positive integer \(training trials\), got 'x'"),
    (lambda c: c.update(trials=True), r"config\.yaml: trials must be a positive integer .*, got True \(bool\)"),
    (lambda c: c.update(trials=0), r"config\.yaml: trials must be a positive integer .*, got 0"),
    (lambda c: c.pop("trials"), r"config\.yaml: trials must be a positive integer .*, got None \(missing\)"),
    (lambda c: c.update(control_dt_s="x"), r"config\.yaml: control_dt_s must be a positive finite number of seconds"),
    (lambda c: c.update(control_dt_s=math.nan), r"config\.yaml: control_dt_s must be .*, got nan"),
    (lambda c: c.update(control_dt_s=[0.01]), r"config\.yaml: control_dt_s must be .*, got \[0\.01\] \(list\)"),
    (lambda c: c.update(seed=1.5), r"config\.yaml: seed must be a non-negative integer, got 1\.5 \(float\)")])
def test_bad_scalars_of_a_run_config_are_one_line_naming_the_field(tmp_path, capsys, edit, match):
    """Issue 25 item 9: python -m train.evaluate --compare replays the run's training trials: a bad trials,
    control_dt_s or seed in config.yaml is one line naming the field (exit 2), before anything runs."""
    pytest.importorskip("stable_baselines3")
    import yaml

    from train import evaluate as evaluate_mod

    d = tmp_path / "run"
    d.mkdir()
    cfg = {"seed": 1, "eval_seed": 10_001, "env_kwargs": {"frame_skip": 10}, "trials": 1, "control_dt_s": 0.01}
    edit(cfg)
    (d / "config.yaml").write_text(yaml.safe_dump(cfg))
    assert evaluate_mod.main([str(d), "--trials", "1", "--compare", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert re.search(match, err) and len(err.strip().splitlines()) == 1, err
