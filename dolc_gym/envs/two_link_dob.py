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
clipped *and reported* (``info["ff_saturated"]``, ``trial_metrics["ff_saturated_steps"]``); NaN/inf,
a wrong shape or a non-real dtype (bool, complex, string, object) raise ``ValueError``.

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

Per simulation step ``-(|x - x_d| / 1 mm)^2`` after the step, with ``x`` (``reward_source``):
``"measured"`` (default) the forward kinematics of the *measured* joint angles, so a policy learns
from the same information as the learning controller; ``"true"`` the true end-effector position
(a noise-free training signal under ``sensor_noise``: privileged, and labelled so in results). The
agent's reward is the mean over its ``frame_skip`` steps (``info["reward_terms"]``). Over a trial,
``sqrt(-mean reward)`` is the Cartesian RMS error in mm (measured or true). A diverging step
additionally gets ``-divergence_penalty``.

## Protocol

``protocol="sim"`` (default of the env) or ``"hardware"`` (default of the command-line tools; see
``docs/protocol.md`` and :mod:`dolc_gym.protocol`). Under ``hardware`` the env refuses to be copied
or pickled, re-seeded after its first seeded reset, or to hand out its random generator
(``np_random``) or drawn plant (``realisation``): :class:`~dolc_gym.protocol.ProtocolError`. Under
either, ``env.ledger`` counts every trial executed on this plant (its first step), including trials
run on copies of it (``ledger.privileged``); the evaluator's shadow copies
(:func:`dolc_gym.protocol.evaluation_copy`) are not counted.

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
``steps_per_trial``, ``control_dt_s``, ``period_s``, ``reset_mode`` and the settings a learnt
memory depends on (:func:`learning_settings`: ``time_law``, ``task`` (its label), ``sim_dt_s``,
``frame_skip``, ``gains``, ``dob``). At the last step of a trial: ``trial_metrics`` (:func:`dolc_gym.metrics.trial_metrics`).

## Rendering

``render_mode="rgb_array"``: ``render()`` returns the current frame, ``(H, W, 3)`` uint8 (``render_size``,
default 768x432; :mod:`dolc_gym.render`): the arm, desired and traced paths, a zoomed inset around the
desired tip point (+-5 mm, wider for larger errors) with the error vector, ``|x - x_d|`` over the trial,
and the trial number, time, error (mm) and scenario. ``render_mode="rgb_array_list"``: the env keeps a
frame at each reset and every ``render_every`` agent steps, and ``render()`` hands them over.
``metadata["render_fps"]`` (per instance) is ``1 / (control_dt * render_every)``, so those frames play
in real time (``render_every`` defaults to 50 frames per simulated second: 20 at 1 kHz).

``gymnasium.wrappers.RecordVideo`` takes a frame after every step. With ``"rgb_array_list"`` its
videos play in real time (it warns, once, "Trying to capture render frame ..." on the steps without a
new frame: harmless; it also keeps the frames in its ``render_history`` until the wrapper's
``render()`` is called, so call that after each recorded episode in long runs): the cheap way, a frame
every ``render_every`` steps. With ``"rgb_array"`` through ``gym.make`` (and no ``render_every``), the
made env's ``metadata["render_fps"]`` is the agent-step rate ``1 / control_dt`` (1000 at 1 kHz), so
RecordVideo's one frame per step also plays in real time (a frame per step to draw and encode: about
25 s per 1 kHz trial at 768x432 on a 2-core machine, 3 s at ``frame_skip=10``); this class's own ``metadata["render_fps"]`` stays ``1 / (control_dt *
render_every)`` (see :mod:`dolc_gym.registration`).
The renderer (``env.render_view``) is built only with a render mode; without one, ``step`` has no
rendering cost.

## Arguments

See :class:`TwoLinkDOBEnv`.

## Version history

* v0: initial release.
"""

from __future__ import annotations

import copy
import math
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from .._checks import integer, real_array
from ..protocol import ExecutionLedger, copy_plant, in_evaluation, refuse
from ..sim import INFO_NAMES, OBS_DIM, OBS_SLICES, RESET_MODES, BatchSim, SimSettings

if TYPE_CHECKING:
    from ..render import SimView

__all__ = ["TwoLinkDOBEnv", "OBS_SLICES", "RESET_MODES"]

# the per-joint info entries are consecutive pairs at the start of the kernel's out row
_INFO_END = 2 * len(INFO_NAMES)  # the per-joint pairs at the start of an info row
_INFO_PAIRS_SHAPE = (len(INFO_NAMES), 2)
#: A step's info keys in their order. Each step's dict is a copy of this template (a copy of its key
#: table, no insertions or resizes), its values then replaced: a new dict every step, never reused.
_STEP_INFO = dict.fromkeys(("time_s", "step", "trial", *INFO_NAMES, "ff_saturated", "torque_saturated_steps",
                            "reward_terms", "diverged"))


def learning_settings(st: SimSettings) -> dict[str, Any]:
    """The reset-info entries a learnt time-indexed memory depends on (JSON-serialisable): ``time_law``
    (``None`` for a task without one), ``task`` (:attr:`dolc_gym.task.Task.label`), ``sim_dt_s`` (s), ``frame_skip``, ``gains`` (``kp``, ``kv`` per joint) and ``dob`` (every
    :class:`~dolc_gym.control.DOBConfig` field). Checkpoints record them and refuse other values."""
    d = st.to_dict()
    return {"time_law": getattr(st.task, "time_law", None), "task": st.task.label, "sim_dt_s": d["sim_dt"],
            "frame_skip": d["frame_skip"], "gains": d["gains"], "dob": d["dob"]}


class TwoLinkDOBEnv(gym.Env):
    """Two-link arm + disturbance observer + feedback; the action is a feed-forward torque.

    Args:
        time_law: ``"smooth"`` (default, rest-to-rest) or ``"constant"`` (paper-literal speed).
        period_s: trial period T (s), default 2.
        radius_m: circle radius (m), default 0.25.
        centre_m: circle centre (m), default (0.4, 0.4).
        direction: +1 counter-clockwise (default) or -1.
        task: the reference family, a name of :data:`dolc_gym.task.TASKS` (``"circle"`` default,
            ``"figure8"``, ``"rose"``, ``"pick_place"``, ``"joint_multisine"``) or a task object;
            the five keywords above are the circle's (and set the same-named fields of another task).
        task_kwargs: the task's settings, e.g. ``{"petals": 3}`` for ``"rose"`` (its docstring).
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
        record: keep the trial's time series (``trial_series()``, rendering), default True.
        reward_source: ``"measured"`` (default) or ``"true"`` (see Rewards).
        protocol: ``"sim"`` (default) or ``"hardware"`` (see Protocol).
        render_mode: ``None``, ``"rgb_array"`` (``render()`` returns the current frame) or
            ``"rgb_array_list"`` (the env keeps a frame every ``render_every`` agent steps and at each
            reset; ``render()`` returns and clears them: the mode for ``gymnasium.wrappers.RecordVideo``,
            whose videos then play in real time).
        render_every: agent steps per frame; default: the nearest to 50 frames per simulated second
            (20 at ``frame_skip=1``). ``metadata["render_fps"] = 1 / (control_dt * render_every)``, so a
            frame every ``render_every`` steps played at ``render_fps`` is real time.
        render_size: frame ``(width, height)`` in pixels, default (768, 432).
    """

    metadata = {"render_modes": ["rgb_array", "rgb_array_list"], "render_fps": 50}

    def __init__(self, render_mode: str | None = None, render_every: int | None = None,
                 render_size: tuple[int, int] = (768, 432), **kwargs: Any) -> None:
        super().__init__()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}; valid: {self.metadata['render_modes']}")
        st = SimSettings.build(**kwargs)
        self.render_mode = render_mode
        self.sim = BatchSim(st, 1)
        self._setup_render(render_every, render_size)
        self.action_space = spaces.Box(-st.action_limit_nm, st.action_limit_nm, (2,), np.float64)
        self.observation_space = spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float64)
        self._scenario_constants: list[dict[str, Any]] | None = None
        self.trial_index = -1
        self._needs_reset = True
        self._started = False
        #: Executions on this plant (see Protocol in the module docstring).
        self.ledger = ExecutionLedger()
        self._on_copy = False  # a privileged copy of a plant: its trials count on the original's ledger
        self._unstepped = False  # reset done, first step not yet: the next step starts an execution
        self._seeded_once = False

    # ---------------------------------------------------------------- protocol
    @property
    def hardware(self) -> bool:
        """Whether this plant runs under the hardware protocol."""
        return self.settings.protocol == "hardware"

    @property
    def np_random(self) -> np.random.Generator:
        """The env's generator (scenario draws, noise); refused under the hardware protocol."""
        if self.hardware:
            refuse("reading the plant's random generator (np_random)")
        return self._rng()

    @np_random.setter
    def np_random(self, value: np.random.Generator) -> None:
        if self.hardware:
            refuse("setting the plant's random generator (np_random)")
        self._np_random = value

    def _rng(self) -> np.random.Generator:
        if self._np_random is None:
            self._np_random, self._np_random_seed = seeding.np_random()
        return self._np_random

    def __deepcopy__(self, memo: dict) -> "TwoLinkDOBEnv":
        new = copy_plant(self, memo, self.hardware)
        new._on_copy = self._on_copy or not in_evaluation()
        return new

    def __getstate__(self) -> dict[str, Any]:
        if self.hardware:
            refuse("pickling or copying the plant")
        return self.__dict__.copy()

    @property
    def settings(self) -> SimSettings:
        """The current trial's settings (its task and length change per trial under ``reference_shift``)."""
        return self.sim.settings

    # convenient read-only views of the settings
    task = property(lambda self: self.settings.task, doc="The current trial's task (:mod:`dolc_gym.task`).")
    params = property(lambda self: self.settings.params, doc="Nominal (pre-scenario) :class:`ArmParams`.")
    dob_config = property(lambda self: self.settings.dob, doc="The :class:`DOBConfig`.")
    gains = property(lambda self: self.settings.gains, doc="The :class:`FeedbackGains`.")
    scenario = property(lambda self: self.settings.scenario, doc="The :class:`Scenario`.")
    sim_dt = property(lambda self: self.settings.sim_dt, doc="Simulation step (s).")
    n_steps = property(lambda self: self.settings.n_steps, doc="Simulation steps per trial.")
    frame_skip = property(lambda self: self.settings.frame_skip, doc="Simulation steps per agent step.")
    reset_mode = property(lambda self: self.settings.reset_mode, doc="``identical`` or ``continuous``.")
    record = property(lambda self: self.settings.record, doc="Whether trial series are kept.")
    steps_per_trial = property(lambda self: self.settings.steps_per_trial, doc="Agent steps per trial.")
    control_dt = property(lambda self: self.settings.control_dt, doc="Agent step (s).")
    @property
    def realisation(self):
        """The current trial's drawn plant (refused under the hardware protocol)."""
        if self.hardware:
            refuse("reading the drawn plant (realisation)")
        return self.sim.realisations[0]

    times_s = property(lambda self: self.sim.times_s, doc="Sample times of a trial, (N+1,) s.")

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start a trial. See the module docstring for ``reset_mode``; ``options`` is unused."""
        if options:
            raise ValueError(f"reset options are not supported, got {sorted(options)}")
        if seed is not None:
            seed = integer(seed, "seed", "None or a non-negative integer", lambda n: n >= 0)
        if seed is not None and self._seeded_once and self.hardware:
            refuse("re-seeding the plant (a second seeded reset replays its noise)")
        if seed is not None:
            self._seeded_once = True
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        rng = self._rng()
        if seed is not None or self._scenario_constants is None:
            fresh = True
            self._scenario_constants = self.scenario.draw_constants(rng)
            self.trial_index = 0
        else:
            fresh = False
            self.trial_index += 1
        real = self.sim.draw(0, self._scenario_constants, rng)
        continuing = (self.reset_mode == "continuous" and not fresh and self._started and self.sim.running(0))
        self.sim.start_trial(0, at_rest=not continuing)
        self._started = True
        self._needs_reset = False
        self._unstepped = True
        obs = self.sim.refresh()[0]
        o, _, _, k, ff_sat, n_tsat = self.sim.arm_outputs(0)
        info = self._info(o, k, ff_sat, n_tsat, 0.0, False)
        info["scenario"] = self.scenario.name
        info["drawn"] = copy.deepcopy(real.drawn)
        info["steps_per_trial"] = self.steps_per_trial
        info["control_dt_s"] = self.control_dt
        info["period_s"] = self.task.period_s
        info["reset_mode"] = self.reset_mode
        info.update(learning_settings(self.settings))
        return obs, info

    # ------------------------------------------------------------------- step
    def step(self, action: Any):
        """Apply feed-forward torque ``action`` (N m) for ``frame_skip`` simulation steps."""
        if self._needs_reset:
            raise RuntimeError("step() called before reset() or after the trial ended; call reset() first")
        a = (action if type(action) is np.ndarray and action.dtype == np.float64
             else real_array(action, "action", "feed-forward torque, N m"))
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,) (feed-forward torque, N m), got {a.shape}")
        a0, a1 = a.item(0), a.item(1)
        if not (math.isfinite(a0) and math.isfinite(a1)):
            raise ValueError(f"action must be finite, got {[a0, a1]}")
        if self._unstepped:  # the first step of a trial: one execution on this plant
            self._unstepped = False
            self.ledger.record(self._on_copy)
        sim, st = self.sim, self.settings
        tau_ff = sim.tau_ff
        tau_ff[0, 0] = a0
        tau_ff[0, 1] = a1
        obs = sim.step(st.frame_skip)[0]  # clips tau_ff to the action bounds and flags it
        o, tracking, diverged, k, ff_sat, n_tsat = sim.arm_outputs(0)
        reward = tracking - st.divergence_penalty if diverged else tracking
        truncated = (k >= st.n_steps) and not diverged
        info = self._info(o, k, ff_sat, n_tsat, tracking, diverged)
        if diverged:
            info["divergence_reason"] = sim.divergence_reason(0)
        if diverged or truncated:
            self._needs_reset = True
            info["trial_metrics"] = sim.metrics(0)
        return obs, reward, diverged, truncated, info

    def _info(self, o: np.ndarray, k: int, ff_sat: np.ndarray, n_tsat: int, tracking: float,
              diverged: bool) -> dict[str, Any]:
        # o is arm_outputs' copy of the out row, new every step: the (2,) views into it are never
        # written again, so an info kept from an earlier step does not change
        info: dict[str, Any] = _STEP_INFO.copy()
        info["time_s"] = k * self.sim.settings.sim_dt
        info["step"] = k
        info["trial"] = self.trial_index
        info.update(zip(INFO_NAMES, o[:_INFO_END].reshape(_INFO_PAIRS_SHAPE)))  # per-joint pairs, views of o
        info["ff_saturated"] = ff_sat
        info["torque_saturated_steps"] = n_tsat
        info["reward_terms"] = {"tracking": tracking}
        info["diverged"] = diverged
        return info

    # --------------------------------------------------------------- extras
    def trial_series(self) -> dict[str, np.ndarray]:
        """Time series of the current (or last) trial up to the present sample.

        Row ``i`` is sample ``t_i = i * sim_dt``; torques in row ``i`` are those applied over
        ``[t_{i-1}, t_i]`` (row 0: zeros). Keys: ``time_s``, ``x_err`` (m), ``dx_err`` (m/s),
        ``e_true`` (rad), ``q``, ``dq``, ``x_d``, ``tau``, ``tau_ff``, ``tau_fb``, ``d_hat``, ``tau_d``
        (N m), ``torque_saturated``. Needs ``record=True``.
        """
        return self.sim.series(0)

    @property
    def reference(self) -> dict[str, np.ndarray]:
        """The trial's reference at samples ``t_k = k sim_dt``, k = 0..N: ``q_d``, ``dq_d``, ``ddq_d``, ``x_d``, ``dx_d``."""
        return self.sim.reference()

    # ----------------------------------------------------------------- render
    def _setup_render(self, render_every: int | None, render_size: tuple[int, int]) -> None:
        """Render settings; with ``render_mode=None`` nothing is built and ``step`` is untouched."""
        from ..render import render_timing

        self.render_every, fps = render_timing(self.control_dt, render_every)
        self.metadata = dict(type(self).metadata, render_fps=fps)
        self.render_view: SimView | None = None
        if self.render_mode is None:
            return
        from ..render import SimView

        self.render_view = SimView(self.sim, render_size)
        if self.render_mode == "rgb_array_list":
            # frames are taken by these wrappers of step/reset, set on this instance only
            self._frames: list[np.ndarray] = []
            # (per-instance overrides of the methods, on purpose: mypy forbids assigning to a method)
            self.step = self._step_and_collect  # type: ignore[method-assign]
            self.reset = self._reset_and_collect  # type: ignore[method-assign]

    def _reset_and_collect(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        out = TwoLinkDOBEnv.reset(self, seed=seed, options=options)
        assert self.render_view is not None  # built by _setup_render, which installs this method
        self._frames = [self.render_view.frame(0, self.trial_index)]
        return out

    def _step_and_collect(self, action: Any):
        out = TwoLinkDOBEnv.step(self, action)
        if (int(self.sim.sample_index[0]) // self.frame_skip) % self.render_every == 0 or out[2]:
            assert self.render_view is not None  # built by _setup_render, which installs this method
            self._frames.append(self.render_view.frame(0, self.trial_index))
        return out

    def render(self):
        """The current frame ``(H, W, 3)`` uint8 (``"rgb_array"``), or the frames kept since the last
        call (``"rgb_array_list"``): arm, desired and traced paths, tip inset, error plot, text
        (:mod:`dolc_gym.render`)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array'")
            return None
        if self.render_mode == "rgb_array_list":
            frames, self._frames = self._frames, []
            return frames
        assert self.render_view is not None  # built by _setup_render whenever there is a render mode
        return self.render_view.frame(0, self.trial_index)

    def config(self) -> dict[str, Any]:
        """The environment's settings as a JSON-serialisable dict."""
        return self.settings.to_dict()
