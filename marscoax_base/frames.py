"""Frame and angle helpers shared by the simulator, the autopilot and the ground tools (design §1).

**Tilt** (the one definition the project uses, everywhere it says "tilt"): the angle between the
body z axis (the rotors' thrust axis) and world up, ``acos(cos φ cos θ)`` for the paper's
Z-Y-X Euler angles (roll φ, pitch θ; yaw does not tilt). It is at least max(|φ|, |θ|) and is
the quantity a tilt limit (MAX_TILT_DEG) is meant to bound.
"""

from __future__ import annotations

import math


def tilt_rad(phi_rad: float, theta_rad: float) -> float:
    """Tilt [rad] of the body z axis from world up: acos(cos φ cos θ), in [0, π]."""
    c = math.cos(phi_rad) * math.cos(theta_rad)
    return math.acos(max(-1.0, min(1.0, c)))
