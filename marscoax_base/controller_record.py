"""The one layout of the autopilot's controller record (design §5.7).

The autopilot publishes one record per control step on Zenoh ``marscoax/S/tap/controller``
(``marscoax_base.zenoh_batch`` record batches); the logger writes it to the MCAP channel
``/controller`` (CDR, schema ``marscoax_msgs/msg/Controller``, docs/logging.md §2a), and
``marscoax log summary | plot | replay`` read it back by these names. Layout
(``CONTROLLER_FIELDS``): the state and reference the controller used at this step, the step
length counted into the IAE (H.4; 0 when the step is not part of the scored flight), then the
controller's internals (:class:`ControllerRecord`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from operator import attrgetter
from typing import Any, ClassVar

TOPIC = "controller"

POSITION_FIELDS = ("x_m", "y_m", "z_m")
VELOCITY_FIELDS = ("vx_mps", "vy_mps", "vz_mps")
EULER_FIELDS = ("phi_rad", "theta_rad", "psi_rad")
REFERENCE_FIELDS = ("ref_x_m", "ref_y_m", "ref_z_m", "ref_psi_rad")
STATE_REF_FIELDS: tuple[str, ...] = (POSITION_FIELDS + VELOCITY_FIELDS + EULER_FIELDS + REFERENCE_FIELDS
                                     + ("iae_dt_s",))


@dataclass(slots=True)
class ControllerRecord:
    """Controller internals of one step (the tail of ``CONTROLLER_FIELDS``). Units: SI; angles rad.

    ``px*_hat``/``py*_hat`` estimate the horizontal flat chains p1..p5 (design §3.4: p1 = x ..
    p4 = x''', p5 = the lumped term of x'''' in m/s^4 that the position law cancels);
    ``z*_hat`` the altitude chain (z, z', z3 = the lumped altitude disturbance in m/s^2).
    """

    t_s: float = 0.0
    fault: float = 0.0
    fault_code: float = 0.0
    sat_u1: float = 0.0
    sat_u2: float = 0.0
    sat_u3: float = 0.0
    sat_u4: float = 0.0
    sat_tilt: float = 0.0
    px1_hat: float = 0.0
    px2_hat: float = 0.0
    px3_hat: float = 0.0
    px4_hat: float = 0.0
    px5_hat: float = 0.0
    py1_hat: float = 0.0
    py2_hat: float = 0.0
    py3_hat: float = 0.0
    py4_hat: float = 0.0
    py5_hat: float = 0.0
    z1_hat: float = 0.0
    z2_hat: float = 0.0
    z3_hat: float = 0.0
    e_x1: float = 0.0
    s_x: float = 0.0
    e_y1: float = 0.0
    s_y: float = 0.0
    e_z1: float = 0.0
    s_z: float = 0.0
    e_psi1: float = 0.0
    s_psi: float = 0.0
    v_x: float = 0.0
    v_y: float = 0.0
    tau_1: float = 0.0
    tau_2: float = 0.0
    tau_z: float = 0.0
    tau_z_dot: float = 0.0
    tau_z_ddot: float = 0.0
    thrust_T_mps2: float = 0.0
    phi_des_rad: float = 0.0
    theta_des_rad: float = 0.0
    u1: float = 0.0
    u2: float = 0.0
    u3: float = 0.0
    u4: float = 0.0

    FIELDS: ClassVar[tuple[str, ...]] = ()
    _GETTER: ClassVar[Callable[[Any], tuple[float, ...]]]

    def as_tuple(self) -> tuple[float, ...]:
        """All fields in ``FIELDS`` order."""
        return ControllerRecord._GETTER(self)

    def as_dict(self) -> dict[str, float]:
        return {n: float(getattr(self, n)) for n in self.FIELDS}


ControllerRecord.FIELDS = tuple(f.name for f in fields(ControllerRecord))
ControllerRecord._GETTER = attrgetter(*ControllerRecord.FIELDS)

INPUT_FIELDS = ("u1", "u2", "u3", "u4")
"""A1's inputs as commanded: u1 in m/s^2, u2..u4 in rad/s^2."""
DISTURBANCE_ESTIMATE_FIELDS = ("px5_hat", "py5_hat", "z3_hat")
"""The observers' lumped-disturbance estimates: x and y (m/s^4, design §3.4), altitude (m/s^2)."""
CONTROLLER_FIELDS: tuple[str, ...] = STATE_REF_FIELDS + ControllerRecord.FIELDS


def controller_values(pos_enu_m: Sequence[float], vel_enu_mps: Sequence[float], euler_rad: Sequence[float],
                      ref_xyz_psi: Sequence[float], iae_dt_s: float, rec: ControllerRecord) -> tuple[float, ...]:
    """One record's values in ``CONTROLLER_FIELDS`` order."""
    return (*pos_enu_m, *vel_enu_mps, *euler_rad, *ref_xyz_psi, iae_dt_s, *rec.as_tuple())
