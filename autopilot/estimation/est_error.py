"""Scoring the estimate against the simulator's truth (summaries, benchmarks; never the estimator's input).

RMS and max over the scored flight of: horizontal and vertical position error, velocity error
norm, roll/pitch error and yaw error (wrapped). ``pos_rms_m`` is the RMS of the 3-D position error
norm and ``att_rms_deg`` the RMS of the (roll, pitch, yaw) error norm: the summary's
``est_pos_rms_m`` / ``est_att_rms_deg``.

``iae_m_s`` (summary ``est_iae_m_s``) is the position error's own IAE, the integral of
(|e_x| + |e_y| + |e_z|) dt over the scored steps, in the units of the tracking IAE (H.4): the part
of the flight's IAE on the truth that flying on the estimate puts there by construction. With the
IAE of the flown state against the reference (``flown_iae_m_s``) it bounds the flight's IAE on each
axis by the triangle inequality: |flown - est| <= IAE <= flown + est (README "Navigation").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from autopilot.records import VehicleState
from marscoax_base.frames import wrap_pi

_KEYS = ("horiz_m", "vert_m", "vel_mps", "roll_pitch_deg", "yaw_deg", "pos_m", "att_deg")


@dataclass(slots=True)
class EstimationError:
    n: int = 0
    sumsq: dict[str, float] = field(default_factory=lambda: dict.fromkeys(_KEYS, 0.0))
    max: dict[str, float] = field(default_factory=lambda: dict.fromkeys(_KEYS, 0.0))
    iae_m_s: float = 0.0     # integral of (|e_x| + |e_y| + |e_z|) dt, m*s

    def add(self, est: VehicleState, truth: VehicleState, dt_s: float) -> None:
        dx, dy, dz = (e - t for e, t in zip(est.pos_enu_m, truth.pos_enu_m, strict=True))
        self.iae_m_s += (abs(dx) + abs(dy) + abs(dz)) * dt_s
        dv = math.sqrt(sum((e - t) ** 2 for e, t in zip(est.vel_enu_mps, truth.vel_enu_mps, strict=True)))
        dphi = math.degrees(est.euler_rad[0] - truth.euler_rad[0])
        dtheta = math.degrees(est.euler_rad[1] - truth.euler_rad[1])
        dpsi = math.degrees(wrap_pi(est.euler_rad[2] - truth.euler_rad[2]))
        vals = {"horiz_m": math.hypot(dx, dy), "vert_m": abs(dz), "vel_mps": dv,
                "roll_pitch_deg": max(abs(dphi), abs(dtheta)), "yaw_deg": abs(dpsi),
                "pos_m": math.sqrt(dx * dx + dy * dy + dz * dz),
                "att_deg": math.sqrt(dphi * dphi + dtheta * dtheta + dpsi * dpsi)}
        self.n += 1
        for k, v in vals.items():
            self.sumsq[k] += v * v if k != "roll_pitch_deg" else 0.5 * (dphi * dphi + dtheta * dtheta)
            if v > self.max[k]:
                self.max[k] = v

    def rms(self, key: str) -> float | None:
        return math.sqrt(self.sumsq[key] / self.n) if self.n else None

    def summary(self) -> dict[str, float | None]:
        out: dict[str, float | None] = {}
        for k in _KEYS:
            out[f"est_{k.rsplit('_', 1)[0]}_rms_{k.rsplit('_', 1)[1]}"] = self.rms(k)
            out[f"est_{k.rsplit('_', 1)[0]}_max_{k.rsplit('_', 1)[1]}"] = self.max[k] if self.n else None
        out["est_iae_m_s"] = self.iae_m_s if self.n else None
        return out
