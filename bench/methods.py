"""The benchmark's methods: every controller of the project, run on the same trials.

A method runs one *unit*: a scenario and a list of seeds, ``n_trials`` consecutive trials per
seed, seed ``s`` playing the trial sequence of a single env reset with ``seed=s`` (Gymnasium's
convention), whether the seeds run batched in the native vector env or one by one. It returns,
per seed, the list of per-trial metric dicts (:func:`dolc_gym.metrics.trial_metrics`).

Kinds:

* ``vector``: a batched agent on :class:`dolc_gym.envs.TwoLinkDOBVectorEnv` (all seeds in one
  pass; identical numbers to single envs).
* ``single``: one env per seed (the oracle reads each trial's drawn plant).
* ``sb3``: a Stable-Baselines3 residual policy (online on the same trials, or pretrained from a
  run directory), one env per seed; needs the ``rl`` extra.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any, Callable

import gymnasium as gym

import dolc_gym
from baselines import (
    DTypeILC,
    NormOptimalILC,
    OracleFeedforward,
    PDTypeILC,
    RepetitiveLearningController,
    ZeroFeedforward,
    run_trials,
    run_trials_vector,
)
from dolc_gym.results.report import rate_label

__all__ = ["Method", "MethodRun", "METHODS", "DEFAULT_METHODS", "RL_FRAME_SKIP", "resolve_method", "run_unit"]

#: Memory-filter cutoff (Hz) of the filtered learning controller.
RLC_FILTER_HZ = 20.0
#: The benchmark's simulation step (s) and steps per trial (the env defaults: T = 2 s at 1 ms).
SIM_DT_S = 1e-3
STEPS_PER_TRIAL = 2000


@dataclass(frozen=True)
class Method:
    """One benchmark method.

    Attributes:
        name: short name used on the command line and in the tables.
        label: a readable description.
        kind: ``"vector"``, ``"single"`` or ``"sb3"`` (see the module docstring).
        make_agent: builds a fresh agent; for ``single`` kinds it gets the env (the oracle needs it).
        env_kwargs: extra environment settings (e.g. ``dob=False`` for feedback only).
        rl: needs Stable-Baselines3.
        noisy: acts with exploration noise; its greedy curve comes from shadow trials.
        frame_skip: the method's own default control rate (simulation steps per agent step), or
            ``None`` for the benchmark's ``--frame-skip``.
        protocol: ``"sim"`` for a method that reads the true plant (the oracle): it runs under the
            ``sim`` protocol whatever the run's, and its rows say so; ``None``: the run's protocol.
    """

    name: str
    label: str
    kind: str
    make_agent: Callable[..., Any] | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    rl: bool = False
    noisy: bool = False
    frame_skip: int | None = None
    protocol: str | None = None


#: Control rate of the SB3 residuals: 10 simulation steps per agent step (100 Hz at sim_dt = 1 ms),
#: the ``env.frame_skip`` of every file in train/hyperparams/; the benchmark passes it explicitly.
RL_FRAME_SKIP = 10

METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("fb_only", "feedback only (no DOB), eq. 14", "vector", lambda: ZeroFeedforward(), {"dob": False}),
        Method("fb_dob", "feedback + DOB, zero feed-forward", "vector", lambda: ZeroFeedforward()),
        Method("rlc", "repetitive learning controller, eq. 16 applied literally (paper)", "vector",
               lambda: RepetitiveLearningController()),
        Method("rlc_ilc", "repetitive learning controller, eq. 16 read as a previous-trial update (mode='ilc')",
               "vector", lambda: RepetitiveLearningController(mode="ilc")),
        Method("rlc_filtered", f"repetitive learning + {RLC_FILTER_HZ:g} Hz zero-phase memory filter", "vector",
               lambda: RepetitiveLearningController(memory_filter_hz=RLC_FILTER_HZ)),
        Method("ilc_d", "Arimoto D-type ILC", "vector", lambda: DTypeILC()),
        Method("ilc_pd_q", "PD-type ILC with lead and Q-filter", "vector", lambda: PDTypeILC()),
        Method("ilc_norm_opt", "norm-optimal ILC (lifted, nominal model)", "vector", lambda: NormOptimalILC()),
        Method("oracle", "oracle: the true drawn plant's inverse dynamics through the DOB (a privileged "
               "reference, sim protocol; not a bound)", "single", lambda env: OracleFeedforward.from_env(env),
               protocol="sim"),
        Method("ppo_residual", "PPO residual over feedback + DOB, online", "sb3", rl=True, noisy=True,
               frame_skip=RL_FRAME_SKIP),
        Method("sac_residual", "SAC residual over feedback + DOB, online", "sb3", rl=True, noisy=True,
               frame_skip=RL_FRAME_SKIP),
        Method("ppo_hybrid", "PPO residual on top of the learning controller, online", "sb3", rl=True, noisy=True,
               frame_skip=RL_FRAME_SKIP),
        Method("tqc_residual",
               "TQC residual over feedback + DOB, online (tqc.yml): the strongest online RL residual measured",
               "sb3", rl=True, noisy=True, frame_skip=RL_FRAME_SKIP),
        Method("tqc_hybrid", "TQC residual on top of the learning controller, online (tqc.yml: hybrid)", "sb3",
               rl=True, noisy=True, frame_skip=RL_FRAME_SKIP),
        Method("sac_hybrid",
               "SAC residual on top of the learning controller (sac.yml: hybrid): the base learns with the residual's "
               "contribution separated out, the evidence gate sets its authority from past executions; one "
               "execution per trial", "sb3", rl=True, noisy=True, frame_skip=RL_FRAME_SKIP),
        Method("sac_hybrid_replay",
               "SAC residual on the learning controller with privileged replays (sac.yml: hybrid_replay; sim "
               "protocol, every replay counted as an execution)", "sb3", rl=True, noisy=True,
               frame_skip=RL_FRAME_SKIP, protocol="sim"),
        Method("pretrained", "frozen pretrained SB3 residual (--pretrained RUN_DIR), deterministic", "sb3", rl=True,
               frame_skip=RL_FRAME_SKIP),
    )
}

#: The default comparison: every non-RL method, the paper's law at the RL rate, one online SB3 residual.
DEFAULT_METHODS = ("fb_only", "fb_dob", "rlc", "rlc@100Hz", "rlc_filtered", "ilc_d", "ilc_pd_q", "ilc_norm_opt",
                   "oracle", "ppo_residual")

_RATE = re.compile(r"^(\d+(?:\.\d+)?)\s*(k?)hz$", re.IGNORECASE)


@dataclass(frozen=True)
class MethodRun:
    """A method at a control rate: what one row of the tables is.

    Attributes:
        name: the :data:`METHODS` key.
        frame_skip: simulation steps per agent step.
        label: the row label ``name@rate``, e.g. ``rlc@1kHz``, ``ppo_residual@100Hz``.
    """

    name: str
    frame_skip: int
    label: str

    @property
    def method(self) -> Method:
        """The :class:`Method`."""
        return METHODS[self.name]


def resolve_method(spec: str, frame_skip: int = 1, sim_dt: float = SIM_DT_S, n_steps: int = STEPS_PER_TRIAL) -> MethodRun:
    """``"rlc"`` or ``"rlc@100Hz"`` -> :class:`MethodRun`.

    Without a rate a method runs at its own default (the SB3 residuals at 100 Hz) or at the
    benchmark's ``frame_skip``. Raises ``ValueError`` for an unknown name or a rate that is not a
    whole divisor of the simulation rate dividing the trial.
    """
    name, _, rate = str(spec).partition("@")
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; valid: {', '.join(METHODS)}")
    fs = METHODS[name].frame_skip or frame_skip
    if rate:
        m = _RATE.match(rate.strip())
        if not m:
            raise ValueError(f"method {spec!r}: rate must look like 100Hz or 1kHz")
        hz = float(m.group(1)) * (1000.0 if m.group(2) else 1.0)
        fs = round(1.0 / (hz * sim_dt)) if hz > 0 else 0
        if fs < 1 or abs(fs * hz * sim_dt - 1.0) > 1e-9 or n_steps % fs:
            raise ValueError(f"method {spec!r}: {hz:g} Hz is not the simulation rate {1 / sim_dt:g} Hz divided by "
                             f"a whole number of steps that divides the {n_steps} steps of a trial")
    return MethodRun(name, int(fs), f"{name}@{rate_label(1.0 / (fs * sim_dt))}")


def run_unit(run: MethodRun, scenario: str, seeds: list[int], n_trials: int, env_kwargs: dict[str, Any],
             options: dict[str, Any] | None = None) -> dict[int, list[dict[str, Any]]]:
    """Run ``run`` (a method at a rate) on ``scenario`` for every seed: ``{seed: [trial metrics, ...]}``.

    ``env_kwargs`` holds the benchmark-wide env settings (time law, reset mode, limits);
    ``options`` method-specific settings (e.g. ``pretrained`` run directory). Trial metric dicts
    of noisy methods carry ``greedy_*`` entries (shadow trials); those of the others do not (their
    greedy value is the online one).
    """
    m = run.method
    kw = {**env_kwargs, **m.env_kwargs, "scenario": scenario, "frame_skip": run.frame_skip}
    if m.protocol is not None:
        kw["protocol"] = m.protocol
    options = dict(options or {})
    if m.kind == "vector":
        venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=len(seeds), vectorization_mode="vector_entry_point",
                            autoreset_mode="disabled", **kw)
        if list(seeds) == list(range(seeds[0], seeds[0] + len(seeds))):
            logs = run_trials_vector(venv, m.make_agent(), n_trials, seed=seeds[0])
        else:  # arbitrary seeds: one batch per seed keeps the convention exact
            logs = []
            for s in seeds:
                one = gym.make_vec(dolc_gym.ENV_ID, num_envs=1, vectorization_mode="vector_entry_point",
                                   autoreset_mode="disabled", **kw)
                logs += run_trials_vector(one, m.make_agent(), n_trials, seed=s)
        return {s: log.metrics for s, log in zip(seeds, logs)}
    if m.kind == "single":
        out = {}
        for s in seeds:
            env = gym.make(dolc_gym.ENV_ID, **kw)
            out[s] = run_trials(env, m.make_agent(env), n_trials, seed=s).metrics
            env.close()
        return out
    if m.kind == "sb3":
        from .rl import run_sb3_unit

        return run_sb3_unit(run.name, kw, seeds, n_trials, options)
    raise ValueError(f"unknown method kind {m.kind!r}")
