"""Slice planning: configurations that share the env-level settings run as one vector env.

Configurations with the same DOB cutoff, ``sim_dt``, reset mode, sensor noise and time law form a
*slice*: one native vector env whose arms differ by learner, gain, memory filter and payload. Slices
are the work items of :func:`bench.executor.run_items` (:func:`bench.atlas.worker.run_slice`).
"""

from __future__ import annotations

from typing import Any

from .grid import ENV_KEYS, LEARNERS, GridError

__all__ = ["env_kwargs", "plan_slices"]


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
