"""``dolc_gym/TwoLinkDOB-v0``: the paper's two-link arm with disturbance observer and feedback.

## Description

A two-link rigid arm in a vertical plane (paper Table 1, :mod:`dolc_gym.physics`) traces a circle
of radius 0.25 m about (0.4, 0.4) m once per trial of T = 2 s (Sec. 4, :mod:`dolc_gym.task`).
Inside the environment, at every simulation step (``sim_dt``, default 1 ms), the feedback law of
eq. (14)-(15) and a per-joint disturbance observer (Sec. 2, Fig. 2, eq. 48,
:mod:`dolc_gym.control`) close the loop. The agent adds a feed-forward torque::

    tau_c = tau_ff + tau_fb                       (eq. 17: tau_ff is the learning term tau_l)

so a repetitive learning controller and an RL residual act through the same channel.
**One episode is one trial.** The agent acts every ``frame_skip`` simulation steps (default 1).

## Action space

``Box(-action_limit_nm, action_limit_nm, (2,), float64)``: feed-forward joint torque ``tau_ff``
(N m), held for ``frame_skip`` steps. Default bounds +-100 N m. Actions outside the bounds are
clipped *and reported* (``info["ff_saturated"]``, ``trial_metrics["ff_saturated_steps"]``); NaN/inf
or a wrong shape raise ``ValueError``.

## Observation space

``Box(-inf, inf, (14,), float64)``, built from measured values (noisy under ``sensor_noise``):

=====  ===========  ==========================================  =======
index  name         meaning                                     unit
=====  ===========  ==========================================  =======
0:2    ``e``        ``q_d - q_meas``                            rad
2:4    ``de``       ``dq_d - dq_meas``                          rad/s
4:6    ``q``        measured joint angles                       rad
6:8    ``dq``       measured joint velocities                   rad/s
8:10   ``q_d``      desired joint angles                        rad
10:12  ``dq_d``     desired joint velocities                    rad/s
12:14  ``phase``    ``sin, cos`` of ``2 pi t / T``              --
=====  ===========  ==========================================  =======

:data:`OBS_SLICES` maps these names to slices.

## Rewards

Per simulation step ``-(|x - x_d| / 1 mm)^2`` with ``x`` the true end-effector position after the
step; the agent's reward is the mean over its ``frame_skip`` steps (``info["reward_terms"]``).
Over a trial, ``sqrt(-mean reward)`` is the Cartesian RMS error in mm. A diverging step
additionally gets ``-divergence_penalty``.

## Starting state

``reset_mode="identical"`` (default): every trial starts at rest at ``q_d(0)``, with the observer
in the steady state that holds the arm there (as if it had been running while the arm waited).
``reset_mode="continuous"``: a reset without a seed continues from where the last trial ended (arm,
observer and estimator states); a seeded reset, the first reset and a reset after divergence
restart at rest.

## Episode end

Truncated after T (``T / (sim_dt * frame_skip)`` agent steps). Terminated early only if the
simulation diverges: a non-finite state, a joint error beyond ``max_joint_error_rad`` (default
1 rad) or a joint speed beyond ``max_joint_velocity_rad_s`` (default 50 rad/s). Then
``info["diverged"] = True`` and the state is left at its last valid value.

## Info

Every step: ``time_s``, ``step`` (simulation steps into the trial), ``trial``, true ``q``, ``dq``;
measured ``q_meas``, ``dq_meas``; ``q_d``, ``dq_d``, ``e``, ``de``, ``r`` (measured-based, at
``time_s``); Cartesian ``x``, ``x_d`` (m); and the torques of the last simulation step (N m):
``tau_fb``, ``tau_ff``, ``tau`` (applied motor torque), ``d_hat`` (observer estimate), ``tau_d``
(true lumped disturbance of eq. 4 at that step's start: ``tau - Mn ddq - Bn dq``), ``tau_ext``
(scenario torque); ``ff_saturated`` (per joint), ``torque_saturated_steps``, ``reward_terms``,
``diverged``. The reset info adds ``scenario``, ``drawn`` (the scenario's random values),
``steps_per_trial``, ``control_dt_s``, ``period_s`` and ``reset_mode``. At the last step of a trial: ``trial_metrics`` (:func:`dolc_gym.metrics.trial_metrics`).

## Arguments

See :class:`TwoLinkDOBEnv`.

## Version history

* v0: initial release.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .. import loop as L
from ..control import DOBConfig, FeedbackGains, design_dob, discretise, dirty_derivative_tf
from ..metrics import trial_metrics
from ..physics import ArmParams, _fk, gravity, friction, forward_kinematics
from ..render import draw_frame
from ..scenarios import Scenario, TrialContext, make_scenario
from ..task import CircleTask

__all__ = ["TwoLinkDOBEnv", "OBS_SLICES", "RESET_MODES"]

#: Named slices of the observation vector.
OBS_SLICES = {
    "e": slice(0, 2),
    "de": slice(2, 4),
    "q": slice(4, 6),
    "dq": slice(6, 8),
    "q_d": slice(8, 10),
    "dq_d": slice(10, 12),
    "phase": slice(12, 14),
}
_OBS_IDX = np.array([L.O_E, L.O_E + 1, L.O_DE, L.O_DE + 1, L.O_QM, L.O_QM + 1, L.O_DQM, L.O_DQM + 1,
                     L.O_QD, L.O_QD + 1, L.O_DQD, L.O_DQD + 1, L.O_SIN, L.O_COS])
RESET_MODES = ("identical", "continuous")
_INFO_PAIRS = (
    ("q", L.O_Q), ("dq", L.O_DQ), ("q_meas", L.O_QM), ("dq_meas", L.O_DQM), ("q_d", L.O_QD),
    ("dq_d", L.O_DQD), ("e", L.O_E), ("de", L.O_DE), ("r", L.O_R), ("x", L.O_X), ("x_d", L.O_XD),
    ("tau_fb", L.O_TFB), ("tau_ff", L.O_TFF), ("tau", L.O_TAU), ("d_hat", L.O_DHAT), ("tau_d", L.O_TD),
    ("tau_ext", L.O_TEXT),
)


def _coerce(value: Any, cls: type, name: str, true_default: Any = None):
    if value is None:
        return cls()
    if isinstance(value, cls):
        return value
    if isinstance(value, dict):
        try:
            return cls(**value)
        except TypeError as exc:
            raise TypeError(f"bad {name} settings {value!r}: {exc}") from exc
    raise TypeError(f"{name} must be a {cls.__name__}, a dict or None, got {type(value).__name__}")


def _limit_pair(value: Any, name: str) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.shape == ():
        a = np.array([a, a])
    if a.shape != (2,) or np.any(np.isnan(a)) or np.any(a <= 0):
        raise ValueError(f"{name} must be a positive scalar or pair (N m), got {value!r}")
    return a


class TwoLinkDOBEnv(gym.Env):
    """Two-link arm + disturbance observer + feedback; the action is a feed-forward torque.

    Args:
        time_law: ``"smooth"`` (default, rest-to-rest) or ``"constant"`` (paper-literal speed).
        period_s: trial period T (s), default 2.
        radius_m: circle radius (m), default 0.25.
        centre_m: circle centre (m), default (0.4, 0.4).
        direction: +1 counter-clockwise (default) or -1.
        params: true arm parameters (:class:`ArmParams` or dict); default Table 1.
        dob: ``True`` (default observer, eq. 48, first-order Q at 100 Hz), ``False`` (no observer),
            a :class:`DOBConfig` or a dict of its fields.
        gains: feedback gains (:class:`FeedbackGains` or dict); default eq. (49).
        scenario: scenario spec (:func:`dolc_gym.scenarios.make_scenario`), default ``"nominal"``.
        scenario_params: per-component settings, e.g. ``{"payload": {"mass_kg_range": (2, 2)}}``.
        sim_dt: simulation, feedback and observer step (s), default 1e-3.
        frame_skip: simulation steps per agent step, default 1 (the agent acts at 1/sim_dt).
        rk4_substeps: RK4 steps per simulation step (torque held), default 1.
        reset_mode: ``"identical"`` (default) or ``"continuous"``.
        action_limit_nm: feed-forward bound per joint (N m), default 100.
        torque_limit_nm: actuator limit on the applied torque per joint (N m), default ``None``.
        max_joint_error_rad: divergence bound on ``|q_d - q|`` (rad), default 1.
        max_joint_velocity_rad_s: divergence bound on ``|dq|`` (rad/s), default 50.
        divergence_penalty: extra negative reward on a diverging step, default 1e4.
        record: keep the trial's time series (needed for ``trial_metrics``), default True.
        render_mode: ``None`` or ``"rgb_array"``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        time_law: str = "smooth",
        period_s: float = 2.0,
        radius_m: float = 0.25,
        centre_m: tuple[float, float] = (0.4, 0.4),
        direction: int = 1,
        params: ArmParams | dict | None = None,
        dob: bool | DOBConfig | dict = True,
        gains: FeedbackGains | dict | None = None,
        scenario: Any = "nominal",
        scenario_params: dict[str, dict[str, Any]] | None = None,
        sim_dt: float = 1e-3,
        frame_skip: int = 1,
        rk4_substeps: int = 1,
        reset_mode: str = "identical",
        action_limit_nm: Any = 100.0,
        torque_limit_nm: Any = None,
        max_joint_error_rad: float = 1.0,
        max_joint_velocity_rad_s: float = 50.0,
        divergence_penalty: float = 1e4,
        record: bool = True,
        render_mode: str | None = None,
    ) -> None:
        super().__init__()
        self.task = CircleTask(centre_m=centre_m, radius_m=radius_m, period_s=period_s,
                               direction=direction, time_law=time_law)
        self.params = _coerce(params, ArmParams, "params")
        if isinstance(dob, bool):
            dob = DOBConfig(enabled=dob)
        self.dob_config: DOBConfig = _coerce(dob, DOBConfig, "dob")
        self.gains: FeedbackGains = _coerce(gains, FeedbackGains, "gains")
        self.scenario: Scenario = make_scenario(scenario, scenario_params)
        if not (isinstance(sim_dt, (float, int)) and math.isfinite(sim_dt) and sim_dt > 0):
            raise ValueError(f"sim_dt must be a positive number of seconds, got {sim_dt!r}")
        n = round(self.task.period_s / sim_dt)
        if n < 1 or abs(n * sim_dt - self.task.period_s) > 1e-9 * self.task.period_s:
            raise ValueError(f"period_s {self.task.period_s} must be a whole number of sim_dt {sim_dt}")
        if not (isinstance(frame_skip, (int, np.integer)) and frame_skip >= 1 and n % frame_skip == 0):
            raise ValueError(f"frame_skip must be a positive integer dividing T/sim_dt = {n}, got {frame_skip!r}")
        if not (isinstance(rk4_substeps, (int, np.integer)) and rk4_substeps >= 1):
            raise ValueError(f"rk4_substeps must be a positive integer, got {rk4_substeps!r}")
        if reset_mode not in RESET_MODES:
            raise ValueError(f"unknown reset_mode {reset_mode!r}; valid: {list(RESET_MODES)}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}; valid: {self.metadata['render_modes']}")
        for name, v in (("max_joint_error_rad", max_joint_error_rad),
                        ("max_joint_velocity_rad_s", max_joint_velocity_rad_s)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive and finite, got {v!r}")
        if not (math.isfinite(divergence_penalty) and divergence_penalty >= 0):
            raise ValueError(f"divergence_penalty must be non-negative, got {divergence_penalty!r}")
        self.task.check_reachable(self.params)
        self.sim_dt = float(sim_dt)
        self.n_steps = int(n)
        self.frame_skip = int(frame_skip)
        self.rk4_substeps = int(rk4_substeps)
        self.reset_mode = reset_mode
        self.render_mode = render_mode
        self.record = bool(record)
        self.divergence_penalty = float(divergence_penalty)
        self.action_limit_nm = _limit_pair(action_limit_nm, "action_limit_nm")
        self.torque_limit_nm = None if torque_limit_nm is None else _limit_pair(torque_limit_nm, "torque_limit_nm")
        self.max_joint_error_rad = float(max_joint_error_rad)
        self.max_joint_velocity_rad_s = float(max_joint_velocity_rad_s)

        self.action_space = spaces.Box(-self.action_limit_nm, self.action_limit_nm, (2,), np.float64)
        self.observation_space = spaces.Box(-np.inf, np.inf, (14,), np.float64)

        # reference table for samples k = 0..N (exact IK / J^-1 / Jdot)
        t = np.arange(self.n_steps + 1) * self.sim_dt
        q_d, dq_d, self.ddq_d = self.task.joint(self.params, t)
        x_d, dx_d, _ = self.task.cartesian(t)
        self.times_s = t
        self._ref = np.ascontiguousarray(np.concatenate([q_d, dq_d, x_d, dx_d], axis=1))

        # packed filters: Q, Q Pn^-1 (Tustin, eq. 48), velocity estimator (set per trial)
        q_f, qpn_f = design_dob(self.dob_config, self.sim_dt)
        self._q_filters = q_f
        self._filt = np.zeros((3, 2, 9))
        self._filt[0] = [f.packed() for f in q_f]
        self._filt[1] = [f.packed() for f in qpn_f]
        self._est_cutoff_hz: float | None = None

        tmax = np.full(2, np.inf) if self.torque_limit_nm is None else self.torque_limit_nm
        self._cfg = np.zeros(L.NC)
        self._cfg[L.C_KP:L.C_KP + 2] = self.gains.kp
        self._cfg[L.C_KV:L.C_KV + 2] = self.gains.kv
        self._cfg[L.C_MN:L.C_MN + 2] = self.dob_config.nominal_inertia
        self._cfg[L.C_BN:L.C_BN + 2] = self.dob_config.nominal_damping
        self._cfg[L.C_TMAX:L.C_TMAX + 2] = tmax
        self._cfg[L.C_DT] = self.sim_dt
        self._cfg[L.C_RK4] = self.rk4_substeps
        self._cfg[L.C_DOB] = 1.0 if self.dob_config.enabled else 0.0
        self._cfg[L.C_MAXERR] = self.max_joint_error_rad
        self._cfg[L.C_MAXVEL] = self.max_joint_velocity_rad_s
        self._cfg[L.C_PERIOD] = self.task.period_s

        self._state = np.zeros((1, L.NS))
        self._out = np.zeros((1, L.NO))
        self._rec = np.zeros((1, self.n_steps + 1 if self.record else 1, L.NR))
        self._dist = np.zeros((1, self.n_steps + 1, L.ND))
        self._pv = np.zeros((1, len(self.params.to_vector())))
        self._tau_ff = np.zeros((1, 2))
        self._status = np.zeros(1, dtype=np.int64)
        self._scenario_constants: list[dict[str, Any]] | None = None
        self.realisation = None
        self.trial_index = -1
        self._needs_reset = True
        self._started = False
        self._ff_sat_steps = 0
        self._agent_steps = 0

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start a trial. See the module docstring for ``reset_mode``; ``options`` is unused."""
        if options:
            raise ValueError(f"reset options are not supported, got {sorted(options)}")
        super().reset(seed=seed)
        fresh = seed is not None or self._scenario_constants is None
        if fresh:
            self._scenario_constants = self.scenario.draw_constants(self.np_random)
            self.trial_index = 0
        else:
            self.trial_index += 1
        ctx = TrialContext(self.params, self.task.period_s, self.sim_dt, self.n_steps)
        real = self.scenario.realise(self._scenario_constants, self.np_random, ctx)
        self.realisation = real
        self._pv[0] = real.params.to_vector()
        self._dist[0, :self.n_steps, L.D_TEXT:L.D_TEXT + 2] = real.tau_ext
        self._dist[0, self.n_steps, L.D_TEXT:L.D_TEXT + 2] = 0.0
        self._dist[0, :, L.D_NOISE:L.D_NOISE + 2] = real.q_noise
        if real.velocity_cutoff_hz != self._est_cutoff_hz or fresh:
            self._set_estimator(real.velocity_cutoff_hz)

        continuing = (self.reset_mode == "continuous" and not fresh and self._started
                      and self._status[0] == L.STATUS_OK)
        s = self._state[0]
        if continuing:
            s[L.S_K] = 0.0
        else:
            self._rest_state(s, real)
        self._status[0] = L.STATUS_OK
        self._started = True
        self._needs_reset = False
        self._ff_sat_steps = 0
        self._agent_steps = 0
        if self.record:
            self._rec[0] = 0.0
            self._rec[0, 0, L.R_EQ:L.R_EQ + 2] = self._ref[0, L.REF_Q:L.REF_Q + 2] - s[L.S_Q:L.S_Q + 2]
            self._rec[0, 0, L.R_Q:L.R_Q + 2] = s[L.S_Q:L.S_Q + 2]
            self._rec[0, 0, L.R_DQ:L.R_DQ + 2] = s[L.S_DQ:L.S_DQ + 2]
        self._tau_ff[0] = 0.0
        L.run_substeps(self._pv, self._state, self._tau_ff, self._ref, self._dist, self._filt, self._cfg,
                       0, self._out, self._rec, False, self._status)
        obs = self._out[0, _OBS_IDX]
        info = self._info(self._out[0].copy(), np.zeros(2, dtype=bool), 0.0, False)
        info["scenario"] = self.scenario.name
        info["drawn"] = real.drawn
        info["steps_per_trial"] = self.steps_per_trial
        info["control_dt_s"] = self.control_dt
        info["period_s"] = self.task.period_s
        info["reset_mode"] = self.reset_mode
        return obs, info

    def _set_estimator(self, cutoff_hz: float | None) -> None:
        self._est_cutoff_hz = cutoff_hz
        if cutoff_hz is None:
            self._filt[2] = 0.0
            self._cfg[L.C_EST] = 0.0
        else:
            if cutoff_hz >= 0.5 / self.sim_dt:
                raise ValueError(f"velocity estimator cutoff {cutoff_hz} Hz must be below Nyquist {0.5 / self.sim_dt} Hz")
            f = discretise(*dirty_derivative_tf(cutoff_hz), self.sim_dt).packed()
            self._filt[2] = [f, f]
            self._cfg[L.C_EST] = 1.0

    def _rest_state(self, s: np.ndarray, real) -> None:
        """Arm at rest at q_d(0); observer and estimator in the steady state that holds it."""
        s[:] = 0.0
        q0 = self._ref[0, L.REF_Q:L.REF_Q + 2]
        s[L.S_Q:L.S_Q + 2] = q0
        s[L.S_QM:L.S_QM + 2] = q0 + real.q_noise[0]
        # holding torque at rest: M ddq + v + f + g = tau + tau_ext with dq = ddq = 0
        tau0 = gravity(real.params, q0) + friction(real.params, np.zeros(2)) - real.tau_ext[0]
        for j in range(2):
            s[L.S_XQ + 2 * j:L.S_XQ + 2 * j + 2] = self._q_filters[j].steady_state(tau0[j])
            if self._cfg[L.C_EST]:
                A, B = self._filt[2, j, :4].reshape(2, 2), self._filt[2, j, 4:6]
                s[L.S_XV + 2 * j:L.S_XV + 2 * j + 2] = np.linalg.solve(np.eye(2) - A, B * s[L.S_QM + j])

    # ------------------------------------------------------------------- step
    def step(self, action: Any):
        """Apply feed-forward torque ``action`` (N m) for ``frame_skip`` simulation steps."""
        if self._needs_reset:
            raise RuntimeError("step() called before reset() or after the trial ended; call reset() first")
        a = action if type(action) is np.ndarray and action.dtype == np.float64 else np.asarray(action, dtype=np.float64)
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,) (feed-forward torque, N m), got {a.shape}")
        a0, a1 = float(a[0]), float(a[1])
        if not (math.isfinite(a0) and math.isfinite(a1)):
            raise ValueError(f"action must be finite, got {[a0, a1]}")
        lim = self.action_limit_nm
        sat = np.array([abs(a0) > lim[0], abs(a1) > lim[1]])
        if sat[0] or sat[1]:
            self._ff_sat_steps += 1
            a0 = min(max(a0, -lim[0]), lim[0])
            a1 = min(max(a1, -lim[1]), lim[1])
        ff = self._tau_ff[0]
        ff[0] = a0
        ff[1] = a1
        L.run_substeps(self._pv, self._state, self._tau_ff, self._ref, self._dist, self._filt, self._cfg,
                       self.frame_skip, self._out, self._rec, self.record, self._status)
        self._agent_steps += 1
        o = self._out[0].copy()
        status = int(self._status[0])
        diverged = status != L.STATUS_OK
        reward = float(o[L.O_REW])
        tracking = reward
        if diverged:
            reward -= self.divergence_penalty
        k = int(self._state[0, L.S_K])
        truncated = (k >= self.n_steps) and not diverged
        obs = o[_OBS_IDX]
        info = self._info(o, sat, tracking, diverged)
        if diverged:
            info["divergence_reason"] = "non-finite state" if status == L.STATUS_NONFINITE else "state beyond bounds"
        if diverged or truncated:
            self._needs_reset = True
            if self.record:
                info["trial_metrics"] = self._trial_metrics(k, diverged)
        return obs, reward, diverged, truncated, info

    def _info(self, o: np.ndarray, ff_sat: np.ndarray, tracking: float, diverged: bool) -> dict[str, Any]:
        k = int(self._state[0, L.S_K])
        info: dict[str, Any] = {"time_s": k * self.sim_dt, "step": k, "trial": self.trial_index}
        for name, i in _INFO_PAIRS:
            info[name] = o[i:i + 2]
        info["ff_saturated"] = ff_sat
        info["torque_saturated_steps"] = int(o[L.O_TSAT])
        info["reward_terms"] = {"tracking": tracking}
        info["diverged"] = diverged
        return info

    def _trial_metrics(self, k: int, diverged: bool) -> dict[str, Any]:
        r = self._rec[0, 1:k + 1]
        return trial_metrics(
            r[:, L.R_EX:L.R_EX + 2], r[:, L.R_EQ:L.R_EQ + 2], r[:, L.R_TAU:L.R_TAU + 2],
            r[:, L.R_TSAT], ff_saturated_steps=self._ff_sat_steps, diverged=diverged,
        )

    # --------------------------------------------------------------- extras
    def trial_series(self) -> dict[str, np.ndarray]:
        """Time series of the current (or last) trial up to the present sample.

        Row ``i`` is sample ``t_i = i * sim_dt``; torques in row ``i`` are those applied over
        ``[t_{i-1}, t_i]`` (row 0: zeros). Keys: ``time_s``, ``x_err`` (m), ``dx_err`` (m/s),
        ``e_true`` (rad), ``q``, ``dq``, ``x_d``, ``tau``, ``tau_ff``, ``tau_fb``, ``d_hat``, ``tau_d``
        (N m), ``torque_saturated``.
        """
        if not self.record:
            raise RuntimeError("trial_series() needs record=True")
        k = int(self._state[0, L.S_K])
        r = self._rec[0, :k + 1]
        cols = {"x_err": L.R_EX, "dx_err": L.R_DEX, "e_true": L.R_EQ, "tau": L.R_TAU, "tau_ff": L.R_TFF,
                "tau_fb": L.R_TFB, "d_hat": L.R_DHAT, "tau_d": L.R_TD, "q": L.R_Q, "dq": L.R_DQ}
        out = {"time_s": self.times_s[:k + 1].copy(), "x_d": self._ref[:k + 1, L.REF_X:L.REF_X + 2].copy()}
        out.update({name: r[:, c:c + 2].copy() for name, c in cols.items()})
        out["torque_saturated"] = r[:, L.R_TSAT] != 0
        return out

    @property
    def reference(self) -> dict[str, np.ndarray]:
        """The trial's reference at samples ``t_k = k sim_dt``, k = 0..N: ``q_d``, ``dq_d``, ``ddq_d``, ``x_d``, ``dx_d``."""
        r = self._ref
        return {"time_s": self.times_s.copy(), "q_d": r[:, 0:2].copy(), "dq_d": r[:, 2:4].copy(),
                "ddq_d": self.ddq_d.copy(), "x_d": r[:, 4:6].copy(), "dx_d": r[:, 6:8].copy()}

    @property
    def steps_per_trial(self) -> int:
        """Agent steps per trial (``T / (sim_dt * frame_skip)``)."""
        return self.n_steps // self.frame_skip

    @property
    def control_dt(self) -> float:
        """Agent step (s)."""
        return self.sim_dt * self.frame_skip

    def render(self):
        """Return an RGB frame (``render_mode="rgb_array"``) of arm, desired circle and traced path."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array'")
            return None
        p = self.realisation.params if self.realisation is not None else self.params
        q = self._state[0, L.S_Q:L.S_Q + 2]
        elbow = np.array([p.l1 * math.cos(q[0]), p.l1 * math.sin(q[0])])
        tip = np.array(_fk(p.to_vector(), q[0], q[1]))
        joints = np.stack([np.zeros(2), elbow, tip])
        k = int(self._state[0, L.S_K])
        if self.record:
            traced = self._rec[0, :k + 1, L.R_EX:L.R_EX + 2] + self._ref[:k + 1, L.REF_X:L.REF_X + 2]
            traced[0] = forward_kinematics(p, self._rec[0, 0, L.R_Q:L.R_Q + 2])
        else:
            traced = tip[None, :]
        return draw_frame(joints, self._ref[:, L.REF_X:L.REF_X + 2], traced)

    def config(self) -> dict[str, Any]:
        """The environment's settings as a JSON-serialisable dict."""
        return {
            "time_law": self.task.time_law, "period_s": self.task.period_s, "radius_m": self.task.radius_m,
            "centre_m": list(self.task.centre_m), "direction": self.task.direction,
            "params": self.params.to_dict(),
            "dob": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(self.dob_config).items()},
            "gains": {"kp": list(self.gains.kp), "kv": list(self.gains.kv)},
            "scenario": self.scenario.name, "scenario_params": self.scenario.to_dict(),
            "sim_dt": self.sim_dt, "frame_skip": self.frame_skip, "rk4_substeps": self.rk4_substeps,
            "reset_mode": self.reset_mode, "action_limit_nm": self.action_limit_nm.tolist(),
            "torque_limit_nm": None if self.torque_limit_nm is None else self.torque_limit_nm.tolist(),
            "max_joint_error_rad": self.max_joint_error_rad,
            "max_joint_velocity_rad_s": self.max_joint_velocity_rad_s,
            "divergence_penalty": self.divergence_penalty, "record": self.record,
        }
