"""Gymnasium wrappers that turn ``dolc_gym/TwoLinkDOB-v0`` into a residual-RL task.

Stack used by training (innermost first)::

    TwoLinkDOBEnv          feedback (eq. 14) + DOB at 1 kHz; action = feed-forward torque (N m)
    TrialSequenceWrapper   env ``rank`` of ``n_envs`` plays its share of ONE seeded trial sequence
    ResidualWrapper        normalised action in [-1, 1] -> residual torque on top of a base controller
    Monitor                (added by SB3's ``make_vec_env``)

**Residual action.** With ``a`` the policy's action in ``[-1, 1]^2`` (clipped, and reported, if
outside) and ``s = residual_scale_nm``::

    tau_ff = tau_base + s * a                                                  (N m, shape (2,))

``tau_base`` is the feed-forward of any base controller, a :class:`baselines.Agent` named by a spec
``{"agent": NAME, "kwargs": {...}}`` (:mod:`train.bases`): ``ZeroFeedforward`` (``tau_base = 0``,
the pure residual over feedback + DOB, the default), the paper's repetitive learning controller,
the ILC baselines, the oracle. It is driven through its ``begin_trial`` / ``act`` / ``end_trial``
inside ``reset`` / ``step``, so a learning base keeps learning across episodes (the hybrid).

**Default scale (50, 15) N m.** The feed-forward that removes most of the feedback + DOB error on
the default circle is the nominal inverse dynamics ``Mn ddq_d + Bn dq_d``, peak (45.4, 12.2) N m
(RMS 12.6, 4.2); the learning controller's memory converges to the same peaks (45.7, 12.0) N m
after 20 trials. A residual over feedback + DOB must be able to represent it, so the scale covers
it with ~10-20 % margin; a much larger scale only inflates the exploration noise (in N m).

**Observation.** The env's 14 values (see :data:`dolc_gym.envs.OBS_SLICES`), optionally without the
reference ``q_d``, ``dq_d`` (``include_reference=False`` -> 10 values), divided by the fixed scales
of :data:`OBS_SCALE` (``normalize_obs=True``) and cast to float32. Fixed scales (not running
statistics) keep the policy input a pure function of the env observation, so a saved policy
needs nothing but its weights and these documented constants.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import dolc_gym
from baselines.agent import Agent
from dolc_gym._checks import POSITIVE, real_pair
from dolc_gym.envs import OBS_SLICES, TwoLinkDOBEnv
from dolc_gym.protocol import info_view
from dolc_gym.registration import trial_steps

from .bases import base_label, base_spec, make_base

__all__ = [
    "BASE_LEARNING",
    "RESIDUAL_GATES",
    "DEFAULT_FRAME_SKIP",
    "OBS_SCALE",
    "DEFAULT_RESIDUAL_SCALE_NM",
    "ResidualWrapper",
    "TrialSequenceWrapper",
    "make_residual_env",
    "zoo_residual_wrapper",
    "policy_observation",
    "residual_torque",
]

#: What a learning base learns from (see :class:`ResidualWrapper`).
BASE_LEARNING = ("online", "greedy", "alone", "separated")
#: Residual gates (``residual_gate``): ``"none"``, ``"base"`` (the new policy against the base alone) and
#: ``"snapshot"`` (the new policy against the deployed snapshot of an earlier one); ``False``/``True`` are
#: ``"none"``/``"base"``. (Not "off": YAML reads an unquoted ``off`` as ``false``.)
RESIDUAL_GATES = ("none", "base", "snapshot", "evidence")
#: The evidence gate's rule (``residual_gate="evidence"``): the residual's authority ``g`` starts at
#: ``start``; after an execution whose measured RMS is below ``1 - margin`` times the base-alone estimate
#: from the same execution it doubles (at most 1), above the estimate it halves (at least ``floor``: a small
#: residual keeps probing), otherwise it stays.
EVIDENCE_RULE = {"start": 0.125, "margin": 0.02, "floor": 1.0 / 32.0}
#: Simulation steps per agent step of every residual (100 Hz at sim_dt = 1 ms): the env's
#: ``frame_skip`` in every file of train/hyperparams/, of :func:`make_residual_env` and of
#: :class:`train.native_vec.NativeResidualVecEnv`.
DEFAULT_FRAME_SKIP = 10
#: Residual torque per unit of normalised action (N m), per joint. See the module docstring.
DEFAULT_RESIDUAL_SCALE_NM = (50.0, 15.0)
#: Fixed divisor of each observation slice when ``normalize_obs=True`` (units of the slice).
#: Chosen from a feedback + DOB trial on the default circle: |e| <= 0.13 rad, |de| <= 1.6 rad/s,
#: |q| <= 2.5 rad, |dq| <= 5.6 rad/s, so every normalised entry is O(1).
OBS_SCALE = {
    "e": 0.05,       # rad
    "de": 0.5,       # rad/s
    "q": math.pi,    # rad
    "dq": 5.0,       # rad/s
    "q_d": math.pi,  # rad
    "dq_d": 5.0,     # rad/s
    "phase": 1.0,    # --
}
_REFERENCE = ("q_d", "dq_d")


def observation_layout(include_reference: bool, normalize_obs: bool) -> tuple[np.ndarray, np.ndarray]:
    """Indices into the env observation and the divisor of each kept entry."""
    idx, scale = [], []
    for name, sl in OBS_SLICES.items():
        if not include_reference and name in _REFERENCE:
            continue
        idx.extend(range(sl.start, sl.stop))
        scale.extend([OBS_SCALE[name] if normalize_obs else 1.0] * (sl.stop - sl.start))
    return np.array(idx), np.array(scale)


def policy_observation(obs: np.ndarray, include_reference: bool = True, normalize_obs: bool = True) -> np.ndarray:
    """The policy's input from an env observation.

    Args:
        obs: env observation, ``(14,)`` (see :data:`dolc_gym.envs.OBS_SLICES`).
        include_reference: keep ``q_d``, ``dq_d`` (indices 8:12).
        normalize_obs: divide by :data:`OBS_SCALE`.

    Returns:
        float32 array, ``(14,)`` or ``(10,)`` without the reference.
    """
    idx, scale = observation_layout(include_reference, normalize_obs)
    return (np.asarray(obs, dtype=np.float64)[idx] / scale).astype(np.float32)


def _check_action(action: Any) -> np.ndarray:
    """A finite normalised action of shape (2,) as float64, or ``ValueError``."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape != (2,):
        raise ValueError(f"residual action must have shape (2,) (normalised, in [-1, 1]), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"residual action must be finite, got {a.tolist()}")
    return a


def residual_torque(action: Any, residual_scale_nm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Map a normalised action to a residual torque.

    Args:
        action: normalised action, ``(2,)``; must be finite.
        residual_scale_nm: N m per unit action, ``(2,)``.

    Returns:
        ``(tau_residual (2,) N m, clipped action (2,), clipped flags (2,) bool)``.

    Raises:
        ValueError: wrong shape or non-finite action.
    """
    a = _check_action(action)
    clipped = np.abs(a) > 1.0
    a = np.clip(a, -1.0, 1.0)
    return residual_scale_nm * a, a, clipped


def scale_pair(value: Any, name: str) -> np.ndarray:
    """A positive, finite per-joint scale ``(2,)`` (N m) from a scalar or pair: :func:`dolc_gym._checks.real_pair`
    as an array (``ValueError`` names ``name``)."""
    return np.array(real_pair(value, name, "positive and finite, in N m", POSITIVE))


def _dob_env(env: gym.Env) -> TwoLinkDOBEnv:
    u = getattr(env, "unwrapped", None)
    if not isinstance(u, TwoLinkDOBEnv):
        raise ValueError(f"expected a dolc_gym/TwoLinkDOB-v0 env (wrapped or not), got {type(u).__name__}")
    return u


class NominalResponse:
    """The joint-space response ``delta`` (rad) of the DOB-compensated loop to an added feed-forward ``rho`` (N m).

    With the observer making each joint the nominal plant ``Mn q'' + Bn q' = tau`` (eq. 11-13) and the
    feedback of eq. (14)-(15), an extra feed-forward moves the joint by ``delta`` with
    ``Mn delta'' + (Kv + Mn) delta' + (Kv + Kp) delta = rho`` per joint; ``rho`` is held over each agent
    step (exact zero-order-hold discretisation, :func:`scipy.signal.cont2discrete`).

    >>> import numpy as np
    >>> r = NominalResponse((1.0, 0.4), (300.0, 300.0), (20.0, 20.0), 1e-3)
    >>> for _ in range(5000): r.advance(np.array([320.0, 320.0]))
    >>> np.round(r.delta, 6).tolist()   # the static gain 1 / (Kv + Kp) = 1/320 rad per N m
    [1.0, 1.0]
    """

    def __init__(self, nominal_inertia: Any, kp: Any, kv: Any, dt_s: float) -> None:
        from scipy.signal import cont2discrete

        self._ad, self._bd = [], []
        for mn, p, v in zip(nominal_inertia, kp, kv):
            a = np.array([[0.0, 1.0], [-(v + p) / mn, -(v + mn) / mn]])
            b = np.array([[0.0], [1.0 / mn]])
            ad, bd, *_ = cont2discrete((a, b, np.eye(2), np.zeros((2, 1))), dt_s, method="zoh")
            self._ad.append(ad)
            self._bd.append(bd[:, 0])
        self.x = np.zeros((2, 2))  # per joint: (delta, delta')

    def reset(self) -> None:
        """Back to rest (a trial's start)."""
        self.x[:] = 0.0

    def advance(self, rho_nm: np.ndarray) -> None:
        """One agent step with ``rho_nm`` (2,) held."""
        for j in range(2):
            self.x[j] = self._ad[j] @ self.x[j] + self._bd[j] * rho_nm[j]

    @property
    def delta(self) -> np.ndarray:
        """``delta`` (2,) rad."""
        return self.x[:, 0]

    @property
    def rate(self) -> np.ndarray:
        """``delta'`` (2,) rad/s."""
        return self.x[:, 1]


class _Shared:
    """A reference that deep copies share (the policy a replay acts with is never copied)."""

    def __init__(self, value: Any = None) -> None:
        self.value = value

    def __deepcopy__(self, memo: dict) -> "_Shared":
        return self


class ResidualWrapper(gym.Wrapper):
    """Residual policy on top of a base controller (any :class:`baselines.Agent`) that is always in the loop.

    ``action_space = Box(-1, 1, (2,), float32)``; ``observation_space = Box(-inf, inf, (d,), float32)``
    with ``d = 14`` (``10`` without the reference). The applied feed-forward is
    ``tau_applied = tau_base + residual_scale_nm * clip(a, -1, 1)`` (N m); the env then clips it to
    its own action limit and reports that (``info["ff_saturated"]``). The base is driven through its
    ``begin_trial`` / ``act`` / ``end_trial`` inside ``reset`` / ``step``, so a learning base keeps
    learning across episodes while the policy learns (the hybrid).

    ``info`` gains, every step: ``tau_base``, ``tau_residual``, ``tau_applied`` (N m, ``(2,)``),
    ``residual_action`` (the clipped normalised action) and ``residual_clipped`` (per joint, bool;
    out-of-range actions are never clipped silently). At the end of a trial: ``residual_metrics`` =
    ``{"residual_clipped_steps": int, "residual_rms_nm": (2,)}`` and, with ``base_learning`` ``"greedy"``
    or ``"alone"``, ``replay_trial_metrics`` (the noise-free replay the base learnt from). The reward is
    ``reward_scale * env reward - residual_penalty * |a|^2`` (the env's reward is
    ``-(|x - x_d| / 1 mm)^2``).

    **What a learning base learns from** (``base_learning``):

    * ``"online"``: the trials as played, exploration noise included (a learning controller then
      integrates the residual's exploration into its memory);
    * ``"greedy"``: a noise-free replay of each trial: at the trial's end the trial is played again
      from its start (a copy of the env and the base taken at the reset: same realisation and noise)
      with the *deterministic* policy (:meth:`attach_policy`), and the base's update is the one the
      replay makes. The base's memory then evolves exactly as in the deployed, deterministic
      hybrid; the policy still learns from the explored trials. One extra (simulated) trial per
      trial; needs a policy attached (:class:`train.warmup.ResidualStart` does it).
    * ``"alone"``: a noise-free replay of each trial *without* the residual: the base's memory
      evolves exactly, bit for bit, as the base alone's would, whatever the residual does; the
      residual only adds to it where it is deployed. (With ``"greedy"`` a residual that removes
      part of the error also removes part of a learning base's learning signal, so the base's
      memory lags the base alone's.) The gate then judges each candidate as the *next* trial's
      controller: the base with the memory it has just learnt, replayed on this trial's conditions
      (for a repeating task, such as ``nominal``, exactly the next trial; so there the deployed
      hybrid is never worse than the base alone).

    **Residual gate** (with ``base_learning`` ``"greedy"`` or ``"alone"``): each trial is replayed
    from its start (the same base memory) with each candidate residual; the one of least Cartesian
    RMS that did not diverge is deployed for the next trial (ties: the earlier candidate below),
    and with ``"greedy"`` the base learns from its replay. The candidates:

    * ``residual_gate="base"`` (or ``True``): the current deterministic policy, and no residual (the
      base alone); ``gate`` = 1 (the policy deployed) or 0 (the residual switched off). The deployed
      residual is the *latest* policy whenever it wins, so it changes after every trial (the policy
      keeps learning).
    * ``residual_gate="snapshot"``: the current policy, the deployed *snapshot* (a frozen copy of
      the policy that won an earlier comparison), and no residual. A new snapshot is taken only
      when the current policy wins; while the snapshot wins the deployed residual stays *exactly*
      as it was (a repeating feed-forward that a learning base contracts like any other), and when
      no residual wins it is dropped. ``gate`` = 1 while a snapshot is deployed; ``snapshot_trial``
      is the trial (from 0) whose replay it won. Needs the policy's ``freeze`` (:meth:`attach_policy`;
      :class:`train.warmup.ResidualStart` gives it).

    The deployed residual acts wherever the policy is *deployed* (the greedy shadow trials,
    ``deployed = True``, through :meth:`deployed_action`, and the trained
    :class:`train.agents.ResidualPolicyAgent`), never in the explored training trials (the policy
    keeps learning what the residual would add). So the deployed hybrid is never worse on a
    replay than the residual it replaces (with ``"base"``: than its base alone); with the gate off
    the base learns from the latest policy's replay.

    Args:
        env: a ``dolc_gym/TwoLinkDOB-v0`` env, possibly wrapped.
        base: the base controller: an :class:`baselines.Agent` of :data:`train.bases.BASE_AGENTS`,
            a spec ``{"agent": NAME, "kwargs": {...}}`` (built here, env-bound bases from ``env``),
            or ``None``: :class:`baselines.simple.ZeroFeedforward` (feedback + DOB only).
        residual_scale_nm: N m per unit action, scalar or per joint; default (50, 15), see the module
            docstring. Must be positive and at most the env's ``action_limit_nm``.
        include_reference: keep ``q_d``, ``dq_d`` in the observation.
        normalize_obs: divide the observation by :data:`OBS_SCALE`.
        reward_scale: positive factor on the env reward.
        base_learning: ``"online"``, ``"greedy"`` or ``"alone"`` (see above).
        residual_gate: ``"none"`` / ``False``, ``"base"`` / ``True`` or ``"snapshot"`` (see above).
        residual_penalty: non-negative weight of ``|a|^2`` (the normalised residual) in the reward.

    Raises:
        ValueError: a bad base, scale, reward scale, learning mode or penalty, or an env that is not a
            ``TwoLinkDOBEnv``.
    """

    def __init__(
        self,
        env: gym.Env,
        base: Any = None,
        residual_scale_nm: Any = DEFAULT_RESIDUAL_SCALE_NM,
        include_reference: bool = True,
        normalize_obs: bool = True,
        reward_scale: float = 1.0,
        base_learning: str = "online",
        residual_penalty: float = 0.0,
        residual_gate: bool | str = False,
    ) -> None:
        super().__init__(env)
        u = _dob_env(env)
        scale = scale_pair(residual_scale_nm, "residual_scale_nm")
        limit = np.asarray(u.action_space.high, dtype=np.float64)  # the env's action_limit_nm
        if np.any(scale > limit):
            raise ValueError(f"residual_scale_nm {scale.tolist()} exceeds the env's action_limit_nm "
                             f"{limit.tolist()}: the residual could never be applied in full")
        if not isinstance(include_reference, (bool, np.bool_)):
            raise ValueError(f"include_reference must be a bool, got {include_reference!r}")
        if not isinstance(normalize_obs, (bool, np.bool_)):
            raise ValueError(f"normalize_obs must be a bool, got {normalize_obs!r}")
        if not (isinstance(reward_scale, (int, float)) and math.isfinite(reward_scale) and reward_scale > 0):
            raise ValueError(f"reward_scale must be a positive finite number, got {reward_scale!r}")
        if base_learning not in BASE_LEARNING:
            raise ValueError(f"base_learning must be one of {list(BASE_LEARNING)}, got {base_learning!r}")
        if isinstance(residual_penalty, bool) or not (isinstance(residual_penalty, (int, float))
                                                      and math.isfinite(residual_penalty) and residual_penalty >= 0):
            raise ValueError(f"residual_penalty must be a non-negative number, got {residual_penalty!r}")
        if isinstance(residual_gate, (bool, np.bool_)):
            residual_gate = "base" if residual_gate else "none"
        if residual_gate not in RESIDUAL_GATES:
            raise ValueError(f"residual_gate must be one of {list(RESIDUAL_GATES)} (or a bool), got {residual_gate!r}")
        if residual_gate in ("base", "snapshot") and base_learning not in ("greedy", "alone"):
            raise ValueError(f"residual_gate={residual_gate!r} needs base_learning='greedy' or 'alone' (the gate "
                             "compares replays)")
        if residual_gate == "evidence" and base_learning != "separated":
            raise ValueError("residual_gate='evidence' needs base_learning='separated': the gate's evidence is the "
                             "base-alone estimate that the separation makes from each execution")
        if isinstance(base, Agent):
            base_spec(base)  # allow-listed class
            self.base_agent: Agent = base
        else:
            self.base_agent = make_base(base, env)
        self.residual_scale_nm = scale
        self.include_reference = bool(include_reference)
        self.normalize_obs = bool(normalize_obs)
        self.reward_scale = float(reward_scale)
        self.base_learning = base_learning
        self.residual_penalty = float(residual_penalty)
        self.residual_gate: str = residual_gate
        #: Gain of the residual where the policy is deployed (0 or 1; 1 without a gate; with the snapshot
        #: gate 1 while a snapshot is deployed; with the evidence gate its authority in (0, 1], applied always).
        self.gate = 0.0 if residual_gate == "snapshot" else (EVIDENCE_RULE["start"] if residual_gate == "evidence"
                                                             else 1.0)
        self._response: NominalResponse | None = None
        if base_learning == "separated":
            st = u.settings
            self._response = NominalResponse(st.dob.nominal_inertia, st.gains.kp, st.gains.kv, st.control_dt)
            self._links = (st.params.l1, st.params.l2)  # the nominal kinematics (link lengths)
        self._evidence = np.zeros(2)  # sums over the trial: |fk(q_meas) - x_d|^2, |fk(q_meas - delta) - x_d|^2
        #: Set on copies that play the deployed controller (the greedy shadow trials): the gate applies.
        self.deployed = False
        #: The snapshot gate's deployed policy (a frozen ``predict``; ``None``: the base alone) and the
        #: trial (from 0) whose replay it won.
        self.snapshot: Any = None
        self.snapshot_trial: int | None = None
        self._policy = _Shared()
        self._freeze = _Shared()
        self._replay: tuple | None = None
        #: Under the hardware protocol the base sees measured signals only and every replay is a new
        #: execution on the plant (the next trial of the sequence, fresh noise), counted in ``ledger``.
        self.hardware = u.hardware
        self.ledger = u.ledger
        self._view = info_view(u.settings.protocol)
        self._trial = -1  # trials reported (episodes), from 0; under hardware replays are not episodes
        self._replays_execute = self.hardware and base_learning in ("greedy", "alone")
        if self.hardware and base_learning in ("greedy", "alone"):
            seq = env
            while seq is not u:
                if isinstance(seq, TrialSequenceWrapper) and seq.n_envs > 1:
                    raise ValueError("base_learning with replays under the hardware protocol needs n_envs = 1: each "
                                     "replay is an execution that takes the plant's next trial")
                seq = getattr(seq, "env", u)
        self._idx, self._scale = observation_layout(self.include_reference, self.normalize_obs)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (len(self._idx),), np.float32)
        self._obs: np.ndarray | None = None  # last raw env observation (14,)
        self._info: dict[str, Any] = {}
        self._clipped_steps = 0
        self._residual_sq = np.zeros(2)
        self._steps = 0

    @property
    def base(self) -> str:
        """Short name of the base (``feedback``, ``rlc``, ...)."""
        return base_label(self.base_agent)

    def attach_policy(self, predict: Any, freeze: Any = None) -> None:
        """The deterministic policy ``predict(policy_obs) -> action`` the greedy replays act with, and
        ``freeze() -> predict`` that returns a frozen copy of it (the snapshot gate's snapshots)."""
        self._policy.value = predict
        self._freeze.value = freeze

    def deployed_action(self, policy_obs: np.ndarray, predict: Any) -> np.ndarray:
        """The normalised action of the deployed controller: the snapshot gate's snapshot (zeros while none
        is deployed), else ``predict(policy_obs)`` (then scaled by ``gate`` in :meth:`step`)."""
        if self.residual_gate == "snapshot":
            return np.zeros(2, np.float32) if self.snapshot is None else self.snapshot(policy_obs)
        return predict(policy_obs)

    def observation(self, obs: np.ndarray) -> np.ndarray:
        """Policy input from a raw env observation (see :func:`policy_observation`)."""
        return (obs[self._idx] / self._scale).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset the env and start the base controller's trial."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._trial = 0 if seed is not None else self._trial + 1
        if self._replays_execute:  # replays took plant trials: report the episode's index
            info["trial"] = self._trial
        self._replay = None
        if self.base_learning in ("greedy", "alone"):  # the base at the trial's start (and, under sim, the plant's copy)
            self._replay = (copy.deepcopy(self.base_agent),
                            None if self.hardware else copy.deepcopy((self.env, obs, info)))
        self.base_agent.begin_trial(self._view(info))
        self._obs, self._info = obs, info
        self._clipped_steps, self._steps = 0, 0
        self._residual_sq = np.zeros(2)
        if self._response is not None:
            self._response.reset()
            self._evidence = np.zeros(2)
        return self.observation(obs), info

    def _base_view(self, obs: np.ndarray, info: dict[str, Any]) -> tuple[np.ndarray, dict[str, Any]]:
        """What the base sees: the measured signals, and with ``base_learning="separated"`` those minus the
        residual's predicted contribution (:class:`NominalResponse`): the trial as the base alone would have
        measured it, so its memory learns as alone."""
        info = self._view(info)
        if self._response is None:
            return obs, info
        d, dd = self._response.delta, self._response.rate
        obs = obs.copy()
        obs[0:2] += d
        obs[2:4] += dd
        obs[4:6] -= d
        obs[6:8] -= dd
        info = dict(info, e=info["e"] + d, de=info["de"] + dd, r=info["r"] + d + dd, q_meas=info["q_meas"] - d,
                    dq_meas=info["dq_meas"] - dd)
        return obs, info

    def _tip_error_sq(self, q: np.ndarray, x_d: np.ndarray) -> float:
        l1, l2 = self._links
        x = l1 * math.cos(q[0]) + l2 * math.cos(q[0] + q[1]) - x_d[0]
        y = l1 * math.sin(q[0]) + l2 * math.sin(q[0] + q[1]) - x_d[1]
        return x * x + y * y

    def _update_evidence_gate(self) -> dict[str, Any]:
        """The evidence gate (:data:`EVIDENCE_RULE`) after an execution; returns what it measured."""
        rms = np.sqrt(self._evidence / max(self._steps, 1))
        ratio = float(rms[0] / rms[1]) if rms[1] > 0 else 1.0
        used = self.gate
        rule = EVIDENCE_RULE
        if ratio < 1.0 - rule["margin"]:
            self.gate = min(1.0, 2.0 * self.gate)
        elif ratio > 1.0:
            self.gate = max(rule["floor"], 0.5 * self.gate)
        return {"measured_rms_m": float(rms[0]), "base_alone_estimate_rms_m": float(rms[1]),
                "evidence_ratio": ratio, "residual_authority": used, "next_residual_authority": self.gate}

    def _replay_start(self, base: Agent) -> tuple:
        """``(env, base, obs, info)`` at the start of a replay for ``base`` (a copy the caller made): under
        ``sim`` a privileged copy of this trial's start (same realisation and noise; counted on the
        ledger); under ``hardware`` a new execution on the plant (its next trial, fresh noise)."""
        if self.hardware:
            env: Any = self.env
            obs, info = env.reset()
        else:
            env, obs, info = copy.deepcopy(self._replay[1])  # type: ignore[index]
        base.begin_trial(self._view(info))
        return env, base, obs, info

    def _replay_once(self, start: tuple, predict: Any) -> tuple[Agent, dict[str, Any]]:
        """Play ``start`` (env, base, obs, info at the trial's start) with the residual of ``predict``
        (``None``: no residual, the base alone). The metrics gain ``reward_rms_m``: the RMS of the
        error the reward measures (``sqrt(-mean reward)``, m), what the gate may judge by."""
        env, base, obs, info = start
        total, n = 0.0, 0
        while True:
            tau_res = np.zeros(2)
            if predict is not None:
                tau_res = residual_torque(predict(self.observation(obs)), self.residual_scale_nm)[0]
            obs, _, terminated, truncated, info = env.step(base.act(obs, self._view(info)) + tau_res)
            total += info["reward_terms"]["tracking"]
            n += 1
            if terminated or truncated:
                break
        base.end_trial(obs, self._view(info))
        return base, {**info["trial_metrics"], "reward_rms_m": 1e-3 * math.sqrt(max(-total / n, 0.0))}

    def _play_replay(self) -> dict[str, Any]:
        """Replay the trial from its start without exploration noise: the base learns from the replay of
        ``base_learning`` (class docstring) and the residual gate compares the new policy with the deployed one."""
        if self._policy.value is None:
            raise RuntimeError(f"base_learning={self.base_learning!r} needs the deterministic policy: call "
                               "attach_policy() (train.warmup.ResidualStart does it at the start of training)")
        base0 = self._replay[0]  # type: ignore[index]
        predict, gate, alone = self._policy.value, self.residual_gate, self.base_learning == "alone"
        if gate == "snapshot" and self._freeze.value is None:
            raise RuntimeError("residual_gate='snapshot' needs attach_policy(predict, freeze) "
                               "(train.warmup.ResidualStart gives it)")
        if gate == "none":
            self.base_agent, metrics = self._replay_once(self._replay_start(copy.deepcopy(base0)),
                                                         None if alone else predict)
            self._replay = None
            return metrics
        # the candidates, in order of preference on a tie: the new policy, the deployed snapshot, no residual
        cands: list[tuple[str, Any]] = [("new", predict)]
        if gate == "snapshot" and self.snapshot is not None:
            cands.append(("snapshot", self.snapshot))
        cands.append(("none", None))
        if alone:
            # the base learns from its own replay; the candidates are then judged as the *next* trial's
            # controller (the base with its updated memory) on this trial's conditions (under hardware:
            # on new executions)
            learnt = self._replay_once(self._replay_start(copy.deepcopy(base0)), None)
            runs = {name: (None, self._replay_once(self._replay_start(copy.deepcopy(learnt[0])), pol)[1])
                    for name, pol in cands}
        else:  # judged on this trial's replay, from which the base then learns
            runs = {name: self._replay_once(self._replay_start(copy.deepcopy(base0)), pol) for name, pol in cands}
        self._replay = None
        win = min((n for n in runs if n == "none" or not runs[n][1]["diverged"]),
                  key=lambda n: runs[n][1]["reward_rms_m"])
        if not alone:
            learnt = runs[win]
        self.base_agent = learnt[0]
        extra: dict[str, Any] = {"deployed_replay_cartesian_rms_m": runs[win][1]["reward_rms_m"]}
        if gate == "base":
            self.gate = 1.0 if win == "new" else 0.0
        else:
            if win == "new":
                self.snapshot, self.snapshot_trial = self._freeze.value(), int(self._info["trial"])
            elif win == "none":
                self.snapshot, self.snapshot_trial = None, None
            self.gate = 0.0 if self.snapshot is None else 1.0
            extra["residual_snapshot_trial"] = -1 if self.snapshot_trial is None else self.snapshot_trial + 1
        return {**learnt[1], "residual_gate": self.gate, **extra}

    def step(self, action: Any):
        """Apply ``tau_base + residual_scale_nm * clip(action)`` for one agent step."""
        if self._obs is None:
            raise RuntimeError("step() called before reset()")
        tau_res, a, clipped = residual_torque(action, self.residual_scale_nm)
        if (self.deployed and self.gate != 1.0 and self.residual_gate == "base") or self.residual_gate == "evidence":
            tau_res = self.gate * tau_res
        tau_base = self.base_agent.act(*self._base_view(self._obs, self._info))
        tau = tau_base + tau_res
        obs, reward, terminated, truncated, info = self.env.step(tau)
        if self._replays_execute:  # replays took plant trials: report the episode's index
            info["trial"] = self._trial
        if self._response is not None:
            self._response.advance(tau_res)
            self._evidence += (self._tip_error_sq(info["q_meas"], info["x_d"]),
                               self._tip_error_sq(info["q_meas"] - self._response.delta, info["x_d"]))
        self._steps += 1
        self._clipped_steps += int(clipped.any())
        self._residual_sq += tau_res**2
        info["tau_base"] = tau_base
        info["tau_residual"] = tau_res
        info["tau_applied"] = tau
        info["residual_action"] = a
        info["residual_clipped"] = clipped
        if terminated or truncated:
            if self._replay is not None:
                info["replay_trial_metrics"] = self._play_replay()
            else:
                self.base_agent.end_trial(*self._base_view(obs, info))
            gate_metrics: dict[str, Any] = {}
            if self.residual_gate == "evidence":
                info["evidence_gate"] = ev = self._update_evidence_gate()
                gate_metrics = {"residual_authority": ev["residual_authority"], "evidence_ratio": ev["evidence_ratio"]}
            info["trial_metrics"] = {**info["trial_metrics"],
                                     "memory_restored": bool(np.all(self.base_agent.memory_restored)),
                                     "executions": int(self.ledger.executions), **gate_metrics}
            info["residual_metrics"] = {"residual_clipped_steps": self._clipped_steps,
                                        "residual_rms_nm": np.sqrt(self._residual_sq / self._steps)}
        self._obs, self._info = obs, info
        reward = self.reward_scale * float(reward)
        if self.residual_penalty:
            reward -= self.residual_penalty * float(a @ a)
        return self.observation(obs), reward, terminated, truncated, info


class TrialSequenceWrapper(gym.Wrapper):
    """Env ``rank`` of ``n_envs`` plays trials ``rank, rank + n_envs, ...`` of one seeded sequence.

    With one env this is a pass-through: ``reset(seed=s)`` then unseeded resets, the convention of
    :func:`baselines.runner.run_trials`, so trial ``k`` of a learner is trial ``k`` of every other
    learner run with the same seed. With ``n_envs > 1`` each env replays the *same* sequence and
    skips the trials of the other envs with extra unseeded resets (scenario randomness is drawn only
    at reset, never during steps, so skipping reproduces the sequence exactly); the env's
    ``info["trial"]`` is then the global trial index.

    Seeding follows SB3's ``VecEnv.seed(s)``, which passes ``s + rank`` to env ``rank``: a seeded
    ``reset(seed=s)`` restarts the sequence with seed ``s - rank``.

    Args:
        env: a ``dolc_gym/TwoLinkDOB-v0`` env.
        rank: this env's index in ``[0, n_envs)``.
        n_envs: number of envs sharing the sequence. ``n_envs > 1`` needs ``reset_mode="identical"``
            (in ``"continuous"`` mode a trial continues the previous one's motion).
    """

    def __init__(self, env: gym.Env, rank: int = 0, n_envs: int = 1) -> None:
        super().__init__(env)
        self._u = _dob_env(env)
        self.rank, self.n_envs = 0, 1
        self.set_sequence_rank(rank, n_envs)
        self._seeded = False

    def set_sequence_rank(self, rank: int, n_envs: int) -> None:
        """Set this env's share of the sequence (before the first reset)."""
        if not (isinstance(n_envs, (int, np.integer)) and n_envs >= 1):
            raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
        if not (isinstance(rank, (int, np.integer)) and 0 <= rank < n_envs):
            raise ValueError(f"rank must be an integer in [0, n_envs={n_envs}), got {rank!r}")
        if n_envs > 1 and self._u.reset_mode != "identical":
            raise ValueError(f"n_envs > 1 needs reset_mode='identical', the env has {self._u.reset_mode!r}: "
                             "continuous trials cannot be split across parallel envs")
        self.rank, self.n_envs = int(rank), int(n_envs)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Next trial of this env's share (seeded: restart the sequence, see the class docstring)."""
        if seed is not None:
            out = self.env.reset(seed=seed - self.rank, options=options)  # global trial 0
            self._seeded = True
            for _ in range(self.rank):  # ... then on to global trial `rank`
                out = self.env.reset(options=options)
            return out
        if self.n_envs > 1 and not self._seeded:
            raise RuntimeError("with n_envs > 1 the first reset must be seeded, or the envs would not share one "
                               "trial sequence")
        for _ in range(self.n_envs - 1):  # skip the trials the other envs play
            self.env.reset(options=options)
        return self.env.reset(options=options)


def make_residual_env(
    env_kwargs: dict[str, Any] | None = None,
    rank: int = 0,
    n_envs: int = 1,
    **wrapper_kwargs: Any,
) -> ResidualWrapper:
    """Build ``ResidualWrapper(TrialSequenceWrapper(TwoLinkDOBEnv(**env_kwargs)))``.

    Args:
        env_kwargs: :class:`dolc_gym.envs.TwoLinkDOBEnv` settings (``frame_skip`` sets the RL
            control rate, default :data:`DEFAULT_FRAME_SKIP` = 10, i.e. 100 Hz; the DOB and feedback
            always run at ``1 / sim_dt``).
        rank, n_envs: see :class:`TrialSequenceWrapper`.
        **wrapper_kwargs: :class:`ResidualWrapper` settings (``base``, ``residual_scale_nm``, ...).

    Raises:
        ValueError: bad env or wrapper settings (e.g. a ``frame_skip`` that does not divide the trial).
    """
    env_kwargs = {"frame_skip": DEFAULT_FRAME_SKIP, **(env_kwargs or {})}
    fs = env_kwargs["frame_skip"]
    if not (isinstance(fs, (int, np.integer)) and not isinstance(fs, bool) and fs >= 1):
        raise ValueError(f"frame_skip must be a positive integer (simulation steps per RL step), got {fs!r}")
    env = gym.make(dolc_gym.ENV_ID, disable_env_checker=True, max_episode_steps=trial_steps(**env_kwargs), **env_kwargs)
    return ResidualWrapper(TrialSequenceWrapper(env, rank, n_envs), **wrapper_kwargs)


_ZOO_PINNED = False


def _pin_zoo_threads() -> None:
    """The zoo's process at dolc-train's thread settings, once: torch on 1 thread (``--torch-threads``'
    default; on 2 cores more threads slow the steps), unless ``OMP_NUM_THREADS`` says otherwise."""
    global _ZOO_PINNED
    if _ZOO_PINNED:
        return
    _ZOO_PINNED = True
    import os

    import torch

    from dolc_gym.cli import status_logger

    if "OMP_NUM_THREADS" in os.environ:
        return
    torch.set_num_threads(1)
    status_logger(__name__).info("torch pinned to 1 thread in this zoo run, as dolc-train does (OMP_NUM_THREADS=N "
                                 "to choose)")


def zoo_residual_wrapper(env: gym.Env, **wrapper_kwargs: Any) -> ResidualWrapper:
    """``env_wrapper`` of rl-baselines3-zoo: ``ResidualWrapper(TrialSequenceWrapper(env), **wrapper_kwargs)``.

    The zoo builds ``env`` itself (``gym.make(env_id, **env_kwargs)`` inside a ``Monitor``), one per
    ``n_envs``; the hyperparameter files name this callable with the wrapper's settings::

        env_wrapper:
          - train.wrappers.zoo_residual_wrapper:
              residual_scale_nm: [50.0, 15.0]
              base: {agent: ZeroFeedforward}

    With one env the trial sequence is the seeded one of ``train.residual`` (``n_envs > 1`` in the
    zoo gives every env its own seed, ``seed + rank``). The first call pins torch to one thread, as
    ``dolc-train`` does (:func:`_pin_zoo_threads`).
    """
    _pin_zoo_threads()
    limit, e = None, env
    while limit is None and hasattr(e, "env"):
        limit = e._max_episode_steps if isinstance(e, gym.wrappers.TimeLimit) else None
        e = e.env
    longest = _dob_env(env).settings.max_steps_per_trial
    if limit is not None and limit < longest:  # a shorter max_episode_steps (env_kwargs) cuts the trial
        raise ValueError(f"the env's TimeLimit of {limit} steps ends the trial before its {longest} steps (task "
                         f"{_dob_env(env).settings.task.label}, frame_skip {_dob_env(env).frame_skip}); add "
                         f"max_episode_steps: {longest} to env_kwargs")
    return ResidualWrapper(TrialSequenceWrapper(env), **wrapper_kwargs)
