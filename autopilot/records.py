"""Records exchanged between the pure modules of the autopilot.

Frames and units follow ../design §1: world ENU (x east, y north, z up) in metres,
Euler angles (phi, theta, psi) as in the paper's model (A1), Euler-angle *rates*
(not body rates). NED/FRD appear only in the MAVLink adapters.
"""

from __future__ import annotations

from dataclasses import dataclass, field

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Full state in the paper's frame, as the controller sees it.

    ``euler_rad`` = (phi, theta, psi) of (A1); ``euler_rate_radps`` = their time
    derivatives (phi_dot, theta_dot, psi_dot), not body rates.
    """

    t_s: float
    pos_enu_m: Vec3
    vel_enu_mps: Vec3
    euler_rad: Vec3
    euler_rate_radps: Vec3


@dataclass(frozen=True, slots=True)
class Reference:
    """One sample of the flat-output reference and its derivatives.

    ``x_m``/``y_m`` hold (value, 1st, 2nd, 3rd, 4th derivative) in m, m/s, ... m/s^4;
    ``z_m`` and ``psi_rad`` hold (value, 1st, 2nd derivative).
    """

    t_s: float
    x_m: tuple[float, float, float, float, float]
    y_m: tuple[float, float, float, float, float]
    z_m: tuple[float, float, float]
    psi_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @staticmethod
    def hold(t_s: float, pos_enu_m: Vec3, psi_rad: float = 0.0) -> Reference:
        """A stationary reference at ``pos_enu_m`` with heading ``psi_rad``."""
        x, y, z = pos_enu_m
        return Reference(t_s, (x, 0.0, 0.0, 0.0, 0.0), (y, 0.0, 0.0, 0.0, 0.0),
                         (z, 0.0, 0.0), (psi_rad, 0.0, 0.0))


@dataclass(slots=True)
class TrackingError:
    """Accumulates IAE = integral of (|e_x| + |e_y| + |e_z|) dt (H.4), rectangle rule
    at the control samples, plus per-axis parts."""

    iae_x_m_s: float = 0.0
    iae_y_m_s: float = 0.0
    iae_z_m_s: float = 0.0
    samples: int = field(default=0)

    def add(self, ref: Reference, pos_enu_m: Vec3, dt_s: float) -> None:
        self.iae_x_m_s += abs(ref.x_m[0] - pos_enu_m[0]) * dt_s
        self.iae_y_m_s += abs(ref.y_m[0] - pos_enu_m[1]) * dt_s
        self.iae_z_m_s += abs(ref.z_m[0] - pos_enu_m[2]) * dt_s
        self.samples += 1

    @property
    def iae_m_s(self) -> float:
        return self.iae_x_m_s + self.iae_y_m_s + self.iae_z_m_s


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One mission item as carried by MISSION_ITEM_INT (MAVLink common).

    For global frames (0, 3, 5, 6, 10, 11) ``x``/``y`` are latitude/longitude in degE7
    and ``z`` the altitude in metres; for local frames they are metres. Parameters keep
    MAVLink's meaning per command (NaN = "unchanged/default" where the spec allows it).
    """

    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    current: int = 0
    autocontinue: int = 1
    mission_type: int = 0
