"""Per-trial tracking metrics, defined once for the env, the runner, the benchmark and training.

All metrics are taken over the samples ``t_1 .. t_n`` after each simulation step of a trial
(``n = T / sim_dt`` for a complete trial), from the *true* (noise-free) arm state.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["trial_metrics", "metrics_from_sums", "METRIC_NAMES"]

#: Scalar metric names, in table order.
METRIC_NAMES = (
    "cartesian_rms_m",
    "cartesian_mean_m",
    "cartesian_max_m",
    "joint_rms_rad",
    "torque_rms_nm",
    "torque_saturated_steps",
    "ff_saturated_steps",
    "n_samples",
    "diverged",
)


def trial_metrics(
    cartesian_error_m: Any,
    joint_error_rad: Any,
    torque_nm: Any,
    torque_saturated: Any = None,
    ff_saturated_steps: int = 0,
    diverged: bool = False,
) -> dict[str, Any]:
    """Metrics of one trial from its error and torque series.

    Args:
        cartesian_error_m: end-effector error ``x - x_d`` per sample, ``(n, 2)`` m.
        joint_error_rad: joint error ``q_d - q`` per sample, ``(n, 2)`` rad.
        torque_nm: applied joint torque per sample, ``(n, 2)`` N m.
        torque_saturated: per-sample flag of actuator saturation, ``(n,)`` (optional).
        ff_saturated_steps: agent steps whose feed-forward action was clipped to the action bounds.
        diverged: whether the trial ended by divergence.

    Returns:
        ``cartesian_rms_m``, ``cartesian_mean_m``, ``cartesian_max_m`` (m): RMS, mean and maximum
        of ``|x - x_d|``; ``joint_rms_rad`` (2,) and ``torque_rms_nm`` (2,) per joint; the
        saturation counts; ``n_samples``; ``diverged``. Empty series give NaN error metrics.
    """
    ex = np.asarray(cartesian_error_m, dtype=np.float64).reshape(-1, 2)
    eq = np.asarray(joint_error_rad, dtype=np.float64).reshape(-1, 2)
    tau = np.asarray(torque_nm, dtype=np.float64).reshape(-1, 2)
    n = ex.shape[0]
    if eq.shape[0] != n or tau.shape[0] != n:
        raise ValueError(f"series lengths differ: {n}, {eq.shape[0]}, {tau.shape[0]}")
    nan2 = np.full(2, np.nan)
    if n == 0:
        dist = np.empty(0)
    else:
        dist = np.hypot(ex[:, 0], ex[:, 1])
    sat = 0 if torque_saturated is None else int(np.count_nonzero(np.asarray(torque_saturated)))
    return {
        "cartesian_rms_m": float(np.sqrt(np.mean(dist**2))) if n else float("nan"),
        "cartesian_mean_m": float(np.mean(dist)) if n else float("nan"),
        "cartesian_max_m": float(np.max(dist)) if n else float("nan"),
        "joint_rms_rad": np.sqrt(np.mean(eq**2, axis=0)) if n else nan2,
        "torque_rms_nm": np.sqrt(np.mean(tau**2, axis=0)) if n else nan2,
        "torque_saturated_steps": sat,
        "ff_saturated_steps": int(ff_saturated_steps),
        "n_samples": int(n),
        "diverged": bool(diverged),
    }


def metrics_from_sums(
    sum_ex2: Any,
    sum_ex: Any,
    max_ex: Any,
    sum_eq2: Any,
    sum_tau2: Any,
    n_torque_saturated: Any,
    n_samples: Any,
    ff_saturated_steps: Any = 0,
    diverged: Any = False,
) -> dict[str, Any]:
    """The metrics of :func:`trial_metrics` from running sums (as the compiled loop keeps them).

    Scalars per trial, or arrays over a batch of trials (shape ``(B,)``; per-joint sums
    ``(B, 2)``): ``sum_ex2 = sum |x - x_d|^2`` (m^2), ``sum_ex = sum |x - x_d|`` (m),
    ``max_ex = max |x - x_d|`` (m), ``sum_eq2`` per joint (rad^2), ``sum_tau2`` per joint
    (N^2 m^2), saturated-step and sample counts.
    """
    n = np.asarray(n_samples, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = np.where(n > 0, 1.0 / np.where(n > 0, n, 1.0), np.nan)
        out = {
            "cartesian_rms_m": np.sqrt(np.asarray(sum_ex2) * inv),
            "cartesian_mean_m": np.asarray(sum_ex) * inv,
            "cartesian_max_m": np.where(n > 0, np.asarray(max_ex, dtype=np.float64), np.nan),
            "joint_rms_rad": np.sqrt(np.asarray(sum_eq2) * inv[..., None]),
            "torque_rms_nm": np.sqrt(np.asarray(sum_tau2) * inv[..., None]),
        }
    out["torque_saturated_steps"] = np.asarray(n_torque_saturated).astype(np.int64)
    out["ff_saturated_steps"] = np.asarray(ff_saturated_steps).astype(np.int64)
    out["n_samples"] = n.astype(np.int64)
    out["diverged"] = np.asarray(diverged, dtype=bool)
    if n.ndim == 0:
        out = {k: (v if v.ndim else v.item()) for k, v in out.items()}
        out = {k: (float(v) if isinstance(v, float) else v) for k, v in out.items()}
    return out
