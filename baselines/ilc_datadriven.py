"""Data-driven ILC (issue 22, item 1): the trial-to-trial map learnt from the learner's own executions,
then a Levenberg-Marquardt (regularised Gauss-Newton) norm-optimal update on it.

No model is given. Between two consecutive executions ``k-1, k`` of the same reference the change of
the feed-forward ``du = u_k - u_{k-1}`` (commanded, exactly known) and the change of the measured
tracking error ``dE = e_k - e_{k-1}`` (samples ``1..n``) are related by the closed loop's trial-to-trial
map, ``dE = G du`` to first order (the repeating part of the error cancels). The learner identifies
``G`` as a MIMO ARX model (2 inputs, 2 outputs, the joint coupling included) on the agent-step grid::

    dE(t) = sum_{k=1..na} A_k dE(t-k) + sum_{k=0..nb-1} B_k du(t-k)        (A_k, B_k 2 x 2)

(``dE(t)`` the error change of sample ``t + 1``, ``du(t)`` the input change held over step ``t``: the
one-sample delay of the plant is built in; default ``na = nb = 2``, the order of a joint's
observer-compensated loop), by least squares on the normal equations of the last ``pairs`` (8) pairs
of consecutive executions (zero initial conditions: each trial starts from the same rest state).
Measurement noise biases this equation-error fit (``sensor_noise``: the model's high-frequency gain
comes out far too large, so the first model-based steps under-correct at 5-20 Hz); instrumental
variables (no measurable change) and an output-error Gauss-Newton refinement (worse) were tried.
The lifted map is the block lower-triangular Toeplitz ``G`` of the model's impulse response
``h_0..h_{n-1}`` (``n x 2 x 2``), never formed: it is applied with FFTs.

Update (from execution 2 on): ``u_{k+1} = u_k + D``, ``D = argmin ||e_k + G D||^2 + w ||D||^2``, i.e.
``(G^T G + w I) D = -G^T e_k``, solved by conjugate gradients with ``G``, ``G^T`` as FFT
convolutions (length ``2^ceil(log2 2n)``). The regularisation is set from the data, as a
Levenberg-Marquardt trust region: ``w = mu * g_ref``, ``g_ref`` the measured gain
``||dE||^2 / ||du||^2`` of the best-excited pair (per joint, the larger; so ``mu`` is dimensionless and
no model error can inflate it) and ``mu`` (start ``mu0 = 0.01``) adapted by the ratio ``rho`` of the
measured error decrease to the decrease the model predicted
for the last update: ``rho > 3/4`` -> ``mu / 4`` (not below ``mu_min``), ``rho < 1/4`` -> ``mu * 4``
(not above ``mu_max``). One setting for every scenario and task.

The first update (after execution 1, before any pair exists) is model-free: a P-type step with a
one-sample lead, ``u_2(i) = u_1(i) + first_gain e_1(i + 1)`` (``first_gain`` N m per rad, 100 by
default: a third of the default position loop's stiffness, a single step, so it cannot build up into
an instability whatever the arm), which is also the identification experiment: execution 2 is an
ordinary trial, counted on the ledger like every other; no other experiment is run. Every later
execution is an update trial whose pair with its predecessor adds to the data (the last ``pairs``
pairs are kept).

Under a reference that changes every trial (``reference_shift``) no pair is ever formed (the error
change would hold the reference's change): the learner makes its probe once and then keeps the
(phase-resampled) memory until two consecutive trials share a reference; a model learnt before
carries over to the new reference (the update is computed on the last trial's error and resampled
with the memory, as for ``ilc_norm_opt``).

A trial whose error is larger than its base point's is rejected as in Levenberg-Marquardt: the next
update starts again from the base point (the better memory and its error), with the larger ``mu``;
the rejected trial still adds its pair to the data. An identified model that is unstable (a pole
modulus >= 1) is not used; the last stable one is (before any, the model-free step again).

Cost per trial (n = 2000 steps, one core, measured ~10 ms per arm, tests/test_ilc_datadriven.py
prints it): the regressors and normal equations of the stored pairs ``O(K n p^2)`` (``K <= pairs``,
``p = 2 na + 2 nb = 8``), the impulse
response ``O(n p)`` (compiled), and ~10-20 preconditioned CG iterations of 10 FFTs of length 4096;
``O(K n)`` memory. A lifted dense solve of the same problem (``4000 x 4000`` Cholesky) would take
~1 s.

Reads only the measured errors (``obs[0:2]``) of its own trials and the reset info's timing: no
nominal model, no gains, no plant parameters, no env (``needs_env = False``), so it runs unchanged
under the hardware protocol and on a plant whose parameters differ from Table 1.

A trial that diverges keeps the memory (and the learner's state) and repeats it; with a vector env
(``(B, n, 2)`` memory) each arm has its own model and ``mu``, computed row by row so a batch equals
single arms bit for bit. A changed reference (``reference_shift``: another trial length) keeps the
model (it does not depend on the length) and drops the pending pair.

Measured (hardware protocol, default circle, executions counted; mean over seeds 0-9, B = 10 batch;
mm at executions 1, 2, 3, 4, 5, 6, 20; ``ilc_norm_opt``, given the nominal model, in brackets):

* ``nominal``: 16.66, 13.28, 0.214, 0.0101, 0.0017, 0.00034, 7.7e-6 (16.66, 1.45, 0.196, 0.074,
  0.042, 0.027, 0.0018): 1 mm at execution 3, 0.05 mm at 4 (norm-optimal: 3 and 5).
* ``payload+coulomb``: 16.64, 13.28, 0.326, 0.0200, 0.0038, 0.0017, 8.1e-5 (16.64, 1.44, 0.196,
  0.073, 0.042, 0.027, 0.0029); worst seed 0.40 mm at 3, 0.0055 mm at 5.
* one seed, other scenarios, at executions 3, 5, 20: ``param_shift`` 0.48, 0.12, 0.047 (0.23, 0.12,
  0.045); ``nonrepeating`` 0.38, 0.12, 0.10 (0.23, 0.12, 0.14); ``sensor_noise`` 2.1, 0.27, 0.042
  (0.21, 0.06, 0.042: the noise bias above); ``reference_shift`` 20.8, 18.7, 14.7 (8.3, 7.2, 1.7:
  no pair is ever formed; fb_dob alone 25.9, 21.2, 18.2). Tasks ``rose``, ``figure8``,
  ``pick_place``, ``joint_multisine``: 0.11, 0.056, 0.093, 0.070 mm at execution 3, below 2e-3 mm
  at 5.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from numba import njit

from .agent import register
from .ilc import _TrialILC

__all__ = ["DataDrivenILC"]


def _number(name: str, value: Any, low: float, high: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not (math.isfinite(value) and low < value < high):
        raise ValueError(f"{name} must be a number in ({low:g}, {high:g}), got {value!r}")
    return float(value)


def _order(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= value <= 16:
        raise ValueError(f"{name} must be an integer in [{low}, 16], got {value!r}")
    return int(value)


def regressors(de: np.ndarray, du: np.ndarray, na: int, nb: int) -> np.ndarray:
    """ARX regressor matrix ``(n, 2 na + 2 nb)`` of one pair: columns ``dE_0(t-1..t-na)``,
    ``dE_1(t-1..t-na)``, ``du_0(t..t-nb+1)``, ``du_1(t..t-nb+1)``, zero before the trial's start."""
    n = de.shape[0]
    cols = []
    for sig, lags in ((de, range(1, na + 1)), (du, range(nb))):
        for j in range(2):
            for k in lags:
                c = np.zeros(n)
                c[k:] = sig[:n - k, j]
                cols.append(c)
    return np.stack(cols, axis=1)


@njit(cache=True, nogil=True, error_model="numpy")
def _simulate(theta, na, nb, u):  # pragma: no cover - compiled
    """The ARX model ``theta`` driven by ``u (n, 2)`` from rest: ``y (n, 2)`` (no noise)."""
    n = u.shape[0]
    y = np.zeros((n, 2))
    for t in range(n):
        for i in range(2):
            acc = 0.0
            for k in range(1, na + 1):
                if t - k >= 0:
                    acc += theta[k - 1, i] * y[t - k, 0] + theta[na + k - 1, i] * y[t - k, 1]
            for k in range(nb):
                if t - k >= 0:
                    acc += theta[2 * na + k, i] * u[t - k, 0] + theta[2 * na + nb + k, i] * u[t - k, 1]
            y[t, i] = acc
    return y


def spectral_radius(theta: np.ndarray, na: int) -> float:
    """Largest pole modulus of the ARX model's autoregressive part (companion matrix, ``2 na`` states)."""
    comp = np.zeros((2 * na, 2 * na))
    for k in range(na):
        comp[0:2, 2 * k:2 * k + 2] = np.stack([theta[k], theta[na + k]], axis=1)  # A_k[i, j]
    comp[2:, :-2] = np.eye(2 * na - 2)
    return float(np.max(np.abs(np.linalg.eigvals(comp))))


class _Lifted:
    """The lifted block-Toeplitz map of an impulse response ``h (m, 2, 2)`` on ``n`` rows, by FFT."""

    def __init__(self, h: np.ndarray, n: int) -> None:
        self.n = n
        self.nfft = 1 << max(1, math.ceil(math.log2(2 * n)))
        self.hf = np.fft.rfft(h[:n], self.nfft, axis=0)  # (f, 2, 2)

    def apply(self, x: np.ndarray) -> np.ndarray:
        xf = np.fft.rfft(x, self.nfft, axis=0)  # (f, 2)
        return np.fft.irfft(np.einsum("fij,fj->fi", self.hf, xf), self.nfft, axis=0)[:self.n]

    def adjoint(self, y: np.ndarray) -> np.ndarray:
        yf = np.fft.rfft(y, self.nfft, axis=0)
        return np.fft.irfft(np.einsum("fij,fi->fj", np.conj(self.hf), yf), self.nfft, axis=0)[:self.n]

    def solve(self, e: np.ndarray, w: float, tol: float = 1e-10, max_iter: int = 200) -> tuple[np.ndarray, int]:
        """``D`` with ``(G^T G + w I) D = -G^T e`` by conjugate gradients preconditioned with the
        circulant ``(H^H H + w I)^{-1}`` on the FFT grid; ``(D (n, 2), iterations)``."""
        hh = np.einsum("fki,fkj->fij", np.conj(self.hf), self.hf) + w * np.eye(2)
        pinv = np.linalg.inv(hh)  # (f, 2, 2), Hermitian positive definite

        def precondition(r: np.ndarray) -> np.ndarray:
            rf = np.fft.rfft(r, self.nfft, axis=0)
            return np.fft.irfft(np.einsum("fij,fj->fi", pinv, rf), self.nfft, axis=0)[:self.n]

        b = -self.adjoint(e)
        x = np.zeros_like(b)
        r = b.copy()
        z = precondition(r)
        p = z.copy()
        rz = float(np.sum(r * z))
        stop = tol * tol * float(np.sum(b * b))
        it = 0
        while it < max_iter and float(np.sum(r * r)) > stop:
            ap = self.adjoint(self.apply(p)) + w * p
            alpha = rz / float(np.sum(p * ap))
            x += alpha * p
            r -= alpha * ap
            z = precondition(r)
            rz_new = float(np.sum(r * z))
            p = z + (rz_new / rz) * p
            rz = rz_new
            it += 1
        return x, it


@register
class DataDrivenILC(_TrialILC):
    """Data-driven norm-optimal ILC: ARX model of the trial-to-trial map from its own executions (module
    docstring), Levenberg-Marquardt update on it.

    Args:
        na, nb: ARX orders (output lags ``1..na``, input lags ``0..nb-1``), per output with both joints.
        first_gain: gain of the model-free first update, ``u_2 = u_1 + first_gain e_1(i + 1)`` (N m / rad).
        mu0: initial Levenberg-Marquardt weight, relative to the model's peak squared gain.
        mu_min, mu_max: bounds of the adapted weight.
        pairs: how many of the latest (du, dE) pairs the identification uses.
        ridge: relative ridge of the identification (on the column-scaled normal equations).

    Attributes:
        mu: per arm the current relative weight (``w = mu * g_max``), ``(...,)``.
        theta: per arm the ARX parameters ``(..., p, 2)`` (``p = 2 na + 2 nb``), zeros before a model.
        last_update: the quantities of the last update of the last arm (iterations, ``w``, ``rho``,
            predicted RMS error, wall time).
    """

    key = "ilc_datadriven"
    label = "data-driven ILC (ARX trial-to-trial map from its own executions; LM norm-optimal update)"

    def __init__(self, na: int = 2, nb: int = 2, first_gain: float = 100.0, mu0: float = 1e-2,
                 mu_min: float = 1e-4, mu_max: float = 1e2, pairs: int = 8,
                 ridge: float = 1e-9) -> None:
        super().__init__()
        self.na, self.nb = _order("na", na, 1), _order("nb", nb, 1)
        self.first_gain = _number("first_gain", first_gain, 0.0)
        self.mu_min = _number("mu_min", mu_min, 0.0)
        self.mu_max = _number("mu_max", mu_max, self.mu_min)
        self.mu0 = _number("mu0", mu0, 0.0)
        if not self.mu_min <= self.mu0 <= self.mu_max:
            raise ValueError(f"mu0 must lie in [mu_min, mu_max] = [{mu_min}, {mu_max}], got {mu0!r}")
        self.n_pairs = _order("pairs", pairs, 1)
        self.ridge = _number("ridge", ridge, 0.0, 1.0)
        self._p = 2 * self.na + 2 * self.nb
        self.du_pairs: np.ndarray | None = None  # (..., K, n, 2) input changes of the stored pairs (N m)
        self.de_pairs: np.ndarray | None = None  # (..., K, n, 2) error changes (rad)
        self.stored: np.ndarray | None = None  # (...,) pairs stored (<= K); slot of the next = pairs_seen % K
        self.pairs_seen: np.ndarray | None = None  # (...,) pairs formed so far
        self.theta: np.ndarray | None = None  # (..., p, 2)
        self.gain_ref: np.ndarray | None = None  # (..., 2) ||dE||^2 / ||du||^2 of the best-excited pair
        self.du_ref: np.ndarray | None = None  # (..., 2) ||du||^2 of that pair
        self.mu: np.ndarray | None = None  # (...,)
        self.predicted: np.ndarray | None = None  # (...,) ||e_k + G D||^2 predicted for the next trial, -1 none
        self.e_prev: np.ndarray | None = None  # (..., n, 2) errors of the last trial
        self.u_prev: np.ndarray | None = None  # (..., n, 2) the feed-forward of the last trial
        self.last_update: dict[str, Any] = {}
        self._diverged: Any = False
        self._new_reference = False

    # -- model ----------------------------------------------------------------------------------
    def _solve(self, lhs: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        d = np.sqrt(np.abs(np.diag(lhs)))
        d = np.where(d > 0, d, 1.0)
        scaled = lhs / np.outer(d, d) + self.ridge * np.eye(self._p)
        return np.linalg.solve(scaled, rhs / d[:, None]) / d[:, None]

    def identify(self, du: np.ndarray, de: np.ndarray) -> tuple[np.ndarray, float]:
        """ARX parameters ``(p, 2)`` (column ``i``: output ``i``) by least squares from pairs
        ``du, de (P, n, 2)``, and their spectral radius."""
        phis = [regressors(de[q], du[q], self.na, self.nb) for q in range(du.shape[0])]
        theta = self._solve(sum(f.T @ f for f in phis), sum(f.T @ de[q] for q, f in enumerate(phis)))
        return theta, spectral_radius(theta, self.na)

    def impulse_response(self, theta: np.ndarray, n: int) -> np.ndarray:
        """``h (n, 2, 2)`` of the ARX model ``theta``: ``h[t, i, j]`` the change of error ``i`` at sample
        ``t + 1`` after a unit change of input ``j`` over step 0."""
        h = np.empty((int(n), 2, 2))
        for j in range(2):
            pulse = np.zeros((int(n), 2))
            pulse[0, j] = 1.0
            h[:, :, j] = _simulate(np.ascontiguousarray(theta, dtype=np.float64), self.na, self.nb, pulse)
        return h

    # -- trial protocol -------------------------------------------------------------------------
    def _check_timing(self, timing, mismatch: str) -> None:
        super()._check_timing(timing, mismatch)  # resamples the memory for a new reference, or refuses
        self._new_reference = True

    def _prepare_trial(self) -> None:
        assert self.memory is not None
        batch, n = self.memory.shape[:-2], self.memory.shape[-2]
        if self.mu is None or self.mu.shape != batch:
            self.stored = np.zeros(batch, dtype=np.int64)
            self.pairs_seen = np.zeros(batch, dtype=np.int64)
            self.theta = np.zeros((*batch, self._p, 2))
            self.gain_ref, self.du_ref = np.zeros((*batch, 2)), np.zeros((*batch, 2))
            self.mu = np.full(batch, self.mu0)
            self.predicted = np.full(batch, -1.0)
            self.e_prev = self.u_prev = self.du_pairs = self.de_pairs = None
        if self._new_reference or (self.e_prev is not None and self.e_prev.shape != self.memory.shape):
            # another reference: the error change between the trials is not the input's; the model stays
            self.e_prev = self.u_prev = None
            self.predicted = np.full(batch, -1.0)
        self._new_reference = False
        if self.du_pairs is None or self.du_pairs.shape[-2] != n:
            self.du_pairs = np.zeros((*batch, self.n_pairs, n, 2))
            self.de_pairs = np.zeros((*batch, self.n_pairs, n, 2))
            assert self.stored is not None
            self.stored[...] = 0

    def end_trial(self, obs: np.ndarray, info: dict[str, Any]) -> None:
        metrics = info.get("trial_metrics") or {}
        self._diverged = metrics.get("diverged", info.get("diverged", False))
        super().end_trial(obs, info)

    def _update(self, u, e, de):
        assert self.du_pairs is not None and self.de_pairs is not None and self.theta is not None
        assert self.mu is not None and self.predicted is not None and self.stored is not None
        assert self.pairs_seen is not None and self.gain_ref is not None and self.du_ref is not None
        batch, n = u.shape[:-2], u.shape[-2]
        rows = int(np.prod(batch, dtype=np.int64))
        diverged = np.broadcast_to(np.asarray(self._diverged, dtype=bool), batch).reshape(rows)
        uf, ef = u.reshape(rows, n, 2), e.reshape(rows, n, 2)
        have_prev = self.e_prev is not None
        e_prev = self.e_prev.reshape(rows, n, 2) if have_prev else np.zeros((rows, n, 2))
        u_prev = self.u_prev.reshape(rows, n, 2) if have_prev else np.zeros((rows, n, 2))
        k = self.n_pairs
        state = (self.du_pairs.reshape(rows, k, n, 2), self.de_pairs.reshape(rows, k, n, 2),
                 self.stored.reshape(rows), self.pairs_seen.reshape(rows), self.theta.reshape(rows, self._p, 2),
                 self.gain_ref.reshape(rows, 2), self.du_ref.reshape(rows, 2), self.mu.reshape(rows),
                 self.predicted.reshape(rows))
        new = uf.copy()
        for r in range(rows):
            if diverged[r]:
                continue  # the base class keeps this arm's memory; its state stays as it was
            new[r], accepted = self._update_arm(r, uf[r], ef[r], (e_prev[r], u_prev[r]) if have_prev else None, *state)
            if accepted:  # a rejected trial leaves the base point (the better trial) as it was
                e_prev[r], u_prev[r] = ef[r], uf[r]
        self.e_prev, self.u_prev = e_prev.reshape(u.shape).copy(), u_prev.reshape(u.shape).copy()
        return new.reshape(u.shape)

    def _update_arm(self, r, u, e, prev, du_pairs, de_pairs, stored, seen, theta, gain_ref, du_ref, mu,
                    pred) -> tuple[np.ndarray, bool]:
        t0 = time.perf_counter()
        err = float(np.sum(e * e))
        rho, accepted = math.nan, True
        if prev is not None:
            e_prev, u_prev = prev
            du, dE = u - u_prev, e - e_prev
            if np.any(du != 0.0):
                slot = int(seen[r] % self.n_pairs)
                du_pairs[r, slot], de_pairs[r, slot] = du, dE
                seen[r] += 1
                stored[r] = min(stored[r] + 1, self.n_pairs)
                uu = np.sum(du * du, axis=0)
                better = uu > du_ref[r]  # the measured gain of the best-excited pair sets the scale of w
                gain_ref[r] = np.where(better, np.sum(dE * dE, axis=0) / np.where(better, uu, 1.0), gain_ref[r])
                du_ref[r] = np.maximum(du_ref[r], uu)
            if pred[r] >= 0.0:  # the ratio test of the last model-based update
                before = float(np.sum(e_prev * e_prev))
                expected = before - pred[r]
                rho = (before - err) / expected if expected > 0 else 0.0
                if rho > 0.75:
                    mu[r] = max(mu[r] / 4.0, self.mu_min)
                elif rho < 0.25:
                    mu[r] = min(mu[r] * 4.0, self.mu_max)
            if err > float(np.sum(e_prev * e_prev)):  # worse than the base point: step from there again
                u, e, accepted = u_prev, e_prev, False
        radius = math.nan
        if stored[r] > 0:
            cand, radius = self.identify(du_pairs[r, :stored[r]], de_pairs[r, :stored[r]])
            if radius < 1.0 and np.all(np.isfinite(cand)):
                theta[r] = cand  # an unstable fit is not used: the last stable model stays
        if not np.any(theta[r] != 0.0):  # no (stable) model yet
            pred[r] = -1.0
            out = u.copy()
            if prev is None and np.any(u != 0.0):
                # a new reference and the probe already made: a P-type step on yet another reference
                # would only accumulate; keep the memory until two trials share a reference
                self.last_update = {"model": False, "radius": radius, "accepted": accepted, "kept": True,
                                    "wall_s": time.perf_counter() - t0}
                return out, accepted
            # the model-free step (the first update, or again after an unstable fit)
            out[:-1] += self.first_gain * e[1:]  # u(i) += g e(sample i + 1); e row i is sample i + 1
            out[-1] += self.first_gain * e[-1]
            self.last_update = {"model": False, "radius": radius, "accepted": accepted,
                                "wall_s": time.perf_counter() - t0}
            return out, accepted
        lifted = _Lifted(self.impulse_response(theta[r], u.shape[0]), u.shape[0])
        w = float(mu[r]) * float(np.max(gain_ref[r]))
        step, iters = lifted.solve(e, w)
        res = e + lifted.apply(step)
        pred[r] = float(np.sum(res * res))
        self.last_update = {"model": True, "pairs": int(stored[r]), "radius": radius, "cg_iterations": iters, "w": w,
                            "mu": float(mu[r]), "rho": rho, "accepted": accepted,
                            "predicted_rms": math.sqrt(pred[r] / e.size), "wall_s": time.perf_counter() - t0}
        return u + step, accepted

    # -- state ----------------------------------------------------------------------------------
    _STATE = ("du_pairs", "de_pairs", "stored", "pairs_seen", "theta", "gain_ref", "du_ref", "mu", "predicted")

    def config(self) -> dict[str, Any]:
        return {"na": self.na, "nb": self.nb, "first_gain": self.first_gain, "mu0": self.mu0,
                "mu_min": self.mu_min, "mu_max": self.mu_max, "pairs": self.n_pairs,
                "ridge": self.ridge}

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        for k in (*self._STATE, "e_prev", "u_prev"):
            v = getattr(self, k)
            if v is not None:
                state[k] = v.copy()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        present = [k for k in self._STATE if state.get(k) is not None]
        for k in (*self._STATE, "e_prev", "u_prev"):
            setattr(self, k, None)
        if not present:
            return
        if len(present) != len(self._STATE) or self.memory is None:
            raise ValueError(f"a data-driven ILC state needs all of {self._STATE} and a memory")
        batch, (n, p, kk) = self.memory.shape[:-2], (self.memory.shape[-2], self._p, self.n_pairs)
        shapes = {"du_pairs": (*batch, kk, n, 2), "de_pairs": (*batch, kk, n, 2), "stored": batch,
                  "pairs_seen": batch, "theta": (*batch, p, 2), "gain_ref": (*batch, 2), "du_ref": (*batch, 2), "mu": batch, "predicted": batch}
        for k in self._STATE:
            if np.shape(state[k]) != shapes[k]:
                raise ValueError(f"{k} has shape {np.shape(state[k])}, expected {shapes[k]}")
            if not np.all(np.isfinite(np.asarray(state[k], dtype=np.float64))):
                raise ValueError(f"{k} has non-finite values")
        if (state.get("e_prev") is None) != (state.get("u_prev") is None) or any(
                state.get(k) is not None and np.shape(state[k]) != self.memory.shape for k in ("e_prev", "u_prev")):
            raise ValueError("e_prev and u_prev must both be present, of the memory's shape, or both absent")
        mu = np.asarray(state["mu"], dtype=np.float64)
        stored = np.asarray(state["stored"])
        if not np.all((mu >= self.mu_min) & (mu <= self.mu_max)) or not np.all((stored >= 0) & (stored <= kk)):
            raise ValueError(f"mu must lie in [mu_min, mu_max] and stored in [0, {kk}]")
        for k in self._STATE:
            dtype = np.int64 if k in ("stored", "pairs_seen") else np.float64
            setattr(self, k, np.array(state[k], dtype=dtype))
        for k in ("e_prev", "u_prev"):
            if state.get(k) is not None:
                setattr(self, k, np.array(state[k], dtype=np.float64))
