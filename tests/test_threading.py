"""Threading of the batched kernel: the OpenMP wait settings reach the runtime, the ``threads``
keyword picks the kernel, and serial and threaded kernels agree bit for bit. No timing here (the
speed beside busy processes is measured by ``benchmarks/contention.py``)."""

from __future__ import annotations

import os
import subprocess
import sys

import gymnasium as gym
import numba
import numpy as np
import pytest

import dolc_gym
from dolc_gym import loop
from dolc_gym.sim import PARALLEL_MIN_BATCH

_PROBE = """
import json, os
import dolc_gym.loop as L
import numba, numpy as np, gymnasium as gym, dolc_gym
env = {k: os.environ.get(k) for k in L.OPENMP_DEFAULTS}
venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=64, vectorization_mode="vector_entry_point", threads=2)
venv.reset(seed=0)
venv.step(np.zeros((64, 2)))
print(json.dumps({"env": env, "layer": numba.threading_layer(), "threads": numba.get_num_threads(),
                  "kernel": venv.unwrapped.sim._kernel.__name__}))
"""


def _probe(**env_over):
    env = {k: v for k, v in os.environ.items() if k not in loop.OPENMP_DEFAULTS and k != "GOMP_SPINCOUNT"}
    env.update(env_over)
    env["OMP_DISPLAY_ENV"] = "VERBOSE"  # the OpenMP runtime prints the settings it read at start-up
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, check=True)
    import json

    return json.loads(out.stdout.strip().splitlines()[-1]), out.stderr


def test_openmp_wait_defaults_reach_the_runtime():
    """Importing the kernel sets OMP_WAIT_POLICY=PASSIVE (and KMP_BLOCKTIME=0) before numba starts its
    OpenMP threads, and the runtime reads them; a value set by the user wins."""
    assert loop.OPENMP_DEFAULTS == {"OMP_WAIT_POLICY": "PASSIVE", "KMP_BLOCKTIME": "0"}
    res, stderr = _probe()
    assert res["env"] == loop.OPENMP_DEFAULTS
    assert res["kernel"] == "run_substeps_threaded"
    assert res["threads"] == numba.config.NUMBA_NUM_THREADS
    assert res["layer"] in ("omp", "tbb", "workqueue")
    if res["layer"] == "omp" and "OPENMP DISPLAY ENVIRONMENT" in stderr:
        assert "OMP_WAIT_POLICY = 'PASSIVE'" in stderr
        if "GOMP_SPINCOUNT" in stderr:  # GNU libgomp: passive means no spinning
            assert "GOMP_SPINCOUNT = '0'" in stderr
    res, stderr = _probe(OMP_WAIT_POLICY="ACTIVE")
    assert res["env"]["OMP_WAIT_POLICY"] == "ACTIVE"
    if res["layer"] == "omp" and "OPENMP DISPLAY ENVIRONMENT" in stderr:
        assert "OMP_WAIT_POLICY = 'ACTIVE'" in stderr


def test_pip_tbb_is_used_when_installed():
    """A pip-installed oneTBB off the loader's path is loaded, so numba picks its TBB layer."""
    venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=PARALLEL_MIN_BATCH, vectorization_mode="vector_entry_point", threads=2)
    venv.reset(seed=0)
    venv.step(np.zeros((PARALLEL_MIN_BATCH, 2)))
    if loop.TBB_LOADED is None:
        assert numba.threading_layer() in ("omp", "tbb", "workqueue")
    else:
        assert os.path.basename(loop.TBB_LOADED) == "libtbb.so.12"
        assert numba.threading_layer() == "tbb"


def test_threads_keyword_selects_the_kernel():
    """threads=None: serial below PARALLEL_MIN_BATCH, threaded from there; 1: serial; k: threaded."""
    def kernel(n, **kw):
        return gym.make_vec(dolc_gym.ENV_ID, num_envs=n, vectorization_mode="vector_entry_point",
                            **kw).unwrapped.sim._kernel

    assert kernel(PARALLEL_MIN_BATCH - 1) is loop.run_substeps
    assert kernel(PARALLEL_MIN_BATCH) is loop.run_substeps_parallel
    assert kernel(PARALLEL_MIN_BATCH, threads=1) is loop.run_substeps
    assert kernel(4, threads=2) is loop.run_substeps_parallel
    for bad in (0, numba.config.NUMBA_NUM_THREADS + 1, -1):
        with pytest.raises(ValueError, match="threads"):
            kernel(4, threads=bad)
    for bad in (True, 2.0, "2"):
        with pytest.raises(TypeError, match="threads"):
            kernel(4, threads=bad)


def _one_trial(n: int, **kw):
    """One trial of ``n`` arms under random actions with disturbances: every output, concatenated."""
    venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=n, vectorization_mode="vector_entry_point",
                        autoreset_mode="disabled", scenario="payload+nonrepeating", **kw)
    rng = np.random.default_rng(1)
    lim = venv.unwrapped.single_action_space.high
    obs, _ = venv.reset(seed=11)
    chunks = [obs]
    for _ in range(venv.unwrapped.steps_per_trial):
        obs, rew, term, trunc, _ = venv.step(rng.uniform(-lim, lim, size=(n, 2)))
        chunks += [obs, rew[:, None], term[:, None], trunc[:, None]]
    m = venv.unwrapped.trial_metrics()
    chunks.append(np.asarray(m["cartesian_rms_m"])[:, None])
    return venv, np.concatenate(chunks, axis=1), venv.unwrapped.sim.state.copy()


def test_serial_and_threaded_kernels_agree_bit_for_bit():
    """128 arms over one trial: the serial kernel, the default (threaded) one and two threads
    give identical bytes; numba's thread count is restored after a threads=k step."""
    before = numba.get_num_threads()
    v_ser, out_ser, st_ser = _one_trial(128, threads=1)
    v_def, out_def, st_def = _one_trial(128)
    v_two, out_two, st_two = _one_trial(128, threads=min(2, numba.config.NUMBA_NUM_THREADS))
    assert v_ser.unwrapped.sim._kernel is loop.run_substeps
    assert v_def.unwrapped.sim._kernel is loop.run_substeps_parallel
    assert numba.get_num_threads() == before
    assert out_ser.tobytes() == out_def.tobytes() == out_two.tobytes()
    assert st_ser.tobytes() == st_def.tobytes() == st_two.tobytes()
    assert np.isfinite(out_ser).all()


def test_auto_threads_run_small_calls_and_a_busy_machine_serially(monkeypatch):
    """threads=None on a threaded batch: a call under THREADED_MIN_ARM_STEPS arm-steps, or any call
    while fewer than 2 CPUs are free of other processes' work, runs the serial kernel; a big call with
    2 free CPUs the threaded one. The numbers are the same whichever runs."""
    from dolc_gym import sim as S

    venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=PARALLEL_MIN_BATCH, vectorization_mode="vector_entry_point")
    bs = venv.unwrapped.sim
    monkeypatch.setattr(S, "free_cpus", lambda: 2)
    assert bs._kernels_for(S.THREADED_MIN_ARM_STEPS - 1) == (loop.run_substeps, None)
    kernels, _ = bs._kernels_for(S.THREADED_MIN_ARM_STEPS)
    assert kernels is loop.run_substeps_parallel
    monkeypatch.setattr(S, "free_cpus", lambda: 1)
    assert bs._kernels_for(10 * S.THREADED_MIN_ARM_STEPS) == (loop.run_substeps, None)
    # an explicit thread count is obeyed whatever the load
    fixed = gym.make_vec(dolc_gym.ENV_ID, num_envs=PARALLEL_MIN_BATCH, vectorization_mode="vector_entry_point",
                         threads=2).unwrapped.sim
    assert fixed._kernels_for(1) == (loop.run_substeps_parallel, 2)


def test_free_cpus_sees_a_busy_process():
    """FreeCpus counts the CPUs other processes leave free: one spinning process on a 2-CPU machine
    leaves one (Linux /proc/stat)."""
    import subprocess
    import sys
    import time

    from dolc_gym.sim import FreeCpus

    meter = FreeCpus(every_s=0.3)
    if meter.usable != 2 or not os.path.exists("/proc/stat"):
        pytest.skip("written for a 2-CPU Linux machine")
    spin = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.4)
        meter.count()
        time.sleep(0.6)
        assert meter.count() == 1
    finally:
        spin.kill()
        spin.wait()
