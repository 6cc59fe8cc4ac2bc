"""Analysis helpers of the monoped, beside its kernel: inverse kinematics, the mechanics of
one configuration (mass matrix, foot position and Jacobian), fixed-step integration of one
phase, impacts and energies, and the properties of a leg design (positive-definite K, the
radial stiffness of small deflections).
"""

from __future__ import annotations

import numpy as np

from models.monoped import eom
from models.monoped.api import _check_eom
from models.monoped.kernel import (
    FLIGHT1,
    FLIGHT2,
    _coulomb_impact_arr,
    _energy_arr,
    _ik,
    _impact_arr,
    integrate_fixed,
)
from models.monoped.params import Params, constants, mechanics


def inverse_kinematics(params: Params, length: float, alpha: float) -> tuple[float, float]:
    """(th_H, th_K) [rad] for a foot at distance ``length`` and angle ``alpha`` [rad]."""
    C = constants(params)
    return _ik(float(length), float(alpha), C.l1, C.l2, C.knee_sign)

def apex_pose(params: Params) -> tuple[float, float]:
    """The alpha = 0 pose at L = l0 (every step starts and ends there)."""
    return inverse_kinematics(params, params.rest_length, 0.0)

def integrate(params: Params, z0, phase: int, duration: float, dt: float, lam: float = 1.0,
              rest: tuple[float, float] | None = None, slip: int = 0
              ) -> tuple[np.ndarray, np.ndarray]:
    """Integrate one phase's dynamics for ``duration`` (no events, no failure checks).

    phase FLIGHT1/FLIGHT2: the flight controller to ``rest`` (default the alpha = 0 pose);
    STANCE1/STANCE2: pinned foot (``slip`` +1 / -1: sliding forward / back on the ground with
    f_x = -slip mu f_y, ``contact = "coulomb"``), AIR1/AIR2: free foot, both with the stance
    torques of thrust factor lam and rest configuration ``rest`` (default: the initial joint
    angles).
    Returns states (n+1, 8) and contact forces (n+1, 2)."""
    _check_eom()
    z0 = np.asarray(z0, dtype=np.float64)
    if rest is None:
        rest = apex_pose(params) if phase in (FLIGHT1, FLIGHT2) else (z0[2], z0[3])
    n = max(1, round(duration / dt))
    out_z = np.empty((n + 1, 8))
    out_f = np.empty((n + 1, 2))
    integrate_fixed(constants(params), z0, int(phase), float(lam), float(rest[0]),
                    float(rest[1]), float(slip), duration / n, n, out_z, out_f)
    return out_z, out_f

def impact(params: Params, z) -> tuple[np.ndarray, np.ndarray]:
    """Plastic foot impact at state z (8,): post-impact state (8,) and impulse Lambda (2,);
    with Coulomb friction (Routh's process) under ``contact = "coulomb"``, else sticking."""
    out = np.empty(11)
    if params.contact == "coulomb":
        _coulomb_impact_arr(constants(params), np.asarray(z, dtype=np.float64), out)
    else:
        _impact_arr(constants(params), np.asarray(z, dtype=np.float64), out)
    return out[:8], out[8:10]

def energy(params: Params, zs) -> np.ndarray:
    """Kinetic + gravitational energy of states zs (..., 8)."""
    zs = np.asarray(zs, dtype=np.float64)
    flat = np.ascontiguousarray(zs.reshape(-1, 8))
    out = np.empty(flat.shape[0])
    _energy_arr(constants(params), flat, out)
    return out.reshape(zs.shape[:-1])

def mass_matrix(params: Params, th_H: float, th_K: float) -> np.ndarray:
    """M(q) as a 4 x 4 array."""
    u = eom.mass_matrix(float(th_H), float(th_K), mechanics(params))
    M = np.empty((4, 4))
    k = 0
    for i in range(4):
        for j in range(i, 4):
            M[i, j] = M[j, i] = u[k]
            k += 1
    return M

def foot_jacobian(params: Params, th_H: float, th_K: float) -> np.ndarray:
    """J (2 x 4)."""
    return np.array(eom.foot_jacobian(float(th_H), float(th_K), mechanics(params))).reshape(2, 4)

def foot_position(params: Params, z) -> np.ndarray:
    """Foot (x, y) of state (or q) z."""
    return np.array(eom.foot(float(z[0]), float(z[1]), float(z[2]), float(z[3]),
                             mechanics(params)))

def stiffness_positive_definite(params: Params) -> bool:
    """K = [[k11, kij], [kij, k22]] positive definite (paper §V-B: the PSO never simulates
    others)."""
    _, k11, k22, kij = (float(v) for v in params.stiffness)
    return k11 > 0.0 and k11 * k22 - kij * kij > 0.0

def radial_stiffness(params: Params, alpha: float = 0.0) -> float:
    """Small-deflection radial stiffness of the virtual leg about l0: k_eq = k_v + g^T K g,
    g = d(th_H, th_K)/dl = J_l^-1 e_r (the joint motion of a radial deflection at fixed leg
    angle; J_l the joint columns of the foot Jacobian, e_r hip -> foot). Independent of alpha:
    rotating the leg rotates J_l and e_r alike."""
    kv, k11, k22, kij = (float(v) for v in params.stiffness)
    th_h, th_k = inverse_kinematics(params, params.rest_length, alpha)
    J = foot_jacobian(params, th_h, th_k)[:, 2:]
    foot = foot_position(params, (0.0, 0.0, th_h, th_k))
    g = np.linalg.solve(J, foot / np.linalg.norm(foot))
    K = np.array([[k11, kij], [kij, k22]])
    return kv + float(g @ K @ g)
