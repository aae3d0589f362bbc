"""Airframe parameters of the Mars coaxial UAV (Table H1 of the paper's supplement)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class AirframeParams:
    """Table H1, with units in the names.

    The damping coefficients are per unit mass / inertia (k_i = K_i / m, A1), so
    k_x..k_z are in 1/s and k_phi..k_psi in 1/s. A1 prints them with a **+** sign
    (``drag_sign = +1``, slightly anti-damping, design §2.1); ``drag_sign = -1``
    makes them ordinary damping. The inertias are listed for completeness: A1's
    inputs u2..u4 are already per unit inertia.
    """

    mass_kg: float = 1.8
    g_mps2: float = 3.71
    inertia_x_kgm2: float = 0.004
    inertia_y_kgm2: float = 0.004
    inertia_z_kgm2: float = 0.009
    k_x_per_s: float = 0.1
    k_y_per_s: float = 0.1
    k_z_per_s: float = 0.1
    k_phi_per_s: float = 0.05
    k_theta_per_s: float = 0.05
    k_psi_per_s: float = 0.05
    drag_sign: float = +1.0

    def effective_damping(self) -> tuple[float, float, float, float, float, float]:
        """(k_x, k_y, k_z, k_phi, k_theta, k_psi) with ``drag_sign`` applied, as they enter A1."""
        s = self.drag_sign
        return (s * self.k_x_per_s, s * self.k_y_per_s, s * self.k_z_per_s,
                s * self.k_phi_per_s, s * self.k_theta_per_s, s * self.k_psi_per_s)

    @property
    def hover_u1_mps2(self) -> float:
        """Thrust per unit mass that balances gravity at level attitude and rest."""
        return self.g_mps2
