"""The atlas's work item: one slice simulated (its learners side by side) and predicted.

A slice's arms carry per-arm :class:`~dolc_gym.physics.ArmParams` with the payload folded into
link 2, exactly what the ``payload`` scenario with ``mass_kg_range = (m, m)`` applies; its learners
are grouped by (learner, memory filter) in one :class:`baselines.composite.ArmGroups`. Beside the
simulation, the estimate of :mod:`baselines.convergence` for every configuration.
"""

from __future__ import annotations

import time
import traceback
from typing import Any

import numpy as np

from baselines.composite import ArmGroups, PerArmPDILC
from baselines.rlc import RepetitiveLearningController

from ..work import Outcome, pinned_threads
from .grid import PD_LEAD, PD_LP_PER_KL, SEED
from .plan import env_kwargs

__all__ = ["make_agents", "arm_params", "build_slice", "predict_slice", "run_slice", "estimate"]

#: Start-up of a spawned worker process (imports, compiled kernels from numba's cache), s.
WORKER_STARTUP_S = 5.0


def make_agents(slc: dict[str, Any], configs: list[dict[str, Any]]) -> list[tuple[Any, slice]]:
    """One batched learner per (learner, memory filter) group of a slice, with its arm range."""
    out = []
    for learner, mf, a, b in slc["groups"]:
        kl = np.array([[configs[c]["kl"]] * 2 for c in slc["arms"][a:b]], dtype=np.float64)
        if learner == "rlc":
            agent = RepetitiveLearningController(kl=kl, memory_filter_hz=mf)
        else:
            agent = PerArmPDILC(PD_LP_PER_KL * kl, kl, PD_LEAD, mf)
        out.append((agent, slice(a, b)))
    return out


def arm_params(payload_kg: float):
    """The arm with a point payload at link 2's tip (the ``payload`` scenario's parameters)."""
    from dolc_gym.physics import ArmParams

    return ArmParams().with_tip_payload(payload_kg) if payload_kg > 0 else ArmParams()


def build_slice(slc: dict[str, Any], configs: list[dict[str, Any]]):
    """``(vector env, ArmGroups)`` of a slice."""
    import gymnasium as gym

    import dolc_gym

    params = [arm_params(configs[c]["payload_kg"]) for c in slc["arms"]]
    venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=len(params), vectorization_mode="vector_entry_point",
                        autoreset_mode="disabled", params=params, **env_kwargs(slc["env"]))
    return venv, ArmGroups(make_agents(slc, configs), len(params))


def predict_slice(slc: dict[str, Any], configs: list[dict[str, Any]], venv) -> dict[int, dict[str, Any]]:
    """:mod:`baselines.convergence` prediction of every configuration of a slice."""
    from baselines.convergence import frozen_loops, predict_pd_ilc, predict_rlc, trial_frequencies

    st = venv.unwrapped.settings
    dt = st.sim_dt
    vel = next((c.velocity_cutoff_hz for c in st.scenario.components if c.name == "sensor_noise"), None)
    f = trial_frequencies(st.task.period_s, dt)
    cache: dict[float, tuple] = {}
    out = {}
    for cid in slc["arms"]:
        c = configs[cid]
        if c["payload_kg"] not in cache:
            loops = frozen_loops(arm_params(c["payload_kg"]), st.dob, st.gains, dt, st.task, velocity_cutoff_hz=vel)
            ge, gde = zip(*(lm.frequency_response(f) for lm in loops))
            cache[c["payload_kg"]] = (loops, (np.stack(ge), np.stack(gde)))
        loops, resp = cache[c["payload_kg"]]
        if c["learner"] == "rlc":
            p = predict_rlc(loops, c["kl"], c["memory_filter_hz"], f, resp)
        else:
            p = predict_pd_ilc(loops, PD_LP_PER_KL * c["kl"], c["kl"], PD_LEAD, c["memory_filter_hz"], f, resp)
        out[cid] = {"pred_growth": p.growth, "pred_growth_mean": p.growth_mean, "pred_peak_hz": p.peak_hz,
                    "pred_peak_t_s": p.peak_t_s,
                    "pred_loop_radius": p.loop_radius, "pred_diverges": p.diverges,
                    "curve": p.curve.astype(np.float32)}
    return out


def run_slice(item: Any, cfg: dict[str, Any]) -> Outcome:
    """Work function of :func:`bench.executor.run_items`: simulate and predict one slice.

    ``item = (slice index, label)``; returns ``Outcome("ok", results={config id: {...}})`` with per
    configuration the per-trial arrays and the prediction, or ``Outcome("failed", error=traceback)``.
    """
    from baselines.runner import run_trials_vector

    t0 = time.perf_counter()
    try:
        slc = cfg["slices"][item[0]]
        configs = cfg["configs"]
        with pinned_threads():
            venv, agent = build_slice(slc, configs)
            logs = run_trials_vector(venv, agent, cfg["trials"], seed=SEED)
            sim_wall = time.perf_counter() - t0
            preds = predict_slice(slc, configs, venv)
            f = np.arange(len(next(iter(preds.values()))["curve"])) / venv.unwrapped.settings.task.period_s
            venv.close()
        dom = np.array(agent.dominant_hz)  # (trials, B)
        results: dict[int, Any] = {}
        for pos, (cid, log) in enumerate(zip(slc["arms"], logs)):
            results[cid] = {
                "rms_mm": 1e3 * log.column("cartesian_rms_m"),
                "terminated": log.column("diverged").astype(bool),
                "memory_restored": log.column("memory_restored").astype(bool),
                "ff_saturated_steps": log.column("ff_saturated_steps").astype(np.int64),
                "torque_saturated_steps": log.column("torque_saturated_steps").astype(np.int64),
                "dominant_hz": dom[:, pos],
                **preds[cid],
            }
        return Outcome("ok", results={"configs": results, "freqs": f, "sim_wall_s": sim_wall},
                       wall_s=time.perf_counter() - t0)
    except Exception:  # recorded with its traceback; the other slices go on
        return Outcome("failed", error=traceback.format_exc(), wall_s=time.perf_counter() - t0)


def estimate(cfg: dict[str, Any], workers: int) -> tuple[float, list[float]]:
    """Seconds the run should take: each slice's learners timed over one trial as the run plays
    it (the compiled loop's fused trial and the end-of-trial updates; after a warm-up trial), times
    its trials; slices scheduled longest first on ``workers``. Returns ``(makespan, per-slice s)``."""
    from baselines.runner import run_trials_vector

    per = []
    with pinned_threads():
        for slc in cfg["slices"]:
            venv, agent = build_slice(slc, cfg["configs"])
            run_trials_vector(venv, agent, 1, seed=SEED)  # warm-up
            t0 = time.perf_counter()
            run_trials_vector(venv, agent, 1, seed=SEED)
            trial_s = time.perf_counter() - t0
            venv.close()
            per.append(cfg["trials"] * trial_s + 0.5 + 0.05 * len(slc["arms"]))
    loads = [0.0] * max(1, workers)
    for s in sorted(per, reverse=True):
        loads[loads.index(min(loads))] += s
    startup = WORKER_STARTUP_S if workers > 1 and len(per) > 1 else 0.0
    return max(loads) + startup, per
