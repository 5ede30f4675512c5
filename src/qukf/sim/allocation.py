"""Control allocation (19)-(25) and rotor mixing (16) for the two-quadrotor beam.

Chain of maps, all in each body frame (every body frame shares the system's axes):

- the system command ``w = [F_th, U_tau]`` (4,: N, N m) is split over the eight UAV inputs
  ``u_c = [u_11..u_14, u_21..u_24]`` (each UAV's thrust and roll, pitch, yaw moments) by the
  weighted minimum-norm solution (25) ``u_c = L^-2 C^T (C L^-2 C^T)^-1 w`` of ``w = C u_c`` (21);
- each UAV's ``[u_i1, u_itau]`` maps to its four rotor thrusts ``f_i`` (N) through the inverse
  of the mixing matrix (16);
- the rotor thrusts are clipped to ``[0, u_max/4]``, and what the plant feels is the clipped
  thrusts mapped forward again through (16) and (21).

The builders are plain numpy (run once); the per-step maps are compiled kernels.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from qukf._jit import jit

if TYPE_CHECKING:
    from qukf.sim.config import PlantConfig

N_UAV = 2
N_ROTOR = 8  # 4 per UAV


def configuration_matrix(l1_m: np.ndarray, l2_m: np.ndarray) -> np.ndarray:
    """``C`` (4, 8) of eq. (21): ``[F_th, U_tau] = C u_c``.

    ``l1_m``, ``l2_m`` (3,): each UAV's position from the centre of mass (m, body frame).
    A UAV's thrust ``u_i1`` at ``l_i`` adds the roll moment ``l_i(2) u_i1`` (the y coordinate)
    and the pitch moment ``-l_i(1) u_i1`` (the x coordinate); its own moments add directly.
    """
    C = np.zeros((4, 8))
    for i, l_m in enumerate((np.asarray(l1_m, float), np.asarray(l2_m, float))):
        c0 = 4 * i
        C[0, c0] = 1.0
        C[1, c0] = l_m[1]
        C[2, c0] = -l_m[0]
        C[1, c0 + 1] = 1.0
        C[2, c0 + 2] = 1.0
        C[3, c0 + 3] = 1.0
    return C


def min_norm_matrix(C: np.ndarray, kappa: np.ndarray) -> np.ndarray:
    """``B = L^-2 C^T (C L^-2 C^T)^-1`` (8, 4) of eq. (25), ``L = diag(kappa)`` (8,).

    ``u_c = B w`` minimises ``sum kappa_ij^2 u_ij^2`` subject to ``C u_c = w``.
    """
    Linv2 = np.diag(1.0 / np.asarray(kappa, float) ** 2)
    return np.asarray(Linv2 @ C.T @ np.linalg.inv(C @ Linv2 @ C.T))


def mixing_matrix(iota_m: float, nu_m: float) -> np.ndarray:
    """The mixing matrix (4, 4) of eq. (16): ``[u_i1, u_itau] = M f_i``.

    ``iota_m``: rotor arm (m); ``nu_m = k_m / k_t`` (m): yaw moment per newton of thrust.
    Rotors 1 and 3 lie on the UAV's +x and -x arms, rotors 2 and 4 on +y and -y (so that
    ``y f`` gives roll and ``-x f`` pitch); the drag of rotors 1 and 3 gives +z moment.
    """
    return np.array(
        [
            [1.0, 1.0, 1.0, 1.0],
            [0.0, iota_m, 0.0, -iota_m],
            [-iota_m, 0.0, iota_m, 0.0],
            [nu_m, -nu_m, nu_m, -nu_m],
        ]
    )


class AllocationArrays(NamedTuple):
    """Everything the compiled allocation kernels need, built once from the plant configuration."""

    C: np.ndarray  # (4, 8) configuration matrix (21)
    B: np.ndarray  # (8, 4) weighted minimum-norm allocation (25)
    mix: np.ndarray  # (4, 4) rotor thrusts -> [u_i1, u_itau] (16)
    unmix: np.ndarray  # (4, 4) inverse of mix
    f_max_n: float  # per-rotor thrust limit u_max / 4 (N)
    k_t: float  # thrust constant (N s^2): f = k_t varpi^2


def allocation_arrays(plant: PlantConfig) -> AllocationArrays:
    """Build the allocation matrices of a plant configuration."""
    C = configuration_matrix(np.asarray(plant.l1), np.asarray(plant.l2))
    B = min_norm_matrix(C, np.asarray(plant.allocation_weights))
    mix = mixing_matrix(plant.rotor_arm_m, plant.drag_constant_n_m_s2 / plant.thrust_constant_n_s2)
    return AllocationArrays(C, B, mix, np.linalg.inv(mix), plant.rotor_limit_n, plant.thrust_constant_n_s2)


@jit
def split_into(w_cmd: np.ndarray, B: np.ndarray, unmix: np.ndarray, f_out: np.ndarray) -> None:
    """Unclipped rotor thrusts ``f_out`` (8,) for the command ``w_cmd = [F_th, U_tau]`` (4,).

    ``u_c = B w_cmd`` (25), then each UAV's four rotor thrusts ``unmix @ u_c[4i:4i+4]`` (16).
    """
    for i in range(N_UAV):
        for j in range(4):
            acc = 0.0
            for m in range(4):
                uc = 0.0
                for c in range(4):
                    uc += B[4 * i + m, c] * w_cmd[c]
                acc += unmix[j, m] * uc
            f_out[4 * i + j] = acc


@jit
def clip_into(f: np.ndarray, f_max_n: float) -> int:
    """Clip rotor thrusts (8,) in place to ``[0, f_max_n]``; return how many were outside."""
    n = 0
    for j in range(f.shape[0]):
        if f[j] < 0.0:
            f[j] = 0.0
            n += 1
        elif f[j] > f_max_n:
            f[j] = f_max_n
            n += 1
    return n


@jit
def allocate_into(
    w_cmd: np.ndarray, B: np.ndarray, unmix: np.ndarray, f_max_n: float, f_out: np.ndarray
) -> int:
    """Clipped rotor thrusts ``f_out`` (8, N) for ``w_cmd``; returns the number of clipped rotors."""
    split_into(w_cmd, B, unmix, f_out)
    return clip_into(f_out, f_max_n)


@jit
def wrench_from_rotors_into(f: np.ndarray, C: np.ndarray, mix: np.ndarray, w_out: np.ndarray) -> None:
    """``w_out = [F_th, U_tau]`` (4,) produced by rotor thrusts ``f`` (8, N): (16) then (21)."""
    for r in range(4):
        w_out[r] = 0.0
    for i in range(N_UAV):
        for m in range(4):
            uc = 0.0
            for j in range(4):
                uc += mix[m, j] * f[4 * i + j]
            for r in range(4):
                w_out[r] += C[r, 4 * i + m] * uc


@jit
def rotor_speeds_into(f: np.ndarray, k_t: float, speed_out: np.ndarray) -> None:
    """Rotor speeds ``sqrt(f / k_t)`` (rad/s) of thrusts ``f`` (N, clipped, so >= 0)."""
    for j in range(f.shape[0]):
        speed_out[j] = np.sqrt(max(f[j], 0.0) / k_t)


def allocate(w_cmd: np.ndarray, arrays: AllocationArrays) -> tuple[np.ndarray, np.ndarray, int]:
    """Convenience wrapper: ``(clipped rotor thrusts (8,), applied [F_th, U_tau] (4,), n_clipped)``."""
    f = np.empty(N_ROTOR)
    n = allocate_into(np.asarray(w_cmd, float), arrays.B, arrays.unmix, arrays.f_max_n, f)
    w = np.empty(4)
    wrench_from_rotors_into(f, arrays.C, arrays.mix, w)
    return f, w, n
