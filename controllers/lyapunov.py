"""The Lyapunov function of Appendix 1 along a recorded run: V = 1/2 s^T M s, the identity (A1.7), the bound (A1.8).

Item 5 of :mod:`controllers.stability` (:func:`lyapunov_check`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.switching_line import StabilityError


# ---------------------------------------------------------------------------
# 5. Lyapunov function along a recorded run
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class LyapunovArm:
    """``V = 1/2 s^T M s`` of one arm along a run, and the terms of (A1.7)/(A1.8).

    The run is a sampled loop: the torque ``T_k`` computed at ``t_k`` is held
    over ``[t_k, t_k + h)``, and the recorded plant outputs at ``t_k`` (the
    contact force ``F``) belong to the torque ``T_{k-1}`` held before. So the
    recorded signals give the *left* derivative at ``t_k`` exactly:
    ``dV/dt(t_k^-) = (A1.7) + s_k^T (T_{k-1} - T_k)``, the continuous-time
    law's value plus a sample-and-hold term.

    Attributes
    ----------
    t : numpy.ndarray
        Sample times (s).
    V : numpy.ndarray
        ``1/2 sum_i m_i s_i^2`` (kg m^2 rad^2/s^2).
    dV_numeric : numpy.ndarray
        ``dV/dt`` by backward differences ``(V_k - V_{k-1}) / h`` (the first
        sample takes the second's value).
    dV_model : numpy.ndarray
        The identity (A1.7) from recorded signals:
        ``-sum (k_i - m_i sigma_i + c_i) s_i^2 - sum s_i dH_i + sum s_i u_F,i``
        (the value under a continuously applied law).
    hold : numpy.ndarray
        ``s_k^T (T_{k-1} - T_k)`` (0 at the first sample, or without torques).
    dV_left : numpy.ndarray
        ``dV_model + hold``: the exact left derivative for the lightweight
        plant whose ``M, C`` are the controller's.
    bound_realized : numpy.ndarray
        (A1.8) with the realized ``u_F``:
        ``-lambda_min ||s||^2 + sum |s_i| |dH_i| + sum s_i u_F,i`` (>= ``dV_model``).
    bound_paper : numpy.ndarray
        (A1.8) as written, for the ideal ``u_F = -k_F sgn s``:
        ``-lambda_min ||s||^2 + sum |s_i| (|dH_i| - k_F,i)``.
    covers_21 : numpy.ndarray
        ``(T, n)`` booleans: condition (21), ``k_F,i >= |dH_i|``.
    """

    t: np.ndarray
    V: np.ndarray
    dV_numeric: np.ndarray
    dV_model: np.ndarray
    hold: np.ndarray
    dV_left: np.ndarray
    bound_realized: np.ndarray
    bound_paper: np.ndarray
    covers_21: np.ndarray

    def summary(self) -> dict[str, float]:
        """Fractions and levels reported for the run (plain floats).

        ``identity_rel_rms`` compares the backward differences with
        ``dV_left`` (RMS of the difference over RMS of the differences);
        ``hold_rel_rms`` is the RMS of the hold term over that of (A1.7).
        """

        def rms(x: np.ndarray) -> float:
            return float(np.sqrt(np.mean(x**2)))

        tail = self.t >= self.t[0] + 0.5 * (self.t[-1] - self.t[0])
        return {
            "samples": int(self.t.size),
            "V_start": float(self.V[0]),
            "V_max": float(np.max(self.V)),
            "V_end": float(self.V[-1]),
            "V_mean_second_half": float(np.mean(self.V[tail])),
            "fraction_dV_nonpositive": float(np.mean(self.dV_numeric[1:] <= 0)),
            "fraction_A17_nonpositive": float(np.mean(self.dV_model <= 0)),
            "fraction_paper_bound_negative": float(np.mean(self.bound_paper < 0)),
            "fraction_dV_within_paper_bound": float(np.mean(self.dV_numeric[1:] <= self.bound_paper[1:])),
            "fraction_dV_within_realized_bound": float(np.mean(self.dV_numeric[1:] <= self.bound_realized[1:])),
            "fraction_condition_21": float(np.mean(self.covers_21)),
            "identity_rel_rms": rms(self.dV_numeric[1:] - self.dV_left[1:]) / max(rms(self.dV_numeric[1:]), 1e-300),
            "hold_rel_rms": rms(self.hold) / max(rms(self.dV_model), 1e-300),
        }


def lyapunov_check(
    t: object, s: object, k: object, u_f: object, delta_h: object, m: object, c: object, sigma: object,
    k_f: object, torque: object = None,
) -> LyapunovArm:
    """Evaluate ``V = 1/2 s^T M s`` and the terms of (A1.7) and (A1.8) for one arm.

    Parameters
    ----------
    t : array_like
        ``(T,)`` strictly increasing sample times (s), ``T >= 3``.
    s : array_like
        ``(T, n)`` recorded ``s_i = de_i + sigma_i e_i`` (rad/s).
    k : array_like
        ``(T, n)`` the gains ``k_i`` the controller applied (N m s/rad).
    u_f : array_like
        ``(T, n)`` the robust term ``u_F,i`` applied (N m); 0 for the conventional law.
    delta_h : array_like
        ``(T, n)`` ``dH_i = (D(q) (F - F^M))_i`` from the recorded force ``F`` and the
        controller's ``F^M`` (N m).
    m, c, sigma, k_f : array_like
        ``(n,)`` controller model, slope and robust amplitude ``k_F,i`` (0 if none).
    torque : array_like, optional
        ``(T, n)`` the recorded torques ``T_k`` (N m), for the hold term.

    Returns
    -------
    LyapunovArm
    """
    t_a = np.asarray(t, dtype=float).ravel()
    if t_a.size < 3 or not np.all(np.isfinite(t_a)) or np.any(np.diff(t_a) <= 0):
        raise StabilityError("t: expected at least 3 strictly increasing finite times")
    arrays = {}
    named = [("s", s), ("k", k), ("u_f", u_f), ("delta_h", delta_h)]
    if torque is not None:
        named.append(("torque", torque))
    for name, value in named:
        arr = np.asarray(value, dtype=float)
        if arr.ndim != 2 or arr.shape[0] != t_a.size:
            raise StabilityError(f"{name}: expected shape ({t_a.size}, n), got {arr.shape}")
        arrays[name] = arr
    n = arrays["s"].shape[1]
    if any(a.shape != (t_a.size, n) for a in arrays.values()):
        raise StabilityError(f"{', '.join(arrays)}: expected the same shape ({t_a.size}, {n})")
    m_a, c_a, sg, kf = (np.broadcast_to(np.asarray(v, dtype=float), (n,)) for v in (m, c, sigma, k_f))
    s_a, k_a, uf, dh = arrays["s"], arrays["k"], arrays["u_f"], arrays["delta_h"]
    v = 0.5 * np.sum(m_a * s_a**2, axis=1)
    dv_num = np.empty_like(v)
    dv_num[1:] = np.diff(v) / np.diff(t_a)
    dv_num[0] = dv_num[1]
    eig = k_a - m_a * sg + c_a  # diagonal K - M sigma + C at each sample
    dv_model = -np.sum(eig * s_a**2, axis=1) - np.sum(s_a * dh, axis=1) + np.sum(s_a * uf, axis=1)
    hold = np.zeros_like(v)
    if "torque" in arrays:
        tq = arrays["torque"]
        hold[1:] = np.sum(s_a[1:] * (tq[:-1] - tq[1:]), axis=1)
    lam = np.min(eig, axis=1)
    norm2 = np.sum(s_a**2, axis=1)
    bound_real = -lam * norm2 + np.sum(np.abs(s_a) * np.abs(dh), axis=1) + np.sum(s_a * uf, axis=1)
    bound_paper = -lam * norm2 + np.sum(np.abs(s_a) * (np.abs(dh) - kf), axis=1)
    return LyapunovArm(t=t_a, V=v, dV_numeric=dv_num, dV_model=dv_model, hold=hold, dV_left=dv_model + hold,
                       bound_realized=bound_real, bound_paper=bound_paper, covers_21=kf >= np.abs(dh))
