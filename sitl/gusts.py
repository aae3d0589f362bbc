"""Gust disturbance fields d(t) of (A1), ENU, m/s^2.

Each model is a deterministic function of time: RK4 evaluates it at its stage times,
and two runs with one seed are bit-identical.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, slots=True)
class NoGust:
    """d = 0."""

    def accel_enu_mps2(self, t_s: float) -> tuple[float, float, float]:
        return (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class SinusoidalGust:
    """H.3: d = (2 sin 0.6t, 2 sin 0.5t, 2 sin 0.4t) m/s^2 (amplitudes and frequencies as fields)."""

    amp_enu_mps2: tuple[float, float, float] = (2.0, 2.0, 2.0)
    freq_enu_radps: tuple[float, float, float] = (0.6, 0.5, 0.4)

    def accel_enu_mps2(self, t_s: float) -> tuple[float, float, float]:
        return sinusoidal_accel(self.amp_enu_mps2, self.freq_enu_radps, t_s)


def sinusoidal_accel(a: tuple[float, float, float], w: tuple[float, float, float], t_s: float
                     ) -> tuple[float, float, float]:
    """``SinusoidalGust`` at ``t_s`` as a pure function (the campaign's compiled flight calls it too)."""
    return (a[0] * math.sin(w[0] * t_s), a[1] * math.sin(w[1] * t_s), a[2] * math.sin(w[2] * t_s))


@dataclass(slots=True)
class StochasticMarsGust:
    """Seeded Dryden-like turbulence acceleration for the Martian boundary layer.

    Model: each axis is a zero-mean Gaussian-like process with the Dryden
    longitudinal spectrum Phi(w) = sigma^2 (2 L / (pi V)) / (1 + (L w / V)^2)
    (MIL-F-8785C form), realised as a sum of ``n_modes`` sinusoids at log-spaced
    frequencies in [w_min, w_max] with amplitudes sqrt(2 Phi(w_k) dw_k), rescaled so the
    variance is exactly sigma^2, and phases drawn once from
    ``numpy.random.default_rng(seed)``. To keep the per-step cost O(1) the sum is
    tabulated on a fixed grid (``grid_dt_s``, chunk by chunk, the chunk boundaries
    fixed by t, so values never depend on evaluation order) and linearly interpolated:
    the interpolant *is* the disturbance, continuous and piecewise linear.

    Assumed figures, and why (they are assumptions, not measurements we fitted):
    - V = 5 m/s mean wind / airspeed: Mars 2020 MEDA and InSight TWINS report typical
      daytime near-surface winds of a few m/s (up to ~10 m/s in gusts).
    - L = 20 m turbulence length scale: the low-altitude Dryden rule L ~ h / 0.177^1.2
      gives ~20 m at h ~ 3 m; Mars daytime convective boundary layers are deep, so
      this is a conservative (short-scale, fast) choice near the ground.
    - sigma: the acceleration the gust exerts per axis. For a rotorcraft in thin air
      the gust force ~ drag-per-mass x gust speed; we do not derive it and instead
      default to sigma = (1.0, 1.0, 0.5) m/s^2, the same order as the paper's 2 m/s^2
      sinusoidal amplitudes (H.3) with a weaker vertical component.
    """

    seed: int = 0
    sigma_enu_mps2: tuple[float, float, float] = (1.0, 1.0, 0.5)
    length_scale_m: float = 20.0
    airspeed_mps: float = 5.0
    n_modes: int = 48
    w_min_radps: float = 0.01
    w_max_radps: float = 20.0
    grid_dt_s: float = 0.01
    chunk_len: int = 4096
    _freq: np.ndarray = field(init=False, repr=False)
    _amp: np.ndarray = field(init=False, repr=False)
    _phase: np.ndarray = field(init=False, repr=False)
    _chunks: dict[int, tuple[list[float], list[float], list[float]]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.seed)
        w = np.geomspace(self.w_min_radps, self.w_max_radps, self.n_modes)
        edges = np.sqrt(w[1:] * w[:-1])
        dw = np.diff(np.concatenate(([w[0] ** 2 / edges[0]], edges, [w[-1] ** 2 / edges[-1]])))
        lv = self.length_scale_m / self.airspeed_mps
        shape = (2.0 * lv / math.pi) / (1.0 + (lv * w) ** 2)
        amp_unit = np.sqrt(2.0 * shape * dw)
        amp_unit /= math.sqrt(0.5 * float(np.sum(amp_unit ** 2)))  # unit variance
        self._freq = w
        self._amp = np.outer(np.asarray(self.sigma_enu_mps2, dtype=float), amp_unit)
        self._phase = rng.uniform(0.0, 2.0 * math.pi, size=(3, self.n_modes))
        self._chunks = {}

    def _chunk_values(self, index: int, n_points: int | None = None) -> list[np.ndarray]:
        """The three axes' values on chunk ``index``'s grid points (chunk_len + 1 of them).

        ``n_points``: only the first ``n_points`` values are computed (the rest are NaN), each the
        same bits as in the whole chunk: the sines are elementwise, and the matrix-vector product
        keeps the whole chunk's shape (the other rows zero), so every row goes through the same
        BLAS kernel path as when the chunk is computed whole (tests/unit/test_gusts.py).
        """
        k = np.arange(index * self.chunk_len, (index + 1) * self.chunk_len + 1, dtype=float)
        t = k * self.grid_dt_s
        arg = np.outer(t, self._freq)  # (n_t, n_modes)
        if n_points is None or n_points >= len(t):
            return [np.sin(arg + self._phase[a]) @ self._amp[a] for a in range(3)]
        n = max(n_points, 0)
        s = np.zeros_like(arg)
        out = []
        for a in range(3):
            s[:n] = np.sin(arg[:n] + self._phase[a])
            v = s @ self._amp[a]
            v[n:] = math.nan  # never read: a read would make the flight non-finite, not wrong
            out.append(v)
        return out

    def _chunk(self, index: int) -> tuple[list[float], list[float], list[float]]:
        got = self._chunks.get(index)
        if got is None:
            vals = self._chunk_values(index)
            got = (vals[0].tolist(), vals[1].tolist(), vals[2].tolist())
            if len(self._chunks) > 64:  # bound memory on very long runs
                self._chunks.clear()
            self._chunks[index] = got
        return got

    def accel_enu_mps2(self, t_s: float) -> tuple[float, float, float]:
        ci, j, frac = grid_point(t_s, self.grid_dt_s, self.chunk_len)
        cx, cy, cz = self._chunk(ci)
        return lerp3(cx, cy, cz, j, frac)

    def table(self, duration_s: float) -> np.ndarray:
        """The chunks covering [0, duration_s] (and the grid point after it) as one array
        (chunk, axis, point): what ``grid_point`` indexes (the campaign's compiled flight). The
        last chunk's points past the one after ``duration_s`` are NaN, not computed (a 50 s flight
        needs 61 % of its two chunks' sines); the others are ``_chunk``'s values to the bit."""
        last, j, _ = grid_point(duration_s + self.grid_dt_s, self.grid_dt_s, self.chunk_len)
        return np.asarray([self._chunk_values(i, None if i < last else j + 2) for i in range(last + 1)], dtype=float)


def grid_point(t_s: float, grid_dt_s: float, chunk_len: int) -> tuple[int, int, float]:
    """(chunk, index in it, fraction to the next grid point) of ``t_s`` on the gust's grid."""
    pos = t_s / grid_dt_s
    k = math.floor(pos)
    frac = pos - k
    ci, j = divmod(k, chunk_len)
    return int(ci), int(j), frac


def lerp3(cx: Sequence[float], cy: Sequence[float], cz: Sequence[float], j: int, frac: float
          ) -> tuple[float, float, float]:
    """The three axes' linear interpolation between grid points j and j + 1."""
    return (cx[j] + frac * (cx[j + 1] - cx[j]),
            cy[j] + frac * (cy[j + 1] - cy[j]),
            cz[j] + frac * (cz[j + 1] - cz[j]))
