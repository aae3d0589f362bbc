"""Configuration of the SITL process (built once from argparse in sitl.__main__)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from marscoax_base.wire import MAX_INSTANCE, autopilot_hil_port, hil_port, sysid_of
from sitl.nav_sensors import NavSensorConfig


@dataclass(frozen=True, slots=True)
class SimConfig:
    instance: int = 0
    plant_rate_hz: int = 1000
    hil_rate_hz: int = 250          # one ODOMETRY/actuator exchange per control period
    sensor_rate_hz: int = 50        # HIL_STATE_QUATERNION (HIL_SENSOR: every step, sitl.nav_sensors)
    gps_rate_hz: int = 10
    lockstep: bool = True
    speed: float = 1.0              # real-time mode: sim seconds per wall second
    # lockstep: at most this many sim seconds per wall second (None: as fast as the pair goes); the
    # numbers do not depend on it (design §5.2), a ground station or a watcher sees a steady pace
    max_speed: float | None = None
    duration_s: float | None = None  # stop after this much sim time (None: run until stopped)
    initial_pos_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_psi_rad: float = 0.0
    gust: str = "none"              # none | paper | stochastic
    seed: int = 0
    sensor_noise: bool = False
    bind_host: str = "127.0.0.1"
    bind_port: int | None = None       # default 4560 + instance (override: e.g. behind a fault proxy)
    autopilot_timeout_s: float = 2.0   # wall seconds without actuator messages -> "autopilot silent"
    hold_last_command_s: float = 0.5   # real-time mode: sim seconds to hold the last command, then zero thrust
    resend_s: float = 0.1              # lockstep: resend the current frame at most this often (wall)
    autopilot_host: str = "127.0.0.1"  # the one address the sim accepts HIL from (design §5.1) ...
    autopilot_port: int | None = None  # ... default port 4660 + instance (the autopilot binds it)
    nav: NavSensorConfig = field(default_factory=NavSensorConfig)  # IMU, laser, VIO, terrain (seeded by seed)
    # the plant step's compiled twin, loaded from the disk cache before the loop (docs/design.md §4.1;
    # the same numbers to the bit)
    jit: bool = True
    # lockstep: compile the twin beside the flight when the cache lacks it (else: load it or stay Python)
    jit_build: bool = False

    @property
    def hil_port(self) -> int:
        return self.bind_port if self.bind_port is not None else hil_port(self.instance)

    @property
    def autopilot_addr(self) -> tuple[str, int]:
        port = self.autopilot_port if self.autopilot_port is not None else autopilot_hil_port(self.instance)
        return (self.autopilot_host, port)

    @property
    def sysid(self) -> int:
        return sysid_of(self.instance)

    @property
    def step_us(self) -> int:
        return 1_000_000 // self.hil_rate_hz

    @property
    def n_substeps(self) -> int:
        return self.plant_rate_hz // self.hil_rate_hz

    def validate(self) -> None:
        if not 0 <= self.instance <= MAX_INSTANCE:
            raise ValueError(f"instance must be 0..{MAX_INSTANCE}, got {self.instance}")
        if 1_000_000 % self.hil_rate_hz or self.plant_rate_hz % self.hil_rate_hz:
            raise ValueError("hil rate must divide 1 MHz and the plant rate")
        if self.speed <= 0:
            raise ValueError("speed must be > 0")
        if self.max_speed is not None and not (self.max_speed > 0 and math.isfinite(self.max_speed)):
            raise ValueError(f"max speed must be a finite number > 0, got {self.max_speed}")
        if self.max_speed is not None and not self.lockstep:
            raise ValueError("max speed paces a lockstep sim; real time has --speed")
        if self.gust not in ("none", "paper", "stochastic"):
            raise ValueError(f"unknown gust model {self.gust!r}")
