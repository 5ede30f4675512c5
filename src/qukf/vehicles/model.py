"""A multirotor as data: mass, inertia, linear drag and its rotors, validated; the effectiveness
matrix and the allocation that follow from the rotors.

Frames and units: body frame at the centre of mass, x forward, y left, z up (FLU); SI units.
Rotor ``i`` with thrust ``T_i`` (N) along its unit axis ``a_i`` at ``p_i`` (m, from the centre
of mass) adds the body force ``T_i a_i`` and the body torque
``p_i x (T_i a_i) + spin_i c_i T_i a_i`` (``c_i``: reaction-torque coefficient, m; ``spin_i``
+1 or -1). Column ``i`` of the effectiveness matrix ``E`` (6, n) is that wrench per newton,
``[a_i, p_i x a_i + spin_i c_i a_i]``, so the rotors' body wrench is ``[F_b, M_b] = E T``.

Allocation: the controllers command ``w = [F_z, M_x, M_y, M_z]`` (collective thrust along body
z and three body torques), the rows 2..5 of ``E`` (``E_4``, 4 x n). The rotor thrusts are the
weighted minimum-norm solution of ``E_4 T = w`` (then clipped to each rotor's limits):

- without sub-vehicles, the minimum-norm rotor thrusts (weight ``W = I``):
  ``T = E_4^T (E_4 E_4^T)^-1 w``;
- with sub-vehicles (every rotor has ``uav = k``): the paper's eqs. (19)-(25). Each
  sub-vehicle's four rotors map to its own thrust and moments about its centre (the centroid
  of its rotors), ``u_k = M_k T_k`` (the mixing matrix, eq. (16)); the system command is
  ``w = C u_c`` (eq. (21), ``u_c`` the sub-vehicles' inputs stacked); ``u_c`` is the
  minimum-norm solution (eq. (25), ``kappa = 1``) and ``T_k = M_k^-1 u_k``. In rotor space
  this is the weighted pseudo-inverse with ``W = M^T M``, ``M = blkdiag(M_k)``.

Both are written in one two-stage form, :class:`Allocation`: ``u_c = B w``, ``T = U u_c``
(allocation) and ``[F_b, M_b] = G (P T)`` (the wrench), with ``E = G P``; without sub-vehicles
``P = U = I`` and ``G = E``.

This package is plain data: it imports only :mod:`qukf.configio` and numpy.
"""

from __future__ import annotations

import contextvars
import math
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from qukf.configio import ConfigError, nonnegative, positive, require

Array = NDArray[np.float64]
Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

# The hover check at load time uses standard gravity; a run re-checks with its own g.
STANDARD_GRAVITY_M_S2 = 9.81
# A rotor axis counts as a unit vector when | |a| - 1 | is below this: a direction written with
# seven significant digits passes, a typo (or an unnormalised vector) does not.
AXIS_UNIT_TOL = 1e-6
# An inertia matrix counts as symmetric when |J - J^T| is below this times max |J_ij|.
SYMMETRY_RTOL = 1e-9
# A singular value of E_4 (or of a sub-vehicle's mixing matrix) below this times the largest
# one counts as zero: far above the round-off of the handful of products that build them.
RANK_RTOL = 1e-9
# The hover thrusts may touch a limit by this much (N) and still count as inside it (round-off
# of the allocation's products and one small inverse).
HOVER_TOL_N = 1e-9
# A multirotor's plausible mass (kg): a vehicle outside is refused unless implausible vehicles
# are allowed (implausible_vehicles_allowed, the command line's --allow-implausible).
PLAUSIBLE_MASS_KG = (1e-3, 1e3)
# The default pulse widths (µs) of a motor output at command 0 and 1 (PX4's and ArduPilot's
# usual PWM range; a vehicle file's pwm_min_us and pwm_max_us replace them).
DEFAULT_PWM_US = (1000.0, 2000.0)
# Control authority at hover (hover_authority), as the acceleration the rotors can add along
# each commanded axis before one reaches a limit: below the first number a vehicle is refused
# (it cannot hold hover against the smallest disturbance), below the second it is marginal
# (a warning). Thrust in m/s^2 (each way), torques in rad/s^2 about the body axes. The
# presets' smallest: the transport's yaw, 0.17 rad/s^2 (its 3.277 kg m^2 of yaw inertia).
REFUSED_BELOW = {"Fz": 0.5, "M": 0.01}
MARGINAL_BELOW = {"Fz": 2.0, "M": 0.1}
_IMPLAUSIBLE_ALLOWED: contextvars.ContextVar[bool] = contextvars.ContextVar("implausible_allowed", default=False)


@contextmanager
def implausible_vehicles_allowed(allowed: bool = True) -> Iterator[None]:
    """Within the block, a vehicle whose mass lies outside :data:`PLAUSIBLE_MASS_KG` is accepted."""
    token = _IMPLAUSIBLE_ALLOWED.set(allowed)
    try:
        yield
    finally:
        _IMPLAUSIBLE_ALLOWED.reset(token)
# Rows of the effectiveness matrix: body force, body torque.
WRENCH_ROWS = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")
# The rows the controllers command: collective thrust along body z and the three torques.
COMMAND_ROWS = slice(2, 6)


@dataclass(frozen=True)
class Rotor:
    """One rotor (a ``[[rotor]]`` table of a vehicle file). Every key but ``uav`` is required."""

    # Position from the centre of mass, body frame (m).
    position_m: Vec3
    # Unit thrust direction, body frame (-).
    axis: Vec3
    # +1 or -1: the sign of the reaction torque spin c T a (see the module docstring).
    spin: int
    # Reaction-torque coefficient c (m): torque per newton of thrust, about the axis.
    torque_per_thrust_m: float
    # Thrust limits (N); the allocation clips to [thrust_min_n, thrust_max_n].
    thrust_min_n: float
    thrust_max_n: float
    # Sub-vehicle index (optional; on every rotor or on none): the allocation of eq. (23).
    uav: int | None = None

    def __post_init__(self) -> None:
        for name in ("position_m", "axis"):
            v = getattr(self, name)
            require(len(v) == 3 and all(math.isfinite(c) for c in v), name, f"must be 3 finite numbers, got {v!r}")
        norm = math.sqrt(sum(c * c for c in self.axis))
        require(abs(norm - 1.0) <= AXIS_UNIT_TOL, "axis", f"must be a unit vector, got {list(self.axis)} "
                f"(norm {norm:.9g})")
        require(self.spin in (1, -1) and not isinstance(self.spin, bool), "spin",
                f"must be +1 or -1, got {self.spin!r}")
        nonnegative(self.torque_per_thrust_m, "torque_per_thrust_m")
        # Rotor speeds are sensed as sqrt(T / k_t), so a rotor cannot push backwards.
        nonnegative(self.thrust_min_n, "thrust_min_n")
        positive(self.thrust_max_n, "thrust_max_n")
        require(self.thrust_min_n <= self.thrust_max_n, "thrust_min_n",
                f"{self.thrust_min_n:g} N is above thrust_max_n = {self.thrust_max_n:g} N")
        require(self.uav is None or (isinstance(self.uav, int) and not isinstance(self.uav, bool)), "uav",
                f"must be an integer, got {self.uav!r}")

    def wrench_per_newton(self, about_m: Array | None = None) -> Array:
        """``[a, (p - o) x a + spin c a]`` (6,): the body wrench of 1 N of thrust, torque about
        the point ``about_m`` (3, m, body; default the centre of mass)."""
        a = np.asarray(self.axis, dtype=float)
        p = np.asarray(self.position_m, dtype=float)
        if about_m is not None:
            p = p - about_m
        return np.concatenate([a, np.cross(p, a) + self.spin * self.torque_per_thrust_m * a])


@dataclass(frozen=True)
class Vehicle:
    """A multirotor: the rigid body and its rotors (see the module docstring for the model).

    ``control`` holds the vehicle file's ``[control]`` table as given: overrides of the
    controller gains, validated by :mod:`qukf.sim.config` (this package does not know the
    controllers).
    """

    name: str
    # Total mass (kg).
    mass_kg: float
    # Inertia about the centre of mass, body frame (kg m^2): symmetric positive definite.
    inertia_kg_m2: Mat3
    # The rotors, in the order of the rotor-thrust vector T.
    rotor: tuple[Rotor, ...]
    # Linear drag (N per m/s), per body axis: F_drag_b = -drag * v_b, component-wise.
    drag_n_per_m_s: Vec3 = (0.0, 0.0, 0.0)
    # Overrides of the controller gains (the [control] table), keys of qukf.control.ControlConfig.
    control: dict[str, Any] = field(default_factory=dict)
    # The motor outputs' pulse widths (µs) at command 0 and 1: a live stream (qukf.live) reads
    # a PWM output as the command clip((pwm - pwm_min_us) / (pwm_max_us - pwm_min_us), 0, 1),
    # the rotor's thrust that command times its thrust_max_n.
    pwm_min_us: float = DEFAULT_PWM_US[0]
    pwm_max_us: float = DEFAULT_PWM_US[1]

    def __post_init__(self) -> None:
        require(isinstance(self.name, str) and self.name.strip() != "", "name", f"must be a non-empty string, "
                f"got {self.name!r}")
        positive(self.mass_kg, "mass_kg")
        lo_kg, hi_kg = PLAUSIBLE_MASS_KG
        require(lo_kg <= self.mass_kg <= hi_kg or _IMPLAUSIBLE_ALLOWED.get(), "mass_kg",
                f"{self.mass_kg:g} kg is not a multirotor's mass ({lo_kg * 1e3:g} g to {hi_kg:g} kg); "
                f"pass --allow-implausible to fly it anyway")
        J = np.asarray(self.inertia_kg_m2, dtype=float)
        require(J.shape == (3, 3) and bool(np.all(np.isfinite(J))), "inertia_kg_m2", "must be a finite 3x3 matrix")
        scale = float(np.max(np.abs(J))) or 1.0
        require(bool(np.all(np.abs(J - J.T) <= SYMMETRY_RTOL * scale)), "inertia_kg_m2",
                f"must be symmetric, got {J.tolist()}")
        eig = np.linalg.eigvalsh(0.5 * (J + J.T))
        require(bool(np.all(eig > 0.0)), "inertia_kg_m2",
                f"must be positive definite, got eigenvalues {[float(f'{e:.6g}') for e in eig]} kg m^2")
        require(len(self.drag_n_per_m_s) == 3, "drag_n_per_m_s", "must have 3 elements")
        for i, d in enumerate(self.drag_n_per_m_s):
            nonnegative(d, f"drag_n_per_m_s[{i}]")
        require(isinstance(self.control, Mapping), "control", "must be a table")
        nonnegative(self.pwm_min_us, "pwm_min_us")
        positive(self.pwm_max_us, "pwm_max_us")
        require(self.pwm_min_us < self.pwm_max_us, "pwm_max_us",
                f"{self.pwm_max_us:g} µs must be above pwm_min_us = {self.pwm_min_us:g} µs")
        require(len(self.rotor) > 0, "rotor", "no rotors: give one [[rotor]] table per rotor")
        for i, r in enumerate(self.rotor):
            require(isinstance(r, Rotor), f"rotor[{i}]", f"must be a Rotor, got {type(r).__name__}")
        _check_rank(self)
        _check_groups(self)
        check_hover(self, STANDARD_GRAVITY_M_S2)
        check_authority(self, STANDARD_GRAVITY_M_S2)

    @property
    def n_rotors(self) -> int:
        return len(self.rotor)

    @property
    def inertia(self) -> Array:
        """J (3, 3) as an array (kg m^2, body frame)."""
        return np.asarray(self.inertia_kg_m2, dtype=float)

    @property
    def drag(self) -> Array:
        """The linear drag coefficients (3,) (N per m/s, body axes)."""
        return np.asarray(self.drag_n_per_m_s, dtype=float)

    @property
    def thrust_min_n(self) -> Array:
        return np.array([r.thrust_min_n for r in self.rotor])

    @property
    def thrust_max_n(self) -> Array:
        return np.array([r.thrust_max_n for r in self.rotor])

    @property
    def has_sub_vehicles(self) -> bool:
        """True when every rotor names its sub-vehicle (``uav``): the allocation of eq. (23)."""
        return self.rotor[0].uav is not None

    def effectiveness(self) -> Array:
        """``E`` (6, n): the body wrench ``[F_b (N), M_b (N m)]`` per newton of each rotor."""
        return effectiveness(self.rotor)


def effectiveness(rotors: tuple[Rotor, ...] | list[Rotor], about_m: Array | None = None) -> Array:
    """``E`` (6, n) of ``rotors``: column i is rotor i's body wrench per newton, the torque about
    ``about_m`` (3, m, body; default the centre of mass)."""
    return np.stack([r.wrench_per_newton(about_m) for r in rotors], axis=1)


def _unreachable(E4: Array) -> str:
    """The command combination ``E_4`` cannot produce (its left null direction), as text."""
    n = np.linalg.svd(E4)[0][:, -1]
    n = n / n[np.argmax(np.abs(n))]
    terms = [(c, name) for c, name in zip(n, WRENCH_ROWS[COMMAND_ROWS], strict=True) if abs(c) > 1e-6]
    text = ""
    for c, name in terms:
        coef = "" if abs(abs(c) - 1.0) < 1e-12 else f"{abs(c):.3g} "
        text += (" - " if c < 0 else " + ") + coef + name
    return text[3:] if text.startswith(" + ") else "-" + text[3:]


def _check_rank(v: Vehicle) -> None:
    E4 = v.effectiveness()[COMMAND_ROWS]
    s = np.linalg.svd(E4, compute_uv=False)
    rank = int(np.sum(s > RANK_RTOL * s[0])) if s.size and s[0] > 0.0 else 0
    require(rank == 4, "rotor", f"the {v.n_rotors} rotors cannot produce total thrust and all three torques: "
            f"the [Fz, Mx, My, Mz] rows of the effectiveness matrix have rank {rank} < 4 "
            f"({_unreachable(E4)} is zero whatever the rotor thrusts)")


class SubVehicle(NamedTuple):
    """The four rotors of one sub-vehicle (``uav = k``) and its mixing (eq. (16)) about its centre."""

    uav: int
    rotors: tuple[int, ...]  # indices into Vehicle.rotor, in file order
    centre_m: Array  # (3,) the centroid of its rotors (m, body)
    mix: Array  # (4, 4): its rotor thrusts -> [thrust along body z, moments about centre_m]


def sub_vehicles(v: Vehicle) -> tuple[SubVehicle, ...]:
    """The sub-vehicles in increasing ``uav`` order (empty without sub-vehicles)."""
    if not v.has_sub_vehicles:
        return ()
    ids = sorted({r.uav for r in v.rotor if r.uav is not None})
    out = []
    for k in ids:
        idx = tuple(i for i, r in enumerate(v.rotor) if r.uav == k)
        rotors = [v.rotor[i] for i in idx]
        centre = np.mean([r.position_m for r in rotors], axis=0)
        mix = effectiveness(rotors, centre)[COMMAND_ROWS]
        out.append(SubVehicle(k, idx, centre, mix))
    return tuple(out)


def _check_groups(v: Vehicle) -> None:
    given = [r.uav is not None for r in v.rotor]
    if not any(given):
        return
    missing = given.index(False) if not all(given) else -1
    require(missing < 0, f"rotor[{missing}].uav", "given on some rotors but not on this one: give uav on every "
            "rotor (the sub-vehicle allocation, eq. (23)) or on none (minimum-norm rotor thrusts)")
    for sv in sub_vehicles(v):
        first = f"rotor[{sv.rotors[0]}].uav"
        require(len(sv.rotors) == 4, first, f"sub-vehicle {sv.uav} has {len(sv.rotors)} rotors "
                f"(rotor{list(sv.rotors)}); the sub-vehicle allocation (eq. (23)) needs exactly 4")
        s = np.linalg.svd(sv.mix, compute_uv=False)
        require(s[-1] > RANK_RTOL * s[0], first, f"sub-vehicle {sv.uav}'s mixing matrix (eq. (16)) is singular: its "
                "four rotors cannot produce its thrust and three moments independently")


def min_norm_matrix(C: Array, kappa: Array) -> Array:
    """``B = L^-2 C^T (C L^-2 C^T)^-1`` (m, 4) of eq. (25), ``L = diag(kappa)`` (m,).

    ``u = B w`` minimises ``sum kappa_j^2 u_j^2`` subject to ``C u = w``.
    """
    Linv2 = np.diag(1.0 / np.asarray(kappa, float) ** 2)
    return np.asarray(Linv2 @ C.T @ np.linalg.inv(C @ Linv2 @ C.T))


class Allocation(NamedTuple):
    """The two-stage allocation and wrench maps of a vehicle (see the module docstring).

    ``p`` is the size of the intermediate input: ``4 K`` with ``K`` sub-vehicles, else ``n``.
    """

    B: Array  # (p, 4): command [Fz, Mx, My, Mz] -> intermediate input u_c (eq. (25))
    unmix: Array  # (n, p): u_c -> rotor thrusts (blkdiag of the inverse mixing of eq. (16), or I)
    mix: Array  # (p, n): rotor thrusts -> u_c (blkdiag of the mixing of eq. (16), or I)
    config: Array  # (6, p): u_c -> body wrench [F_b, M_b] (eq. (21) with the force rows, or E)


def _sub_vehicle_config(E_k: Array, sv: SubVehicle) -> Array:
    """``G_k`` (6, 4): sub-vehicle ``k``'s ``[thrust, moments about its centre]`` -> body wrench.

    With every axis along body z the force is ``[0, 0, u_1]`` and the torque about the centre
    of mass ``tau + c x F``: the columns of eq. (21), exactly. Otherwise ``E_k M_k^-1``.
    """
    if np.all(E_k[0:2] == 0.0):
        c = sv.centre_m
        G = np.zeros((6, 4))
        G[2, 0] = 1.0
        G[3, 0] = c[1]
        G[4, 0] = -c[0]
        G[3, 1] = 1.0
        G[4, 2] = 1.0
        G[5, 3] = 1.0
        return G
    return np.asarray(E_k @ np.linalg.inv(sv.mix))


def allocation(v: Vehicle) -> Allocation:
    """The allocation of ``v``: eqs. (19)-(25) with sub-vehicles, minimum-norm rotor thrusts without."""
    E = v.effectiveness()
    n = v.n_rotors
    svs = sub_vehicles(v)
    if not svs:
        eye = np.eye(n)
        return Allocation(min_norm_matrix(E[COMMAND_ROWS], np.ones(n)), eye, eye.copy(), E)
    p = 4 * len(svs)
    mix, unmix, G = np.zeros((p, n)), np.zeros((n, p)), np.zeros((6, p))
    for k, sv in enumerate(svs):
        cols = list(sv.rotors)
        mix[4 * k : 4 * k + 4, cols] = sv.mix
        unmix[cols, 4 * k : 4 * k + 4] = np.linalg.inv(sv.mix)
        G[:, 4 * k : 4 * k + 4] = _sub_vehicle_config(E[:, cols], sv)
    B = min_norm_matrix(G[COMMAND_ROWS], np.ones(p))
    return Allocation(B, unmix, mix, G)


def rotor_allocation_matrix(v: Vehicle) -> Array:
    """``A = U B`` (n, 4): the rotor thrusts per unit command ``[Fz, Mx, My, Mz]`` (before clipping)."""
    a = allocation(v)
    return np.asarray(a.unmix @ a.B)


def hover_thrusts_n(v: Vehicle, gravity_m_s2: float) -> Array:
    """Rotor thrusts (n, N) the allocation asks for to hover level: ``[m g, 0, 0, 0]``."""
    return rotor_allocation_matrix(v) @ np.array([v.mass_kg * gravity_m_s2, 0.0, 0.0, 0.0])


def check_hover(v: Vehicle, gravity_m_s2: float) -> None:
    """Raise :class:`ConfigError` (naming the limiting rotor's limit) unless the allocation's
    hover thrusts lie within every rotor's ``[thrust_min_n, thrust_max_n]``."""
    f = hover_thrusts_n(v, gravity_m_s2)
    lo, hi = v.thrust_min_n, v.thrust_max_n
    weight = v.mass_kg * gravity_m_s2
    over = f - hi
    under = lo - f
    i = int(np.argmax(np.maximum(over, under)))
    if over[i] > HOVER_TOL_N:
        raise ConfigError(f"rotor[{i}].thrust_max_n: the vehicle cannot hover within its limits: hovering "
                          f"(m g = {weight:.4g} N) needs {f[i]:.4g} N on rotor[{i}], above its "
                          f"thrust_max_n = {hi[i]:g} N")
    if under[i] > HOVER_TOL_N:
        raise ConfigError(f"rotor[{i}].thrust_min_n: the vehicle cannot hover within its limits: hovering "
                          f"(m g = {weight:.4g} N) needs {f[i]:.4g} N on rotor[{i}], below its "
                          f"thrust_min_n = {lo[i]:g} N")


class AxisAuthority(NamedTuple):
    """What the rotors can add along one commanded axis at hover before one reaches a limit."""

    axis: str  # "Fz", "Mx", "My" or "Mz"
    up: float  # N or N m, along +axis
    down: float  # N or N m, along -axis
    up_per_inertia: float  # m/s^2 (Fz: per kg) or rad/s^2 (torques: per the axis's inertia)
    down_per_inertia: float
    unit: str  # of up and down
    per_inertia_unit: str


def _reach(f0: Array, d: Array, lo: Array, hi: Array) -> float:
    """How far ``f0 + t d`` goes (t >= 0) before one rotor leaves ``[lo, hi]``."""
    t = math.inf
    for f, di, a, b in zip(f0, d, lo, hi, strict=True):
        if di > 0.0:
            t = min(t, (b - f) / di)
        elif di < 0.0:
            t = min(t, (a - f) / di)
    return max(t, 0.0)


def hover_authority(v: Vehicle, gravity_m_s2: float) -> tuple[tuple[AxisAuthority, ...], float]:
    """Each commanded axis's authority at hover through the vehicle's allocation (the command
    moved along one axis alone until a rotor reaches a limit), and the condition number of the
    commanded rows of the effectiveness matrix (how unevenly the rotors reach the four axes)."""
    A = rotor_allocation_matrix(v)
    f0 = A @ np.array([v.mass_kg * gravity_m_s2, 0.0, 0.0, 0.0])
    lo, hi = v.thrust_min_n, v.thrust_max_n
    J = np.diag(v.inertia)
    out = []
    for a, name in enumerate(WRENCH_ROWS[COMMAND_ROWS]):
        up, down = _reach(f0, A[:, a], lo, hi), _reach(f0, -A[:, a], lo, hi)
        scale = v.mass_kg if a == 0 else float(J[a - 1])
        unit, per = ("N", "m/s^2") if a == 0 else ("N m", "rad/s^2")
        out.append(AxisAuthority(name, up, down, up / scale, down / scale, unit, per))
    return tuple(out), float(np.linalg.cond(v.effectiveness()[COMMAND_ROWS]))


def _short_of(v: Vehicle, gravity_m_s2: float, limits: Mapping[str, float]) -> list[str]:
    """The axes whose authority at hover is below ``limits``, as text."""
    axes, _ = hover_authority(v, gravity_m_s2)
    out = []
    for ax in axes:
        limit = limits["Fz" if ax.axis == "Fz" else "M"]
        for sign, value, per in (("+", ax.up, ax.up_per_inertia), ("-", ax.down, ax.down_per_inertia)):
            if per < limit:
                out.append(f"{sign}{ax.axis}: {value:.3g} {ax.unit} ({per:.3g} {ax.per_inertia_unit}, "
                           f"below {limit:g})")
    return out


def check_authority(v: Vehicle, gravity_m_s2: float) -> None:
    """Raise :class:`ConfigError` naming the axis and the number unless the rotors can hold
    hover with a margin on every commanded axis (:data:`REFUSED_BELOW`)."""
    short = _short_of(v, gravity_m_s2, REFUSED_BELOW)
    if short:
        raise ConfigError(f"rotor: the vehicle cannot hold hover with a margin: at hover the rotors can add "
                          f"only {'; '.join(short)}")


def authority_warnings(v: Vehicle, gravity_m_s2: float = STANDARD_GRAVITY_M_S2) -> list[str]:
    """The axes on which ``v``'s authority at hover is marginal (:data:`MARGINAL_BELOW`), as
    one line each (empty when none is)."""
    return [f"vehicle {v.name}: marginal control authority at hover: {s}"
            for s in _short_of(v, gravity_m_s2, MARGINAL_BELOW)]


def describe(v: Vehicle, gravity_m_s2: float = STANDARD_GRAVITY_M_S2) -> dict[str, Any]:
    """Every field of ``v`` spelled out (defaults included), plus what follows from it: the
    effectiveness matrix, the allocation kind and the hover thrusts. JSON-ready."""
    E = v.effectiveness()
    return {
        "name": v.name,
        "mass_kg": v.mass_kg,
        "inertia_kg_m2": [list(row) for row in v.inertia_kg_m2],
        "drag_n_per_m_s": list(v.drag_n_per_m_s),
        "rotor": [{"position_m": list(r.position_m), "axis": list(r.axis), "spin": r.spin,
                   "torque_per_thrust_m": r.torque_per_thrust_m, "thrust_min_n": r.thrust_min_n,
                   "thrust_max_n": r.thrust_max_n, "uav": r.uav} for r in v.rotor],
        "control": dict(v.control),
        "pwm_min_us": v.pwm_min_us,
        "pwm_max_us": v.pwm_max_us,
        "n_rotors": v.n_rotors,
        "allocation": ("sub-vehicles (eqs. (19)-(25))" if v.has_sub_vehicles
                       else "minimum-norm rotor thrusts (W = I)"),
        "effectiveness": {row: E[i].tolist() for i, row in enumerate(WRENCH_ROWS)},
        "hover_gravity_m_s2": gravity_m_s2,
        "hover_thrusts_n": hover_thrusts_n(v, gravity_m_s2).tolist(),
        "units": {"mass_kg": "kg", "inertia_kg_m2": "kg m^2", "drag_n_per_m_s": "N s/m", "position_m": "m",
                  "torque_per_thrust_m": "m", "thrust_min_n": "N", "thrust_max_n": "N",
                  "pwm_min_us": "µs", "pwm_max_us": "µs",
                  "effectiveness": "N/N (force rows), N m/N (torque rows)", "hover_thrusts_n": "N"},
    }
