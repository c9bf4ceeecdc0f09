"""The SIMD-friendly kernel: its own sin/cos, the Coulomb/plain variants, the blocked layout."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from numba import njit

import dolc_gym
from dolc_gym import loop as L
from dolc_gym.physics import _sincos
from dolc_gym.sim import _Blocked


@njit
def _sincos_compiled(x):
    out = np.empty((x.size, 2))
    for i in range(x.size):
        out[i, 0], out[i, 1] = _sincos(x[i])
    return out


def test_sincos_is_within_one_ulp_of_the_c_library_and_the_same_compiled_or_not():
    x = np.concatenate([np.random.default_rng(0).uniform(-60.0, 60.0, 200_000),
                        np.arange(-8, 9) * np.pi / 4, [0.0, 1e-300, -1e-9, 7.0e3]])
    got = _sincos_compiled(x)
    for col, ref in ((0, np.sin(x)), (1, np.cos(x))):
        err = np.abs(got[:, col] - ref)
        # 1 ulp, or near a zero of sin/cos the reduction's absolute error (pi/2 carried to 86 bits)
        assert np.all((err <= np.spacing(np.abs(ref))) | (err <= 1e-24))
        assert np.mean(err == 0.0) > 0.9  # and mostly the same number
    s, c = _sincos(x)  # NumPy arrays, not compiled: the same arithmetic, bit for bit
    assert np.array_equal(s, got[:, 0]) and np.array_equal(c, got[:, 1])


def _run(n, scenario, force_coulomb):
    venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", scenario=scenario)
    venv.reset(seed=3)
    sim = venv.unwrapped.sim
    if force_coulomb:
        sim._coulomb = True
    rng = np.random.default_rng(1)
    obs = []
    for _ in range(300):
        o, *_ = venv.step(rng.normal(0.0, 2.0, (n, 2)))
        obs.append(o)
    return np.array(obs), sim.state.copy()


def test_the_coulomb_kernel_gives_the_plain_kernels_numbers_for_arms_without_coulomb_friction():
    a, sa = _run(40, "nominal", False)
    b, sb = _run(40, "nominal", True)
    assert np.array_equal(a, b) and np.array_equal(sa, sb)


def test_blocked_arrays_index_like_batch_first_arrays():
    B, K = 37, 5  # two blocks, the second partial
    ref = np.arange(B * K, dtype=float).reshape(B, K)
    flat = np.zeros((-(-B // L.LANES), K * L.ROW))
    a = _Blocked(flat, K, B)
    blocks = flat.reshape(-1, K, L.ROW)
    a[:] = ref
    mask = np.zeros(B, dtype=bool)
    mask[[0, 5, 33, 36]] = True
    for key in (3, 36, (slice(None), 2), (slice(2, 9), slice(1, 3)), np.array([0, 35, 32]), mask,
                (mask, 4), (7, slice(0, 2)), (np.array([1, 34]), 0)):
        assert np.array_equal(a[key], ref[key]), key
    a[np.array([1, 34]), 2:4] = -1.0
    ref[np.array([1, 34]), 2:4] = -1.0
    assert np.array_equal(a.copy(), ref) and a.shape == (B, K)
    # arms beyond the batch stay zero in the padding lanes, and so does the rows' padding
    assert not blocks[-1, :, B % L.LANES:].any() and not blocks[:, :, L.LANES:].any()


def test_an_arm_is_not_stepped_beyond_the_trials_last_sample():
    env = gym.make(dolc_gym.ENV_ID)
    env.reset(seed=0)
    sim = env.unwrapped.sim
    n = env.unwrapped.n_steps
    sim.step(n - 3)
    sim.step(10)  # only 3 samples are left: the arm stops at the last one
    assert sim.sample_index.tolist() == [n] and sim.running(0)
    before = sim.state[0].copy()
    sim.step(5)
    assert np.array_equal(sim.state[0], before)


def test_sincos_is_nan_beyond_its_reduction_range_never_unbounded():
    x = np.array([1.5e6, -1.6e6, 1.7e6, -1e23, 1e300, np.inf, np.nan])
    got = _sincos_compiled(x)
    assert np.allclose(got[:2, 0], np.sin(x[:2]), rtol=0, atol=1e-9)
    assert np.isnan(got[2:]).all()  # a diverged simulation stops as non-finite


def _started(n, params=None, threads=1):
    from dolc_gym.sim import BatchSim, SimSettings

    sim = BatchSim(SimSettings.build(), n, params=params, threads=threads)
    rng = np.random.default_rng(0)
    for b in range(n):
        sim.draw(b, sim.settings.scenario.draw_constants(rng), rng)
        if params is not None:  # the nominal draw loads the batch's base parameters of arm b
            assert np.array_equal(sim.pv[b], params[b].to_vector())
    sim.start_trial(np.arange(n), at_rest=True)
    return sim


def _feedforward(n, k):
    return np.random.default_rng(k).normal(0.0, 3.0, (n, 2))


def test_arms_with_their_own_parameters_step_as_if_alone():
    """Arms of one batch with different parameters (each block its own parameter rows) and arms that
    share them (one block every block reads) give each arm the numbers it gets alone, bit for bit."""
    from dolc_gym.physics import ArmParams

    n = 70  # two blocks, the second partial
    own = [ArmParams(m2=10.0 + 0.5 * (b % 3)) for b in range(n)]
    for params, shared in ((own, False), (None, True)):
        sim = _started(n, params)
        alone = [_started(1, None if params is None else [params[b]]) for b in range(n)]
        for k in range(40):
            ff = _feedforward(n, k)
            sim.set_feedforward(ff)
            sim.step(1)
            for b, one in enumerate(alone):
                one.set_feedforward(ff[b:b + 1])
                one.step(1)
        assert (sim._kernel_pv().shape[0] == 1) == shared
        assert np.array_equal(sim.state[:, :], np.concatenate([one.state[:, :] for one in alone]))


def test_a_block_with_held_arms_steps_the_others_as_if_all_ran():
    """The passes compiled for blocks where some arms do not step (``*_some``) give the stepping arms
    the numbers of the passes for blocks where every arm steps; held arms keep their state."""
    n = 64
    ref, held = _started(n), _started(n)
    mask = np.zeros(n, dtype=bool)
    mask[[3, 40]] = True
    before = held.state[:, :][mask]
    for k in range(30):
        for sim, hold in ((ref, None), (held, mask)):
            sim.set_feedforward(_feedforward(n, k))
            sim.step(2, hold=hold)
    assert np.array_equal(held.state[:, :][~mask], ref.state[:, :][~mask])
    assert np.array_equal(held.state[:, :][mask], before)


def test_a_call_whose_block_has_a_held_arm_gives_the_others_every_output_of_an_all_running_call():
    """A call's own passes have a path for blocks whose arms all run and step (``begin_every``,
    ``finish_every``: no branch per arm) and the general one; both give the running arms the same
    clipped feed-forward, flags, outputs, observations and status, bit for bit (feed-forward beyond
    the action bound, and -0.0, included)."""
    n = 64
    ref, held = _started(n), _started(n)
    limit = ref.settings.action_limit_nm
    mask = np.zeros(n, dtype=bool)
    mask[[0, 63]] = True
    for k in range(40):
        ff = np.random.default_rng(k).normal(0.0, 1.2, (n, 2)) * limit  # about 40 % beyond the bound
        ff[5 + k % 7] = -0.0
        for sim, hold in ((ref, None), (held, mask)):
            sim.set_feedforward(ff)
            sim.obs_last = sim.step(1 + k % 3, hold=hold)
        run = ~mask
        assert np.array_equal(held.tau_ff[run].view(np.int64), ref.tau_ff[run].view(np.int64))
        assert np.array_equal(held.obs_last[run].view(np.int64), ref.obs_last[run].view(np.int64))
        assert np.array_equal(held.out[:, :][run].view(np.int64), ref.out[:, :][run].view(np.int64))
        assert np.array_equal(held.status[run], ref.status[run])
        assert held.ff_saturated()[run].any()  # the bound was reached
    assert np.array_equal(held.state[:, :][~mask], ref.state[:, :][~mask])


def test_the_vector_envs_compiled_outputs_follow_their_definitions():
    """``BatchSim.step_outputs`` (one compiled pass) against the definitions from the accessors:
    terminated = diverged, truncated = trial complete and not diverged, reward = the step's reward
    minus the penalty where diverged; skipped arms reward 0 and, with autoreset, neither flag."""
    n = 70
    sim = _started(n)
    sim.state[::9, L.S_Q] += 4.0  # some arms far off the reference: stopped by the bounds
    rng = np.random.default_rng(2)
    penalty = sim.settings.divergence_penalty
    for k in range(sim.settings.n_steps + 2):
        sim.step(1)
        if k % 97 and k < sim.settings.n_steps - 1:
            continue
        skip = rng.random(n) < 0.2
        for autoreset in (False, True):
            reward, term, trunc, ff_sat, step, diverged, any_ended = sim.step_outputs(skip, bool(skip.any()), autoreset)
            d = sim.diverged()
            exp_term = d & ~skip if autoreset else d
            exp_trunc = sim.trial_complete() & ~d & ~(skip if autoreset else np.zeros(n, bool))
            exp_reward = np.where(d, sim.rewards() - penalty, sim.rewards())
            exp_reward[skip] = 0.0
            assert np.array_equal(term, exp_term) and np.array_equal(trunc, exp_trunc)
            assert np.array_equal(reward, exp_reward)
            assert np.array_equal(ff_sat, sim.ff_saturated()) and np.array_equal(step, sim.sample_index)
            assert np.array_equal(diverged, d & ~skip)
            assert any_ended == bool(((exp_term | exp_trunc) & ~skip).any())
    assert sim.diverged().any() and sim.trial_complete().any()


def test_the_kernels_sines_and_cosines_are_those_of_its_angles():
    """State rows S_SC (carried from one step's kinematics to the next step's dynamics) hold
    ``_sincos`` of the joint angles, bit for bit, after resets and steps, serial and threaded."""
    for threads in (1, 2):
        sim = _started(130, threads=threads)
        for k in range(25):
            sim.set_feedforward(_feedforward(130, k))
            sim.step(3)
            if k == 10:
                sim.start_trial(np.arange(0, 130, 7), at_rest=True)
            if k in (10, 24):  # right after a reset of some arms, and after steps
                s = sim.state[:, :]
                s1, c1 = _sincos(s[:, L.S_Q])
                s2, c2 = _sincos(s[:, L.S_Q + 1])
                assert np.array_equal(s[:, L.S_SC:L.S_SC + 4], np.stack([s1, c1, s2, c2], axis=1))


def test_the_kernel_cache_is_stamped_by_every_source_compiled_into_it(tmp_path, monkeypatch):
    """numba stamps a cached function by its own file; the kernels' stamp is the hash of loop.py,
    physics.py and control.py together, so an edit to physics.py alone invalidates them."""
    import hashlib

    locator = L.run_substeps.step._cache._impl._locator
    assert type(locator).__name__.startswith("Kernel")
    assert [p.rsplit("/", 1)[-1] for p in L.KERNEL_SOURCES] == ["loop.py", "physics.py", "control.py"]
    texts = [open(p, "rb").read() for p in L.KERNEL_SOURCES]
    assert locator.get_source_stamp() == hashlib.sha256(b"".join(texts)).digest()
    copies = []
    for path, text in zip(L.KERNEL_SOURCES, texts):
        copy = tmp_path / path.rsplit("/", 1)[-1]
        copy.write_bytes(text)
        copies.append(str(copy))
    monkeypatch.setattr(L, "KERNEL_SOURCES", tuple(copies))
    before = locator.get_source_stamp()
    (tmp_path / "physics.py").write_bytes(texts[1] + b"\n# an edit\n")
    assert locator.get_source_stamp() != before


def test_start_all_starts_every_arm_at_rest_on_the_reference():
    from dolc_gym.sim import BatchSim, SimSettings

    sim = BatchSim(SimSettings.build(), 70).start_all(seed=1)
    assert sim.running().all() and sim.sample_index.tolist() == [0] * 70
    assert np.array_equal(sim.state[:, L.S_Q:L.S_Q + 2], np.tile(sim.ref[0, L.REF_Q:L.REF_Q + 2], (70, 1)))
    assert np.all(sim.state[:, L.S_DQ:L.S_DQ + 2] == 0.0)


_STEP_IN_A_NEW_PROCESS = """
import gc, json, gymnasium as gym, numba, dolc_gym
env = gym.make("dolc_gym/TwoLinkDOB-v0")
env.reset(seed=0)
env.step(env.action_space.sample())
kernels = [d for d in gc.get_objects() if isinstance(d, numba.core.dispatcher.Dispatcher)
           and d.py_func.__module__ == "dolc_gym.loop"]
print(json.dumps({"hits": sum(sum(d._cache_hits.values()) for d in kernels),
                  "misses": sorted(d.py_func.__qualname__ for d in kernels if d._cache_misses)}))
"""


def test_a_new_process_loads_the_kernels_it_uses_from_the_cache():
    """numba's own cache key pickles a function's closure, and a dispatcher pickles with a per-process
    uuid: every kernel that calls a pass missed the cache in each new process (2.5 s per env reset, and
    one more entry on disk each time). Of two fresh processes stepping an env, the second (whatever
    the first had to compile) compiles nothing and loads its kernel from the cache."""
    import json
    import subprocess
    import sys

    runs = [json.loads(subprocess.run([sys.executable, "-c", _STEP_IN_A_NEW_PROCESS], capture_output=True,
                                      text=True, check=True, timeout=600).stdout) for _ in range(2)]
    assert runs[1] == {"hits": 1, "misses": []}, runs
