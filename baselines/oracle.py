"""Oracle feed-forward (N m): the true inverse dynamics of each trial's drawn plant, through the DOB.

``tau_ff = (1 - Q)[tau_id] + (Q Pn^-1)[dq_meas]`` with ``tau_id = M(q_d) ddq_d + v + f + g - tau_ext``
from the trial's ``realisation`` (read from the unwrapped env at every :meth:`~OracleFeedforward.begin_trial`),
the env's own discrete DOB filters and initial states, held per simulation step by the ``zoh`` rule.

A privileged reference, not a bound on what a learner can reach: it is open loop in the learning
sense (nothing is learnt from the trial's measurements) and by default assumes the velocity is
measured exactly, so the repeating error of the ``sensor_noise`` velocity estimator's lag stays in
every trial (0.35 mm) while a learner removes it. At ``t = 0`` it takes the measurements of the
reset info (at rest: ``dq_meas(0) = 0`` under the constant law), what the observer receives.
Derivation, limits and measurements: ``docs/oracle.md``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dolc_gym.control import design_dob, dirty_derivative_tf, discretise, feedback_torque
from dolc_gym.physics import ArmParams, holding_torque, inverse_dynamics

from .agent import Agent, refuse_new_reference, register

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


@register
class OracleFeedforward(Agent):
    """Feed-forward from the true model of the current trial, through the DOB (``docs/oracle.md``).

    Args:
        env: a ``dolc_gym/TwoLinkDOB-v0`` env (wrapped or not); a reference to ``env.unwrapped`` is
            kept and its ``realisation`` read at every :meth:`begin_trial`.
        zoh: value held over each simulation step: ``"average"`` (default), ``"midpoint"``, ``"start"``.
        params: model arm parameters; ``None`` (default) uses the trial's true ``realisation.params``.
            A wrong model here gives the control experiment of a mis-informed "oracle".
        compensate_measurements: also cancel the predicted feedback and observer response to the
            trial's measurement noise and velocity estimator (default False; see ``docs/oracle.md``;
            no effect without ``sensor_noise``).
    """

    key = "oracle"
    label = ("oracle: the true drawn plant's inverse dynamics through the DOB (a privileged reference, sim "
             "protocol; not a bound)")
    needs_env = True
    privileged = True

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
        self.task_label = u.task.label  # the reference it is built for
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
        refuse_new_reference(self, info)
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
