"""Ground contact during take-off: the controller starts over while the legs may hold the vehicle. Pure.

Why (design §3.9): on its legs the airframe can neither move nor tilt (the SITL's ground levels it,
sitl/ground.py, as legs do), so observers that keep integrating there learn the ground's reaction
as a disturbance, and the command they build for it is flown the moment the vehicle lifts off. In
the paper's gusts a vehicle that a gust tips back onto its legs in the first half second of a
take-off did exactly that: torques of 80-200 rad/s^2 at lift-off and a run-away (demo mission
on the estimate, seeds 1 and 16: IAE 232 and 516 m s against a median of 9.6). The anchors do
the same thing for the same reason: PX4 resets its integrators while its land detector reports
ground contact or "maybe landed", ArduPilot relaxes its attitude controllers while landed.

Rule: from the start of a flight that begins on the ground until the vehicle is airborne (height
above its take-off point above ``airborne_m``, latched for the flight), a control step may be on
the legs when

    h <= k sd_z + floor,   |v_z| <= k sd_vz + floor,   u1 cos(phi) cos(theta) < g,

with h the height above the take-off point, v_z the vertical velocity, sd_z and sd_vz their
standard deviations as the state source knows them (the estimator's covariance; 0 on the truth,
where the test is exact) and u1 the last command's thrust per unit mass (it could not lift the
vehicle). On such a step the controller is reset to the measurement before it runs. A flight that
starts in the air (the controller restarted after a fault) is never tested.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class GroundContactConfig:
    enabled: bool = True
    sigma_k: float = 2.0          # k: heights and speeds within k standard deviations of rest
    floor: float = 1.0e-3         # m and m/s: the test's floor on the truth (sd = 0)
    airborne_m: float = 0.2       # above the take-off point by this much: airborne for the flight
    g_mps2: float = 3.71


class TakeoffContact:
    """The latch and the test of the module docstring, one per vehicle."""

    def __init__(self, cfg: GroundContactConfig | None = None) -> None:
        self.cfg = cfg or GroundContactConfig()
        self.active = False           # a take-off from the ground is under way, not yet airborne
        self.z0_m = 0.0
        self.contact_steps = 0        # steps of all flights on which the controller was reset

    def start(self, z_m: float, on_ground: bool) -> None:
        """A flight starts at height ``z_m`` (ENU up); ``on_ground``: it starts from the ground."""
        self.active = self.cfg.enabled and on_ground
        self.z0_m = z_m

    def on_legs(self, z_m: float, vz_mps: float, phi_rad: float, theta_rad: float, u1_mps2: float,
                sd_z_m: float, sd_vz_mps: float) -> bool:
        """True: this step may be on the legs, reset the controller (module docstring)."""
        if not self.active:
            return False
        c = self.cfg
        h = z_m - self.z0_m
        if h > c.airborne_m:
            self.active = False
            return False
        lift = u1_mps2 * math.cos(phi_rad) * math.cos(theta_rad)
        legs = (h <= c.sigma_k * sd_z_m + c.floor and abs(vz_mps) <= c.sigma_k * sd_vz_mps + c.floor
                and lift < c.g_mps2)
        if legs:
            self.contact_steps += 1
        return legs
