"""Parameters of the estimation models: the physical constants and the estimators' tuning.

* :class:`ModelParams` holds what the estimators assume about the rigid body: mass,
  inertia, linear drag, gravity and the sample time. The experiment layer fills it from the
  vehicle, so that truth and model agree unless a study wants them not to.
* :class:`EstimatorConfig` holds the tuning (the paper's Table II): the observer
  gain ``delta``, the sigma-point parameters, and *overrides* of what the models and sensors
  declare. Each model declares its state's blocks once with their default initial standard
  deviation and process noise (:mod:`qukf.models.paper`, :mod:`qukf.models.coupled`), each
  sensor its default noise (:mod:`qukf.sensors`); the configuration names blocks and sensors to
  change them, and nothing else spells out a noise diagonal. In TOML::

      [estimator.coupled.q]          # continuous process-noise density per block, per second
      F_h = [0.2, 0.2, 0.2]          # N^2/s (Q_k = Q dt)
      [estimator.coupled.sigma0]     # initial standard deviation per block
      M_h = [0.5, 0.5, 0.5]          # N m
      [estimator.sensors.position]   # the filters' belief about a sensor
      variance = [1e-4, 1e-4, 1e-4]  # m^2, its R block
      gate_probability = 0.999       # its chi-square gate (1: none)

* :class:`FaultConfig` (``EstimatorConfig.faults``): the resets of persistently rejected
  sensors and what a non-finite sample in a stream does.

Blocks and sensors are checked against the model and the sensor set an estimator is built with
(an unknown name is refused, naming it).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from qukf.configio import ConfigError, positive, require
from qukf.vehicles import STANDARD_GRAVITY_M_S2, TRANSPORT, Vehicle, preset

Array = NDArray[np.float64]
Mode = Literal["paper", "coupled"]
MODES: tuple[Mode, ...] = ("paper", "coupled")
Tuning = Literal["paper", "consistent"]
TUNINGS: tuple[Tuning, ...] = ("paper", "consistent")

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

# Default number of consecutive rejections of a sensor before its states are reset (0.1 s at 100 Hz).
DEFAULT_RESET_AFTER = 10
DEFAULT_GATE_PROBABILITY = 0.999

# An inertia matrix is accepted as symmetric when |J - J^T| is below this, relative to |J|.
INERTIA_SYMMETRY_RTOL = 1e-12

# The vehicle whose numbers are ModelParams' defaults: the transport preset's file, read once here.
_DEFAULT_VEHICLE = preset(TRANSPORT)


@dataclass(frozen=True)
class ModelParams:
    """Physical constants the estimation models assume (Section V-A of the paper). The defaults
    are the transport preset's (its vehicle file, :mod:`qukf.vehicles`), with standard gravity
    and a 100 Hz filter.

    mass_kg : total mass ``m`` of the rigid body, kg.
    inertia : ``J`` about the centre of mass in the body frame, kg m^2, a symmetric positive
        definite 3x3 given as rows; need not be diagonal.
    gravity_m_s2 : gravity, m/s^2, along ``-E_z`` of the world.
    sample_time_s : the filter's fixed-rate step, s (the asynchronous API takes any interval).
    drag_n_per_m_s : linear drag per body axis, ``F_drag_b = -drag * v_b`` (N per m/s).
    """

    mass_kg: float = _DEFAULT_VEHICLE.mass_kg
    inertia: Mat3 = _DEFAULT_VEHICLE.inertia_kg_m2
    gravity_m_s2: float = STANDARD_GRAVITY_M_S2
    sample_time_s: float = 0.01
    drag_n_per_m_s: Vec3 = _DEFAULT_VEHICLE.drag_n_per_m_s

    def __post_init__(self) -> None:
        J = np.array(self.inertia, dtype=np.float64)
        require(J.shape == (3, 3), "inertia", f"must be 3x3, got shape {J.shape}")
        # Accept any nested sequence or array, but store plain tuples (hashable, TOML-ready).
        object.__setattr__(self, "inertia", tuple(tuple(float(v) for v in row) for row in J))
        object.__setattr__(self, "drag_n_per_m_s", tuple(float(v) for v in self.drag_n_per_m_s))
        positive(self.mass_kg, "mass_kg")
        positive(self.sample_time_s, "sample_time_s")
        require(math.isfinite(self.gravity_m_s2) and self.gravity_m_s2 >= 0.0, "gravity_m_s2",
                f"must be finite and >= 0, got {self.gravity_m_s2!r}")
        require(bool(np.all(np.isfinite(J))), "inertia", "must be finite")
        require(bool(np.allclose(J, J.T, rtol=0.0, atol=INERTIA_SYMMETRY_RTOL * np.abs(J).max())),
                "inertia", "must be symmetric")
        require(bool(np.all(np.linalg.eigvalsh(J) > 0.0)), "inertia", "must be positive definite")
        require(len(self.drag_n_per_m_s) == 3, "drag_n_per_m_s", f"must have 3 numbers, got {self.drag_n_per_m_s}")
        for i, d in enumerate(self.drag_n_per_m_s):
            require(math.isfinite(d) and d >= 0.0, f"drag_n_per_m_s[{i}]", f"must be finite and >= 0, got {d!r}")

    @classmethod
    def from_vehicle(cls, vehicle: Vehicle, gravity_m_s2: float, sample_time_s: float,
                     drag_n_per_m_s: Sequence[float] | None = None) -> ModelParams:
        """What the estimators assume of ``vehicle``: its mass (kg), inertia (kg m^2, body
        frame) and linear drag (N per m/s, body axes; ``drag_n_per_m_s`` overrides it, as a
        calibration does), with gravity (m/s^2) and the filter's step (s) of the run."""
        drag = vehicle.drag_n_per_m_s if drag_n_per_m_s is None else drag_n_per_m_s
        return cls(mass_kg=vehicle.mass_kg, inertia=vehicle.inertia_kg_m2, gravity_m_s2=gravity_m_s2,
                   sample_time_s=sample_time_s, drag_n_per_m_s=tuple(drag))  # type: ignore[arg-type]

    @property
    def J(self) -> Array:
        """The inertia matrix (3, 3), kg m^2, body frame."""
        return np.array(self.inertia, dtype=np.float64)

    @property
    def drag(self) -> Array:
        """The linear drag per body axis (3,), N per m/s."""
        return np.array(self.drag_n_per_m_s, dtype=np.float64)


def _positive_values(table: dict[str, tuple[float, ...]], where: str) -> None:
    for name, values in table.items():
        require(len(values) > 0, f"{where}.{name}", "must have at least one number")
        for i, v in enumerate(values):
            positive(v, f"{where}.{name}[{i}]")


@dataclass(frozen=True)
class ModelNoise:
    """Overrides, by block name, of a model's declared process noise and initial spread.

    q : continuous process-noise density per error component of the block (its unit^2 per
        second; ``Q_k = Q dt``, paper below eq. (42)).
    sigma0 : initial standard deviation per error component (``P0 = diag(sigma0^2)``).
    """

    q: dict[str, tuple[float, ...]] = field(default_factory=dict)
    sigma0: dict[str, tuple[float, ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "q", {k: tuple(float(x) for x in v) for k, v in self.q.items()})
        object.__setattr__(self, "sigma0", {k: tuple(float(x) for x in v) for k, v in self.sigma0.items()})
        _positive_values(self.q, "q")
        _positive_values(self.sigma0, "sigma0")


@dataclass(frozen=True)
class SensorNoise:
    """The filters' belief about one sensor.

    variance : its noise variance per residual component (the unit's squared: m^2, rad^2,
        (rad/s)^2, ...), its block of ``R``; None keeps the sensor's declared default.
    gate_probability : the chi-square gate on its normalised innovation squared
        ``NIS = nu^T S^-1 nu`` (degrees of freedom: its residual dimension): a sample whose NIS
        exceeds ``chi2.ppf(p, dof)`` is rejected (left out of the update) and counted.
        ``1.0`` turns the gate off. Default 0.999 (16.27 for 3 dof).
    """

    variance: tuple[float, ...] | None = None
    gate_probability: float = DEFAULT_GATE_PROBABILITY

    def __post_init__(self) -> None:
        if self.variance is not None:
            object.__setattr__(self, "variance", tuple(float(v) for v in self.variance))
            for i, v in enumerate(self.variance):
                positive(v, f"variance[{i}]")
        p = self.gate_probability
        require(math.isfinite(p) and 0.0 < p <= 1.0, "gate_probability", f"must lie in (0, 1] (1: no gate), got {p!r}")


@dataclass(frozen=True)
class FaultConfig:
    """Resets and the stream behaviour of the estimators.

    reset_after : after this many consecutive rejections of a sensor (a persistent jump, not a
        spike), the states it measures are reset to its measurement (attitude -> ``q_wb``,
        position -> ``r_w``, rate -> ``omega_b``), their covariance rows and columns to its
        ``R`` block with zero cross terms. ``0``: never reset.
    strict : what a non-finite ``u`` or ``y`` does. False (default, the stream behaviour): the
        sample is skipped (a non-finite input is replaced by the last finite one, a
        non-finite sensor's sample is left out of the update) and counted; True: it raises a
        ``ValueError`` naming the argument, the state unchanged.
    """

    reset_after: int = DEFAULT_RESET_AFTER
    strict: bool = False

    def __post_init__(self) -> None:
        require(isinstance(self.reset_after, int) and not isinstance(self.reset_after, bool)
                and self.reset_after >= 0, "reset_after",
                f"must be an integer >= 0 (0: never reset), got {self.reset_after!r}")
        require(isinstance(self.strict, bool), "strict", f"must be true or false, got {self.strict!r}")


# The QUKF prediction's two forms (EstimatorConfig.sigma): the linear tail in closed form, or
# every sigma point through the model.
SIGMA_FORMS = ("reduced", "full")


@dataclass(frozen=True)
class EstimatorConfig:
    """Tuning of the estimators (Table II).

    delta : observer gain of the paper model, ``Gamma = delta chi_dot``, ``A = delta M^-1``
        (eq. (36)); unused by the coupled model.
    alpha, beta, kappa : sigma-point parameters, the paper's ``phi, gamma, sigma`` (eq. (52)).
    sigma : how the QUKF's predictions treat the model's linear tail (the wrench, the observer
        state, the IMU biases: blocks in which the step is affine). ``"reduced"`` (default): in
        closed form, with sigma points only along the other directions; ``"full"``: all
        ``2n + 1`` sigma points through the model. The same filter to round-off
        (:func:`qukf.filters.ukf_core.ukf_predict_end`); ``"full"`` is the reference.
    paper, coupled : each model's overrides of its declared noise (:class:`ModelNoise`).
    sensors : the filters' belief about each sensor, by name (:class:`SensorNoise`).
    faults : resets and the stream behaviour (:class:`FaultConfig`).
    """

    delta: float = 72.0
    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 0.0
    sigma: str = "reduced"
    paper: ModelNoise = field(default_factory=ModelNoise)
    coupled: ModelNoise = field(default_factory=ModelNoise)
    sensors: dict[str, SensorNoise] = field(default_factory=dict)
    faults: FaultConfig = field(default_factory=FaultConfig)

    def __post_init__(self) -> None:
        positive(self.delta, "delta")
        positive(self.alpha, "alpha")
        require(math.isfinite(self.beta), "beta", f"must be finite, got {self.beta!r}")
        require(math.isfinite(self.kappa), "kappa", f"must be finite, got {self.kappa!r}")
        require(self.sigma in SIGMA_FORMS, "sigma", f"must be one of {list(SIGMA_FORMS)}, got {self.sigma!r}")

    @staticmethod
    def tuned(tuning: Tuning, base: EstimatorConfig | None = None) -> EstimatorConfig:
        """``base`` (default: the defaults) with the noise of the named tuning (:data:`TUNINGS`).

        ``"paper"``: ``base`` itself (Table II for the paper model, the coupled model's own starting
        points). ``"consistent"``: :data:`CONSISTENT_PAPER` and
        :data:`CONSISTENT_COUPLED`, chosen so that NEES and NIS match their chi-square
        statistics on the default scenario (see :mod:`qukf.evaluation.consistency`).
        """
        cfg = base if base is not None else EstimatorConfig()
        if tuning == "paper":
            return cfg
        if tuning == "consistent":
            return dataclasses.replace(cfg, paper=CONSISTENT_PAPER, coupled=CONSISTENT_COUPLED)
        raise ConfigError(f"tuning: must be one of {list(TUNINGS)}, got {tuning!r}")

    def noise(self, mode: str) -> ModelNoise:
        """The noise overrides of the model ``mode`` ("paper" or "coupled")."""
        if mode == "paper":
            return self.paper
        if mode == "coupled":
            return self.coupled
        raise ConfigError(f"mode: must be one of {list(MODES)}, got {mode!r}")

    def sensor_variance(self) -> dict[str, tuple[float, ...]]:
        """The configured variances by sensor name (the rest keep their declared default)."""
        return {k: v.variance for k, v in self.sensors.items() if v.variance is not None}

    def gate_probabilities(self) -> dict[str, float]:
        """The gate probability of every configured sensor."""
        return {k: v.gate_probability for k, v in self.sensors.items()}


# The consistent tuning (EstimatorConfig.tuned("consistent")), calibrated on the default
# scenario with `qukf consistency` (50 runs, seed 0) so that the time-averaged NEES of the full
# state and of the wrench come out near their dimensions (18 and 6); the README gives the
# numbers. Step by step it cannot be consistent there: the truth has no process noise, so any
# Q > 0 makes the filter conservative where the wrench is steady, while the wrench's 1 s ramps
# are far from a random walk and make it overconfident there.
#
# Coupled model: the truth's attitude, position, velocity and rate follow the model exactly
# (the plant is deterministic, the rotor speeds exact), so their Q is tiny, only to keep P well
# conditioned. The wrench's Q is 0.3 times the scenario's mean squared wrench rate per axis,
# (1/t_end) int (d tau/dt)^2 dt, where a raised-cosine ramp of height h adds pi^2 h^2 / 8 per
# second of ramp (x, y: 0.24 N^2/s, z: 0.076 N^2/s; M_z: 2.4e-3 (N m)^2/s, M_x, M_y: none).
# sigma0 is R's for the measured states (the filter starts from a measurement) and small for
# the velocity and the wrench (the system starts at rest, untouched).
CONSISTENT_KINEMATIC_Q = (1e-8, 1e-8, 1e-8)
CONSISTENT_COUPLED = ModelNoise(
    q={"q_wb": CONSISTENT_KINEMATIC_Q, "r_w": CONSISTENT_KINEMATIC_Q, "v_w": CONSISTENT_KINEMATIC_Q,
       "omega_b": CONSISTENT_KINEMATIC_Q, "F_h": (0.072, 0.072, 0.0228), "M_h": (3e-7, 3e-7, 7.2e-4)},
    sigma0={"r_w": (1e-2,) * 3, "v_w": (1e-2,) * 3, "omega_b": (math.sqrt(1e-3),) * 3, "F_h": (0.1,) * 3,
            "M_h": (0.1,) * 3})
# Paper model: its velocity and rate models lack the human wrench, so their Q must stay large
# enough to cover it; Table II's Q divided by 10 balances the two, with the same sigma0 as above
# for the measured states.
CONSISTENT_PAPER = ModelNoise(
    q={"q_wb": (1e-5,) * 3, "r_w": (1e-5,) * 3, "v_w": (1e-2,) * 3, "omega_b": (1e-4,) * 3,
       "upsilon_f": (1e-3,) * 3, "upsilon_m": (1e-3,) * 3},
    sigma0={"r_w": (1e-2,) * 3, "omega_b": (math.sqrt(1e-3),) * 3})
