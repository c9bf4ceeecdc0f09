"""Oracle feed-forward: exact inverse dynamics of the *true* plant of the current trial, passed
through the disturbance observer, so the whole loop tracks the reference (an upper bound).

Derivation
----------
The env's loop at sample ``k`` (:mod:`dolc_gym.loop`) is::

    tau_fb = Kv (e + de) + Kp e + (Mn - Bn) de               (feedback, measured e, de at t_k)
    tau_c  = tau_ff + tau_fb
    tau    = tau_c + d_hat,   d_hat = Q[tau] - (Q Pn^-1)[dq_meas]      (DOB, per joint)
    plant over [t_k, t_k+1] with tau + tau_ext(k) held:  M ddq + v + f + g = tau + tau_ext

If tracking is exact, the plant needs ``tau = tau_id`` with the true inverse dynamics along the
reference::

    tau_id(k) = M(q_d) ddq_d + v(q_d, dq_d) + f(dq_d) + g(q_d) - tau_ext(k)

(``realisation.params`` and ``realisation.tau_ext`` of the trial), and the measurements are
``q_meas = q_d``, ``dq_meas = dq_d``, so ``e = de = 0`` and ``tau_fb = 0``. The applied torque is
then ``tau = tau_ff + d_hat`` with ``d_hat = Q[tau] - (Q Pn^-1)[dq_d]``; requiring ``tau = tau_id``::

    tau_ff = tau_id - Q[tau_id] + (Q Pn^-1)[dq_d] = (1 - Q)[tau_id] + (Q Pn^-1)[dq_d]

with the *same* discrete (Tustin) filters as the env (:func:`dolc_gym.control.design_dob`) and
the same initial filter states: ``Q`` in the steady state of the holding torque at rest,
``tau0 = g(q0) + f(0) - tau_ext(0)``, and ``Q Pn^-1`` at zero (steady for ``dq = 0``), exactly as
the env's reset, so at rest the oracle adds nothing spurious: at the first sample of the
rest-to-rest (smooth) law ``tau_id`` equals the holding torque and ``tau_ff(0) = 0`` to rounding
with ``zoh="start"`` (~0.01 N m with ``"average"``, which already sees the motion starting).
The DOB's algebraic loop through ``D_Q`` is consistent with this: ``tau = (tau_c + w - y) /
(1 - D_Q)`` with ``tau_c = tau_ff`` gives back ``tau_id``. Without observer
(``dob_config.enabled`` False), ``tau_ff = tau_id``.

Measurement noise (``sensor_noise``), option ``compensate_measurements``: the oracle also knows the
trial's noise ``q_noise`` and the velocity estimator, so it can predict the measurements the loop
will see *under exact tracking* (``q_meas = q_d + noise``, ``dq_meas`` = the env's band-limited
differentiator of ``q_meas``) and cancel the loop's response to them too::

    tau_ff = tau_id - tau_fb(e, de) - Q[tau_id] + (Q Pn^-1)[dq_meas],  e = q_d - q_meas, de = dq_d - dq_meas

(noise-free with exact velocity measurement, the extra terms vanish and this is the formula
above). It is off by default: the observer differentiates the noise, and cancelling that response
needs ``|tau_ff|`` up to ~220 N m, beyond the env's default action bound of +-100 N m, so the
clipped result is worse (2-3 mm) than not compensating (~0.35 mm under the default
``sensor_noise``); with ``action_limit_nm=1e4`` it tracks to ~1e-5 mm. By default the oracle uses
the formula above with ``dq_meas = dq_d`` and leaves the noise response to the loop. In both cases
the first sample's measurements are taken from the reset ``info`` (``q_meas``, ``dq_meas``), which
is what the loop uses at ``k = 0``.

Zero-order hold
---------------
The env holds the torque constant over each step ``[t_k, t_k+1]`` while ``tau_id(t)`` varies, so
no constant torque tracks exactly within a step. ``zoh`` chooses the value per step:

* ``"start"``: ``tau_id(t_k)`` -- lags the continuous torque by half a step;
* ``"midpoint"``: ``tau_id(t_k + dt/2)`` (reference evaluated exactly by the task);
* ``"average"`` (default): the mean of ``tau_id`` over the step by Simpson's rule
  (``(tau(t_k) + 4 tau(t_k + dt/2) + tau(t_k+1)) / 6``). The constant torque that gives the same
  velocity change over the step as the continuous one is, to first order, the step average of the
  required torque, so the velocity error does not build up; the remaining position drift is of
  order ``dt^2``.

Measured (trial-1 Cartesian RMS error, 2026-12, ``sim_dt`` = 1 ms, frame_skip 1):

===============================================  ==========  ==========  ==========
configuration                                      start       midpoint    average
===============================================  ==========  ==========  ==========
default (smooth law, DOB, nominal)                3.75e-3 mm  4.07e-4 mm  4.04e-4 mm
``payload+coulomb+external``, DOB                 4.05e-3 mm  3.73e-4 mm  3.68e-4 mm
===============================================  ==========  ==========  ==========

The residual is the zero-order-hold discretisation error, not a model error: halving ``sim_dt``
divides it by 2 for ``"start"`` and by 4 for ``"midpoint"``/``"average"``; more RK4 sub-steps do
not change it. ``tau_ext`` is already held per step by the env and enters unchanged. The residual
is left to the feedback and the observer.

Being an oracle
---------------
The feed-forward is recomputed in :meth:`OracleFeedforward.begin_trial` from the env's current
``realisation`` (drawn at ``reset``), so payload, Coulomb friction, parameter shifts, repeating
*and non-repeating* external torques and sensor noise are all known to it: it reads the trial's
own disturbance draws, which no causal learner can know in advance (the non-repeating torque is
new every trial). That is what makes it a true oracle. The protocol's ``begin_trial(info)`` only
gets the reset info, so the oracle keeps a reference to the *unwrapped* env (acceptable for an
oracle, and not for a learner). For the control experiment, ``params`` replaces the true arm
parameters by a (wrong) model.

Frame skip: with ``frame_skip > 1`` the agent's torque is held for ``frame_skip`` simulation
steps while the feedback and observer run at ``sim_dt``; the oracle then returns the mean of its
per-simulation-step feed-forward over each agent step (the best constant in the least-squares
sense). Tracking is then no longer exact (the sub-step variation of ``tau_ff`` is missing) but
stays close. Exactness holds only for ``frame_skip == 1``.

``reset_mode="continuous"``: when a reset continues the motion, the env keeps its observer and
estimator states; the oracle carries its predicted end-of-trial filter states (driven by
``tau_id``, ``dq_meas`` and ``q_meas``) over likewise. Limits the oracle cannot beat: a start that
does not match the reference (constant time law from rest: of order 1 mm in trial 1), the action bounds
(``tau_ff`` outside ``+-action_limit_nm`` is clipped by the env; check
``trial_metrics["ff_saturated_steps"]``) and an actuator limit ``torque_limit_nm`` below
``|tau_id|``. Note that *without* observer ``tau_ff = tau_id`` reaches ~118 N m at joint 1 on the
smooth law (gravity up to 88 N m plus inertia), beyond the default +-100 N m action bound: the
clipped oracle then gets ~2.7 mm; use e.g. ``action_limit_nm=200`` for an unclipped bound. With
the observer, ``(1 - Q)`` removes the slow part and ``|tau_ff|`` stays below ~45 N m.

Checkpoints: the oracle learns nothing; it cannot be rebuilt by :meth:`Agent.load` since it needs
the env.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dolc_gym.control import design_dob, dirty_derivative_tf, discretise, feedback_torque
from dolc_gym.physics import ArmParams, holding_torque, inverse_dynamics

from .agent import Agent

__all__ = ["ZOH_RULES", "OracleFeedforward", "inverse_dynamics"]

ZOH_RULES = ("start", "midpoint", "average")


def _run_filter(f, u: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outputs ``C x + D u`` of a :class:`DiscreteFilter` over ``u`` from ``x0``, and the final state.

    Same recursion as :meth:`DiscreteFilter.lfilter` and the env's kernel, but also returns the state
    after the last input (needed to continue in ``reset_mode="continuous"``).
    """
    A, B, C, D = f.A, f.B, f.C, f.D
    x = np.array(x0, dtype=np.float64)
    y = np.empty(len(u))
    for k, uk in enumerate(u):
        y[k] = C @ x + D * uk
        x = A @ x + B * uk
    return y, x


class OracleFeedforward(Agent):
    """Feed-forward from the true model of the current trial, through the DOB (see module docstring).

    Args:
        env: a ``dolc_gym/TwoLinkDOB-v0`` env (wrapped or not); a reference to ``env.unwrapped`` is
            kept and its ``realisation`` read at every :meth:`begin_trial`.
        zoh: value held over each simulation step: ``"average"`` (default), ``"midpoint"``, ``"start"``.
        params: model arm parameters; ``None`` (default) uses the trial's true ``realisation.params``.
            A wrong model here gives the control experiment of a mis-informed "oracle".
        compensate_measurements: also cancel the predicted feedback and observer response to the
            trial's measurement noise and velocity estimator (default False; see the module docstring;
            no effect without ``sensor_noise``).
    """

    name = "oracle_ff"

    def __init__(self, env, zoh: str = "average", params: ArmParams | dict | None = None,
                 compensate_measurements: bool = False) -> None:
        super().__init__()
        u = getattr(env, "unwrapped", env)
        if not (hasattr(u, "realisation") and hasattr(u, "reference") and hasattr(u, "dob_config")):
            raise TypeError(f"OracleFeedforward needs a dolc_gym TwoLinkDOB env, got {type(u).__name__}")
        if zoh not in ZOH_RULES:
            raise ValueError(f"unknown zoh rule {zoh!r}; valid: {list(ZOH_RULES)}")
        if isinstance(params, dict):
            params = ArmParams.from_dict(params)
        if params is not None and not isinstance(params, ArmParams):
            raise TypeError(f"params must be ArmParams, a dict or None, got {type(params).__name__}")
        self.env = u
        self.zoh = zoh
        self.model_params = params
        self.compensate_measurements = bool(compensate_measurements)
        self.frame_skip = int(u.frame_skip)
        self._q_filters, self._qpn_filters = design_dob(u.dob_config, u.sim_dt)
        ref = u.reference
        self._q_d, self._dq_d = ref["q_d"], ref["dq_d"]
        self._tau_dyn_cache: dict[Any, np.ndarray] = {}
        self.feedforward_sim: np.ndarray | None = None  # per simulation step, (N, 2) N m
        self.feedforward: np.ndarray | None = None  # per agent step, (N / frame_skip, 2) N m
        self._carry: dict[str, Any] | None = None  # predicted filter states at the last trial's end

    @classmethod
    def from_env(cls, env, **kwargs) -> OracleFeedforward:
        """Build the oracle of ``env`` (keeps a reference to ``env.unwrapped``)."""
        return cls(env, **kwargs)

    # -- computation ----------------------------------------------------------------------------
    def _tau_dyn(self, p: ArmParams) -> np.ndarray:
        """``M ddq_d + v + f + g`` held over each simulation step by the ``zoh`` rule, ``(N, 2)``."""
        key = tuple(p.to_vector())
        if key in self._tau_dyn_cache:
            return self._tau_dyn_cache[key]
        u = self.env
        ref = u.reference
        n, dt = u.n_steps, u.sim_dt
        at_samples = inverse_dynamics(p, ref["q_d"], ref["dq_d"], ref["ddq_d"])  # k = 0..N
        if self.zoh == "start":
            tau = at_samples[:-1]
        else:
            t_mid = (np.arange(n) + 0.5) * dt
            q, dq, ddq = u.task.joint(u.params, t_mid)  # same kinematics as the env's reference
            mid = inverse_dynamics(p, q, dq, ddq)
            tau = mid if self.zoh == "midpoint" else (at_samples[:-1] + 4.0 * mid + at_samples[1:]) / 6.0
        self._tau_dyn_cache = {key: tau}  # one model at a time (params change per trial at most)
        return tau

    def _compute(self, info: dict[str, Any]) -> None:
        u = self.env
        real = u.realisation
        n = u.n_steps
        p = real.params if self.model_params is None else self.model_params
        tau_id = self._tau_dyn(p) - real.tau_ext  # (N, 2): the torque the plant needs at each step

        continuing = (u.reset_mode == "continuous" and self._carry is not None
                      and int(info.get("trial", 0)) == self._carry["trial"] + 1)
        carry = self._carry if continuing else None

        # measurements at t_0..t_N under exact tracking; t_0: what the loop actually starts from
        q_meas, dq_meas = self._q_d.copy(), self._dq_d.copy()
        q_meas[0] = np.asarray(info["q_meas"], dtype=np.float64)
        dq_meas[0] = np.asarray(info["dq_meas"], dtype=np.float64)
        x_est_end = None
        if self.compensate_measurements:
            q_meas[1:] += real.q_noise[1:]
            if real.velocity_cutoff_hz is not None:  # the env's band-limited differentiator of q_meas
                est = discretise(*dirty_derivative_tf(real.velocity_cutoff_hz), u.sim_dt)
                x_est_end = np.zeros((2, 2))
                for j in range(2):
                    x0 = carry["est"][j] if carry is not None and carry["est"] is not None \
                        else est.steady_state(q_meas[0, j])
                    dq_meas[1:, j], x_est_end[j] = _run_filter(est, q_meas[1:, j], x0)

        tau_ff = tau_id.copy()
        if self.compensate_measurements:
            e = self._q_d[:n] - q_meas[:n]
            de = self._dq_d[:n] - dq_meas[:n]
            tau_ff -= feedback_torque(u.gains, u.dob_config, e, de)

        xq_end = xqp_end = None
        if u.dob_config.enabled:
            xq_end, xqp_end = np.zeros((2, 2)), np.zeros((2, 2))
            # holding torque at rest (the env's reset), from the oracle's model
            tau0 = holding_torque(p, self._q_d[0], real.tau_ext[0])
            for j in range(2):
                fq, fqp = self._q_filters[j], self._qpn_filters[j]
                xq0 = carry["q"][j] if carry is not None else fq.steady_state(tau0[j])
                xqp0 = carry["qpn"][j] if carry is not None else np.zeros(2)
                q_tau, xq_end[j] = _run_filter(fq, tau_id[:, j], xq0)
                qpn_dq, xqp_end[j] = _run_filter(fqp, dq_meas[:n, j], xqp0)
                tau_ff[:, j] += qpn_dq - q_tau

        self._carry = {"trial": int(info.get("trial", 0)), "q": xq_end, "qpn": xqp_end, "est": x_est_end}
        self.feedforward_sim = tau_ff
        self.feedforward = tau_ff.reshape(-1, self.frame_skip, 2).mean(axis=1)

    # -- protocol -------------------------------------------------------------------------------
    def begin_trial(self, info: dict[str, Any]) -> None:
        """Recompute the feed-forward from the env's current ``realisation`` (call after ``reset``)."""
        super().begin_trial(info)
        assert self.timing is not None  # set by Agent.begin_trial
        u = self.env
        if u.realisation is None:
            raise RuntimeError("begin_trial() before the env's reset(): no realisation to read")
        if u.frame_skip != self.frame_skip or self.timing.steps_per_trial != u.steps_per_trial:
            raise ValueError(f"the env's trial has {u.steps_per_trial} agent steps (frame_skip {u.frame_skip}); "
                             f"the oracle was built for frame_skip {self.frame_skip}")
        if "trial" in info and int(info["trial"]) != u.trial_index:
            raise ValueError(f"reset info of trial {info['trial']} but the env is in trial {u.trial_index}; "
                             "pass the info of the latest reset")
        self._compute(info)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """The precomputed feed-forward of the current agent step (N m)."""
        i = self.step_index
        if self.feedforward is None or i >= len(self.feedforward):
            raise RuntimeError("act() called outside a trial or past its end; call begin_trial() first")
        self.step_index = i + 1
        return self.feedforward[i].copy()

    def end_trial(self, obs: np.ndarray, info: dict[str, Any]) -> None:
        """Forget the carried filter states if the trial diverged (the env then restarts at rest)."""
        super().end_trial(obs, info)
        if info.get("diverged", False):
            self._carry = None

    def config(self) -> dict[str, Any]:
        """Settings (the env itself is not serialisable; :meth:`Agent.load` cannot rebuild an oracle)."""
        return {"zoh": self.zoh, "compensate_measurements": self.compensate_measurements,
                "params": None if self.model_params is None else self.model_params.to_dict()}
