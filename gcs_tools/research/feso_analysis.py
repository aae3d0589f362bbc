"""Convergence analysis of the paper's FESO gains (design §3.6, Tables H2/H3, H.2).

The estimation-error dynamics of (D1)/(E3), written for an (n+1)-state observer with
e = (x_1 - xh_1, ..., x_{n+1} - xh_{n+1}) and h = d'(t), are

    e' = A e - C [e_1]^alpha + B h,   A = shift - l_lin e_1^T,  C = l_frac.

Three questions, each answered by a function that returns numbers (docs/convergence.md
quotes :func:`convergence_report`):

1. *Linear part.* Is s^(n+1) + l_1 s^n + ... + l_(n+1) Hurwitz (roots, Routh table)?
   Compared with the H1 bandwidth rule, which places all roots at -omega.
2. *Near e_1 = 0.* The fractional term has infinite slope at 0: for a small error it acts
   like a linear gain k = |e_1|^(alpha-1) -> infinity on the vector l_frac. The loop
   polynomial s^(n+1) + sum_i (l_i1 + k l_i2) s^(n+1-i) has n roots that tend to the
   roots of the *limiting polynomial* l_12 s^n + ... + l_(n+1)2 (a root locus argument),
   so that polynomial must be Hurwitz for the error to settle at 0. When it is not, there
   is a critical gain k* beyond which the loop is unstable; the harmonic balance of the
   Lur'e loop  e_1 = -G(s) [e_1]^alpha,  G = (l_12 s^n + ...)/(s^(n+1) + l_11 s^n + ...),
   with the describing function N(a) = c_alpha a^(alpha-1) of [.]^alpha, predicts a limit
   cycle: frequency w* where Im G(jw*) = 0, amplitude a* from N(a*) = -1/Re G(jw*).
3. *Simulation.* The shipped discrete observer (autopilot.control.feso.ExtendedStateObserver,
   explicit Euler) on an exact chain with a known disturbance and with none: the residual
   error amplitude, its dominant frequency, the settling time, at several steps dt_s
   (the discrete chattering) and with fine substeps (the continuous-time limit).

Pure module: numpy + autopilot.control.feso only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from autopilot.control.controller import ControllerConfig
from autopilot.control.feso import (
    TABLE_H2_ALPHA,
    TABLE_H2_L_FRAC,
    TABLE_H2_L_LIN,
    TABLE_H3_ALPHA,
    TABLE_H3_L_FRAC,
    TABLE_H3_L_LIN,
    ExtendedStateObserver,
    h1_position_gains,
    h2_comparison_gains,
)


def routh_first_column(coeffs: Sequence[float]) -> list[float]:
    """First column of the Routh array of a polynomial (coefficients highest first).

    A zero pivot is replaced by a tiny epsilon (the usual textbook device); the number of
    sign changes of the column is the number of right-half-plane roots.
    """
    c = [float(v) for v in coeffs]
    n = len(c)
    rows = [c[0::2], c[1::2]]
    width = len(rows[0])
    rows = [r + [0.0] * (width - len(r)) for r in rows]
    for _ in range(n - 2):
        a, b = rows[-2], rows[-1]
        pivot = b[0] if b[0] != 0.0 else 1e-12
        new = [(pivot * a[j + 1] - a[0] * b[j + 1]) / pivot for j in range(width - 1)] + [0.0]
        rows[-1] = [pivot] + b[1:]
        rows.append(new)
    return [r[0] for r in rows[:n]]


def rhp_root_count(coeffs: Sequence[float]) -> int:
    """Number of sign changes in the Routh first column (= roots with Re > 0)."""
    col = routh_first_column(coeffs)
    return sum(1 for a, b in zip(col, col[1:], strict=False) if (a > 0) != (b > 0))


def is_hurwitz(coeffs: Sequence[float]) -> bool:
    """All roots in the open left half plane (checked on the roots, not only Routh)."""
    return bool(max(np.roots(coeffs).real) < 0.0)


def describing_function_coefficient(alpha: float) -> float:
    """c_alpha in N(a) = c_alpha a^(alpha-1), the describing function of [e]^alpha for
    e = a sin(wt): c = (2/sqrt(pi)) Gamma(1 + alpha/2) / Gamma(3/2 + alpha/2) (c_1 = 1)."""
    return 2.0 / math.sqrt(math.pi) * math.gamma(1.0 + alpha / 2.0) / math.gamma(1.5 + alpha / 2.0)


def loop_polynomial(l_lin: Sequence[float], l_frac: Sequence[float], k: float) -> list[float]:
    """s^(n+1) + sum (l_i1 + k l_i2) s^(n+1-i): the error polynomial with [e]^alpha ~ k e."""
    return [1.0] + [float(a) + k * float(b) for a, b in zip(l_lin, l_frac, strict=True)]


def critical_gain(l_lin: Sequence[float], l_frac: Sequence[float],
                  k_max: float = 1e8) -> float | None:
    """Smallest equivalent gain k >= 0 at which the loop polynomial stops being Hurwitz
    (None if it stays Hurwitz up to ``k_max``). Log scan, then bisection."""
    ks = np.concatenate(([0.0], np.logspace(-4, math.log10(k_max), 400)))
    prev = 0.0
    for k in ks:
        if not is_hurwitz(loop_polynomial(l_lin, l_frac, float(k))):
            lo, hi = prev, float(k)
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                if is_hurwitz(loop_polynomial(l_lin, l_frac, mid)):
                    lo = mid
                else:
                    hi = mid
            return hi
        prev = float(k)
    return None


def unstable_gain_band(l_lin: Sequence[float], l_frac: Sequence[float],
                       k_max: float = 1e8) -> tuple[float, float] | None:
    """(k_lo, k_hi): the range of equivalent gains where the loop polynomial is not
    Hurwitz (k_hi = k_max when it never restabilises, i.e. the limit polynomial is not
    Hurwitz). A Hurwitz limit polynomial is necessary, not sufficient: an unstable band
    at intermediate k still sustains an oscillation (the error decays into it)."""
    k_lo = critical_gain(l_lin, l_frac, k_max)
    if k_lo is None:
        return None
    ks = np.logspace(math.log10(k_lo * 1.001), math.log10(k_max), 400)
    stable_after = [float(k) for k in ks if is_hurwitz(loop_polynomial(l_lin, l_frac, float(k)))]
    if not stable_after:
        return (k_lo, k_max)
    lo, hi = k_lo, stable_after[0]
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        if is_hurwitz(loop_polynomial(l_lin, l_frac, mid)):
            hi = mid
        else:
            lo = mid
    return (k_lo, hi)


@dataclass(frozen=True, slots=True)
class LimitCycle:
    """Harmonic-balance prediction of a self-sustained error oscillation."""

    omega_radps: float
    equivalent_gain: float
    e1_amplitude: float
    e_last_amplitude: float


def harmonic_balance(l_lin: Sequence[float], l_frac: Sequence[float],
                     alpha: float) -> list[LimitCycle]:
    """Solutions of 1 + N(a) G(jw) = 0 (see the module docstring), lowest frequency first.

    The last-state amplitude uses e_(n+1)' = -(l_(n+1)1 + N l_(n+1)2) e_1 at jw.
    """
    num = [float(v) for v in l_frac]
    den = [1.0] + [float(v) for v in l_lin]
    w = np.logspace(-3, 4, 200_001)
    g = np.polyval(num, 1j * w) / np.polyval(den, 1j * w)
    c_alpha = describing_function_coefficient(alpha)
    out: list[LimitCycle] = []
    for i in np.where(np.diff(np.sign(g.imag)) != 0)[0]:
        lo, hi = float(w[i]), float(w[i + 1])
        for _ in range(60):  # bisection on Im G
            mid = 0.5 * (lo + hi)
            gm = np.polyval(num, 1j * mid) / np.polyval(den, 1j * mid)
            g_lo = np.polyval(num, 1j * lo) / np.polyval(den, 1j * lo)
            if np.sign(gm.imag) == np.sign(g_lo.imag):
                lo = mid
            else:
                hi = mid
        gw = complex(np.polyval(num, 1j * lo) / np.polyval(den, 1j * lo))
        if gw.real >= 0.0:
            continue
        n_eq = -1.0 / gw.real
        a1 = (n_eq / c_alpha) ** (1.0 / (alpha - 1.0))
        g_last = float(l_lin[-1]) + n_eq * float(l_frac[-1])
        out.append(LimitCycle(lo, n_eq, a1, g_last * a1 / lo))
    return out


def simulate_error(l_lin: Sequence[float], l_frac: Sequence[float], alpha: float, *,
                   dt_s: float, t_end_s: float = 40.0, substeps: int = 1,
                   dist_amp: float = 0.0, dist_omega_radps: float = 0.6,
                   y0_error: float = 0.01, kind: str = "feso") -> dict[str, float]:
    """Run the shipped observer on an exact chain x^(n) = d(t), d = dist_amp sin(w t).

    The chain is analytic (x_1 = dist_amp/w^n sin(w t), its derivatives exact), so the
    only errors are the observer's. Starts with every estimate exact except x_1 offset by
    ``y0_error``. Steady state = the last 25 % of the run. Returns steady-state maxima of
    |e_1| and |e_last|, the RMS of e_last, the dominant frequency of e_1 (FFT, after
    removing the response forced at w), and the time after which |e_last| stays within
    1.5x its steady-state maximum.
    """
    n1 = len(l_lin)
    n = n1 - 1
    w = dist_omega_radps

    def truth(t: float) -> list[float]:
        # i-th derivative of dist_amp/w^n sin(w t): amp w^(i-n) sin(w t + i pi/2).
        return [dist_amp * w ** (i - n) * math.sin(w * t + i * math.pi / 2.0) for i in range(n1)]

    obs = ExtendedStateObserver(l_lin, l_frac, alpha, kind=kind, substeps=substeps)
    x0 = truth(0.0)
    obs.reset(x0[0] - y0_error, x0[1:])
    steps = int(round(t_end_s / dt_s))
    t = np.arange(1, steps + 1) * dt_s
    e1 = np.empty(steps)
    el = np.empty(steps)
    for k in range(steps):
        xh = obs.update(truth(float(t[k]) - dt_s)[0], 0.0, dt_s)
        xt = truth(float(t[k]))
        e1[k] = xt[0] - xh[0]
        el[k] = xt[n] - xh[n]
    ss = t > 0.75 * t_end_s
    e1_ss = e1[ss] - e1[ss].mean()
    spec = np.abs(np.fft.rfft(e1_ss * np.hanning(e1_ss.size)))
    freq = np.fft.rfftfreq(e1_ss.size, dt_s) * 2.0 * math.pi
    if dist_amp != 0.0:  # ignore the bins of the forced response at w
        spec[freq < 3.0 * w] = 0.0
    el_max = float(np.abs(el[ss]).max())
    above = np.where(np.abs(el) > 1.5 * el_max)[0]
    return {
        "dt_s": dt_s,
        "substeps": float(substeps),
        "e1_ss_max": float(np.abs(e1[ss]).max()),
        "e_last_ss_max": el_max,
        "e_last_ss_rms": float(np.sqrt(np.mean(el[ss] ** 2))),
        "e1_dominant_omega_radps": float(freq[int(spec.argmax())]),
        "settle_s": float(t[above[-1]]) if above.size else 0.0,
    }


def analyse(name: str, l_lin: Sequence[float], l_frac: Sequence[float], alpha: float, *,
            omega_radps: float = 5.0, dts_s: Sequence[float] = (0.004, 0.001),
            dist_amp: float = 0.72, dist_omega_radps: float = 0.6,
            sim_t_end_s: float = 40.0) -> dict[str, object]:
    """Everything of the module docstring for one observer, as a plain dict."""
    n1 = len(l_lin)
    lin = [1.0, *map(float, l_lin)]
    lim = [float(v) for v in l_frac]
    rule = [float(math.comb(n1, i)) * omega_radps ** i for i in range(n1 + 1)]
    k_star = critical_gain(l_lin, l_frac)
    cycles = harmonic_balance(l_lin, l_frac, alpha) if k_star is not None else []
    sims: list[dict[str, float]] = []
    for dt in dts_s:
        sims.append({"disturbance": 0.0, **simulate_error(l_lin, l_frac, alpha, dt_s=dt,
                                                          t_end_s=sim_t_end_s)})
        sims.append({"disturbance": dist_amp, **simulate_error(
            l_lin, l_frac, alpha, dt_s=dt, t_end_s=sim_t_end_s, dist_amp=dist_amp,
            dist_omega_radps=dist_omega_radps)})
    # continuous-time limit: 1 ms with 20 Euler substeps (50 us), no disturbance
    sims.append({"disturbance": 0.0, **simulate_error(l_lin, l_frac, alpha, dt_s=0.001,
                                                      substeps=20, t_end_s=sim_t_end_s)})
    leso = simulate_error(l_lin, l_frac, alpha, dt_s=dts_s[0], t_end_s=sim_t_end_s,
                          dist_amp=dist_amp, dist_omega_radps=dist_omega_radps, kind="leso")
    return {
        "name": name,
        "l_lin": [float(v) for v in l_lin],
        "l_frac": lim,
        "alpha": alpha,
        "linear_roots": [complex(r) for r in np.roots(lin)],
        "linear_hurwitz": is_hurwitz(lin),
        "linear_routh_first_column": routh_first_column(lin),
        "binomial_rule_coeffs": rule[1:],  # (s + omega)^(n+1)
        "binomial_rule_omega_radps": omega_radps,
        "limit_polynomial_roots": [complex(r) for r in np.roots(lim)],
        "limit_polynomial_hurwitz": is_hurwitz(lim),
        "limit_polynomial_rhp_roots": rhp_root_count(lim),
        "limit_routh_first_column": routh_first_column(lim),
        "critical_gain": k_star,
        "unstable_gain_band": unstable_gain_band(l_lin, l_frac) if k_star is not None else None,
        # e_1 below which the equivalent gain |e_1|^(alpha-1) exceeds k*
        "critical_e1": None if k_star is None else k_star ** (1.0 / (alpha - 1.0)),
        "limit_cycles": [_lc_dict(c) for c in cycles],
        "simulations": sims,
        "leso_same_linear_gains": leso,
    }


def _lc_dict(c: LimitCycle) -> dict[str, float]:
    return {"omega_radps": c.omega_radps, "equivalent_gain": c.equivalent_gain,
            "e1_amplitude": c.e1_amplitude, "e_last_amplitude": c.e_last_amplitude}


def convergence_report(sim_t_end_s: float = 40.0) -> dict[str, dict[str, object]]:
    """The observers the paper prints: Table H2 (as printed, and with the H1 rule's
    l_41 = 3125), Table H3 (altitude, E2), the H.2 comparison FESO (a = 60), plus the
    controller's current 'tuned' preset and one converging choice (l_i2 = 0.06 l_i1).

    The disturbance of the simulations is the 4th (position) / 2nd (altitude, H.2)
    derivative seen by the chain: amplitude 0.72 m/s^4 at 0.6 rad/s for position (the
    H.3 gust 2 sin 0.6t differentiated twice), 2 m/s^2 at 0.4 rad/s for altitude (the
    z gust), and 0.5 at 1.2 rad/s (the larger term of H.2's d(t)) for the H.2 observer.
    """
    l_h2, f_h2, a_h2 = h2_comparison_gains(60.0)
    tuned = ControllerConfig.preset("tuned")
    return {
        "position_table_h2": analyse("Table H2 position FESO (l41 = 2500 as printed)",
                                     TABLE_H2_L_LIN, TABLE_H2_L_FRAC, TABLE_H2_ALPHA,
                                     sim_t_end_s=sim_t_end_s),
        "position_h1_rule": analyse("Table H2 with l41 = 3125 (H1 rule, (s+5)^5)",
                                    h1_position_gains(5.0), TABLE_H2_L_FRAC, TABLE_H2_ALPHA,
                                    sim_t_end_s=sim_t_end_s),
        "position_tuned": analyse("controller preset 'tuned', position observer",
                                  tuned.pos_l_lin, tuned.pos_l_frac, tuned.pos_alpha,
                                  sim_t_end_s=sim_t_end_s),
        "position_proportional": analyse("H1 rule + l_i2 = 0.06 l_i1 (a converging choice)",
                                         h1_position_gains(5.0),
                                         [0.06 * v for v in h1_position_gains(5.0)],
                                         TABLE_H2_ALPHA, sim_t_end_s=sim_t_end_s),
        "altitude_table_h3": analyse("Table H3 altitude FESO (E2)", TABLE_H3_L_LIN,
                                     TABLE_H3_L_FRAC, TABLE_H3_ALPHA, dist_amp=2.0,
                                     dist_omega_radps=0.4,
                                     sim_t_end_s=sim_t_end_s),
        "altitude_tuned": analyse("controller preset 'tuned', altitude observer",
                                  tuned.alt_l_lin, tuned.alt_l_frac, tuned.alt_alpha,
                                  dist_amp=2.0, dist_omega_radps=0.4, sim_t_end_s=sim_t_end_s),
        "h2_comparison": analyse("H.2 FESO (a = 60)", l_h2, f_h2, a_h2, omega_radps=60.0,
                                 dts_s=(0.001,), dist_amp=0.5, dist_omega_radps=1.2,
                                 sim_t_end_s=sim_t_end_s),
    }


def _fmt(v: object) -> str:
    if isinstance(v, complex):
        return f"{v.real:.4g}{v.imag:+.4g}j"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_fmt(x)}" for k, x in v.items()) + "}"
    return str(v)


def main() -> int:
    """Print the report (``python -m gcs_tools.research.feso_analysis``); docs/convergence.md quotes it."""
    for key, res in convergence_report().items():
        print(f"## {key}")
        for k, v in res.items():
            if k == "simulations":
                for s in v:  # type: ignore[attr-defined]
                    print(f"  sim: {_fmt(s)}")
            else:
                print(f"  {k}: {_fmt(v)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
