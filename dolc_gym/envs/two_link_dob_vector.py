"""Native vector version of ``dolc_gym/TwoLinkDOB-v0``: N arms stepped in one compiled pass.

``gymnasium.make_vec("dolc_gym/TwoLinkDOB-v0", num_envs=N, vectorization_mode="vector_entry_point")``
builds :class:`TwoLinkDOBVectorEnv`. It runs the same kernel as the single environment
(:class:`dolc_gym.sim.BatchSim`; threaded over the batch from 64 arms) and, for the same seeds,
reproduces N single environments exactly: sub-environment ``i`` reset with seed ``s_i`` draws its
scenario from its own generator ``np.random.default_rng``-compatible stream seeded like
``gymnasium.Env.reset(seed=s_i)``.

* ``reset(seed=s)`` seeds sub-env ``i`` with ``s + i``; ``seed=[s_0, ..., s_{N-1}]`` sets each;
  ``reset()`` starts every sub-env's next trial (unseeded, as the single env).
  ``options={"reset_mask": mask}`` resets only the selected sub-envs (``mask``: bool array ``(N,)``).
* Per-environment parameters: ``params=[ArmParams, ...]`` (one per sub-env; link lengths shared).
* Actions ``(N, 2)`` N m; observations ``(N, 14)``; rewards, terminations, truncations ``(N,)``.
* ``metadata["autoreset_mode"]``: ``NEXT_STEP`` by default (a sub-env that ended is reset by the
  next ``step``, which ignores its action and returns its first observation with reward 0), or
  ``DISABLED`` with ``autoreset_mode="disabled"``: an ended sub-env stays frozen (reward 0,
  terminated/truncated repeated) until ``reset``; this is what the trial runners use.
* ``info``: ``step`` and ``trial`` per sub-env every step; ``trial_metrics`` (a dict of arrays) with
  the mask ``_trial_metrics`` on steps where sub-envs end; ``diverged``. With ``full_info=True``
  also every per-joint quantity of the single env's info as ``(N, 2)`` arrays (costs a copy).
* ``render_mode="rgb_array"``: ``render()`` returns the frame of sub-env ``render_arm`` (default 0),
  drawn as the single env draws it (:mod:`dolc_gym.render`); ``render_every`` and ``render_size`` as
  there. The traced path needs ``record=True``; otherwise it is made of the states seen by earlier
  ``render()`` calls of the trial.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .._checks import boolean, integer, real_array
from ..physics import ArmParams
from ..protocol import copy_plant, refuse
from ..sim import OBS_DIM, BatchSim, SimSettings
from .two_link_dob import learning_settings

__all__ = ["TwoLinkDOBVectorEnv"]

_AUTORESET = {"next_step": AutoresetMode.NEXT_STEP, "disabled": AutoresetMode.DISABLED}


class TwoLinkDOBVectorEnv(VectorEnv):
    """N two-link arms with DOB and feedback in one batch (see the module docstring).

    Args:
        num_envs: number of sub-environments.
        params: one :class:`ArmParams` (or dict) for all, or a sequence of ``num_envs`` of them.
        autoreset_mode: ``"next_step"`` (default) or ``"disabled"``.
        full_info: include every per-joint info quantity in each step's info.
        record: keep every sub-env's trial series (memory ``N (T/sim_dt) 21`` floats); default False.
        threads: threads of the compiled kernel (:class:`dolc_gym.sim.BatchSim`): ``None`` (default)
            serial below 64 sub-envs, numba's thread count (every core) from there; ``1`` serial;
            ``k`` on ``k`` threads. Results are identical for every choice.
        render_mode: ``None`` or ``"rgb_array"`` (the frame of sub-env ``render_arm``).
        render_arm: the sub-env ``render()`` draws, default 0.
        render_every: agent steps per frame (``metadata["render_fps"] = 1 / (control_dt render_every)``);
            default as the single env (20 at ``frame_skip=1``).
        render_size: frame ``(width, height)`` in pixels, default (768, 432).
        **kwargs: every other keyword argument of :class:`dolc_gym.envs.TwoLinkDOBEnv`.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, num_envs: int = 1, params: Any = None, autoreset_mode: str = "next_step",
                 full_info: bool = False, record: bool = False, render_mode: str | None = None,
                 render_arm: int = 0, render_every: int | None = None, render_size: tuple[int, int] = (768, 432),
                 threads: int | None = None, **kwargs: Any) -> None:
        num_envs = integer(num_envs, "num_envs", "a positive integer", lambda n: n >= 1)
        full_info = boolean(full_info, "full_info")
        if autoreset_mode not in _AUTORESET:
            raise ValueError(f"unknown autoreset_mode {autoreset_mode!r}; valid: {list(_AUTORESET)}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode {render_mode!r}; valid: [None, 'rgb_array']")
        if isinstance(render_arm, bool) or not isinstance(render_arm, (int, np.integer)) or not 0 <= render_arm < num_envs:
            raise ValueError(f"render_arm must be a sub-env index in [0, {num_envs}), got {render_arm!r}")
        per_env = isinstance(params, Sequence) and not isinstance(params, (str, dict))
        st = SimSettings.build(params=None if per_env else params, record=record, **kwargs)
        if per_env:
            plist = [p if isinstance(p, ArmParams) else ArmParams(**p) for p in params]
            if len(plist) != num_envs:
                raise ValueError(f"params has {len(plist)} entries for {num_envs} envs")
        else:
            plist = None
        self.num_envs = int(num_envs)
        self.sim = BatchSim(st, self.num_envs, params=plist, record=record, threads=threads)
        self.full_info = bool(full_info)
        from ..render import render_timing

        self.render_every, fps = render_timing(st.control_dt, render_every)
        self.metadata = dict(self.metadata, autoreset_mode=_AUTORESET[autoreset_mode], render_fps=fps)
        self.render_mode = render_mode
        self.render_arm = int(render_arm)
        self.render_view = None
        if render_mode is not None:
            from ..render import SimView

            self.render_view = SimView(self.sim, render_size)
        self.single_action_space = spaces.Box(-st.action_limit_nm, st.action_limit_nm, (2,), np.float64)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float64)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._constants: list[list[dict[str, Any]] | None] = [None] * self.num_envs
        self._started = np.zeros(self.num_envs, dtype=bool)
        self.trial_index = np.full(self.num_envs, -1, dtype=np.int64)
        self._done = np.ones(self.num_envs, dtype=bool)
        self._reset_called = False

    @property
    def settings(self) -> SimSettings:
        """The current trial's settings (its task and length change per trial under ``reference_shift``)."""
        return self.sim.settings

    def __deepcopy__(self, memo: dict) -> "TwoLinkDOBVectorEnv":
        return copy_plant(self, memo, self.settings.protocol == "hardware")

    def __getstate__(self) -> dict[str, Any]:
        if self.settings.protocol == "hardware":
            refuse("pickling or copying the plant")
        return self.__dict__.copy()

    # --------------------------------------------------------------------- reset
    def _seeds(self, seed: int | Sequence[int | None] | None) -> list[int | None]:
        if seed is None:
            return [None] * self.num_envs
        if not isinstance(seed, (list, tuple)) and not (isinstance(seed, np.ndarray) and seed.ndim == 1):
            first = integer(seed, "seed", f"None, a non-negative integer or a list of {self.num_envs} of them",
                            lambda n: n >= 0)
            return [first + i for i in range(self.num_envs)]
        seeds = [None if s is None else integer(s, f"seed[{i}]", "None or a non-negative integer", lambda n: n >= 0)
                 for i, s in enumerate(seed)]
        if len(seeds) != self.num_envs:
            raise ValueError(f"seed list has {len(seeds)} entries for {self.num_envs} envs")
        return seeds

    def _reset_envs(self, idx: np.ndarray, seeds: list[int | None]) -> None:
        st = self.settings
        sim = self.sim
        at_rest: list[int] = []
        cont: list[int] = []
        for i in idx:
            seed = seeds[i]
            if seed is not None and self._rngs[i] is not None and st.protocol == "hardware":
                refuse("re-seeding the plant (a second seeded reset replays its noise)")
            rng, constants = self._rngs[i], self._constants[i]
            fresh = seed is not None or rng is None
            if fresh:
                rng, _ = seeding.np_random(seed)
                constants = st.scenario.draw_constants(rng)
                self._rngs[i], self._constants[i] = rng, constants
                self.trial_index[i] = 0
            else:
                self.trial_index[i] += 1
            assert rng is not None and constants is not None  # (set together by a sub-env's first reset)
            sim.draw(int(i), constants, rng)
            continuing = st.reset_mode == "continuous" and not fresh and self._started[i] and sim.running(int(i))
            (cont if continuing else at_rest).append(int(i))
        if at_rest:
            sim.start_trial(np.array(at_rest), at_rest=True)
        if cont:
            sim.start_trial(np.array(cont), at_rest=False)
        self._started[idx] = True
        self._done[idx] = False

    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None):
        """Start a trial in every sub-env (or those in ``options["reset_mask"]``)."""
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if options:
            raise ValueError(f"unsupported reset options {sorted(options)}; valid: ['reset_mask']")
        seeds = self._seeds(seed)
        if mask is None:
            idx = np.arange(self.num_envs)
        else:
            m = np.asarray(mask)
            if m.dtype != np.bool_ or m.shape != (self.num_envs,):
                raise ValueError(f"reset_mask must be a boolean array of shape ({self.num_envs},) (True: reset that "
                                 f"sub-env), got dtype {m.dtype} and shape {m.shape}")
            idx = np.flatnonzero(m)
            never = np.flatnonzero(~(self._started | m))
            if never.size:  # they would be stepped from a state no reset made
                raise ValueError(f"reset_mask leaves sub-envs {never[:10].tolist()} without any reset yet; the "
                                 "first reset of a sub-env must include it")
        self._reset_envs(idx, seeds)
        self._reset_called = True
        self.sim.refresh()
        info = self._info(self.sim.info_row())
        st = self.settings
        info.update({"num_envs": self.num_envs, "steps_per_trial": st.steps_per_trial,
                     "control_dt_s": st.control_dt, "period_s": st.task.period_s,
                     "reset_mode": st.reset_mode, "scenario": st.scenario.name, **learning_settings(st)})
        return self.sim.observations(), info

    # ---------------------------------------------------------------------- step
    def step(self, actions: Any):
        """Apply feed-forward torques ``actions (N, 2)`` (N m) for ``frame_skip`` simulation steps."""
        if not self._reset_called:
            raise RuntimeError("step() called before reset()")
        a = (actions if type(actions) is np.ndarray and actions.dtype == np.float64
             else real_array(actions, "actions", "feed-forward torques, N m"))
        if a.shape != (self.num_envs, 2):
            raise ValueError(f"actions must have shape ({self.num_envs}, 2) (N m), got {a.shape}")
        if not np.isfinite(a).all():
            bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
            raise ValueError(f"actions must be finite; non-finite in envs {bad[:10].tolist()}")
        sim, st = self.sim, self.settings
        autoreset = self.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
        skip = self._done.copy()  # reset by this call (next-step) or frozen (disabled): not stepped
        any_skip = skip.any()
        if autoreset and any_skip:
            self._reset_envs(np.flatnonzero(skip), [None] * self.num_envs)
            sim.refresh()
        sim.set_feedforward(a)
        obs = sim.step(st.frame_skip, hold=skip if any_skip else None)  # clips tau_ff and flags it
        # terminated: diverged; truncated: trial complete; skipped arms get reward 0 (and, with
        # next-step autoreset, neither flag); one compiled pass (dolc_gym.loop.vector_outputs)
        reward, terminated, truncated, ff_sat, step, diverged, any_ended = sim.step_outputs(
            skip, bool(any_skip), autoreset)
        self._done |= terminated | truncated
        info = self._info(sim.info_row() if self.full_info else None, step)
        info["ff_saturated"] = ff_sat
        info["diverged"] = diverged
        if any_ended:
            info["trial_metrics"] = sim.metrics()
            info["_trial_metrics"] = (terminated | truncated) & ~skip
        return obs, reward, terminated, truncated, info

    def _info(self, row: np.ndarray | None, step: np.ndarray | None = None) -> dict[str, Any]:
        """``step`` (the sample index, read from the sim if not given), ``trial``, and with ``full_info``
        the per-joint entries of ``row``."""
        info: dict[str, Any] = {"step": self.sim.sample_index if step is None else step,
                                "trial": self.trial_index.copy()}
        if self.full_info and row is not None:
            info.update(self.sim.info_entries(row))
        return info

    # --------------------------------------------------------------------- extras
    def play_trial(self, table: np.ndarray, gain: np.ndarray | None = None, log: bool = False):
        """Play the whole trial just reset, in one compiled call: the fused path of
        :func:`baselines.runner.run_trials_vector` (see :meth:`dolc_gym.sim.BatchSim.run_trial_fused`).

        Returns ``(obs, info, log)``: the observations after the last step, an info dict with
        ``trial_metrics`` and ``diverged``, and the ``e``/``de`` log (or ``None``). Needs
        ``autoreset_mode="disabled"`` and a fresh reset of every sub-env.
        """
        if self.metadata["autoreset_mode"] != AutoresetMode.DISABLED:
            raise RuntimeError("play_trial needs autoreset_mode='disabled'")
        if (self.sim.sample_index != 0).any() or self._done.any():
            raise RuntimeError("play_trial plays a whole trial: reset every sub-env first")
        logbuf = self.sim.run_trial_fused(table, gain, log)
        self._done[:] = True
        m = self.sim.metrics()
        return self.sim.observations(), {"trial_metrics": m, "diverged": m["diverged"]}, logbuf

    def trial_metrics(self) -> dict[str, Any]:
        """Metrics of every sub-env's current (or last) trial, as arrays over the batch."""
        return self.sim.metrics()

    @property
    def steps_per_trial(self) -> int:
        """Agent steps per trial."""
        return self.settings.steps_per_trial

    @property
    def reference(self) -> dict[str, np.ndarray]:
        """The (shared) reference at samples k = 0..N."""
        return self.sim.reference()

    # one frame (of sub-env render_arm), not VectorEnv's tuple of frames: a deliberate, documented override
    def render(self) -> np.ndarray | None:  # type: ignore[override]
        """The frame ``(H, W, 3)`` uint8 of sub-env ``render_arm`` now (``render_mode="rgb_array"``)."""
        if self.render_view is None:
            return None
        b = self.render_arm
        return self.render_view.frame(b, int(self.trial_index[b]))

    def close_extras(self, **kwargs: Any) -> None:
        """Nothing to release."""
