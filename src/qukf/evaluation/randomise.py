"""A randomised run of ``qukf campaign --randomise``: what it flies, drawn from its generator.

:func:`draw_run` takes a base configuration (the campaign's: vehicle, sensor set, duration,
tuning) and one seeded :class:`numpy.random.Generator` and returns the configuration and the
human-wrench scenario of one run, and a JSON-ready description of every number it drew. Each
draw is a named range below; the generator is the only source, and it is drawn in a fixed
order (the vehicle, the sensor noise, the faults, the initial error, then the wrench profile,
whose number of draws varies, last), so a run is the same whatever else the campaign does.

What is drawn (``U(a, b)`` uniform, ``logU(a, b)`` log-uniform: ``exp(U(ln a, ln b))``):

* **the vehicle**: the mass times ``U(0.7, 1.3)``; each diagonal element ``J_ii`` of the inertia
  times its own ``s_i ~ U(0.7, 1.3)`` (``J -> S J S`` with ``S = diag(sqrt(s_i))``, so that the
  products of inertia follow and ``J`` stays positive definite); every rotor's ``thrust_max_n``
  times one factor ``U(0.8, 1.2)``, *clamped* from below (not redrawn) to the smallest factor
  with which the drawn vehicle is marginal on no axis (:func:`thrust_factor_floor`: the
  authority at hover that ``qukf vehicles`` asks for, 2 m/s^2 of thrust and 0.1 rad/s^2 about
  each axis, as far as the rotors' upper limits set it); the vehicle is then never refused. An
  axis that the rotors' lower limits bind (the yaw of a light vehicle with a large yaw inertia:
  the hover thrusts leave little room below) can stay marginal whatever the upper limits: such
  a vehicle flies, with the warning ``qukf vehicles`` gives it. The estimators and the
  controllers know the drawn vehicle (it is the one flown: what is tested is the estimation,
  not a wrong model);
* **the sensor noise**: each simulated sensor's noise standard deviation times its own
  ``logU(0.5, 2)`` (its variance by the square); the estimators keep their tuned ``R``, so a
  factor above 1 makes them overconfident, below 1 too cautious;
* **the faults** of the sensors sampled every ``T`` (:class:`~qukf.sim.config.SensorFaultConfig`):
  dropouts starting at ``U(0, 0.2)`` per second per sensor, of mean length ``U(0.02, 0.5)`` s;
  outliers with probability ``U(0, 0.01)`` per sample and sensor, of ``logU(10, 100)`` standard
  deviations;
* **the initial error** of every estimator (:class:`~qukf.runs.config.InitialError`): an attitude,
  a position and a velocity offset, each along a direction uniform on the sphere with a
  magnitude ``U(0, 3 deg)``, ``U(0, 0.3 m)``, ``U(0, 0.3 m/s)``;
* **the wrench profile** (:class:`~qukf.sim.scenario.Scenario`): after a quiet
  :data:`QUIET_START_S`, segments one after the other, each after a pause ``U(0.5, 3)`` s and
  lasting ``U(1, 8)`` s (the last one cut to the run's end, if at least 1 s remains), each a
  *step* (ramp 0), a *ramp* (a raised-cosine rise and fall of ``U(0.1, 0.5)`` of its length)
  or a *sinusoid* (``logU(0.1, 1)`` Hz under a 0.5 s envelope), with equal probability; it
  pushes a force (along a direction uniform on the sphere), a torque or both (equal
  probability), at ``U(0.2, 1)`` of the drawn vehicle's margin (:func:`margins`), halved for
  each part of a segment that pushes both.

The margin of a push (:class:`Margins`): at most :data:`WRENCH_MARGIN_SHARE` of the vehicle's
authority at hover (:func:`qukf.vehicles.model.hover_authority`, the smaller of up and down) on
the thrust and on each torque axis, divided by what the closed loop adds to a push at its onset
(:func:`admittance_gains`); a force also at most what tilts the vehicle by :data:`MAX_TILT_DEG`
through the admittance, and for a sinusoid of angular frequency ``omega`` at most the tilt
``theta`` whose ``theta omega^2`` is that share of the smaller roll or pitch authority (rad/s^2);
each torque also at most :data:`MAX_ANGULAR_ACCEL_RAD_S2` times its axis's inertia, and the
torques together (``sum_i |M_i| / cap_i <= 1``). Beyond these the closed loop, not the
estimators, fails first: the attitude loop rejects a push by feedback while the estimators
learn it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from qukf.runs.run import InitialError, RunConfig
from qukf.sensors import SENSOR_SETS, UNITS
from qukf.sim.config import SensorFaultConfig
from qukf.sim.scenario import COMPONENTS, Scenario, Segment
from qukf.vehicles import Vehicle, rotor_allocation_matrix
from qukf.vehicles.model import MARGINAL_BELOW, hover_authority

Array = NDArray[np.float64]
Range = tuple[float, float]

# The vehicle.
MASS_FACTOR: Range = (0.7, 1.3)  # U
INERTIA_FACTOR: Range = (0.7, 1.3)  # U, each diagonal element
THRUST_MAX_FACTOR: Range = (0.8, 1.2)  # U, one for every rotor, clamped from below
# A clamped factor lies this much (relative) above the floor, so that round-off keeps the margins.
THRUST_FLOOR_RTOL = 1e-9
# The sensors.
NOISE_STD_FACTOR: Range = (0.5, 2.0)  # logU, per sensor
DROPOUT_RATE_HZ: Range = (0.0, 0.2)  # U
DROPOUT_MEAN_S: Range = (0.02, 0.5)  # U
OUTLIER_PROBABILITY: Range = (0.0, 0.01)  # U
OUTLIER_SIGMA: Range = (10.0, 100.0)  # logU
# The initial error: magnitudes U(0, max) along directions uniform on the sphere.
INITIAL_ATTITUDE_MAX_DEG = 3.0
INITIAL_POSITION_MAX_M = 0.3
INITIAL_VELOCITY_MAX_M_S = 0.3
# The wrench profile.
PROFILE_KINDS = ("step", "ramp", "sinusoid")
PUSHES = ("force", "torque", "both")
QUIET_START_S = 1.0  # no push before this (the estimators settle, the controllers ramp the wrench in)
PAUSE_S: Range = (0.5, 3.0)  # U, before each segment
SEGMENT_S: Range = (1.0, 8.0)  # U
RAMP_FRACTION: Range = (0.1, 0.5)  # U, a ramp's rise (and fall) as a fraction of its segment
SINUSOID_HZ: Range = (0.1, 1.0)  # logU
SINUSOID_ENVELOPE_S = 0.5
# A segment's amplitude: at most this share of the vehicle's authority at hover, times U(0.2, 1);
# a force also at most what tilts the vehicle by MAX_TILT_DEG through the admittance.
WRENCH_MARGIN_SHARE = 0.5
MAX_TILT_DEG = 15.0
# A torque also at most what turns the vehicle at this angular acceleration about its axis: the
# attitude loop rejects a torque by feedback while the estimators learn it, and beyond about
# 1 rad/s^2 (the transport's roll at 1 Hz) it loses the vehicle.
MAX_ANGULAR_ACCEL_RAD_S2 = 0.5
AMPLITUDE_FRACTION: Range = (0.2, 1.0)


def uniform(rng: np.random.Generator, r: Range) -> float:
    """One draw of ``U(r[0], r[1])``."""
    return float(rng.uniform(r[0], r[1]))


def log_uniform(rng: np.random.Generator, r: Range) -> float:
    """One draw of ``exp(U(ln r[0], ln r[1]))``."""
    return float(math.exp(rng.uniform(math.log(r[0]), math.log(r[1]))))


def unit_vector(rng: np.random.Generator) -> Array:
    """A direction (3,) uniform on the unit sphere."""
    v = rng.standard_normal(3)
    n = float(np.linalg.norm(v))
    return np.asarray(v / n if n > 0.0 else np.array([1.0, 0.0, 0.0]), dtype=np.float64)


def thrust_factor_floor(vehicle: Vehicle, mass_kg: float, inertia_kg_m2: Array, gravity_m_s2: float) -> float:
    """The smallest factor of every rotor's ``thrust_max_n`` with which ``vehicle``, flying
    ``mass_kg`` and ``inertia_kg_m2`` (3, 3), is marginal on no commanded axis by its rotors'
    upper limits (:data:`~qukf.vehicles.model.MARGINAL_BELOW`, the level at which ``qukf
    vehicles`` warns).

    Moving the command along axis ``a`` (either way) by ``h`` moves the rotor thrusts from the
    hover thrusts ``f0 = A [m g, 0, 0, 0]`` along ``d = +-A[:, a]``; rotor ``i`` with
    ``d_i > 0`` stays below ``c thrust_max_i`` for the headroom ``h_a`` (the marginal
    acceleration times the mass or the axis's inertia) when ``c >= (f0_i + h_a d_i) /
    thrust_max_i``. The lower limits do not move with ``c``."""
    A = rotor_allocation_matrix(vehicle)
    f0 = A[:, 0] * mass_kg * gravity_m_s2
    scale = np.r_[mass_kg, np.diag(inertia_kg_m2)]
    need = np.r_[MARGINAL_BELOW["Fz"], MARGINAL_BELOW["M"], MARGINAL_BELOW["M"], MARGINAL_BELOW["M"]] * scale
    floor = 0.0
    for a in range(4):
        for d in (A[:, a], -A[:, a]):
            up = d > 0.0
            if up.any():
                floor = max(floor, float(np.max((f0[up] + need[a] * d[up]) / vehicle.thrust_max_n[up])))
    return floor


def draw_vehicle(rng: np.random.Generator, base: Vehicle, gravity_m_s2: float) -> tuple[Vehicle, dict[str, Any]]:
    """The base vehicle with its mass, inertia and rotor limits drawn (see the module
    docstring), and what was drawn."""
    mass_factor = uniform(rng, MASS_FACTOR)
    inertia_factors = rng.uniform(*INERTIA_FACTOR, size=3)
    drawn_thrust = uniform(rng, THRUST_MAX_FACTOR)
    mass = base.mass_kg * mass_factor
    S = np.diag(np.sqrt(inertia_factors))
    J = S @ base.inertia @ S
    thrust = max(drawn_thrust, thrust_factor_floor(base, mass, J, gravity_m_s2) * (1.0 + THRUST_FLOOR_RTOL))
    inertia = tuple(tuple(float(c) for c in row) for row in J)
    rotors = tuple(dataclasses.replace(r, thrust_max_n=r.thrust_max_n * thrust) for r in base.rotor)
    vehicle = dataclasses.replace(base, mass_kg=mass, inertia_kg_m2=inertia, rotor=rotors)  # type: ignore[arg-type]
    return vehicle, {"mass_factor": mass_factor, "inertia_diagonal_factors": inertia_factors.tolist(),
                     "thrust_max_factor_drawn": drawn_thrust, "thrust_max_factor": thrust,
                     "thrust_max_clamped": thrust > drawn_thrust, "mass_kg": mass,
                     "inertia_diagonal_kg_m2": np.diag(J).tolist(),
                     "thrust_max_n": [r.thrust_max_n for r in rotors]}


def draw_noise_factors(rng: np.random.Generator, set_name: str) -> dict[str, float]:
    """Each sensor of the set's noise standard-deviation factor, in the set's order."""
    return {name: log_uniform(rng, NOISE_STD_FACTOR) for name in SENSOR_SETS[set_name]}


def scaled_variance(variance: Mapping[str, Sequence[float]],
                    factors: Mapping[str, float]) -> dict[str, tuple[float, ...]]:
    """Each sensor's simulated variance (``variance`` over the unit's default) times its
    factor squared."""
    return {name: tuple(float(v) * f * f for v in variance.get(name, UNITS[name].variance))
            for name, f in factors.items()}


def draw_faults(rng: np.random.Generator) -> SensorFaultConfig:
    """The run's dropout and outlier settings."""
    return SensorFaultConfig(dropout_rate_hz=uniform(rng, DROPOUT_RATE_HZ), dropout_mean_s=uniform(rng, DROPOUT_MEAN_S),
                             outlier_probability=uniform(rng, OUTLIER_PROBABILITY),
                             outlier_sigma=log_uniform(rng, OUTLIER_SIGMA))


def _offset(rng: np.random.Generator, magnitude_max: float) -> tuple[float, float, float]:
    v = unit_vector(rng) * uniform(rng, (0.0, magnitude_max))
    return float(v[0]), float(v[1]), float(v[2])


def draw_initial_error(rng: np.random.Generator) -> InitialError:
    """Every estimator's start offset: attitude, position, velocity."""
    return InitialError(attitude_rad=_offset(rng, math.radians(INITIAL_ATTITUDE_MAX_DEG)),
                        position_m=_offset(rng, INITIAL_POSITION_MAX_M),
                        velocity_m_s=_offset(rng, INITIAL_VELOCITY_MAX_M_S))


def admittance_gains(config: RunConfig) -> tuple[float, float, float]:
    """The admittance's virtual mass ``M_v`` (kg) of ``config``'s controllers, and how many
    times the human's push the rotors must add at its onset, for a force and for a yaw
    torque: the reference accelerates at ``F / M_v`` (and turns at ``M_z / J_v``), which the
    vehicle of mass ``m`` follows with ``m F / M_v`` while the push itself gives ``F``:
    ``max(1, |m / M_v - 1|)``, and ``max(1, |J_zz / J_v - 1|)``. A torque about x or y moves
    no reference: the rotors hold it, times 1."""
    gains = config.control_gains()
    v = config.vehicle
    assert gains.admittance_mass_kg is not None and gains.yaw_inertia_kg_m2 is not None  # resolved
    force = max(1.0, abs(v.mass_kg / gains.admittance_mass_kg - 1.0))
    yaw = max(1.0, abs(float(v.inertia[2, 2]) / gains.yaw_inertia_kg_m2 - 1.0))
    return gains.admittance_mass_kg, force, yaw


class Margins(NamedTuple):
    """What a push may ask of a drawn vehicle (see the module docstring)."""

    force_n: float  # the largest force (N) of a held push, a ramp or a step
    torque_n_m: Array  # (3,) the torques' caps (N m), body axes
    tilt_force_n: float  # M_v g (N): a force F tilts the vehicle by atan(F / (M_v g)) through the admittance
    tilt_accel_rad_s2: float  # the share of the smaller roll or pitch authority per inertia (rad/s^2)

    def force_at(self, frequency_hz: float | None) -> float:
        """The largest force (N) of a push at ``frequency_hz`` (None: held): the tilt it asks
        for, ``theta``, within :data:`MAX_TILT_DEG`, and for a sinusoid ``theta omega^2``
        within ``tilt_accel_rad_s2``."""
        if frequency_hz is None:
            return self.force_n
        omega = 2.0 * math.pi * frequency_hz
        tilt = min(math.radians(MAX_TILT_DEG), self.tilt_accel_rad_s2 / omega**2)
        return min(self.force_n, self.tilt_force_n * math.tan(tilt))


def margins(config: RunConfig) -> Margins:
    """The :class:`Margins` of ``config``'s vehicle under its controllers: the smaller of its
    up and down authority at hover on the thrust and on each torque axis
    (:func:`~qukf.vehicles.model.hover_authority`), divided by what the closed loop adds to a
    push (:func:`admittance_gains`), times :data:`WRENCH_MARGIN_SHARE`; the force also
    within the tilt of :data:`MAX_TILT_DEG`, each torque within
    :data:`MAX_ANGULAR_ACCEL_RAD_S2` times its axis's inertia."""
    g = config.plant.gravity_m_s2
    axes, _ = hover_authority(config.vehicle, g)
    caps = [min(ax.up, ax.down) for ax in axes]  # Fz, Mx, My, Mz
    tilt_accel = WRENCH_MARGIN_SHARE * min(min(ax.up_per_inertia, ax.down_per_inertia) for ax in axes[1:3])
    mass_v, force_gain, yaw_gain = admittance_gains(config)
    tilt_force = mass_v * g
    force = min(WRENCH_MARGIN_SHARE * caps[0] / force_gain, tilt_force * math.tan(math.radians(MAX_TILT_DEG)))
    torque = np.minimum(WRENCH_MARGIN_SHARE * np.array([caps[1], caps[2], caps[3] / yaw_gain]),
                        MAX_ANGULAR_ACCEL_RAD_S2 * np.diag(config.vehicle.inertia))
    return Margins(force_n=force, torque_n_m=torque,
                   tilt_force_n=tilt_force, tilt_accel_rad_s2=tilt_accel)


def draw_segment(rng: np.random.Generator, start_s: float, length_s: float, caps: Margins, index: int) -> Segment:
    """One push of the profile from ``start_s`` for ``length_s`` (s)."""
    kind = PROFILE_KINDS[int(rng.integers(len(PROFILE_KINDS)))]
    push = PUSHES[int(rng.integers(len(PUSHES)))]
    share = uniform(rng, AMPLITUDE_FRACTION) / (2.0 if push == "both" else 1.0)
    if kind == "step":
        ramp, freq = 0.0, None
    elif kind == "ramp":
        ramp, freq = uniform(rng, RAMP_FRACTION) * length_s, None
    else:
        ramp, freq = SINUSOID_ENVELOPE_S, log_uniform(rng, SINUSOID_HZ)
    force = unit_vector(rng) * share * caps.force_at(freq) if push != "torque" else np.zeros(3)
    d = unit_vector(rng)
    torque = d / np.sum(np.abs(d)) * share * caps.torque_n_m if push != "force" else np.zeros(3)
    values = dict(zip(COMPONENTS, (*force.tolist(), *torque.tolist()), strict=True))
    return Segment(name=f"{index}: {kind} of {push}", start_s=start_s, end_s=start_s + length_s, ramp_s=ramp,
                   frequency_hz=freq, **values)


def draw_profile(rng: np.random.Generator, config: RunConfig) -> Scenario:
    """The wrench profile of a run of ``config`` (its vehicle, its duration; see the module
    docstring)."""
    caps = margins(config)
    segments: list[Segment] = []
    t = QUIET_START_S
    while True:
        start = t + uniform(rng, PAUSE_S)
        length = min(uniform(rng, SEGMENT_S), config.duration_s - start)
        if length < SEGMENT_S[0]:
            break
        segments.append(draw_segment(rng, start, length, caps, len(segments)))
        t = start + length
    return Scenario(segment=tuple(segments))


def draw_run(rng: np.random.Generator, base: RunConfig) -> tuple[RunConfig, Scenario, dict[str, Any]]:
    """One randomised run from the campaign's configuration ``base``: its configuration, its
    wrench profile, and a JSON-ready description of everything drawn (see the module
    docstring). Every number comes from ``rng``."""
    g = base.plant.gravity_m_s2
    vehicle, vehicle_drawn = draw_vehicle(rng, base.vehicle, g)
    factors = draw_noise_factors(rng, base.sensors.set)
    faults = draw_faults(rng)
    error = draw_initial_error(rng)
    sensors = dataclasses.replace(base.sensors, variance=scaled_variance(base.sensors.variance, factors),
                                  faults=faults)
    config = dataclasses.replace(base, vehicle=vehicle, sensors=sensors, initial_error=error)
    scenario = draw_profile(rng, config)
    caps = margins(config)
    description = {
        "vehicle": vehicle_drawn,
        "noise_std_factors": factors,
        "faults": dataclasses.asdict(faults),
        "initial_error": {**dataclasses.asdict(error),
                          "attitude_deg": math.degrees(float(np.linalg.norm(error.attitude_rad))),
                          "position_norm_m": float(np.linalg.norm(error.position_m)),
                          "velocity_norm_m_s": float(np.linalg.norm(error.velocity_m_s))},
        "wrench": {"force_cap_n": caps.force_n, "torque_caps_n_m": caps.torque_n_m.tolist(),
                   "tilt_accel_rad_s2": caps.tilt_accel_rad_s2,
                   "segments": [profile_entry(s) for s in scenario.segment]},
    }
    return config, scenario, description


def profile_entry(seg: Segment) -> dict[str, Any]:
    """A drawn segment as the description lists it."""
    return {"name": seg.name, "start_s": seg.start_s, "end_s": seg.end_s, "ramp_s": seg.ramp_s,
            "frequency_hz": seg.frequency_hz, "force_n": float(np.linalg.norm(seg.wrench[:3])),
            "wrench": list(seg.wrench)}


def segment_at(description: Mapping[str, Any], t_s: float) -> str:
    """What the drawn profile was doing at ``t_s`` (s): the segment under way or the one just
    ended (within :data:`SEGMENT_S`'s shortest length), as text; ``"no push"`` otherwise."""
    for seg in description["wrench"]["segments"]:
        if seg["start_s"] <= t_s <= seg["end_s"] + SEGMENT_S[0]:
            when = "during" if t_s <= seg["end_s"] else "after"
            w = seg["wrench"]
            return (f"{when} segment {seg['name']} ({seg['start_s']:.1f}-{seg['end_s']:.1f} s, |F| "
                    f"{seg['force_n']:.3g} N, M [{w[3]:.3g}, {w[4]:.3g}, {w[5]:.3g}] N m)")
    return "no push"
