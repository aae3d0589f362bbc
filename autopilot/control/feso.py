"""Extended state observers: the paper's FESO (2.6, E2, H2) and its baselines.

One class serves every observer of the stack. For a chain of ``n`` integrators
driven by a known input ``u`` and an unknown lumped disturbance ``d`` (G1),

    x_1' = x_2, ..., x_{n-1}' = x_n, x_n' = u + d,     x_{n+1} := d,

the (n+1)-state observer is (2.6 for n = 4, E2 / H2 for n = 2)

    xh_i'     = xh_{i+1} + g_i(e)           i = 1..n   (u added on line n)
    xh_{n+1}' = g_{n+1}(e),                  e = y - xh_1 (the measured x_1 minus its estimate)

with the correction g_i chosen by ``kind``:

* ``'feso'``: g_i(e) = l_lin[i] e + l_frac[i] [e]^alpha, [e]^a = |e|^a sign(e) (the paper).
* ``'leso'``: g_i(e) = l_lin[i] e (classic linear ESO; Gao's bandwidth form).
* ``'neso'``: g_i(e) = l_lin[i] delta^(1-alpha_i) fal(e, alpha_i, delta), Han's fal
  with alpha_i = alpha^(i-1) (1, alpha, alpha^2, ...), normalised so that g_i is exactly
  the linear ESO inside |e| < delta and grows only like |e|^alpha_i outside (less
  peaking after large errors). This is a member of the nonlinear-ESO class whose
  convergence Guo & Zhao (2011, paper ref. 4) analyse (g_i linear near 0, sector
  bounded); we did not have their eq. (2.16) at hand, so this is our documented choice,
  not a transcription. Un-normalised fal multiplies the gain by delta^(alpha_i-1)
  inside the linear zone, which made the explicit-Euler observer diverge in H.2.

Discretisation: explicit forward Euler at ``dt_s`` (optionally ``substeps`` Euler
substeps with the measurement and input held). Forward Euler is what an embedded
autopilot runs; it is accurate when omega * dt << 1 (omega = 5 rad/s at 250 Hz gives
0.02; the H.2 observer with a = 60 at 1 kHz gives 0.06). Near e = 0 the fractional
term's infinite slope makes the discrete observer chatter in a small limit cycle of
amplitude ~ (l_frac * dt)^2 in e; substeps shrink it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

KINDS = ("feso", "leso", "neso")
KIND_CODES = {k: i for i, k in enumerate(KINDS)}  # 0 feso, 1 leso, 2 neso (the pure step functions)
FESO, LESO, NESO = 0, 1, 2

# Table H2 (position FESO, 5 states per axis). l_41 is printed as 2500; the H1
# bandwidth rule with omega_1 = 5 gives 5 * 5^4 = 3125 (see design §3.6).
TABLE_H2_L_LIN: tuple[float, ...] = (25.0, 250.0, 1250.0, 2500.0, 3125.0)
TABLE_H2_L_FRAC: tuple[float, ...] = (1.5, 2.5, 3.5, 4.5, 5.5)
TABLE_H2_ALPHA = 0.5
# Table H3 (altitude FESO E2): (l_z1, l_z3, l_z5), (l_z2, l_z4, l_z6), alpha_z.
TABLE_H3_L_LIN: tuple[float, ...] = (25.0, 250.0, 1250.0)
TABLE_H3_L_FRAC: tuple[float, ...] = (1.5, 2.5, 3.5)
TABLE_H3_ALPHA = 0.5


def sig(e: float, alpha: float) -> float:
    """[e]^alpha = |e|^alpha sign(e) (0 at e = 0)."""
    if e > 0.0:
        return e ** alpha
    if e < 0.0:
        return -((-e) ** alpha)
    return 0.0


def fal(e: float, alpha: float, delta: float) -> float:
    """Han's fal(e, alpha, delta): [e]^alpha outside |e| < delta, linear e/delta^(1-alpha) inside."""
    if -delta < e < delta:
        return e / delta ** (1.0 - alpha)
    return sig(e, alpha)


def binomial_bandwidth_gains(n_states: int, omega_radps: float) -> tuple[float, ...]:
    """Gains placing all observer poles at -omega: l_i = C(n_states, i) omega^i (Gao's rule)."""
    return tuple(float(math.comb(n_states, i)) * omega_radps ** i for i in range(1, n_states + 1))


def h1_position_gains(omega_radps: float) -> tuple[float, ...]:
    """(H1): l_11..l_51 = 5w, 10w^2, 10w^3, 5w^4, w^5 (= all poles at -w)."""
    return binomial_bandwidth_gains(5, omega_radps)


def h1_altitude_gains(omega_radps: float) -> tuple[float, ...]:
    """H.1's z-channel rule as printed: l_z1 = 5w, l_z3 = 10w^2, l_z5 = 10w^3 (Table H3 for w = 5).

    Not the 3-state binomial rule (3w, 3w^2, w^3); s^3 + 5w s^2 + 10w^2 s + 10w^3 is
    still Hurwitz (Routh: 50 w^3 > 10 w^3).
    """
    return (5.0 * omega_radps, 10.0 * omega_radps ** 2, 10.0 * omega_radps ** 3)


def h2_comparison_gains(a: float = 60.0) -> tuple[tuple[float, ...], tuple[float, ...], float]:
    """H.2's FESO: l_1, l_3, l_5 = 3a, 3a^2, a^3; l_2, l_4, l_6 = 1, 3, 5; alpha_0 = 0.5."""
    return (3.0 * a, 3.0 * a * a, a ** 3), (1.0, 3.0, 5.0), 0.5


def characteristic_polynomial(l_lin: Sequence[float]) -> tuple[float, ...]:
    """Coefficients (highest first) of det(sI - A) for the error matrix A of (D1)/(E3):
    s^(n+1) + l_1 s^n + ... + l_(n+1)."""
    return (1.0, *(float(v) for v in l_lin))


def characteristic_roots(l_lin: Sequence[float]) -> list[complex]:
    """Roots of the observer error polynomial (linear part, or the fractional limit when
    given l_frac)."""
    return [complex(r) for r in np.roots(characteristic_polynomial(l_lin))]


def is_hurwitz(l_lin: Sequence[float]) -> bool:
    """True when every root of s^(n+1) + l_1 s^n + ... has a negative real part."""
    return all(r.real < 0.0 for r in characteristic_roots(l_lin))


class ExtendedStateObserver:
    """(n+1)-state extended state observer, explicit Euler (see module docstring).

    Parameters
    ----------
    l_lin : gains of the linear correction, one per state (n+1 values).
    l_frac : gains of the fractional correction [e]^alpha (``'feso'``); ignored otherwise.
    alpha : exponent in (0, 1); for ``'neso'`` the fal exponents are alpha^(i-1).
    kind : ``'feso'`` | ``'leso'`` | ``'neso'``.
    delta : linear zone half-width of fal (``'neso'`` only), same unit as y.
    substeps : Euler substeps per ``update`` (measurement and input held).
    """

    __slots__ = ("_l_lin", "_l_frac", "_alpha", "_kind", "_delta", "_substeps", "_x", "_n1",
                 "_fal_alpha", "_fal_scale", "frozen_disturbance")

    def __init__(self, l_lin: Sequence[float], l_frac: Sequence[float] | None = None,
                 alpha: float = 0.5, kind: str = "feso", delta: float = 0.01,
                 substeps: int = 1) -> None:
        self._x: list[float] = [0.0] * len(l_lin)
        self.frozen_disturbance = False
        self.set_gains(l_lin, l_frac, alpha, kind, delta, substeps)

    def set_gains(self, l_lin: Sequence[float], l_frac: Sequence[float] | None = None,
                  alpha: float = 0.5, kind: str = "feso", delta: float = 0.01,
                  substeps: int = 1) -> None:
        """Change gains without touching the estimates (same number of states)."""
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, not {kind!r}")
        if len(l_lin) < 2:
            raise ValueError("an extended state observer needs at least 2 states")
        if len(l_lin) != len(self._x):
            raise ValueError("set_gains cannot change the observer order")
        l_frac_t = tuple(float(v) for v in (l_frac if l_frac is not None else (0.0,) * len(l_lin)))
        if len(l_frac_t) != len(l_lin):
            raise ValueError("l_frac must have as many entries as l_lin")
        if not 0.0 < alpha <= 1.0:
            raise ValueError("alpha must be in (0, 1]")
        self._l_lin = tuple(float(v) for v in l_lin)
        self._l_frac = l_frac_t if kind == "feso" else (0.0,) * len(l_lin)
        self._alpha = float(alpha)
        self._kind = kind
        self._delta = float(delta)
        self._substeps = max(1, int(substeps))
        self._n1 = len(l_lin)
        self._fal_alpha = tuple(alpha ** i for i in range(self._n1))
        # fal normalisation (see module docstring): slope 1 at e = 0 for every line.
        self._fal_scale = tuple(self._l_lin[i] * self._delta ** (1.0 - self._fal_alpha[i])
                                for i in range(self._n1))

    @property
    def order(self) -> int:
        """Number of observer states (n + 1)."""
        return self._n1

    @property
    def kind(self) -> str:
        return self._kind

    @property
    def xhat(self) -> tuple[float, ...]:
        """Current estimates (x_1, ..., x_n, d)."""
        return tuple(self._x)

    def reset(self, y0: float, rest: Sequence[float] | None = None) -> None:
        """Start at the measurement y0; the other states at ``rest`` (default 0)."""
        self._x = [float(y0)] + [0.0] * (self._n1 - 1)
        if rest is not None:
            for i, v in enumerate(rest[: self._n1 - 1]):
                self._x[i + 1] = float(v)

    def set_state(self, index: int, value: float) -> None:
        """Overwrite one estimate (used by the controller's anti-windup)."""
        self._x[index] = float(value)

    def update(self, y_meas: float, u_known: float, dt_s: float) -> tuple[float, ...]:
        """Advance by ``dt_s`` with measurement ``y_meas`` and known input ``u_known``.

        While ``frozen_disturbance`` is set the last (disturbance) state is held: the
        controller's anti-windup when its command saturates. Returns ``xhat``.
        """
        x = self._x
        n1 = self._n1
        if n1 == 5 or n1 == 3:
            # the controller's observers: the pure step functions it also runs compiled (docs/campaigns.md)
            step = eso5_step if n1 == 5 else eso3_step
            xs = step(x, y_meas, u_known, dt_s, self._substeps, KIND_CODES[self._kind], self._l_lin, self._l_frac,
                      self._alpha, self._fal_alpha, self._fal_scale, self._delta, self.frozen_disturbance)
            self._x = list(xs)
            return xs
        h = dt_s / self._substeps
        kind = self._kind
        frozen = self.frozen_disturbance
        last = n1 - 1
        l_lin = self._l_lin
        for _ in range(self._substeps):
            e = y_meas - x[0]
            if kind == "feso":
                sg = sig(e, self._alpha)
                l_frac = self._l_frac
                corr = [l_lin[i] * e + l_frac[i] * sg for i in range(n1)]
            elif kind == "leso":
                corr = [l_lin[i] * e for i in range(n1)]
            else:
                d = self._delta
                fa = self._fal_alpha
                fs = self._fal_scale
                corr = [fs[i] * fal(e, fa[i], d) for i in range(n1)]
            new = [x[i] + h * (x[i + 1] + corr[i]) for i in range(last)]
            new[last - 1] += h * u_known
            new.append(x[last] if frozen else x[last] + h * corr[last])
            x = new
        self._x = x
        return tuple(x)


def eso5_step(x: Sequence[float], y_meas: float, u_known: float, dt_s: float, substeps: int, kind: int,
              ll: Sequence[float], lf: Sequence[float], alpha: float, fa: Sequence[float], fs: Sequence[float],
              delta: float, frozen: bool) -> tuple[float, float, float, float, float]:
    """One ``update`` of the 5-state observer as a pure function (the controller's horizontal FESO).

    ``kind`` is FESO/LESO/NESO; ``lf`` must be zero unless FESO, ``fa``/``fs`` are the fal exponents
    and scales (NESO). Floats in, a tuple out, so it also compiles unchanged (docs/campaigns.md).
    The operation order is that of the generic loop (NESO) and of the unrolled form (FESO/LESO).
    """
    x0, x1, x2, x3, x4 = x[0], x[1], x[2], x[3], x[4]
    h = dt_s / substeps
    for _ in range(substeps):
        e = y_meas - x0
        if kind == NESO:
            c0 = fs[0] * fal(e, fa[0], delta)
            c1 = fs[1] * fal(e, fa[1], delta)
            c2 = fs[2] * fal(e, fa[2], delta)
            c3 = fs[3] * fal(e, fa[3], delta)
            c4 = fs[4] * fal(e, fa[4], delta)
            n3 = x3 + h * (x4 + c3)
            n3 += h * u_known
            x0, x1, x2, x3, x4 = (x0 + h * (x1 + c0), x1 + h * (x2 + c1), x2 + h * (x3 + c2), n3,
                                  x4 if frozen else x4 + h * c4)
        else:
            sg = sig(e, alpha) if kind == FESO else 0.0
            x0, x1, x2, x3, x4 = (x0 + h * (x1 + ll[0] * e + lf[0] * sg),
                                  x1 + h * (x2 + ll[1] * e + lf[1] * sg),
                                  x2 + h * (x3 + ll[2] * e + lf[2] * sg),
                                  x3 + h * (x4 + ll[3] * e + lf[3] * sg + u_known),
                                  x4 if frozen else x4 + h * (ll[4] * e + lf[4] * sg))
    return (x0, x1, x2, x3, x4)


def eso3_step(x: Sequence[float], y_meas: float, u_known: float, dt_s: float, substeps: int, kind: int,
              ll: Sequence[float], lf: Sequence[float], alpha: float, fa: Sequence[float], fs: Sequence[float],
              delta: float, frozen: bool) -> tuple[float, float, float]:
    """``eso5_step`` for the 3-state observer (the controller's altitude FESO, E2)."""
    x0, x1, x2 = x[0], x[1], x[2]
    h = dt_s / substeps
    for _ in range(substeps):
        e = y_meas - x0
        if kind == NESO:
            c0 = fs[0] * fal(e, fa[0], delta)
            c1 = fs[1] * fal(e, fa[1], delta)
            c2 = fs[2] * fal(e, fa[2], delta)
            n1 = x1 + h * (x2 + c1)
            n1 += h * u_known
            x0, x1, x2 = x0 + h * (x1 + c0), n1, x2 if frozen else x2 + h * c2
        else:
            sg = sig(e, alpha) if kind == FESO else 0.0
            x0, x1, x2 = (x0 + h * (x1 + ll[0] * e + lf[0] * sg),
                          x1 + h * (x2 + ll[1] * e + lf[1] * sg + u_known),
                          x2 if frozen else x2 + h * (ll[2] * e + lf[2] * sg))
    return (x0, x1, x2)
