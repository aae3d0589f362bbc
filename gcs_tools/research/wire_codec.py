"""The MAVLink HIL wire's numerics, for the in-process co-simulation.

The SITL flight sends ODOMETRY (float32 fields) and HIL_ACTUATOR_CONTROLS (float32
controls). Injecting these codecs into :class:`gcs_tools.research.cosim.CosimConfig` makes the
in-process flight see exactly the numbers the two-process flight sees: the same encoder
(sitl.hil_encode), float32 rounding as MAVLink packs it, the same decoder
(autopilot.mavlink.hil_decode). That is what lets a test demand bit-identical results.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

from pymavlink.dialects.v20 import common as mavlink2

from autopilot.estimation.navigation import NavConfig, NavigationSource
from autopilot.mavlink.hil_decode import decode_odometry
from autopilot.records import VehicleState
from sitl.hil_encode import odometry_values
from sitl.nav_sensors import NavSensorConfig, NavSensors
from sitl.sensors import SensorParams

_F32 = struct.Struct("<f")


def f32(x: float) -> float:
    """Round to the nearest float32, as struct (and so pymavlink) packs a MAVLink float."""
    return _F32.unpack(_F32.pack(x))[0]


def wire_state_codec(state: list[float], t_s: float) -> VehicleState:
    """Plant state -> ODOMETRY fields -> float32 -> the autopilot's decoded VehicleState."""
    pos, vel, euler, rates = wire_state_values(state)
    return VehicleState(int(round(t_s * 1e6)) / 1e6, pos, vel, euler, rates)


def wire_state_values(state: Sequence[float]) -> tuple[tuple[float, float, float], ...]:
    """The float part of ``wire_state_codec``: the SITL's ODOMETRY values (sitl.hil_encode), each
    rounded to float32 as MAVLink packs it, decoded as the autopilot decodes them
    (autopilot.mavlink.hil_decode): (pos, vel, euler, Euler-angle rates)."""
    v = odometry_values(state)
    return decode_odometry(f32(v[0]), f32(v[1]), f32(v[2]), f32(v[3]), f32(v[4]), f32(v[5]), f32(v[6]),
                           f32(v[7]), f32(v[8]), f32(v[9]), f32(v[10]), f32(v[11]), f32(v[12]))


def wire_command_codec(u: tuple[float, ...]) -> tuple[float, float, float, float]:
    """u1..u4 as HIL_ACTUATOR_CONTROLS.controls[0..3] carry them (float32)."""
    return (f32(u[0]), f32(u[1]), f32(u[2]), f32(u[3]))


class NavWire:
    """The simulator's navigation sensors, through real MAVLink packing, into the autopilot's estimator.

    The same suite (sitl.nav_sensors) the SITL process sends from, the same seed, each message
    packed and parsed by pymavlink as it travels between the processes, then handed to
    autopilot.estimation.navigation in arrival order: the co-simulation's estimate equals the
    two-process flight's bit for bit.
    """

    def __init__(self, sensors: NavSensorConfig, seed: int, nav: NavConfig, g_mps2: float) -> None:
        self.sensors = NavSensors(sensors.seeded(seed), SensorParams(g_mps2=g_mps2))
        self.tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=200)
        self.rx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=200)
        self.source = NavigationSource(nav)

    def step(self, state: list[float], accel_enu_mps2: tuple[float, float, float], t_us: int) -> VehicleState | None:
        for m in self.sensors.messages(self.tx, state, accel_enu_mps2, t_us):
            self.source.on_message(self.rx.decode(bytearray(m.pack(self.tx))))
        return self.source.estimate(t_us / 1e6)
