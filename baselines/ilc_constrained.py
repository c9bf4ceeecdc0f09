"""Constrained norm-optimal ILC (issue 22, item 3): the norm-optimal update as a QP whose feed-forward
torque and its rate are bounded, solved by OSQP on a piecewise-linear basis, warm-started across trials.

The update of :class:`baselines.ilc.NormOptimalILC` (same model, weights and sample convention)::

    u_{k+1} = argmin ||e_k - G (u_{k+1} - u_k)||^2 + w_du ||u_{k+1} - u_k||^2 + w_u ||u_{k+1}||^2
    subject to   |u_{k+1}(i)| <= u_max                                  (the action clip, N m)
                 |u_{k+1}(i+1) - u_{k+1}(i)| <= du_max dt               (the rate bound, N m/s)

per joint, with ``G`` the lifted DOB-compensated nominal joint model
(:func:`baselines.ilc.closed_loop_error_tf`). The memory never leaves the bounds, so the torque the
arm applies is the one the model is told it applied: no clip acts behind the learner's back (the
plain norm-optimal ILC keeps integrating the error of samples where the env clips, winding up its
memory there).

Solution. When the unconstrained update (the Riccati solve of
:class:`~baselines.ilc.NormOptimalILC`, ``O(n)``) already satisfies every bound, it is the QP's
solution (a convex problem whose unconstrained minimiser is feasible) and is returned as it is:
where no bound is active this learner *is* ``ilc_norm_opt``, bit for bit. Otherwise the QP is
solved by OSQP over a piecewise-linear feed-forward ``u_{k+1} = Phi v`` with knots every
``knot_steps`` samples (default 4: 4 ms at 1 kHz, far above the update's learning bandwidth of a
few Hz; :meth:`ConstrainedILC.basis`). Linear interpolation makes the bounds exact on every sample:
``|v| <= u_max`` bounds the torque, a knot difference ``|v_{k+1} - v_k| <= du_max dt (spacing)`` its
rate. The condensed Hessian ``Phi^T (G^T G + w I) Phi`` is well conditioned (the eigenvalues of
``G^T G + w I`` lie in ``[w, |H(0)|^2 + w]``, a ratio of ~11 at the defaults), so OSQP converges in
100-250 iterations with the clip binding (1-4 thousand with a binding rate bound of 100 N m/s); it is set up (and factored) once per trial length, only the linear cost and
the bounds change between trials, and each solve is warm-started from the previous trial's solution
of the same arm and joint, then polished (OSQP's active-set refinement) when a bound is active.
(A full-resolution QP on the model's states, ``3n`` sparse variables, was tried first: OSQP needs
10^4 iterations there, and the dense full-resolution one seconds per factorisation.) The returned
memory is made to satisfy the bounds exactly (a forward pass clipping each sample to the box and to
the rate window of its predecessor: a no-op on a solution within the bounds, a correction of the
solver's residual otherwise). ``qp_always=True`` calls OSQP even where the Riccati update is
feasible; its solution is then the unconstrained optimum over the basis, within 1e-3 (relative) of
the full-resolution update (tests/test_ilc_frontier.py).

Cost: at n = 2000 the first constrained update of a trial length takes ~1 s (forming ``G Phi`` and
the factorisation), later ones ~0.15-0.4 s for both joints (the Riccati pass included; ~1-2 s with a binding rate bound); ``n x n``
memory for forming ``G Phi``, refused above :attr:`~baselines.ilc.NormOptimalILC.max_lifted_bytes`.

The bound ``u_max_nm`` is the env's action clip: :meth:`from_env` reads it from the action space
(the benchmark builds this learner with its env); without an env it is a constructor setting
(default 100 N m, the benchmark's clip). Needs OSQP: ``pip install 'dolc_gym[qp]'``.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from dolc_gym._checks import POSITIVE, real_pair
from dolc_gym.sim import BENCHMARK_LIMITS

from .agent import register
from .ilc import NormOptimalILC, riccati_step

__all__ = ["ConstrainedILC", "rate_box_project", "DEFAULT_DU_MAX_NM_PER_S"]

#: Default rate bound (N m/s): 100 N m per 1 ms step, not binding on the benchmark's references.
DEFAULT_DU_MAX_NM_PER_S = 1e5


def _osqp():
    try:
        import osqp
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError("ilc_constrained (ConstrainedILC) solves its update with OSQP, which is not installed: "
                          "pip install 'dolc_gym[qp]' (or pip install osqp)") from exc
    return osqp


def rate_box_project(u: np.ndarray, u_max: float, step_max: float) -> np.ndarray:
    """``u`` (``(..., n)``) made to satisfy ``|u_i| <= u_max`` and ``|u_{i+1} - u_i| <= step_max``: a
    forward pass clipping each sample to the box intersected with its predecessor's rate window
    (never empty, the predecessor lies in the box). Leaves a feasible ``u`` unchanged."""
    out = np.clip(u, -u_max, u_max)
    if np.all(np.abs(np.diff(out, axis=-1)) <= step_max):
        return out
    for i in range(1, out.shape[-1]):
        lo = np.maximum(out[..., i - 1] - step_max, -u_max)
        hi = np.minimum(out[..., i - 1] + step_max, u_max)
        out[..., i] = np.clip(out[..., i], lo, hi)
    return out


@register
class ConstrainedILC(NormOptimalILC):
    """Norm-optimal ILC with the feed-forward bounded (box and rate) as a QP (module docstring).

    Args:
        u_max_nm: bound on the feed-forward per joint (N m), default the benchmark's clip (100);
            :meth:`from_env` takes the env's action clip.
        du_max_nm_per_s: bound on its rate per joint (N m/s), default 1e5.
        w_du, w_u, nominal_inertia, nominal_damping, kp, kv: as :class:`~baselines.ilc.NormOptimalILC`.
        knot_steps: spacing (agent samples) of the knots of the QP's piecewise-linear feed-forward
            (:meth:`basis`), default 4 (4 ms at 1 kHz, far above the update's learning bandwidth).
        qp_always: solve the QP even when the unconstrained update is feasible (for tests; slower).
        eps: OSQP's absolute and relative tolerance (of the problem scaled by ``1 / (w_du + w_u)``).

    Attributes:
        last_solve: per trial, ``{"qp_solves", "osqp_iterations", "solve_s", "active_box", "active_rate"}``
            of the latest update (solves and iterations summed over arms and joints).
    """

    key = "ilc_constrained"
    label = "constrained norm-optimal ILC (torque and rate bounds as a QP, OSQP, warm-started)"
    needs_env = True

    def __init__(self, u_max_nm: Any = BENCHMARK_LIMITS["action_limit_nm"],
                 du_max_nm_per_s: Any = DEFAULT_DU_MAX_NM_PER_S, w_du: float = 1e-6, w_u: float = 0.0,
                 nominal_inertia: Any = None, nominal_damping: Any = None, kp: Any = None, kv: Any = None,
                 knot_steps: int = 4, qp_always: bool = False, eps: float = 1e-6) -> None:
        super().__init__(w_du=w_du, w_u=w_u, nominal_inertia=nominal_inertia, nominal_damping=nominal_damping,
                         kp=kp, kv=kv)
        _osqp()
        self.u_max = np.array(real_pair(u_max_nm, "u_max_nm", "positive and finite, in N m", POSITIVE))
        self.du_max = np.array(real_pair(du_max_nm_per_s, "du_max_nm_per_s", "positive and finite, in N m/s",
                                         POSITIVE))
        if not (np.all(np.isfinite(self.u_max)) and np.all(np.isfinite(self.du_max))):
            raise ValueError("u_max_nm and du_max_nm_per_s must be finite")
        if not (isinstance(eps, (int, float)) and not isinstance(eps, bool) and math.isfinite(eps) and 0 < eps < 1):
            raise ValueError(f"eps must be in (0, 1), got {eps!r}")
        if isinstance(knot_steps, bool) or not isinstance(knot_steps, (int, np.integer)) or knot_steps < 1:
            raise ValueError(f"knot_steps must be an integer >= 1 (agent samples), got {knot_steps!r}")
        self.knot_steps = int(knot_steps)
        self.qp_always, self.eps = bool(qp_always), float(eps)
        self._solvers: dict[tuple[int, float], list] = {}  # (n, dt) -> per joint an OSQP instance
        self._warm: dict[tuple[int, float, int, int], tuple[np.ndarray, np.ndarray]] = {}  # (n, dt, arm, joint)
        self.last_solve: dict[str, Any] = {}

    @classmethod
    def from_env(cls, env: Any, **kwargs: Any) -> "ConstrainedILC":
        """Built with the env's action clip as ``u_max_nm`` (its action space's bound), unless given;
        an env without a finite clip keeps the default."""
        if "u_max_nm" not in kwargs:
            high = np.asarray(getattr(env, "action_space", None).high, dtype=np.float64).reshape(-1)
            if high.shape == (2,) and np.all(np.isfinite(high)) and np.all(high > 0):
                kwargs["u_max_nm"] = high.tolist()
        return cls(**kwargs)

    # -- the QP -----------------------------------------------------------------------------------
    def basis(self, n: int) -> sp.csc_matrix:
        """Piecewise-linear basis ``Phi`` (``n x m``, sparse) of the QP's feed-forward: hat functions
        on knots every :attr:`knot_steps` samples and at the last sample. ``u = Phi v`` interpolates
        the knot values ``v`` linearly, so ``|v| <= u_max`` bounds every sample and a knot difference
        ``|v_{k+1} - v_k| <= du_max dt (spacing)`` bounds every sample's rate."""
        knots = self.basis_knots(n)
        i = np.arange(n)
        seg = np.clip(np.searchsorted(knots, i, side="right") - 1, 0, max(len(knots) - 2, 0))
        if len(knots) == 1:
            return sp.csc_matrix(np.ones((n, 1)))
        left, right = knots[seg], knots[seg + 1]
        frac = (i - left) / (right - left)
        rows = np.r_[i, i]
        cols = np.r_[seg, seg + 1]
        vals = np.r_[1.0 - frac, frac]
        return sp.csc_matrix((vals, (rows, cols)), shape=(n, len(knots)))

    def _problem(self, j: int) -> dict[str, Any]:
        """Joint ``j``'s QP for the current trial length: basis, ``G Phi``, and an OSQP instance set up
        once (its matrices do not change between trials)."""
        assert self.timing is not None
        key = (self.timing.steps_per_trial, self.timing.control_dt_s)
        if key not in self._solvers:
            if len(self._solvers) >= 8:
                self._solvers.pop(next(iter(self._solvers)))
            self._solvers[key] = [None, None]
        problems = self._solvers[key]
        if problems[j] is None:
            n, dt = key
            self._check_size(n)
            phi = self.basis(n)
            h = self.impulse_response(n, dt)[:, j]
            g = scipy.linalg.toeplitz(h, np.zeros(n))  # lifted G of the joint (n x n), only to form G Phi
            gphi = np.asarray((phi.T @ g.T).T)
            del g
            w = self.w_du + self.w_u
            hess = (gphi.T @ gphi) / w + (phi.T @ phi).toarray()  # cost scaled by 1 / w
            m = phi.shape[1]
            spacing = np.diff(np.asarray(self.basis_knots(n), dtype=np.float64))
            A = sp.vstack([sp.eye(m), sp.eye(m - 1, m, k=1) - sp.eye(m - 1, m)], format="csc")
            solver = _osqp().OSQP()
            solver.setup(sp.csc_matrix(np.triu(2.0 * hess)), np.zeros(m), A, -np.ones(A.shape[0]),
                         np.ones(A.shape[0]), eps_abs=self.eps, eps_rel=self.eps, polishing=False,
                         polish_refine_iter=5, max_iter=50000, verbose=False, warm_starting=True)
            problems[j] = {"phi": phi, "gphi": gphi, "h": h, "spacing": spacing, "solver": solver}
        return problems[j]

    def basis_knots(self, n: int) -> np.ndarray:
        """The knot samples of :meth:`basis` for ``n`` steps."""
        return np.unique(np.r_[np.arange(0, n, self.knot_steps), n - 1])

    def solve_qp(self, j: int, u: np.ndarray, e: np.ndarray, arm: int = 0) -> tuple[np.ndarray, Any]:
        """The constrained update ``u_{k+1} = Phi v`` of joint ``j`` (``(n,)`` N m) from ``u_k`` and the
        errors ``e_k`` of samples ``1..n`` (rad) by OSQP, warm-started from this arm's previous
        solution; ``(u_{k+1} before the exactness pass, OSQP's info)``.

        With ``e~ = e_k + G u_k`` (the error the model predicts without feed-forward) the cost is
        ``||e~ - G Phi v||^2 + w_du ||Phi v - u_k||^2 + w_u ||Phi v||^2``."""
        assert self.timing is not None
        n, dt = self.timing.steps_per_trial, self.timing.control_dt_s
        pr = self._problem(j)
        w = self.w_du + self.w_u
        e_free = e + np.convolve(pr["h"], u)[:n]
        q = (-2.0 / w) * (pr["gphi"].T @ e_free + self.w_du * (pr["phi"].T @ u))
        step = self.du_max[j] * dt
        m = pr["phi"].shape[1]
        hi = np.r_[np.full(m, self.u_max[j]), step * pr["spacing"]]
        solver = pr["solver"]
        solver.update(q=q, l=-hi, u=hi)
        warm = self._warm.get((n, dt, arm, j))
        if warm is not None:
            solver.warm_start(x=warm[0], y=warm[1])
        res = solver.solve(raise_error=False)
        iterations = int(res.info.iter)
        status = str(res.info.status)
        if status == "solved" and np.all(np.isfinite(res.x)):
            z = np.r_[res.x, np.diff(res.x)]
            if np.any(np.abs(z) >= hi - 1e-4 * np.abs(hi)):  # bounds active: polish to the exact active-set solution
                solver.update_settings(polishing=True)
                solver.warm_start(x=res.x, y=res.y)
                res = solver.solve(raise_error=False)
                solver.update_settings(polishing=False)
                iterations += int(res.info.iter)
                status = str(res.info.status)
        if status != "solved" or not np.all(np.isfinite(res.x)):
            raise FloatingPointError(f"OSQP did not solve the constrained ILC update of joint {j + 1}: {status}")
        res.info.iter = iterations
        self._warm[(n, dt, arm, j)] = (res.x.copy(), res.y.copy())
        return np.asarray(pr["phi"] @ res.x), res.info

    def _update(self, u, e, de):
        assert self.timing is not None
        models = self._models[(self.timing.steps_per_trial, self.timing.control_dt_s)]
        n, dt = u.shape[-2], self.timing.control_dt_s
        new = np.empty_like(u)
        stats = {"qp_solves": 0, "osqp_iterations": 0, "solve_s": 0.0, "active_box": 0, "active_rate": 0}
        t0 = time.perf_counter()
        for j in range(2):
            ej, uj = e[..., j].reshape(-1, n), u[..., j].reshape(-1, n)
            free = uj + riccati_step(*models[j], ej, self.w_u * uj)
            step = self.du_max[j] * dt
            out = np.empty_like(free)
            for arm in range(free.shape[0]):
                feasible = np.all(np.abs(free[arm]) <= self.u_max[j]) and np.all(np.abs(np.diff(free[arm])) <= step)
                if feasible and not self.qp_always:
                    out[arm] = free[arm]
                    continue
                out[arm], info = self.solve_qp(j, uj[arm], ej[arm], arm)
                stats["qp_solves"] += 1
                stats["osqp_iterations"] += int(info.iter)
            out = rate_box_project(out, float(self.u_max[j]), float(step))
            tol = 1e-9 * self.u_max[j]
            stats["active_box"] += int(np.sum(np.abs(out) >= self.u_max[j] - tol))
            stats["active_rate"] += int(np.sum(np.abs(np.diff(out, axis=-1)) >= step - tol))
            new[..., j] = out.reshape(u.shape[:-1])
        stats["solve_s"] = time.perf_counter() - t0
        self.last_solve = stats
        return new

    def config(self) -> dict[str, Any]:
        return {**super().config(), "u_max_nm": self.u_max.tolist(), "du_max_nm_per_s": self.du_max.tolist(),
                "knot_steps": self.knot_steps, "qp_always": self.qp_always, "eps": self.eps}
