"""``dolc-atlas``: the convergence atlas of the learning laws, simulated beside predicted (issue 12).

Usage (also ``python -m bench.atlas``)::

    dolc-atlas                          # the default grid (see DEFAULT_GRID), 300 trials each
    dolc-atlas --preset tiny            # a 2 x 2 grid (Kl x DOB cutoff), 5 trials: a quick look
    dolc-atlas --grid my_grid.yml --trials 100 --out /tmp/atlas
    dolc-atlas --backend ray [--address auto] [--workers N]

A *configuration* is one learner (``rlc``: the paper's eq. 16, :class:`baselines.RepetitiveLearningController`;
``pd_ilc``: :class:`baselines.PDTypeILC`) with one learning gain ``kl``, DOB Q-filter cutoff
(``DOBConfig.cutoff_hz``), memory filter (``memory_filter_hz``: ``null`` or Hz; for ``pd_ilc`` its
Q-filter ``q_cutoff_hz``), tip payload (kg, 0 = the nominal arm), sensor noise (off/on: the
``sensor_noise`` scenario), ``sim_dt``, reset mode and time law. ``pd_ilc`` maps the gain to
``Lp = 5 Kl``, ``Ld = Kl`` (``Kl = 20`` is the class default 100, 20) with a lead of 10 samples.
Each configuration runs ``trials`` trials (default 300) from an empty memory, seed 0, under the
paper-literal limits (:data:`dolc_gym.sim.PAPER_LITERAL_LIMITS`: no feed-forward clip, no stops;
only a non-finite state ends a trial early, after which the learner restores its memory).

Configurations that share the env-level settings (DOB cutoff, ``sim_dt``, reset mode, sensor
noise, time law) form a *slice*: one native vector env whose arms differ by learner, gain, memory
filter and payload (per-arm :class:`~dolc_gym.physics.ArmParams` with the payload folded into link 2,
exactly what the ``payload`` scenario with ``mass_kg_range = (m, m)`` applies). Slices are the work
items of :func:`bench.executor.run_items` (process pool or Ray). Beside each simulation the
estimate of :mod:`baselines.convergence`: the sampled closed loop's trial-to-trial map, frozen in
time along the reference and for an infinitely long trial, so an estimate of the growth per trial
of a time-varying loop, not a bound (its spectral radius bounds no norm). The summary scores its
divergence call against the simulated outcome (precision, recall, false alarms among the
configurations that converged) and tabulates measured over predicted growth against the predicted
value, over all configurations.

A grid file (YAML) is a mapping of grid keys to lists of values (a full factorial), or
``blocks:`` a list of such mappings (their union), optionally with ``trials:``. Keys left out take
the defaults in :data:`DEFAULTS`. Example::

    trials: 200
    blocks:
      - learner: [rlc, pd_ilc]
        kl: [5, 20, 100]
        dob_cutoff_hz: [50, 100]
        memory_filter_hz: [null, 20]
      - kl: [20]
        sensor_noise: [true]

Outputs in ``results/atlas/<name>/`` (``--out DIR``): ``atlas.csv`` (one row per configuration),
``per_trial.csv``, ``heatmap_<learner>.png``, ``growth.png``, ``summary.md``, ``config.json``.
Definitions of every column: ``docs/convergence.md``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import traceback
from pathlib import Path
from typing import Any

import numpy as np

from baselines.agent import Agent, FusedPlan
from baselines.convergence import GROWTH_TOL
from baselines.ilc import PDTypeILC
from baselines.rlc import RepetitiveLearningController

from .executor import Outcome, backend_problem, install_signal_handlers, pinned_threads, run_items

__all__ = ["main", "run_slice", "load_grid", "validate_grid", "expand", "plan_slices", "trial_statistics",
           "divergence_scores", "growth_by_prediction", "GridError", "DEFAULTS", "DEFAULT_GRID", "PRESETS",
           "ArmGroups", "PRED_GROWTH_BINS"]

LEARNERS = ("rlc", "pd_ilc")
TIME_LAWS = ("smooth", "constant")
RESET_MODES = ("identical", "continuous")
#: Grid keys and their meaning (used in error messages).
GRID_KEYS = {
    "learner": f"the learning law, one of {list(LEARNERS)}",
    "kl": "learning gain Kl (N m per unit of r; pd_ilc: Lp = 5 Kl, Ld = Kl), a non-negative number",
    "dob_cutoff_hz": "DOB Q-filter cutoff (Hz), a positive number below the Nyquist frequency of sim_dt",
    "memory_filter_hz": "zero-phase memory filter cutoff (Hz) or null for none",
    "payload_kg": "tip payload (kg), a non-negative number (0: the nominal arm)",
    "sensor_noise": "measurement noise on q with a 200 Hz velocity estimator, true or false",
    "sim_dt": "simulation (and control) step (s), a positive number dividing the 2 s period",
    "reset_mode": f"trial reset, one of {list(RESET_MODES)}",
    "time_law": f"reference time law, one of {list(TIME_LAWS)}",
}
#: Values of the keys a grid leaves out.
DEFAULTS: dict[str, Any] = {"learner": "rlc", "kl": 20.0, "dob_cutoff_hz": 100.0, "memory_filter_hz": None,
                            "payload_kg": 0.0, "sensor_noise": False, "sim_dt": 1e-3, "reset_mode": "identical",
                            "time_law": "smooth"}
ENV_KEYS = ("dob_cutoff_hz", "sim_dt", "reset_mode", "sensor_noise", "time_law")
ARM_KEYS = ("learner", "memory_filter_hz", "kl", "payload_kg")
KEY_ORDER = ("learner", "kl", "dob_cutoff_hz", "memory_filter_hz", "payload_kg", "sensor_noise", "sim_dt",
             "reset_mode", "time_law")
PERIOD_S = 2.0
SEED = 0
#: PD-type ILC settings of the atlas: ``Lp = PD_LP_PER_KL * Kl``, ``Ld = Kl``, lead in samples.
PD_LP_PER_KL = 5.0
PD_LEAD = 10
#: Observation definitions (docs/convergence.md): RMS rise that counts as diverging, last-window
#: length of the growth fit, RMS (mm) beyond which the fit stops (large-error, nonlinear regime),
#: shortest post-minimum stretch fitted on its own.
DIVERGE_FACTOR = 10.0
RISE_FACTOR = 1.5
GROWTH_WINDOW = 50
LINEAR_CAP_MM = 10.0
MIN_FIT = 10
#: Upper edges of the predicted-growth bins of :func:`growth_by_prediction` (per-trial factor; the
#: last bin is everything above, including ``inf``: a loop unstable within a trial).
PRED_GROWTH_BINS = (1.0, 1.0 + GROWTH_TOL, 1.01, 1.03, 1.1, 1.3)
#: The files an atlas writes (an earlier atlas's are removed before a new one is written).
OUTPUT_FILES = ("atlas.csv", "per_trial.csv", "heatmap_*.png", "growth.png", "summary.md", "config.json",
                "failed_slice_*.txt")
#: Start-up of a spawned worker process (imports, compiled kernels from numba's cache), s.
WORKER_STARTUP_S = 5.0
_KL_SET = [2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0]
#: The default atlas: the (learner x Kl x DOB cutoff x memory filter x payload) factorial on the
#: nominal 1 kHz loop, and the env-level variations (sensor noise, continuous operation, 2 ms step)
#: at the default cutoff. 308 configurations in 7 slices; ~4 min on 2 cores.
DEFAULT_GRID: dict[str, Any] = {
    "trials": 300,
    "blocks": [
        {"learner": list(LEARNERS), "kl": _KL_SET, "dob_cutoff_hz": [25.0, 50.0, 100.0, 200.0],
         "memory_filter_hz": [None, 20.0], "payload_kg": [0.0, 2.0]},
        {"learner": list(LEARNERS), "kl": _KL_SET, "memory_filter_hz": [None, 20.0], "sensor_noise": [True]},
        {"learner": list(LEARNERS), "kl": _KL_SET, "memory_filter_hz": [None, 20.0], "reset_mode": ["continuous"]},
        {"learner": list(LEARNERS), "kl": _KL_SET, "memory_filter_hz": [None, 20.0], "sim_dt": [2e-3]},
    ],
}
PRESETS: dict[str, dict[str, Any]] = {
    "default": DEFAULT_GRID,
    "tiny": {"trials": 5, "blocks": [{"kl": [20.0, 500.0], "dob_cutoff_hz": [50.0, 100.0],
                                      "memory_filter_hz": [20.0]}]},
}


class GridError(ValueError):
    """A bad grid (file): the message names the key and value."""


class UsageError(Exception):
    """A bad command line: printed as one line, exit status 2."""


# ---------------------------------------------------------------------------------------------
# Grid: parsing, validation, expansion, slices
# ---------------------------------------------------------------------------------------------


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_value(key: str, v: Any, where: str) -> Any:
    """One grid value, normalised (numbers to float), or :class:`GridError` naming ``where``."""
    bad = GridError(f"{where}: {v!r} is not a valid {key} ({key}: {GRID_KEYS[key]})")
    if key == "learner":
        if v not in LEARNERS:
            raise bad
        return v
    if key in ("reset_mode", "time_law"):
        if v not in (RESET_MODES if key == "reset_mode" else TIME_LAWS):
            raise bad
        return v
    if key == "sensor_noise":
        if not isinstance(v, bool):
            raise bad
        return v
    if key == "memory_filter_hz" and v is None:
        return None
    if not _is_number(v):
        raise bad
    v = float(v)
    if key in ("kl", "payload_kg") and v < 0:
        raise bad
    if key in ("dob_cutoff_hz", "memory_filter_hz", "sim_dt") and v <= 0:
        raise bad
    if key == "sim_dt":
        n = round(PERIOD_S / v)
        if n < 2 or abs(n * v - PERIOD_S) > 1e-9 * PERIOD_S:
            raise GridError(f"{where}: sim_dt {v!r} does not divide the {PERIOD_S:g} s period into whole steps "
                            f"(sim_dt: {GRID_KEYS['sim_dt']})")
    return v


def validate_grid(raw: Any, source: str = "grid") -> dict[str, Any]:
    """Check a grid mapping and return ``{"trials": int | None, "blocks": [{key: [values]}]}``.

    Every key and value is checked; :class:`GridError` names the file, the block, the key and the
    value. A scalar value is read as a one-element list.
    """
    if not isinstance(raw, dict):
        raise GridError(f"{source}: a grid must be a mapping of grid keys to lists of values (or 'blocks:' "
                        f"a list of such mappings), got {type(raw).__name__}")
    top = dict(raw)
    trials = top.pop("trials", None)
    if trials is not None and (isinstance(trials, bool) or not isinstance(trials, int) or trials < 1):
        raise GridError(f"{source}: trials must be a positive integer, got {trials!r}")
    if "blocks" in top:
        blocks = top.pop("blocks")
        if top:
            raise GridError(f"{source}: with 'blocks', grid keys go inside the blocks; unexpected top-level key "
                            f"{sorted(top)[0]!r}")
        if not isinstance(blocks, list) or not blocks:
            raise GridError(f"{source}: blocks must be a non-empty list of mappings, got {blocks!r}")
        named = [(f"{source}: blocks[{i}]", b) for i, b in enumerate(blocks)]
    else:
        named = [(source, top)]
    out = []
    for where, block in named:
        if not isinstance(block, dict):
            raise GridError(f"{where}: a block must be a mapping of grid keys to lists, got {block!r}")
        if not block:
            raise GridError(f"{where}: an empty block; give at least one grid key ({', '.join(GRID_KEYS)})")
        checked: dict[str, list[Any]] = {}
        for key, values in block.items():
            if key not in GRID_KEYS:
                raise GridError(f"{where}: unknown key {key!r}; valid keys: {', '.join(GRID_KEYS)} (and 'trials', "
                                "'blocks' at the top level)")
            vals = values if isinstance(values, list) else [values]
            if not vals:
                raise GridError(f"{where}: {key} has an empty list of values")
            vals = [_check_value(key, v, f"{where}: {key}[{i}]") for i, v in enumerate(vals)]
            if len(set(vals)) != len(vals):
                raise GridError(f"{where}: {key} lists a value twice: {vals!r}")
            checked[key] = vals
        out.append(checked)
    return {"trials": trials, "blocks": out}


def load_grid(path: str | Path) -> dict[str, Any]:
    """Read and validate a YAML grid file (:class:`GridError` naming the file, key and value)."""
    import yaml

    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise GridError(f"cannot read grid file {path}: {exc.strerror or exc}") from None
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise GridError(f"{path}: not valid YAML ({exc})") from None
    return validate_grid(raw, str(path))


def expand(grid: dict[str, Any]) -> list[dict[str, Any]]:
    """Every configuration of the grid (union of the blocks' factorials, first occurrence order)."""
    import itertools

    seen, out = set(), []
    for block in grid["blocks"]:
        axes = [block.get(k, [DEFAULTS[k]]) for k in KEY_ORDER]
        for combo in itertools.product(*axes):
            cfg = dict(zip(KEY_ORDER, combo))
            key = tuple(combo)
            if key not in seen:
                seen.add(key)
                out.append(cfg)
    return out


def env_kwargs(env: dict[str, Any]) -> dict[str, Any]:
    """Keyword arguments of the vector env for a slice's env-level settings (paper-literal limits)."""
    from dolc_gym.sim import PAPER_LITERAL_LIMITS

    return {"time_law": env["time_law"], "reset_mode": env["reset_mode"], "sim_dt": env["sim_dt"],
            "dob": {"cutoff_hz": env["dob_cutoff_hz"]},
            "scenario": "sensor_noise" if env["sensor_noise"] else "nominal", **PAPER_LITERAL_LIMITS}


def _none_first(v: Any) -> tuple:
    return (v is not None, v if v is not None else 0.0)


def plan_slices(configs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Group configurations by env-level settings; arms sorted by (learner, memory filter, kl, payload).

    Each slice: ``{"index", "label", "env": {...}, "arms": [config ids], "groups": [[learner, filter, start, stop]]}``.
    Raises :class:`GridError` for settings the env or a learner refuses (e.g. a cutoff above Nyquist).
    """
    from dolc_gym.sim import SimSettings

    by_env: dict[tuple, list[int]] = {}
    for cid, c in enumerate(configs):
        by_env.setdefault(tuple(c[k] for k in ENV_KEYS), []).append(cid)
    slices = []
    for index, (key, ids) in enumerate(by_env.items()):
        env = dict(zip(ENV_KEYS, key))
        try:
            SimSettings.build(**env_kwargs(env))
        except (ValueError, TypeError) as exc:
            raise GridError(f"configuration dob_cutoff_hz={env['dob_cutoff_hz']:g}, sim_dt={env['sim_dt']:g}: {exc}") \
                from None
        nyquist = 0.5 / env["sim_dt"]
        for cid in ids:
            mf = configs[cid]["memory_filter_hz"]
            if mf is not None and mf >= nyquist:
                raise GridError(f"memory_filter_hz {mf:g} must be below the Nyquist frequency {nyquist:g} Hz of "
                                f"sim_dt {env['sim_dt']:g} s")
        ids = sorted(ids, key=lambda i: (LEARNERS.index(configs[i]["learner"]),
                                         _none_first(configs[i]["memory_filter_hz"]), configs[i]["kl"],
                                         configs[i]["payload_kg"]))
        groups: list[list[Any]] = []
        for pos, cid in enumerate(ids):
            g = [configs[cid]["learner"], configs[cid]["memory_filter_hz"]]
            if groups and groups[-1][:2] == g:
                groups[-1][3] = pos + 1
            else:
                groups.append(g + [pos, pos + 1])
        label = (f"Q {env['dob_cutoff_hz']:g} Hz, dt {env['sim_dt'] * 1e3:g} ms, {env['reset_mode']}"
                 + (", noise" if env["sensor_noise"] else "") + ("" if env["time_law"] == "smooth" else ", constant law"))
        slices.append({"index": index, "label": label, "env": env, "arms": ids, "groups": groups})
    return slices


# ---------------------------------------------------------------------------------------------
# Learners side by side on one vector env
# ---------------------------------------------------------------------------------------------


class PerArmPDILC(PDTypeILC):
    """:class:`~baselines.ilc.PDTypeILC` with one ``(Lp, Ld)`` pair per arm of a batch (``(B, 2)`` each)."""

    def __init__(self, lp: np.ndarray, ld: np.ndarray, lead: int, q_cutoff_hz: float | None) -> None:
        super().__init__(lead=lead, q_cutoff_hz=q_cutoff_hz)
        self.lp = np.asarray(lp, dtype=np.float64)[:, None, :]  # (B, 1, 2): broadcasts over the trial's steps
        self.ld = np.asarray(ld, dtype=np.float64)[:, None, :]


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


class ArmGroups(Agent):
    """Several batched learners side by side on one vector env: learner ``g`` acts on the arms ``sl_g``.

    Also records the joint error ``e`` of every step to find, at each trial's end, the dominant
    frequency of each arm's error (:attr:`dominant_hz`, one ``(B,)`` array per trial). Arms whose
    trial has ended (non-finite state: frozen by the env) get a zero action, which the env ignores.
    """

    name = "arm_groups"

    def __init__(self, agents: list[tuple[Any, slice]], num_arms: int) -> None:
        super().__init__()
        self.groups = agents
        self.num_arms = int(num_arms)
        self.dominant_hz: list[np.ndarray] = []
        self._e: np.ndarray | None = None

    def begin_trial(self, info: dict[str, Any]) -> None:
        super().begin_trial(info)
        for agent, sl in self.groups:
            agent.begin_trial(dict(info, num_envs=sl.stop - sl.start))
        n = self.timing.steps_per_trial
        if self._e is None or self._e.shape[1] != n:
            self._e = np.zeros((self.num_arms, n, 2))
        self._out = np.zeros((self.num_arms, 2))
        self._frozen = np.zeros(self.num_arms, dtype=bool)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        i = self.step_index
        self._e[:, i] = obs[:, 0:2]
        self.step_index = i + 1
        out = self._out
        for agent, sl in self.groups:
            out[sl] = agent.act(obs[sl], info)
        d = info.get("diverged")
        if d is not None and d.any():
            self._frozen |= d
        if self._frozen.any():
            out[self._frozen] = 0.0
        return out

    def fused_plan(self) -> FusedPlan | None:
        """The groups' plans side by side: one table of every arm (the learning controllers' rows
        updated by eq. 16 in the compiled loop, with their gains; the others' read, gain 0, which
        leaves them bit for bit as they are), and the error log (for the dominant frequency and the
        ILC laws). ``None`` if a group has no fused path."""
        plans = [agent.fused_plan() for agent, _ in self.groups]
        if any(p is None for p in plans) or self.timing is None:
            return None
        table = np.empty((self.num_arms, self.timing.steps_per_trial, 2))
        gain = np.zeros((self.num_arms, 2))
        literal = False
        for plan, (_, sl) in zip(plans, self.groups):
            assert plan is not None
            table[sl] = plan.table
            if plan.gain is not None:
                gain[sl] = np.broadcast_to(plan.gain, (sl.stop - sl.start, 2))
                literal = True
        self._plans = plans
        self._table = table
        return FusedPlan(table, gain=gain if literal else None, log=True)

    def fused_replay(self, log: np.ndarray | None) -> None:
        assert log is not None and self._e is not None and self.timing is not None
        n = self.timing.steps_per_trial
        for plan, (agent, sl) in zip(self._plans, self.groups):
            if plan.gain is not None:
                plan.table[...] = self._table[sl]  # the memory learned in the compiled loop
            agent.fused_replay(log[sl] if plan.log else None)
        self._e[...] = log[:, :n, 0:2]  # samples 0..n-1, as act() records them
        self.step_index = n

    def end_trial(self, obs: np.ndarray, info: dict[str, Any]) -> None:
        super().end_trial(obs, info)
        m = info.get("trial_metrics") or {}
        restored = np.zeros(self.num_arms, dtype=bool)
        for agent, sl in self.groups:
            sub = {k: (v[sl] if np.ndim(v) >= 1 else v) for k, v in m.items()}
            sub_info = dict(info, trial_metrics=sub)
            if np.ndim(info.get("diverged")) >= 1:
                sub_info["diverged"] = info["diverged"][sl]
            agent.end_trial(obs[sl], sub_info)
            restored[sl] = np.broadcast_to(np.asarray(agent.memory_restored, dtype=bool), (sl.stop - sl.start,))
        self.memory_restored = restored
        power = np.sum(np.abs(np.fft.rfft(self._e, axis=1)) ** 2, axis=2)  # (B, n/2 + 1)
        self.dominant_hz.append((1 + np.argmax(power[:, 1:], axis=1)) / self.timing.period_s)


# ---------------------------------------------------------------------------------------------
# The work item: one slice
# ---------------------------------------------------------------------------------------------


def arm_params(payload_kg: float):
    """The arm with a point payload at link 2's tip (the ``payload`` scenario's parameters)."""
    from dolc_gym.physics import ArmParams

    return ArmParams().with_tip_payload(payload_kg) if payload_kg > 0 else ArmParams()


def build_slice(slc: dict[str, Any], configs: list[dict[str, Any]]):
    """``(vector env, ArmGroups)`` of a slice."""
    import gymnasium as gym

    import dolc_gym  # noqa: F401  (registers the env)

    params = [arm_params(configs[c]["payload_kg"]) for c in slc["arms"]]
    venv = gym.make_vec("dolc_gym/TwoLinkDOB-v0", num_envs=len(params), vectorization_mode="vector_entry_point",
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


# ---------------------------------------------------------------------------------------------
# Analysis
# ---------------------------------------------------------------------------------------------


def trial_statistics(rms_mm: np.ndarray, terminated: np.ndarray, window: int = GROWTH_WINDOW,
                     cap_mm: float = LINEAR_CAP_MM, min_fit: int = MIN_FIT) -> dict[str, Any]:
    """Per-configuration statistics of a run's per-trial Cartesian RMS (mm); trials numbered from 1.

    * ``best_mm``/``best_trial``: the minimum over the trials that ran to the end.
    * ``first_diverging_trial``: the first terminated trial or the first whose RMS exceeds
      :data:`DIVERGE_FACTOR` x the best of the earlier trials (``None``: neither).
    * ``growth``: ``exp`` of the least-squares slope of ``ln RMS`` vs trial over the growth window:
      the last ``window`` trials before the first terminated trial and before the RMS passes
      ``cap_mm`` after the minimum (large errors: the nonlinear regime), starting after the minimum if
      at least ``min_fit`` trials follow it (else the window may include the approach to the minimum).
    * ``observed_diverges``: a first diverging trial, or ``growth > 1 + GROWTH_TOL`` with the RMS at
      the window's end at least :data:`RISE_FACTOR` x the best.
    """
    rms = np.asarray(rms_mm, dtype=np.float64)
    term = np.asarray(terminated, dtype=bool)
    n = len(rms)
    valid = ~term & np.isfinite(rms)
    t_idx = np.flatnonzero(term)
    k_end = int(t_idx[0]) if len(t_idx) else n
    out: dict[str, Any] = {"trials": n, "rms_first_mm": float(rms[0]), "rms_final_mm": float(rms[-1]),
                           "final_terminated": bool(term[-1]),
                           "first_terminated_trial": int(k_end + 1) if len(t_idx) else None,
                           "n_terminated": int(term.sum())}
    if valid.any():
        kb_all = int(np.flatnonzero(valid)[np.argmin(rms[valid])])
        out["best_mm"], out["best_trial"] = float(rms[kb_all]), kb_all + 1
    else:
        out["best_mm"], out["best_trial"] = math.nan, None
    first_div = None
    run_min = math.inf
    for k in range(n):
        if term[k] or (rms[k] > DIVERGE_FACTOR * run_min):
            first_div = k + 1
            break
        if valid[k]:
            run_min = min(run_min, rms[k])
    out["first_diverging_trial"] = first_div
    growth, start, stop = math.nan, 0, 0
    if k_end >= 2:
        kb = int(np.argmin(rms[:k_end]))
        stop = k_end
        above = np.flatnonzero(rms[kb + 1:k_end] > cap_mm)
        if len(above):
            stop = kb + 1 + int(above[0])
        start = max(stop - window, kb + 1) if stop - (kb + 1) >= min_fit else max(0, stop - window)
        if stop - start >= 3:
            t = np.arange(start, stop)
            growth = float(np.exp(np.polyfit(t, np.log(rms[start:stop]), 1)[0]))
    out["growth"] = growth
    out["growth_window"] = f"{start + 1}-{stop}" if stop - start >= 3 else ""
    out["_window_end"] = stop
    risen = stop >= 1 and valid.any() and rms[stop - 1] >= RISE_FACTOR * out["best_mm"]
    out["observed_diverges"] = bool(first_div is not None or (growth > 1.0 + GROWTH_TOL and risen))
    return out


def divergence_scores(predicted: Any, observed: Any) -> dict[str, Any]:
    """Scores of a divergence call against the simulated outcome, ``"diverges"`` the positive class.

    ``predicted`` and ``observed`` hold ``"diverges"``/``"converges"`` per configuration. Returns the
    counts ``tp``, ``fp`` (false alarms), ``fn`` (missed divergences), ``tn``, and
    ``precision = tp / (tp + fp)`` (the predicted divergences that diverged), ``recall = tp / (tp + fn)``
    (the divergences that were predicted), ``false_alarm_rate = fp / (fp + tn)`` (the converging
    configurations predicted to diverge); ``nan`` where a denominator is 0.

    >>> s = divergence_scores(["diverges", "diverges", "converges"], ["diverges", "converges", "converges"])
    >>> [s[k] for k in ("tp", "fp", "fn", "tn", "precision", "recall", "false_alarm_rate")]
    [1, 1, 0, 1, 0.5, 1.0, 0.5]
    """
    pred = np.asarray(predicted) == "diverges"
    obs = np.asarray(observed) == "diverges"
    if pred.shape != obs.shape:
        raise ValueError(f"predicted and observed differ in length: {pred.shape} and {obs.shape}")
    tp, fp = int(np.sum(pred & obs)), int(np.sum(pred & ~obs))
    fn, tn = int(np.sum(~pred & obs)), int(np.sum(~pred & ~obs))

    def ratio(a: int, b: int) -> float:
        return a / b if b else math.nan

    return {"tp": tp, "fp": fp, "fn": fn, "tn": tn, "precision": ratio(tp, tp + fp), "recall": ratio(tp, tp + fn),
            "false_alarm_rate": ratio(fp, fp + tn)}


def growth_by_prediction(df, edges: tuple[float, ...] = PRED_GROWTH_BINS) -> list[dict[str, Any]]:
    """Measured against predicted growth per trial, binned by the predicted factor ``pred_growth``.

    Every configuration falls in one bin (``(-inf, e0]``, ``(e0, e1]``, ..., ``(e_last, inf)``, and
    ``inf``: unstable within a trial), whatever either verdict. Per bin: ``n`` configurations,
    ``observed_diverging``, ``n_fit`` (with a measured growth factor), the median measured factor and
    the quartiles of ``growth / pred_growth`` (``nan`` for the ``inf`` bin or an empty fit).
    """
    pg = df["pred_growth"].to_numpy(dtype=np.float64)
    g = df["growth"].to_numpy(dtype=np.float64)
    div = (df["observed"] == "diverges").to_numpy()
    bounds = [-math.inf, *edges, math.inf]
    out = []
    for k in range(len(bounds)):
        if k < len(bounds) - 1:
            lo, hi = bounds[k], bounds[k + 1]
            sel = (pg > lo) & (pg <= hi) & np.isfinite(pg)
            label = (f"<= {hi:g}" if lo == -math.inf else f"> {lo:g}" if hi == math.inf else f"{lo:g}-{hi:g}")
        else:
            lo = hi = math.inf
            sel = ~np.isfinite(pg)
            label = "inf (unstable in a trial)"
        fit = sel & np.isfinite(g)
        r = g[fit] / pg[fit] if k < len(bounds) - 1 else np.array([])
        out.append({"pred_growth": label, "low": lo, "high": hi, "n": int(sel.sum()),
                    "observed_diverging": int((sel & div).sum()), "n_fit": int(fit.sum()),
                    "median_growth": float(np.median(g[fit])) if fit.any() else math.nan,
                    "ratio_q25": float(np.quantile(r, 0.25)) if len(r) else math.nan,
                    "ratio_median": float(np.median(r)) if len(r) else math.nan,
                    "ratio_q75": float(np.quantile(r, 0.75)) if len(r) else math.nan})
    return out


def _fmt_opt(v: Any) -> str:
    return "none" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:g}"


def _fmt_value(v: Any) -> str:
    """A grid value for titles and tables (bools and strings as they are, numbers by :func:`_fmt_opt`)."""
    if isinstance(v, (bool, np.bool_, str)):
        return str(v)
    return _fmt_opt(float(v)) if v is not None else "none"


def analyse(configs: list[dict[str, Any]], results: dict[int, dict[str, Any]], freqs: dict[int, np.ndarray],
            slice_of: dict[int, int]):
    """``(atlas frame, per-trial frame)`` from the slices' results (pandas)."""
    import pandas as pd

    rows, trial_rows = [], []
    for cid, c in enumerate(configs):
        if cid not in results:
            continue
        r = results[cid]
        st = trial_statistics(r["rms_mm"], r["terminated"])
        row: dict[str, Any] = {"config": cid, **c, "slice": slice_of[cid]}
        pd_ilc = c["learner"] == "pd_ilc"
        row["pd_lp"] = PD_LP_PER_KL * c["kl"] if pd_ilc else math.nan  # pd_ilc's gains (N m/rad, N m s/rad)
        row["pd_ld"] = c["kl"] if pd_ilc else math.nan
        for k in ("trials", "rms_first_mm", "rms_final_mm", "final_terminated", "best_mm", "best_trial",
                  "first_diverging_trial", "first_terminated_trial", "growth", "growth_window"):
            row[k] = st[k]
        end = st["_window_end"]
        f_dom = float(r["dominant_hz"][end - 1]) if end >= 1 else math.nan
        row["dominant_hz"] = f_dom
        row["n_terminated"] = st["n_terminated"]
        row["n_memory_restored"] = int(np.sum(r["memory_restored"]))
        row["ff_saturated_steps"] = int(np.sum(r["ff_saturated_steps"]))
        row["torque_saturated_steps"] = int(np.sum(r["torque_saturated_steps"]))
        row["observed"] = "diverges" if st["observed_diverges"] else "converges"
        row["pred_growth"] = r["pred_growth"]
        row["pred_growth_mean"] = r["pred_growth_mean"]
        row["pred_peak_hz"] = r["pred_peak_hz"]
        row["pred_peak_t_s"] = r["pred_peak_t_s"]
        row["pred_loop_radius"] = r["pred_loop_radius"]
        f = freqs[slice_of[cid]]
        row["pred_growth_at_dominant"] = (float(r["curve"][int(np.argmin(np.abs(f - f_dom)))])
                                          if math.isfinite(f_dom) and math.isfinite(r["pred_growth"]) else math.nan)
        row["predicted"] = "diverges" if r["pred_diverges"] else "converges"
        row["agree"] = row["predicted"] == row["observed"]
        gm = r["pred_growth_mean"]
        row["predicted_mean"] = "diverges" if not (gm <= 1.0 + GROWTH_TOL) else "converges"
        row["agree_mean"] = row["predicted_mean"] == row["observed"]
        # trials the fastest predicted mode needs to grow 100-fold; a run shorter than that cannot show it
        gp = r["pred_growth"]
        row["pred_trials_x100"] = (math.log(100.0) / math.log(gp) if gp > 1.0 + GROWTH_TOL and math.isfinite(gp)
                                   else (0.0 if not math.isfinite(gp) else math.nan))
        row["decidable"] = not (row["pred_trials_x100"] > len(r["rms_mm"]))
        g, gp = row["growth"], row["pred_growth"]
        row["growth_rate_ratio"] = (math.log(g) / math.log(gp) if row["observed"] == row["predicted"] == "diverges"
                                    and math.isfinite(g) and math.isfinite(gp) and g > 1 and gp > 1 else math.nan)
        rows.append(row)
        for k in range(len(r["rms_mm"])):
            trial_rows.append({"config": cid, "trial": k + 1, "rms_mm": float(r["rms_mm"][k]),
                               "terminated": bool(r["terminated"][k]), "memory_restored": bool(r["memory_restored"][k]),
                               "ff_saturated_steps": int(r["ff_saturated_steps"][k]),
                               "dominant_hz": float(r["dominant_hz"][k])})
    return pd.DataFrame(rows), pd.DataFrame(trial_rows)


# ---------------------------------------------------------------------------------------------
# Outputs
# ---------------------------------------------------------------------------------------------


def plot_heatmaps(df, out: Path) -> list[str]:
    """One PNG per learner: Kl (rows) x DOB cutoff (columns) per combination of the other settings
    that varies both; colour ``log10(final / best)``; ``D``/``C`` observed | predicted; red frame:
    disagreement; the numbers: measured / predicted growth per trial."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    others = [k for k in KEY_ORDER if k not in ("learner", "kl", "dob_cutoff_hz")]
    for learner in [x for x in LEARNERS if x in set(df["learner"])]:
        d = df[df["learner"] == learner]
        panels = []
        for key, g in d.groupby([d[k].map(repr) for k in others], sort=False):
            if g["kl"].nunique() >= 2 and g["dob_cutoff_hz"].nunique() >= 2:
                panels.append(g)
        if not panels:
            continue
        firsts = [g.iloc[0] for g in panels]
        vary = [k for k in others if len({repr(r[k]) for r in firsts}) > 1]
        ncol = min(len(panels), 2)
        nrow = math.ceil(len(panels) / ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(6.2 * ncol, 4.6 * nrow), squeeze=False, layout="constrained")
        im = None
        for ax, g in zip(axes.ravel(), panels):
            kls = sorted(g["kl"].unique())
            qs = sorted(g["dob_cutoff_hz"].unique())
            val = np.full((len(kls), len(qs)), np.nan)
            for _, row in g.iterrows():
                i, j = kls.index(row["kl"]), qs.index(row["dob_cutoff_hz"])
                ratio = row["rms_final_mm"] / row["best_mm"] if row["best_mm"] > 0 else np.nan
                val[i, j] = np.log10(max(ratio, 1.0)) if np.isfinite(ratio) else 4.0
                obs, pred = row["observed"][0].upper(), row["predicted"][0].upper()
                gm = "-" if not np.isfinite(row["growth"]) else f"{row['growth']:.3f}"
                gp = "inf" if not np.isfinite(row["pred_growth"]) else f"{row['pred_growth']:.3f}"
                ax.text(j, i, f"{obs}|{pred}\n{gm}/{gp}", ha="center", va="center", fontsize=6.5,
                        color="white" if val[i, j] > 2.0 else "black")
                if not row["agree"]:
                    ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec="red", lw=2.0))
            im = ax.imshow(val, origin="lower", aspect="auto", cmap="viridis", vmin=0.0, vmax=4.0)
            ax.set_xticks(range(len(qs)), [f"{q:g}" for q in qs])
            ax.set_yticks(range(len(kls)), [f"{k:g}" for k in kls])
            ax.set_xlabel("DOB Q-filter cutoff (Hz)")
            ax.set_ylabel("Kl" if learner == "rlc" else "Kl (Lp = 5 Kl, Ld = Kl)")
            first = g.iloc[0]
            ax.set_title(", ".join(f"{k} {_fmt_value(first[k])}" for k in vary) or "all configurations", fontsize=9)
        for ax in axes.ravel()[len(panels):]:
            ax.axis("off")
        fig.suptitle(f"{learner}: log10(final / best RMS); cell: observed|predicted (C converges, D diverges), "
                     "growth per trial measured/predicted; red frame: disagreement", fontsize=9)
        fig.colorbar(im, ax=axes.ravel().tolist(), shrink=0.8, label="log10(final / best)")
        name = f"heatmap_{learner}.png"
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        files.append(name)
    return files


def plot_growth(df, out: Path) -> list[str]:
    """Measured vs predicted per-trial growth factor (and vs the prediction at the dominant frequency),
    and measured / predicted against the predicted factor, coloured by the observed outcome."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = df[np.isfinite(df["growth"]) & np.isfinite(df["pred_growth"])]
    if d.empty:
        return []
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.6))
    for ax, col, title in ((axes[0], "pred_growth", "predicted growth (max over frequency)"),
                           (axes[1], "pred_growth_at_dominant", "predicted growth at the error's dominant frequency")):
        for learner, marker in zip(LEARNERS, ("o", "s")):
            for agree, colour in ((True, "tab:blue"), (False, "tab:red")):
                s = d[(d["learner"] == learner) & (d["agree"] == agree)]
                if len(s):
                    ax.scatter(s[col], s["growth"], marker=marker, s=16, c=colour, alpha=0.7,
                               label=f"{learner}, {'agree' if agree else 'disagree'}")
        lo = float(min(d["growth"].min(), d[col].min(), 0.5))
        hi = float(max(d["growth"].max(), d[col][np.isfinite(d[col])].max(), 1.2))
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
        ax.axhline(1.0, color="grey", lw=0.5)
        ax.axvline(1.0, color="grey", lw=0.5)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(title)
        ax.set_ylabel("measured growth per trial (Cartesian RMS)")
        ax.legend(fontsize=7)
    ax = axes[2]
    for learner, marker in zip(LEARNERS, ("o", "s")):
        for outcome, colour in (("converges", "tab:green"), ("diverges", "tab:purple")):
            s = d[(d["learner"] == learner) & (d["observed"] == outcome)]
            if len(s):
                ax.scatter(s["pred_growth"], s["growth"] / s["pred_growth"], marker=marker, s=16, c=colour, alpha=0.7,
                           label=f"{learner}, observed {outcome}")
    ax.axhline(1.0, color="k", ls="--", lw=0.8)
    ax.axvline(1.0 + GROWTH_TOL, color="grey", lw=0.5)
    ax.set_xscale("log")
    ax.set_xlabel("predicted growth per trial (the estimate)")
    ax.set_ylabel("measured / predicted growth per trial")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "growth.png", dpi=110)
    plt.close(fig)
    return ["growth.png"]


def _grid_text(grid: dict[str, Any]) -> str:
    lines = []
    for i, b in enumerate(grid["blocks"]):
        parts = [f"{k} {{{', '.join(_fmt_opt(v) if not isinstance(v, (str, bool)) else str(v) for v in b[k])}}}"
                 for k in KEY_ORDER if k in b]
        lines.append(f"- block {i + 1}: " + " x ".join(parts))
    rest = ", ".join(f"{k} {_fmt_opt(v) if not isinstance(v, (str, bool)) else v}" for k, v in DEFAULTS.items())
    lines.append(f"- keys a block leaves out: {rest}")
    return "\n".join(lines)


def _frac(a: int, b: int) -> str:
    """``a/b = x %``, or ``a/0 (n/a)``."""
    return f"{a}/{b} = {100.0 * a / b:.1f} %" if b else f"{a}/0 (n/a)"


def _agree_mean_text(df) -> str:
    """Agreement of the trial-averaged verdict with the simulation, ``k/n = x % agree``."""
    return _frac(int(df["agree_mean"].sum()), len(df)) + " agree"


def summary_markdown(df, grid: dict[str, Any], meta: dict[str, Any]) -> str:
    """The atlas summary (also printed)."""
    import pandas as pd

    n = len(df)
    obs_div = int((df["observed"] == "diverges").sum())
    pred_div = int((df["predicted"] == "diverges").sum())
    agree = int(df["agree"].sum())
    lines = [f"# Convergence atlas: {meta['name']}", "",
             f"{n} configurations x {meta['trials']} trials (seed {SEED}, paper-literal limits: no feed-forward "
             f"clip, no stops), {len(meta['slices'])} slices on {meta['workers']} worker(s) ({meta['backend']}); "
             f"wall time **{meta['wall_s']:.0f} s** ("
             + (f"estimated {meta['estimate_s']:.0f} s" if math.isfinite(meta["estimate_s"]) else "no estimate")
             + f"); {meta['date']}.", "",
             "## Grid", "", _grid_text(grid), "",
             "## Outcome", "",
             f"- observed: **{n - obs_div} converge, {obs_div} diverge**; predicted (the estimate): {n - pred_div} "
             f"converge, {pred_div} diverge",
             f"- **agreement of the prediction with the simulation: {agree}/{n} = {100.0 * agree / max(n, 1):.1f} %**"]
    conf = pd.crosstab(df["predicted"], df["observed"]).reindex(index=["converges", "diverges"],
                                                                columns=["converges", "diverges"], fill_value=0)
    lines += ["", "| predicted \\ observed | converges | diverges |", "|---|---:|---:|"]
    for p in conf.index:
        lines.append(f"| {p} | {conf.loc[p, 'converges']} | {conf.loc[p, 'diverges']} |")
    sc = divergence_scores(df["predicted"], df["observed"])
    scm = divergence_scores(df["predicted_mean"], df["observed"])
    lines += ["", f"- **divergence call (positive: diverges): precision {_frac(sc['tp'], sc['tp'] + sc['fp'])}, "
              f"recall {_frac(sc['tp'], sc['tp'] + sc['fn'])}; false alarms {_frac(sc['fp'], sc['fp'] + sc['tn'])} of "
              f"the configurations that converged**",
              f"- with the trial-averaged growth (pred_growth_mean, the frozen points averaged): {_agree_mean_text(df)}; "
              f"precision {_frac(scm['tp'], scm['tp'] + scm['fp'])}, recall {_frac(scm['tp'], scm['tp'] + scm['fn'])}, "
              f"false alarms {_frac(scm['fp'], scm['fp'] + scm['tn'])}",
              "- agreement by learner: " + "; ".join(f"{k} {int(v['sum'])}/{int(v['count'])}" for k, v in
                                                   df.groupby("learner")["agree"].agg(["sum", "count"]).iterrows())]
    slow = df[~df["decidable"]]
    if len(slow):
        lines.append(f"- predicted to need more than the run's {meta['trials']} trials to grow 100-fold: {len(slow)} "
                     f"configurations, of which {int((slow['observed'] == 'diverges').sum())} diverged and "
                     f"{int((slow['observed'] == 'converges').sum())} converged")

    bins = [b for b in growth_by_prediction(df) if b["n"]]
    if bins:
        lines += ["", "Measured over predicted growth per trial, by the predicted factor (all configurations; the "
                  "prediction is a frozen-time, infinite-trial estimate):", "",
                  "| predicted growth | configurations | observed diverging | with a measured growth | "
                  "median measured growth | measured / predicted: median | quartiles |",
                  "|---|---:|---:|---:|---:|---:|---:|"]
        for b in bins:
            med = "-" if math.isnan(b["median_growth"]) else f"{b['median_growth']:.4f}"
            rat = "-" if math.isnan(b["ratio_median"]) else f"{b['ratio_median']:.4f}"
            qs = "-" if math.isnan(b["ratio_q25"]) else f"{b['ratio_q25']:.4f}-{b['ratio_q75']:.4f}"
            lines.append(f"| {b['pred_growth']} | {b['n']} | {b['observed_diverging']} | {b['n_fit']} | {med} | "
                         f"{rat} | {qs} |")

    def rate_ratio(pred_col: str):
        sel = df[(df["observed"] == "diverges") & (df[pred_col] > 1) & np.isfinite(df[pred_col])
                 & np.isfinite(df["growth"]) & (df["growth"] > 1)]
        return np.log(sel["growth"]) / np.log(sel[pred_col])

    parts = []
    for col, what in (("pred_growth", "the prediction (max over the reference)"),
                      ("pred_growth_mean", "the trial-averaged prediction"),
                      ("pred_growth_at_dominant", "the prediction at the error's dominant frequency")):
        rr = rate_ratio(col)
        if len(rr):
            parts.append(f"| {what} | {len(rr)} | {rr.median():.2f} | {rr.quantile(0.25):.2f}-{rr.quantile(0.75):.2f} | "
                         f"{int((np.abs(rr - 1) <= 0.25).sum())} |")
    if parts:
        lines += ["", "Growth rates of the configurations observed to diverge (with a measured and a predicted factor "
                  "above 1), measured against predicted (rate = ln of the per-trial growth factor):", "",
                  "| against | configurations | median measured/predicted rate | quartiles | within 25 % |",
                  "|---|---:|---:|---:|---:|", *parts]
    tab = df.assign(filt=df["memory_filter_hz"].map(_fmt_opt)).pivot_table(
        index="kl", columns=["learner", "filt"], values="observed", aggfunc=lambda s: f"{(s == 'diverges').sum()}/{len(s)}")
    if tab.size:
        lines += ["", "Diverging / total per Kl (columns: learner, memory filter Hz):", "",
                  "| Kl | " + " | ".join(f"{a} {b}" for a, b in tab.columns) + " |",
                  "|---:|" + "---:|" * len(tab.columns)]
        for kl, row in tab.iterrows():
            lines.append(f"| {kl:g} | " + " | ".join(str(v) if isinstance(v, str) else "" for v in row) + " |")
    lines += ["", "## Limit events", "",
              f"- configurations with a terminated trial (non-finite state): {int((df['n_terminated'] > 0).sum())} "
              f"({int(df['n_terminated'].sum())} trials); memory restorations: {int(df['n_memory_restored'].sum())}",
              f"- feed-forward clipped steps: {int(df['ff_saturated_steps'].sum())}; actuator-limited steps: "
              f"{int(df['torque_saturated_steps'].sum())} (no limits under the paper's setting)"]
    dis = df[~df["agree"]]
    if len(dis):
        cols = ["config", "learner", "kl", "dob_cutoff_hz", "memory_filter_hz", "payload_kg", "sensor_noise", "sim_dt",
                "reset_mode", "best_mm", "rms_final_mm", "growth", "pred_growth", "pred_growth_mean", "pred_peak_hz",
                "decidable", "observed", "predicted"]
        shown = dis[cols].head(40).assign(memory_filter_hz=dis["memory_filter_hz"].map(_fmt_opt))
        lines += ["", f"## Disagreements ({len(dis)})", "", shown.to_markdown(index=False, floatfmt=".4g")]
        if len(dis) > 40:
            lines.append(f"\n... and {len(dis) - 40} more (atlas.csv, column agree).")
    lines += ["", "## Definitions", "",
              f"- observed *diverges*: a terminated trial, an RMS above {DIVERGE_FACTOR:g}x the best so far (the first "
              f"diverging trial), or a growth above 1 + {GROWTH_TOL:g} per trial that has raised the RMS to "
              f"{RISE_FACTOR:g}x its best; growth: least-squares fit of ln RMS over the last {GROWTH_WINDOW} trials after "
              f"the minimum, before a terminated trial and before the RMS passes {LINEAR_CAP_MM:g} mm",
              f"- predicted *diverges*: the estimated trial-to-trial map of the sampled loop (linearised and frozen at "
              f"points of the reference, for an infinitely long trial) has a growth factor (spectral radius) above "
              f"1 + {GROWTH_TOL:g} at some frequency, or the loop is unstable within a trial "
              "(baselines/convergence.py, docs/convergence.md); an estimate of a time-varying loop, not a bound",
              "- precision: the predicted divergences that diverged; recall: the divergences that were predicted; "
              "false alarms: the configurations that converged but were predicted to diverge"]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# Time estimate and progress
# ---------------------------------------------------------------------------------------------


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


class Progress:
    """Configurations done: a tqdm bar on a terminal, one plain line per slice otherwise."""

    def __init__(self, total: int, quiet: bool) -> None:
        self.total, self.done, self.quiet = total, 0, quiet
        self.t0 = time.perf_counter()
        self.bar = None
        if not quiet and sys.stderr.isatty():
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, unit="config", desc="dolc-atlas")

    def update(self, label: str, n: int, outcome: Outcome) -> None:
        self.done += n
        status = "done" if outcome.status == "ok" else "FAILED"
        if self.bar is not None:
            self.bar.update(n)
            self.bar.set_postfix_str(f"{label}: {status}")
        elif not self.quiet:
            print(f"[{self.done}/{self.total} configurations, {time.perf_counter() - self.t0:.0f} s] slice {label}: "
                  f"{status} in {outcome.wall_s:.1f} s", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


# ---------------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------------


def _load() -> tuple[float | None, int]:
    """The 1-minute load average (``None`` where unknown) and the usable CPUs."""
    import os

    from dolc_gym.results.provenance import usable_cpus

    try:
        return os.getloadavg()[0], usable_cpus()
    except (AttributeError, OSError):
        return None, usable_cpus()


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, no usage dump
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="dolc-atlas", description=__doc__.split("\n\n")[0],
                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--version", action="version", version=f"dolc-atlas {__import__('dolc_gym').__version__}")
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--preset", choices=tuple(PRESETS), default=None,
                     help="default: the default grid (308 configurations x 300 trials, about 20 s on 2 cores); tiny: Kl {20, 500} x DOB "
                          "cutoff {50, 100} Hz with a 20 Hz memory filter, 5 trials")
    src.add_argument("--grid", default=None, help="a YAML grid file (see the module docstring)")
    ap.add_argument("--trials", type=int, default=None, help="trials per configuration (default: the grid's, else 300)")
    ap.add_argument("--out", default=None, help="output folder (default results/atlas/<name>)")
    ap.add_argument("--name", default=None, help="results/atlas/<name> (default: the preset or grid file name)")
    ap.add_argument("--workers", type=int, default=None, help="processes, or CPUs of a local Ray (default: usable CPUs)")
    ap.add_argument("--backend", choices=("process", "ray"), default="process")
    ap.add_argument("--address", default=None, help="with --backend ray: the cluster to connect to")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--no-estimate", action="store_true", help="skip the timing of a short batch before the run")
    ap.add_argument("--quiet", action="store_true", help="no progress output")
    return ap


def resolve(args: argparse.Namespace) -> dict[str, Any]:
    """The run's configuration from the command line (raises :class:`UsageError` / :class:`GridError`)."""
    from dolc_gym.results.provenance import usable_cpus

    if args.grid is not None:
        grid = load_grid(args.grid)
        name = args.name or Path(args.grid).stem
    else:
        preset = args.preset or "default"
        grid = validate_grid(PRESETS[preset], f"preset {preset}")
        name = args.name or preset
    trials = args.trials if args.trials is not None else (grid["trials"] or 300)
    if trials < 1:
        raise UsageError("--trials must be >= 1")
    problem = backend_problem(args.backend, args.address)
    if problem:
        raise UsageError(problem)
    workers = args.workers if args.workers is not None else usable_cpus()
    if workers < 1:
        raise UsageError("--workers must be >= 1")
    if not name or "/" in name or name in (".", ".."):
        raise UsageError(f"--name must be a plain folder name, got {name!r}")
    configs = expand(grid)
    try:
        slices = plan_slices(configs)
    except GridError as exc:
        raise GridError(f"{args.grid or 'preset ' + (args.preset or 'default')}: {exc}") from None
    out = Path(args.out) if args.out else Path("results") / "atlas" / name
    return {"name": name, "grid": grid, "trials": int(trials), "configs": configs, "slices": slices,
            "workers": int(workers), "backend": args.backend, "address": args.address, "out": out}


def _prepare_out(out: Path) -> None:
    from dolc_gym.io import read_json

    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        cfg = out / "config.json"
        try:
            ok = cfg.is_file() and read_json(cfg).get("tool") == "dolc-atlas"
        except (ValueError, AttributeError):
            ok = False
        if not ok:
            raise UsageError(f"{out} is not empty and holds no earlier atlas (config.json of dolc-atlas); "
                             "choose another --out")
        for pattern in OUTPUT_FILES:  # an earlier atlas: its outputs go, nothing else
            for f in out.glob(pattern):
                f.unlink()
    out.mkdir(parents=True, exist_ok=True)


def main(argv: list[str] | None = None) -> int:
    """Run the atlas; returns the exit status (0 ok, 1 a slice failed, 2 bad arguments or grid, 130/143 interrupted)."""

    from dolc_gym.io import write_json_atomic
    from dolc_gym.results.provenance import provenance

    t_start = time.perf_counter()
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = build_parser().parse_args(argv)
        run = resolve(args)
        _prepare_out(run["out"])
    except (UsageError, GridError) as exc:
        print(f"dolc-atlas: error: {exc}", file=sys.stderr)
        return 2
    out, configs, slices = run["out"], run["configs"], run["slices"]
    cfg = {"configs": configs, "slices": slices, "trials": run["trials"]}
    arm_steps = sum(len(s["arms"]) * round(PERIOD_S / s["env"]["sim_dt"]) for s in slices) * run["trials"]
    est, per_slice = (math.nan, [math.nan] * len(slices))
    restore = install_signal_handlers()
    try:
        if not args.no_estimate:
            est, per_slice = estimate(cfg, run["workers"] if run["backend"] == "process" else run["workers"])
        if not args.quiet:
            note = "no estimate"
            if math.isfinite(est):
                note = f"estimated {est:.0f} s ({est / 60:.1f} min) from a timed short batch of each slice"
                load, cpus = _load()
                if load is not None and run["backend"] == "process" and load + run["workers"] > cpus + 0.5:
                    busy = est * (load + run["workers"]) / cpus
                    note += (f"; other processes keep the {cpus} CPU(s) busy (load average {load:.1f}): "
                             f"expect up to {busy:.0f} s")
            print(f"dolc-atlas: {len(configs)} configurations in {len(slices)} slices x {run['trials']} trials "
                  f"({arm_steps:.3g} arm-steps) on {run['workers']} worker(s) ({run['backend']}); {note}",
                  file=sys.stderr, flush=True)
        items = sorted(((s["index"], s["label"]) for s in slices),
                       key=lambda it: -per_slice[it[0]] if math.isfinite(per_slice[it[0]]) else 0.0)
        results: dict[int, dict[str, Any]] = {}
        freqs: dict[int, np.ndarray] = {}
        failed: dict[str, str] = {}
        walls: dict[int, float] = {}
        progress = Progress(len(configs), args.quiet)

        def on_done(item: Any, outcome: Outcome) -> None:
            idx, label = item
            if outcome.status == "ok":
                results.update(outcome.results["configs"])
                freqs[idx] = outcome.results["freqs"]
                walls[idx] = outcome.wall_s
            else:
                failed[label] = outcome.error
                (out / f"failed_slice_{idx}.txt").write_text(outcome.error)
            progress.update(label, len(slices[idx]["arms"]), outcome)

        t0 = time.perf_counter()
        try:
            run_items(items, cfg, run["workers"], on_done, backend=run["backend"], address=run["address"], fn=run_slice)
        finally:
            progress.close()
        sim_wall = time.perf_counter() - t0
    except KeyboardInterrupt:
        print("\ndolc-atlas: interrupted", file=sys.stderr)
        return 130
    except SystemExit as exc:
        if exc.code == 143:
            print("\ndolc-atlas: terminated", file=sys.stderr)
            return 143
        raise
    finally:
        restore()
    slice_of = {cid: s["index"] for s in slices for cid in s["arms"]}
    df, trials_df = analyse(configs, results, freqs, slice_of)
    files = []
    meta = {"tool": "dolc-atlas", "name": run["name"], "command": ["dolc-atlas", *argv], "trials": run["trials"],
            "seed": SEED, "workers": run["workers"], "backend": run["backend"], "address": run["address"],
            "grid": run["grid"], "defaults": DEFAULTS, "configurations": len(configs),
            "slices": [{"index": s["index"], "label": s["label"], "env": s["env"], "configs": s["arms"],
                        "env_kwargs": env_kwargs(s["env"]), "estimate_s": per_slice[s["index"]],
                        "wall_s": walls.get(s["index"])} for s in slices],
            "learners": {"rlc": "RepetitiveLearningController(kl=(Kl, Kl), mode='repetitive', memory_filter_hz)",
                         "pd_ilc": f"PDTypeILC(lp={PD_LP_PER_KL:g} Kl, ld=Kl, lead={PD_LEAD}, q_cutoff_hz=memory_filter_hz)"},
            "definitions": {"diverge_factor": DIVERGE_FACTOR, "rise_factor": RISE_FACTOR, "growth_window": GROWTH_WINDOW,
                            "linear_cap_mm": LINEAR_CAP_MM, "min_fit": MIN_FIT, "growth_tol": GROWTH_TOL},
            "estimate_s": est, "wall_s": time.perf_counter() - t_start, "simulation_wall_s": sim_wall,
            "failed_slices": sorted(failed), "date": time.strftime("%Y-%m-%d %H:%M"), "provenance": provenance()}
    if len(df):
        df.to_csv(out / "atlas.csv", index=False, float_format="%.6g")
        trials_df.to_csv(out / "per_trial.csv", index=False, float_format="%.6g")
        files += ["atlas.csv", "per_trial.csv"]
        if not args.no_plots:
            files += plot_heatmaps(df, out)
            files += plot_growth(df, out)
        meta["divergence_call"] = {"pred_growth": divergence_scores(df["predicted"], df["observed"]),
                                   "pred_growth_mean": divergence_scores(df["predicted_mean"], df["observed"])}
        meta["growth_by_prediction"] = growth_by_prediction(df)
        meta["wall_s"] = time.perf_counter() - t_start
        text = summary_markdown(df, run["grid"], meta)
        (out / "summary.md").write_text(text)
        files.append("summary.md")
    meta["files"] = files + ["config.json"]
    write_json_atomic(out / "config.json", meta)
    if len(df) and not args.quiet:
        print(text)
    est_text = f"estimated {est:.0f} s" if math.isfinite(est) else "no estimate"
    print(f"dolc-atlas: {len(df)} of {len(configs)} configurations in {meta['wall_s']:.1f} s "
          f"({est_text}); wrote {', '.join(meta['files'])} to {out}/", file=sys.stderr)
    if failed:
        print(f"dolc-atlas: {len(failed)} slice(s) FAILED: {', '.join(failed)} (tracebacks in {out}/failed_slice_*.txt)",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
