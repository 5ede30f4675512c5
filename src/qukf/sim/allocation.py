"""Control allocation and the rotors' wrench, for any vehicle (:mod:`qukf.vehicles`).

The controllers command ``w = [F_z, M_x, M_y, M_z]`` (4,: collective thrust along body z (N)
and body torques (N m)). The vehicle's two-stage allocation (:class:`qukf.vehicles.Allocation`)
turns it into rotor thrusts, ``u_c = B w``, ``T = U u_c`` (for the transport: the paper's
weighted minimum-norm split (25) over the UAVs' inputs, then each UAV's inverse mixing (16));
the thrusts are clipped to each rotor's ``[thrust_min_n, thrust_max_n]``, and what the plant
feels is the clipped thrusts mapped forward through the full effectiveness,
``u = [F_b, M_b] = G (P T)`` (6,: body force (N) and body torque (N m)), so saturation shows in
the flight, as it would in reality.

The builders are plain numpy (run once); the per-step maps are compiled kernels.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from qukf._jit import jit
from qukf.vehicles import allocation

if TYPE_CHECKING:
    from qukf.sim.config import PlantConfig
    from qukf.vehicles import Vehicle

# Size of the command [F_z, M_x, M_y, M_z] and of the rotors' body wrench [F_b, M_b].
N_COMMAND = 4
N_WRENCH = 6


class AllocationArrays(NamedTuple):
    """Everything the compiled allocation kernels need, built once from the vehicle.

    ``n`` rotors, ``p`` intermediate inputs (``4 K`` for ``K`` sub-vehicles, else ``n``).
    """

    B: np.ndarray  # (p, 4) command -> intermediate input u_c (weighted minimum norm, eq. (25))
    unmix: np.ndarray  # (n, p) u_c -> rotor thrusts (inverse mixing (16), or I)
    mix: np.ndarray  # (p, n) rotor thrusts -> u_c (mixing (16), or I)
    config: np.ndarray  # (6, p) u_c -> body wrench [F_b, M_b] (eq. (21) with force rows, or E)
    f_min_n: np.ndarray  # (n,) per-rotor thrust minimum (N)
    f_max_n: np.ndarray  # (n,) per-rotor thrust limit (N)
    k_t: float  # thrust constant (N s^2): T = k_t varpi^2 (the rotor-speed sensing)

    @property
    def n_rotors(self) -> int:
        return int(self.f_max_n.shape[0])


def allocation_arrays(vehicle: Vehicle, plant: PlantConfig) -> AllocationArrays:
    """Build the allocation arrays of ``vehicle`` (the rotor-speed constant from ``plant``)."""
    a = allocation(vehicle)
    return AllocationArrays(a.B, a.unmix, a.mix, a.config, vehicle.thrust_min_n, vehicle.thrust_max_n,
                            plant.thrust_constant_n_s2)


@jit
def split_into(w_cmd: np.ndarray, B: np.ndarray, unmix: np.ndarray, f_out: np.ndarray) -> None:
    """Unclipped rotor thrusts ``f_out`` (n,) for the command ``w_cmd = [F_z, M_x, M_y, M_z]`` (4,):
    ``u_c = B w_cmd`` (eq. (25)), then ``f = U u_c`` (each sub-vehicle's inverse mixing (16))."""
    p = B.shape[0]
    uc = np.empty(p)
    for r in range(p):
        acc = 0.0
        for c in range(N_COMMAND):
            acc += B[r, c] * w_cmd[c]
        uc[r] = acc
    for j in range(f_out.shape[0]):
        acc = 0.0
        for r in range(p):
            acc += unmix[j, r] * uc[r]
        f_out[j] = acc


@jit
def clip_into(f: np.ndarray, f_min_n: np.ndarray, f_max_n: np.ndarray) -> int:
    """Clip rotor thrusts (n,) in place to ``[f_min_n, f_max_n]``; return how many were outside."""
    n = 0
    for j in range(f.shape[0]):
        if f[j] < f_min_n[j]:
            f[j] = f_min_n[j]
            n += 1
        elif f[j] > f_max_n[j]:
            f[j] = f_max_n[j]
            n += 1
    return n


@jit
def allocate_into(w_cmd: np.ndarray, B: np.ndarray, unmix: np.ndarray, f_min_n: np.ndarray,
                  f_max_n: np.ndarray, f_out: np.ndarray) -> int:
    """Clipped rotor thrusts ``f_out`` (n, N) for ``w_cmd`` (4,); returns the number of clipped rotors."""
    split_into(w_cmd, B, unmix, f_out)
    return clip_into(f_out, f_min_n, f_max_n)


@jit
def wrench_from_rotors_into(f: np.ndarray, mix: np.ndarray, config: np.ndarray, w_out: np.ndarray) -> None:
    """``w_out = [F_b (3, N), M_b (3, N m)]`` (6,, body) produced by rotor thrusts ``f`` (n, N):
    ``u_c = P f`` (each sub-vehicle's mixing (16)), then ``G u_c`` (eq. (21) and the force rows)."""
    p = mix.shape[0]
    for r in range(N_WRENCH):
        w_out[r] = 0.0
    for m in range(p):
        uc = 0.0
        for j in range(f.shape[0]):
            uc += mix[m, j] * f[j]
        for r in range(N_WRENCH):
            w_out[r] += config[r, m] * uc


@jit
def rotor_speeds_into(f: np.ndarray, k_t: float, speed_out: np.ndarray) -> None:
    """Rotor speeds ``sqrt(f / k_t)`` (rad/s) of thrusts ``f`` (N, clipped, so >= 0)."""
    for j in range(f.shape[0]):
        speed_out[j] = np.sqrt(max(f[j], 0.0) / k_t)


def allocate(w_cmd: np.ndarray, arrays: AllocationArrays) -> tuple[np.ndarray, np.ndarray, int]:
    """Convenience wrapper: ``(clipped rotor thrusts (n,), applied [F_b, M_b] (6,), n_clipped)``."""
    f = np.empty(arrays.n_rotors)
    n = allocate_into(np.asarray(w_cmd, float), arrays.B, arrays.unmix, arrays.f_min_n, arrays.f_max_n, f)
    w = np.empty(N_WRENCH)
    wrench_from_rotors_into(f, arrays.mix, arrays.config, w)
    return f, w, n
