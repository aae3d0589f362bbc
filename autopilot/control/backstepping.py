"""Backstepping sliding-mode laws: position (§2.5), altitude (E4), yaw (F1).

All laws are linear in the tracking errors plus one fractional power [s]^gamma of the
sliding variable, [x]^g = |x|^g sign(x). Pure floats.
"""

from __future__ import annotations

from dataclasses import dataclass

from autopilot.control.feso import sig
from marscoax_base.frames import wrap_pi


def _shift(m: list[float]) -> list[float]:
    """d/dt of sum m_j eps_j when m has no eps_4 term: eps_j' = eps_(j+1)."""
    return [0.0, m[0], m[1], m[2]]


def position_gains(c1: float, c2: float, c3: float, k5: float
                   ) -> tuple[tuple[float, float, float, float], tuple[float, float, float, float]]:
    """(K, M4) of §2.5: v = x_r^(4) + K.eps + k_s [s]^gamma - p5_hat, s = e4 = M4.eps,
    eps_i = x_r^(i-1) - p_i.

    Recursion (e_0 = 0): e_1 = eps_1, e_(i+1) = c_i e_i + e_(i-1) + e_i' for i = 1..3, and
    v = alpha_3' + e_3 + k5 e_4 + ..., alpha_3' = x_r^(4) + shift(e_4 without eps_4).
    """
    e1 = [1.0, 0.0, 0.0, 0.0]
    e0 = [0.0, 0.0, 0.0, 0.0]
    es = [e0, e1]
    for c in (c1, c2, c3):
        ei, eim1 = es[-1], es[-2]
        d = _shift(ei)
        es.append([c * ei[j] + eim1[j] + d[j] for j in range(4)])
    e3, e4 = es[3], es[4]
    a3d = _shift([e4[0], e4[1], e4[2], 0.0])
    k = tuple(a3d[j] + e3[j] + k5 * e4[j] for j in range(4))
    return (k[0], k[1], k[2], k[3]), (e4[0], e4[1], e4[2], e4[3])


def position_v(ref: tuple[float, float, float, float, float], p1: float, p2: float, p3: float,
               p4: float, p5_hat: float, k_vec: tuple[float, ...], m4: tuple[float, ...],
               k_s: float, gamma: float) -> tuple[float, float]:
    """(v, s): v = x_r^(4) + K.eps + k_s [s]^gamma - p5_hat (§2.5); s = e4."""
    e1 = ref[0] - p1
    e2 = ref[1] - p2
    e3 = ref[2] - p3
    e4 = ref[3] - p4
    s = m4[0] * e1 + m4[1] * e2 + m4[2] * e3 + m4[3] * e4
    v = (ref[4] + k_vec[0] * e1 + k_vec[1] * e2 + k_vec[2] * e3 + k_vec[3] * e4
         + k_s * sig(s, gamma) - p5_hat)
    return v, s


@dataclass(frozen=True, slots=True)
class AltitudeLaw:
    """(E4), Table H3: c_z1 = 2, k_z = 5 (a controller gain, not the drag), k_sz = 2, gamma_z = 0.5."""

    c_z1: float = 2.0
    k_z: float = 5.0
    k_sz: float = 2.0
    gamma_z: float = 0.5


def _second_order_law(c1: float, c2: float, k_s: float, gamma: float, e1: float, e2: float,
                      cancel: float, r_ddot: float) -> float:
    """The common form of (E4) and (F1) for a second-order channel with error e1 = r - y and
    sliding variable e2 = c1 e1 + r' - y': (1 - c1^2) e1 + (c1 + c2) e2 + k_s [e2]^gamma - cancel
    + r'' (``cancel``: the estimated disturbance, or the model term, the law removes)."""
    return (1.0 - c1 * c1) * e1 + (c1 + c2) * e2 + k_s * sig(e2, gamma) - cancel + r_ddot


def altitude_tau(law: AltitudeLaw, ref: tuple[float, float, float], z: float, vz: float,
                 wz_hat: float) -> tuple[float, float, float]:
    """(E4): tau_z = (1 - c^2) e1 + (c + k_z) e2 + k_sz [e2]^gamma - wz_hat + z_r''.

    e1 = z_r - z, e2 = c e1 + z_r' - vz = s_z. Returns (tau_z, e1, s_z).
    """
    return altitude_tau_gains(law.c_z1, law.k_z, law.k_sz, law.gamma_z, ref, z, vz, wz_hat)


def altitude_tau_gains(c_z1: float, k_z: float, k_sz: float, gamma_z: float, ref: tuple[float, float, float],
                       z: float, vz: float, wz_hat: float) -> tuple[float, float, float]:
    """``altitude_tau`` with the gains as floats (the form the controller's step function calls)."""
    e1 = ref[0] - z
    e2 = c_z1 * e1 + ref[1] - vz
    return _second_order_law(c_z1, k_z, k_sz, gamma_z, e1, e2, wz_hat, ref[2]), e1, e2


@dataclass(frozen=True, slots=True)
class YawLaw:
    """(F1), Table H4: c_psi1 = 0.5, c_psi2 = 1.0, k_s_psi = 0.1, gamma_psi = 0.1."""

    c_psi1: float = 0.5
    c_psi2: float = 1.0
    k_s_psi: float = 0.1
    gamma_psi: float = 0.1


def yaw_u4(law: YawLaw, ref: tuple[float, float, float], psi: float, psi_d: float,
           k_psi_model: float) -> tuple[float, float, float]:
    """(F1): u4 = (1 - c1^2) e1 + (c1 + c2) e2 + k_s [e2]^gamma - k_psi psi' + psi_r''.

    e1 = psi_r - psi (wrapped to [-pi, pi), marscoax_base.frames), e2 = c1 e1 + psi_r' - psi'. ``k_psi_model`` is
    the model's yaw damping of (A1) (with its sign), not a gain. Returns (u4, e1, s_psi).
    """
    return yaw_u4_gains(law.c_psi1, law.c_psi2, law.k_s_psi, law.gamma_psi, ref, psi, psi_d, k_psi_model)


def yaw_u4_gains(c_psi1: float, c_psi2: float, k_s_psi: float, gamma_psi: float, ref: tuple[float, float, float],
                 psi: float, psi_d: float, k_psi_model: float) -> tuple[float, float, float]:
    """``yaw_u4`` with the gains as floats (the form the controller's step function calls)."""
    e1 = wrap_pi(ref[0] - psi)
    e2 = c_psi1 * e1 + ref[1] - psi_d
    u4 = _second_order_law(c_psi1, c_psi2, k_s_psi, gamma_psi, e1, e2, k_psi_model * psi_d, ref[2])
    return u4, e1, e2
