"""Parameters of the estimation models: the physical constants and the estimator's tuning.

* :class:`ModelParams` holds what the estimators assume about the lumped rigid body (SPEC §2):
  mass, inertia, gravity and the sample time. The experiment layer fills it from the plant's
  configuration, so that truth and model agree unless a study wants them not to.
* :class:`EstimatorConfig` holds the filter's tuning (SPEC §7, §7b; the paper's Table II): the
  observer gain ``delta``, the sigma-point parameters and, per model mode, the diagonals of the
  continuous process noise ``Q`` (discretised as ``Q_k = Q T``, paper below eq. (42)), of the
  measurement noise ``R`` and of the initial covariance ``P0``. It reads from TOML through
  :mod:`qukf.configio`; every field is validated.
* :class:`FaultConfig` (``EstimatorConfig.faults``) holds how the estimators protect
  themselves (SPEC §10): a chi-square gate per measurement group, the number of consecutive
  rejections after which a group's states are reset to the measurement, and what a
  non-finite sample in a stream does.

The error state the diagonals refer to (18 numbers; the paper's constant ``1`` is not part of
it, see :mod:`qukf.models.transport`):
``[phi (3) rad, r (3) m, v (3) m/s, omega (3) rad/s, w_force (3) N, w_torque (3) N m]``,
where ``w`` is ``Upsilon`` in the paper mode and ``[F_h (world), M_h (body)]`` in the coupled
mode. The measurement residual (9 numbers) is ``[attitude (3) rad, position (3) m,
rate (3) rad/s]``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from qukf.configio import ConfigError, positive, require

Array = NDArray[np.float64]
Mode = Literal["paper", "coupled"]
MODES: tuple[Mode, ...] = ("paper", "coupled")
Tuning = Literal["paper", "consistent"]
TUNINGS: tuple[Tuning, ...] = ("paper", "consistent")

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

# The measurement groups of y = [q, r, omega]: their residual dimensions are 3 each.
GROUP_NAMES: tuple[str, str, str] = ("attitude", "position", "rate")
GROUP_DOF = 3
# Default gate: the 99.9 % quantile of chi-square with 3 degrees of freedom (NIS 16.27).
DEFAULT_GATE_PROBABILITY = 0.999
# Default number of consecutive rejections of a group before its states are reset (0.1 s at 100 Hz).
DEFAULT_RESET_AFTER = 10

# An inertia matrix is accepted as symmetric when |J - J^T| is below this, relative to |J|.
INERTIA_SYMMETRY_RTOL = 1e-12


@dataclass(frozen=True)
class ModelParams:
    """Physical constants the estimation models assume (SPEC §2, Section V-A of the paper).

    mass_kg : total mass ``m_s`` of the lumped system, kg.
    inertia : ``J`` about the centre of mass in the body frame, kg m^2, a symmetric positive
        definite 3x3 given as rows; need not be diagonal.
    g : gravity, m/s^2, along ``-E_z`` of the world.
    T : sample time of the filter, s.
    """

    mass_kg: float = 3.49
    inertia: Mat3 = ((3.227, 0.0, 0.0), (0.0, 0.061, 0.0), (0.0, 0.0, 3.277))
    g: float = 9.81
    T: float = 0.01

    def __post_init__(self) -> None:
        J = np.array(self.inertia, dtype=np.float64)
        require(J.shape == (3, 3), "inertia", f"must be 3x3, got shape {J.shape}")
        # Accept any nested sequence or array, but store plain tuples (hashable, TOML-ready).
        object.__setattr__(self, "inertia", tuple(tuple(float(v) for v in row) for row in J))
        positive(self.mass_kg, "mass_kg")
        positive(self.T, "T")
        require(math.isfinite(self.g) and self.g >= 0.0, "g", f"must be finite and >= 0, got {self.g!r}")
        require(bool(np.all(np.isfinite(J))), "inertia", "must be finite")
        require(bool(np.allclose(J, J.T, rtol=0.0, atol=INERTIA_SYMMETRY_RTOL * np.abs(J).max())),
                "inertia", "must be symmetric")
        require(bool(np.all(np.linalg.eigvalsh(J) > 0.0)), "inertia", "must be positive definite")

    @property
    def J(self) -> Array:
        """The inertia matrix (3, 3), kg m^2, body frame."""
        return np.array(self.inertia, dtype=np.float64)


def _positive_triples(obj: object) -> None:
    """Every field of ``obj`` is a triple of finite positive numbers."""
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        require(len(value) == 3, f.name, f"must have 3 elements, got {len(value)}")
        for i, v in enumerate(value):
            positive(v, f"{f.name}[{i}]")


@dataclass(frozen=True)
class NoiseConfig:
    """Noise and initial-covariance diagonals of one model mode, per axis.

    Defaults are the paper's Table II (the paper mode). ``q_*`` are the continuous process
    noise densities (per second: ``Q_k = Q T``), ``r_*`` the measurement variances, ``p0_*``
    the initial variances. ``*_force`` / ``*_torque`` refer to the first / last three wrench
    states: ``Upsilon``'s in the paper mode, ``F_h`` (N, world) and ``M_h`` (N m, body) in the
    coupled mode.
    """

    q_rot: Vec3 = (1e-4, 1e-4, 1e-4)  # rad^2/s
    q_pos: Vec3 = (1e-4, 1e-4, 1e-4)  # m^2/s
    q_vel: Vec3 = (1e-1, 1e-1, 1e-1)  # (m/s)^2/s
    q_angvel: Vec3 = (1e-3, 1e-3, 1e-3)  # (rad/s)^2/s
    q_force: Vec3 = (1e-2, 1e-2, 1e-2)  # N^2/s
    q_torque: Vec3 = (1e-2, 1e-2, 1e-2)  # (N m)^2/s
    r_att: Vec3 = (1e-4, 1e-4, 1e-4)  # rad^2
    r_pos: Vec3 = (1e-4, 1e-4, 1e-4)  # m^2
    r_rate: Vec3 = (1e-3, 1e-3, 1e-3)  # (rad/s)^2
    p0_rot: Vec3 = (1e-4, 1e-4, 1e-4)  # rad^2
    p0_pos: Vec3 = (1e-2, 1e-2, 1e-2)  # m^2
    p0_vel: Vec3 = (1e-2, 1e-2, 1e-2)  # (m/s)^2
    p0_angvel: Vec3 = (1e-2, 1e-2, 1e-2)  # (rad/s)^2
    p0_force: Vec3 = (1.0, 1.0, 1.0)  # N^2
    p0_torque: Vec3 = (1.0, 1.0, 1.0)  # (N m)^2

    def __post_init__(self) -> None:
        _positive_triples(self)

    def q_continuous(self) -> Array:
        """Diagonal of the continuous process noise ``Q`` (18,), in error-state order, per s."""
        return np.concatenate([self.q_rot, self.q_pos, self.q_vel, self.q_angvel,
                               self.q_force, self.q_torque])

    def q_discrete(self, T: float) -> Array:
        """The per-step process noise ``Q_k = Q T`` (18, 18) for the sample time ``T`` (s)."""
        return np.diag(self.q_continuous() * T)

    def r_matrix(self) -> Array:
        """Measurement noise ``R`` (9, 9): attitude, position, body rate."""
        return np.diag(np.concatenate([self.r_att, self.r_pos, self.r_rate]))

    def p0_matrix(self) -> Array:
        """Initial error-state covariance ``P0`` (18, 18)."""
        return np.diag(np.concatenate([self.p0_rot, self.p0_pos, self.p0_vel, self.p0_angvel,
                                       self.p0_force, self.p0_torque]))


@dataclass(frozen=True)
class CoupledNoiseConfig(NoiseConfig):
    """:class:`NoiseConfig` with the coupled mode's starting points (SPEC §7b).

    Velocity and rate are nearly deterministic once the wrench drives them; the wrench is a
    random walk. ``R`` and ``P0`` are Table II's.
    """

    q_vel: Vec3 = (1e-4, 1e-4, 1e-4)  # (m/s)^2/s
    q_angvel: Vec3 = (1e-4, 1e-4, 1e-4)  # (rad/s)^2/s
    q_force: Vec3 = (1e-1, 1e-1, 1e-1)  # N^2/s
    q_torque: Vec3 = (1e-3, 1e-3, 1e-3)  # (N m)^2/s


@dataclass(frozen=True)
class FaultConfig:
    """Outlier gates, resets and the stream behaviour of the estimators (SPEC §10).

    gate_probability : per group (attitude, position, rate), the probability of the
        chi-square gate on the group's normalised innovation squared
        ``NIS_g = nu_g^T S_gg^-1 nu_g`` (3 degrees of freedom): a group whose NIS exceeds
        ``chi2.ppf(p, 3)`` is rejected (left out of the update) and counted. ``1.0`` turns
        the gate off. Default 0.999, the threshold 16.27.
    reset_after : after this many consecutive rejections of a group (a persistent jump, not a
        spike), the group's states are reset to the measurement (attitude -> ``q_wb``,
        position -> ``r_w``, rate -> ``omega_b``), their covariance rows and columns to ``R``'s
        block with zero cross terms. ``0``: never reset.
    strict : what a non-finite ``u`` or ``y`` does. False (default, the stream behaviour): the
        sample is skipped (a non-finite input is replaced by the last finite one, a
        non-finite measurement group is left out of the update) and counted; True: it raises
        a ``ValueError`` naming the argument, the state unchanged.
    """

    gate_probability: Vec3 = (DEFAULT_GATE_PROBABILITY,) * 3
    reset_after: int = DEFAULT_RESET_AFTER
    strict: bool = False

    def __post_init__(self) -> None:
        require(len(self.gate_probability) == len(GROUP_NAMES), "gate_probability",
                f"must have {len(GROUP_NAMES)} elements, one per group {list(GROUP_NAMES)}, "
                f"got {len(self.gate_probability)}")
        for name, p in zip(GROUP_NAMES, self.gate_probability, strict=True):
            require(math.isfinite(p) and 0.0 < p <= 1.0, "gate_probability",
                    f"must lie in (0, 1] (1: no gate), got {p!r} for the {name} group")
        require(isinstance(self.reset_after, int) and not isinstance(self.reset_after, bool)
                and self.reset_after >= 0, "reset_after",
                f"must be an integer >= 0 (0: never reset), got {self.reset_after!r}")
        require(isinstance(self.strict, bool), "strict", f"must be true or false, got {self.strict!r}")

    def gates(self) -> Array:
        """The NIS thresholds (3,) of the groups, ``chi2.ppf(p, 3)``; ``inf`` where ``p = 1``."""
        # chi2.ppf(p, k) is 2 gammaincinv(k / 2, p), bit for bit; scipy.special is imported
        # here, not at module level, to keep it (and scipy.stats) out of the start-up time.
        from scipy.special import gammaincinv

        p = np.asarray(self.gate_probability, dtype=np.float64)
        return np.asarray(2.0 * gammaincinv(0.5 * GROUP_DOF, p), dtype=np.float64)


@dataclass(frozen=True)
class EstimatorConfig:
    """Tuning of the four estimators (SPEC §7, §7b; Table II).

    delta : observer gain of the paper mode, ``Gamma = delta chi_dot``, ``A = delta M^-1``
        (eq. (36)); unused by the coupled mode.
    alpha, beta, kappa : sigma-point parameters, the paper's ``phi, gamma, sigma`` (eq. (52)).
    paper, coupled : the noise diagonals of each mode.
    faults : gates, resets and the stream behaviour (:class:`FaultConfig`).
    """

    delta: float = 72.0
    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 0.0
    paper: NoiseConfig = field(default_factory=NoiseConfig)
    coupled: CoupledNoiseConfig = field(default_factory=CoupledNoiseConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)

    def __post_init__(self) -> None:
        positive(self.delta, "delta")
        positive(self.alpha, "alpha")
        require(math.isfinite(self.beta), "beta", f"must be finite, got {self.beta!r}")
        require(math.isfinite(self.kappa), "kappa", f"must be finite, got {self.kappa!r}")
        # The sigma-point spread c = alpha^2 (n + kappa) must be > 0 for the 18-dim error state.
        require(18 + self.kappa > 0.0, "kappa", f"must be > -18 (the error-state size), got {self.kappa!r}")

    @staticmethod
    def tuned(tuning: Tuning, base: EstimatorConfig | None = None) -> EstimatorConfig:
        """``base`` (default: the defaults) with the noise of the named tuning (:data:`TUNINGS`).

        ``"paper"``: ``base`` itself (Table II for the paper mode, SPEC §7b's starting points
        for the coupled mode). ``"consistent"``: :data:`CONSISTENT_PAPER` and
        :data:`CONSISTENT_COUPLED`, chosen so that NEES and NIS match their chi-square
        statistics on the default scenario (see :mod:`qukf.experiments.consistency`).
        """
        cfg = base if base is not None else EstimatorConfig()
        if tuning == "paper":
            return cfg
        if tuning == "consistent":
            return dataclasses.replace(cfg, paper=CONSISTENT_PAPER, coupled=CONSISTENT_COUPLED)
        raise ConfigError(f"tuning: must be one of {list(TUNINGS)}, got {tuning!r}")

    def noise(self, mode: Mode) -> NoiseConfig:
        """The noise diagonals of ``mode`` ("paper" or "coupled")."""
        if mode == "paper":
            return self.paper
        if mode == "coupled":
            return self.coupled
        raise ConfigError(f"mode: must be one of {list(MODES)}, got {mode!r}")


# The consistent tuning (EstimatorConfig.tuned("consistent")), calibrated on the default
# scenario with `qukf consistency` (50 runs, seed 0) so that the time-averaged NEES of the full
# state and of the wrench come out near their dimensions (18 and 6); the README gives the
# numbers. Step by step it cannot be consistent there: the truth has no process noise, so any
# Q > 0 makes the filter conservative where the wrench is steady, while the wrench's 1 s ramps
# are far from a random walk and make it overconfident there.
#
# Coupled mode: the truth's attitude, position, velocity and rate follow the model exactly (the
# plant is deterministic, the rotor speeds exact), so their Q is tiny, only to keep P well
# conditioned. The wrench's Q is 0.3 times the scenario's mean squared wrench rate per axis,
# (1/t_end) int (d tau/dt)^2 dt, where a raised-cosine ramp of height h adds pi^2 h^2 / 8 per
# second of ramp (x, y: 0.24 N^2/s, z: 0.076 N^2/s; M_z: 2.4e-3 (N m)^2/s, M_x, M_y: none).
# P0 is R for the measured states (the filter starts from a measurement) and small for the
# velocity and the wrench (the system starts at rest, untouched).
CONSISTENT_KINEMATIC_Q = (1e-8, 1e-8, 1e-8)
CONSISTENT_COUPLED = CoupledNoiseConfig(
    q_rot=CONSISTENT_KINEMATIC_Q, q_pos=CONSISTENT_KINEMATIC_Q, q_vel=CONSISTENT_KINEMATIC_Q,
    q_angvel=CONSISTENT_KINEMATIC_Q,
    q_force=(0.072, 0.072, 0.0228), q_torque=(3e-7, 3e-7, 7.2e-4),
    p0_pos=(1e-4, 1e-4, 1e-4), p0_vel=(1e-4, 1e-4, 1e-4), p0_angvel=(1e-3, 1e-3, 1e-3),
    p0_force=(1e-2, 1e-2, 1e-2), p0_torque=(1e-2, 1e-2, 1e-2))
# Paper mode: its velocity and rate models lack the human wrench, so their Q must stay large
# enough to cover it; Table II's Q divided by 10 balances the two, with the same P0 as above
# for the measured states.
CONSISTENT_PAPER = NoiseConfig(
    q_rot=(1e-5, 1e-5, 1e-5), q_pos=(1e-5, 1e-5, 1e-5), q_vel=(1e-2, 1e-2, 1e-2), q_angvel=(1e-4, 1e-4, 1e-4),
    q_force=(1e-3, 1e-3, 1e-3), q_torque=(1e-3, 1e-3, 1e-3),
    p0_pos=(1e-4, 1e-4, 1e-4), p0_angvel=(1e-3, 1e-3, 1e-3))
