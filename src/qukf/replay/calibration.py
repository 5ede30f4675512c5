"""Calibration of a logged flight's input: thrust scale, linear drag, force and torque offsets.

A flight log gives the rotors' body force and torque only as the flight stack believes them
(its thrust model, its mass). Fed to an estimator as they are, every error of that belief
comes out as "external force": on the nominal ACSL X8 flight the logged thrust is 26 N in
hover against ``m g`` = 18.8 N. Over a *contact-free* window (nobody touches the vehicle,
it does not touch the ground) the external wrench is zero, and the log's own motion tells
what the input really was. This module fits that, as a least-squares problem, and applies it.

The model fitted
----------------
Frames as everywhere in qukf: world z up, body FLU at the centre of mass; ``R = R(q_wb)``;
``v_b = R^T v_w``; the logged input ``u = [F_b, M_b]`` (body, N and N m, from the rotors
through the vehicle's geometry). With ``m``, ``J`` the vehicle's mass and inertia and ``g``
gravity, the calibrated input and the drag are::

    F_b' = s F_b + f_b                     (N, body)
    M_b' = s M_b + t_b                     (N m, body)
    F_drag,w = -R (d * v_b)                (N, world; d >= 0 per body axis, component-wise)

and over the window (no external wrench) the rigid body obeys, at every instant::

    m (a_w + g e_z) = R F_b' + F_drag,w = s R F_b + R f_b - R (d * v_b)     (3 equations)
    J omega_dot + omega x J omega = M_b' = s M_b + t_b                       (3 equations)

which are linear in the unknowns ``theta = [s, f_b, d]`` (force) and ``t_b`` (torque). These
are exactly the estimators' equations (:mod:`qukf.models.coupled`: ``v_dot = (R F_b +
F_drag + F_h) / m - g e_z``, ``J omega_dot = M_b - omega x J omega + M_h``) with ``F_h =
M_h = 0``, so a replay with the calibration applied sees zero external wrench where the fit
holds. ``s`` scales every rotor's thrust, so it scales the rotor torques too.

How it is solved (offline): the log is resampled onto its uniform grid and differentiated
(:mod:`qukf.replay.kinematics`: position into ``v_w`` and ``a_w``, body rate into
``omega_dot``, by a centred Savitzky-Golay filter :data:`SMOOTH_S` long). Every regressor column is
smoothed by the same filter as the left-hand side, so both sides see the same low-pass. The
force unknowns are solved by bounded linear least squares (``s > 0``, ``d >= 0``) over the
grid points of the window; then ``t_b`` is the mean over the window of ``J omega_dot + omega x
J omega - s M_b``. This differentiation is offline and non-causal (the filter is centred):
it is for the fit only, never for the replay.

What is and is not identifiable
-------------------------------
* Only ``s F_b / m`` is observed: a thrust scale and an error of the stated mass are the same
  thing. ``s`` is "the true thrust per logged newton, for the stated mass"; a replay with the
  vehicle's mass and ``s`` is consistent, but ``s`` alone does not say which of the two was
  wrong.
* The offset along body z (``f_b[2]``) is **not fitted** (it stays 0): in near-hover flight the
  thrust hardly varies (1-6 % of its mean over the windows of these logs), so ``s F_z + f_z``
  is one number and the data split it into ``s`` and ``f_z`` only with standard errors of
  several newtons. Any constant thrust error is put into ``s`` at the window's thrust.
* ``f_b[0:2]``: constant body-frame horizontal forces (a thrust axis tilted against the body
  frame the attitude measures, a centre-of-mass offset seen by the thrust). In a window with a
  constant yaw they are indistinguishable from a constant world-frame force (a steady wind).
* The drag ``d_k`` of body axis ``k`` is fitted only when the body velocity along that axis
  *varies* over the window (a standard deviation of at least
  :data:`DRAG_MIN_SPEED_STD_M_S`) and the fit then determines it to a standard error of at
  most :data:`DRAG_MAX_SE_N_S_M` (otherwise it is fitted again without it); an axis not
  fitted keeps the vehicle's drag and is reported as such. A constant velocity makes the drag
  a constant force, which the offsets (x, y) or the thrust scale (z: a steady climb or
  descent) cannot be told from; in a hover (velocity near zero) no drag is identifiable, and
  nothing of it is absorbed either.
* ``t_b``: a constant body torque (a centre-of-mass offset, motor mismatch); always fitted.
  Its accuracy rests on the logged body rate (differentiated) and the stated inertia.

The standard errors written with a calibration are those of the least-squares fit with the
residuals' effective sample size (the samples divided by the residuals' integrated
autocorrelation time, which the smoothing and the flight's own slow errors make long); they
are indicative, not rigorous.

``--calibrate auto`` (:func:`auto_window`) picks the first steady hover after take-off by the
rule written in :func:`auto_window`'s docstring.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf._io import write_json_atomic
from qukf.logs import FlightLog, LogError
from qukf.replay.kinematics import GRID_HZ, SMOOTH_S, grid_points, kinematics, kinematics_blocks
from qukf.vehicles import Vehicle

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

CALIBRATION_VERSION = 1
# The fewest usable grid points a fit accepts (1 s at GRID_HZ).
MIN_FIT_POINTS = 100
# A body axis's drag is a candidate of the fit only when the body velocity along it varies over
# the window by at least this standard deviation (m/s): below, its column is nearly a constant
# force, which the offsets (and, along z, the thrust scale) already are.
DRAG_MIN_SPEED_STD_M_S = 0.2
# ... and it is kept only when the window determines it to this standard error (N per m/s, the
# fit's, with the residuals' effective sample size): 0.2 N of drag force at 1 m/s. On the
# nominal X8 flight the drag along body x passes (0.06-0.16 on windows of 4.5-14 s of the
# stadium-shaped trajectory), along y and z it does not (0.2-0.5).
DRAG_MAX_SE_N_S_M = 0.2

# --- the rule of --calibrate auto (see auto_window) ---
# The rotors idle (or are off) below this fraction of the vehicle's weight: a vehicle that does
# not move with its rotors idle stands on the ground (or is held). On the logs at hand the
# idle thrust is 0 (ACSL) or 0.3 % of the weight (PX4) and the hover thrust 1.0-2.7 times the
# weight (the flight stacks' own thrust models), so the threshold sits far from both.
AUTO_IDLE_WEIGHT_FRACTION = 0.5
AUTO_GROUND_MIN_S = 0.5  # the shortest still, idle stretch that tells the ground height (s)
AUTO_AIRBORNE_M = 0.3  # airborne: this far above the ground height (m)
AUTO_SETTLE_S = 1.0  # skip this long after take-off (the climb's transient), s
AUTO_HOVER_SPEED_M_S = 0.3  # a hover: speed below this (m/s); also "still" on the ground
AUTO_STEADY_SPEED_M_S = 1.0  # the fallback when the flight never hovers: steady flight below this (m/s)
AUTO_ACCEL_M_S2 = 0.5  # steady: |acceleration| below this (m/s^2; 0.05 g)
AUTO_RATE_RAD_S = 0.5  # steady: |body rate| below this (rad/s)
AUTO_MIN_S = 2.0  # the shortest window accepted (s)
AUTO_MAX_S = 8.0  # the window is cut at this length (s)


@dataclass(frozen=True)
class Calibration:
    """A calibration of a vehicle's logged input (the model of the module docstring).

    ``thrust_scale`` ``s`` (-); ``drag_n_per_m_s`` ``d`` (3,) N per m/s, body axes (it
    replaces the vehicle's drag in the estimators); ``force_offset_n`` ``f_b`` (3,) N, body
    FLU; ``torque_offset_nm`` ``t_b`` (3,) N m, body FLU. ``window_s``: the window it was
    fitted on (s from the first sample of ``log``), ``None`` for one not fitted; ``rule``:
    how the window was chosen; ``fitted``: per parameter, whether the window determined it (see
    the module docstring); ``standard_error``, ``residual_rms_before``/``_after``, ``points``:
    the fit's diagnostics; ``vehicle``, ``mass_kg``: the vehicle it belongs to.
    """

    thrust_scale: float = 1.0
    drag_n_per_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    force_offset_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    torque_offset_nm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    window_s: tuple[float, float] | None = None
    rule: str = ""
    vehicle: str = ""
    mass_kg: float = math.nan
    log: str = ""
    fitted: Mapping[str, Any] = field(default_factory=dict)
    standard_error: Mapping[str, Any] = field(default_factory=dict)
    residual_rms_before: Mapping[str, Any] = field(default_factory=dict)
    residual_rms_after: Mapping[str, Any] = field(default_factory=dict)
    points: int = 0

    def __post_init__(self) -> None:
        s = float(self.thrust_scale)
        if not (math.isfinite(s) and s > 0.0):
            raise LogError(f"calibration: thrust_scale must be finite and > 0, got {self.thrust_scale!r}")
        for name in ("drag_n_per_m_s", "force_offset_n", "torque_offset_nm"):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise LogError(f"calibration: {name} must be 3 finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        if any(d < 0.0 for d in self.drag_n_per_m_s):
            raise LogError(f"calibration: drag_n_per_m_s must be >= 0, got {list(self.drag_n_per_m_s)}")
        object.__setattr__(self, "thrust_scale", s)
        if self.window_s is not None:
            w = tuple(float(x) for x in self.window_s)
            if len(w) != 2 or not (w[0] < w[1]):
                raise LogError(f"calibration: window_s must be [t0, t1] with t0 < t1, got {self.window_s!r}")
            object.__setattr__(self, "window_s", w)

    def apply(self, u: ArrayLike) -> Array:
        """(..., 6) logged ``[F_b, M_b]`` -> the calibrated ``[s F_b + f_b, s M_b + t_b]``."""
        ua = np.asarray(u, dtype=np.float64)
        out: Array = self.thrust_scale * ua + np.concatenate([self.force_offset_n, self.torque_offset_nm])
        return out

    def to_json(self) -> dict[str, Any]:
        """The ``calibration.json`` layout (SI units; frames named in ``"frames"``)."""
        return {
            "version": CALIBRATION_VERSION,
            "vehicle": self.vehicle,
            "mass_kg": self.mass_kg,
            "log": self.log,
            "window_s": list(self.window_s) if self.window_s is not None else None,
            "rule": self.rule,
            "thrust_scale": self.thrust_scale,
            "drag_n_per_m_s": list(self.drag_n_per_m_s),
            "force_offset_n": list(self.force_offset_n),
            "torque_offset_nm": list(self.torque_offset_nm),
            "fitted": dict(self.fitted),
            "standard_error": dict(self.standard_error),
            "residual_rms_before": dict(self.residual_rms_before),
            "residual_rms_after": dict(self.residual_rms_after),
            "points": self.points,
            "frames": {"force_offset_n": "body FLU", "torque_offset_nm": "body FLU",
                       "drag_n_per_m_s": "per body axis: F_drag_b = -d * v_b",
                       "residual force": "world (z up)", "residual torque": "body FLU"},
            "model": ("F_b' = s F_b + f_b, M_b' = s M_b + t_b, F_drag_w = -R (d * R^T v_w) "
                      "(qukf.replay.calibration)"),
        }

    def summary(self) -> str:
        """One line for people."""
        where = (f"on {self.window_s[0]:.2f}..{self.window_s[1]:.2f} s ({self.rule})" if self.window_s is not None
                 else f"from {self.log or 'a file'}")
        return (f"calibration {where}: thrust scale {self.thrust_scale:.4f}, "
                f"drag {_fmt(self.drag_n_per_m_s)} N/(m/s), force offset {_fmt(self.force_offset_n)} N (body), "
                f"torque offset {_fmt(self.torque_offset_nm, 4)} N m")


def _fmt(v: Sequence[float], digits: int = 3) -> str:
    return "[" + ", ".join(f"{x:.{digits}f}" for x in v) + "]"


def read_json(path: Path, what: str, kind: str) -> Any:
    """The JSON document in ``path``; :class:`LogError` naming the file when it cannot be read
    (``cannot read <what>``) or is not JSON (``not <kind>``)."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise LogError(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LogError(f"{path}: not {kind} (not JSON: {exc})") from None


def load_calibration(path: str | Path) -> Calibration:
    """Read a ``calibration.json`` (written by :func:`write_calibration`); :class:`LogError`
    naming the file and the field when it cannot be used."""
    p = Path(path)
    data = read_json(p, "the calibration", "a calibration file")
    if not isinstance(data, dict):
        raise LogError(f"{p}: not a calibration file (not a JSON object)")
    for key in ("thrust_scale", "drag_n_per_m_s", "force_offset_n", "torque_offset_nm"):
        if key not in data:
            raise LogError(f"{p}: missing field {key!r}")
    try:
        return Calibration(
            thrust_scale=data["thrust_scale"], drag_n_per_m_s=tuple(data["drag_n_per_m_s"]),
            force_offset_n=tuple(data["force_offset_n"]), torque_offset_nm=tuple(data["torque_offset_nm"]),
            window_s=tuple(data["window_s"]) if data.get("window_s") is not None else None,  # type: ignore[arg-type]
            rule=str(data.get("rule", "")), vehicle=str(data.get("vehicle", "")),
            mass_kg=float(data.get("mass_kg", math.nan)), log=str(data.get("log", "")),
            fitted=data.get("fitted", {}), standard_error=data.get("standard_error", {}),
            residual_rms_before=data.get("residual_rms_before", {}),
            residual_rms_after=data.get("residual_rms_after", {}), points=int(data.get("points", 0)))
    except LogError as exc:
        raise LogError(f"{p}: {exc}") from None
    except (TypeError, ValueError) as exc:
        raise LogError(f"{p}: not a calibration file ({exc})") from None


def write_calibration(calibration: Calibration, path: str | Path) -> None:
    """Write ``calibration.json`` aside, then move it into place."""
    write_json_atomic(path, calibration.to_json())


# --- the fit ----------------------------------------------------------------------------------------
def _effective_fraction(res: Array) -> float:
    """``1 / tau``: the share of independent samples among residuals (M, k) whose integrated
    autocorrelation time is ``tau = 1 + 2 sum_k rho_k`` (in samples, the autocorrelation
    averaged over the columns and summed up to its first negative value)."""
    r = res - res.mean(axis=0)
    n = r.shape[0]
    f = np.fft.rfft(r, n=2 * n, axis=0)
    acf = np.fft.irfft(f * np.conj(f), axis=0)[:n].sum(axis=1)
    if acf[0] <= 0.0:
        return 1.0
    rho = acf / acf[0]
    neg = np.flatnonzero(rho[1:] < 0.0)
    stop = int(neg[0]) + 1 if neg.size else n
    tau = 1.0 + 2.0 * float(np.sum(rho[1:stop]))
    return 1.0 / max(tau, 1.0)


def _rms(x: Array) -> list[float]:
    return [float(v) for v in np.sqrt(np.mean(x * x, axis=0))]


@dataclass(frozen=True)
class _ForceFit:
    thrust_scale: float
    force_offset: tuple[float, float, float]
    drag: list[float]
    residual: Array  # (n, 3) N, world
    se: dict[str, float]  # standard error of each fitted parameter, by name


def _solve_force(lhs: Array, RF: Array, axis_cols: list[Array], drag_cols: list[Array], d_vehicle: Array,
                 drag_fit: list[bool]) -> _ForceFit:
    """The bounded least squares of the force equation (module docstring) with the drag of the
    axes ``drag_fit`` free (``>= 0``) and the others at ``d_vehicle``; ``s > 0``."""
    from scipy.optimize import lsq_linear

    known = sum((d_vehicle[j] * drag_cols[j] for j in range(3) if not drag_fit[j]), np.zeros_like(lhs))
    cols = [RF, axis_cols[0], axis_cols[1]] + [drag_cols[j] for j in range(3) if drag_fit[j]]
    names = ["thrust_scale", "force_offset_x", "force_offset_y"] + [f"drag_{'xyz'[j]}" for j in range(3) if drag_fit[j]]
    A = np.stack([c.reshape(-1) for c in cols], axis=1)
    y = (lhs - known).reshape(-1)
    lower = np.array([1e-6, -np.inf, -np.inf] + [0.0] * (len(cols) - 3))
    theta = lsq_linear(A, y, bounds=(lower, np.full(len(cols), np.inf)), method="bvls").x
    d = [float(d_vehicle[j]) for j in range(3)]
    i = 3
    for j in range(3):
        if drag_fit[j]:
            d[j] = float(theta[i])
            i += 1
    res = (y - A @ theta).reshape(-1, 3)
    sigma2 = float(res.reshape(-1) @ res.reshape(-1)) / max(A.shape[0] - A.shape[1], 1)
    try:
        cov = np.linalg.inv(A.T @ A) * sigma2 / _effective_fraction(res)
        se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        se = np.full(len(cols), math.nan)
    return _ForceFit(float(theta[0]), (float(theta[1]), float(theta[2]), 0.0), d, res,
                     dict(zip(names, (float(x) for x in se), strict=True)))


def fit_calibration(log: FlightLog, u_t: Array, u: Array, vehicle: Vehicle, window_s: tuple[float, float],
                    gravity_m_s2: float, rule: str = "manual", fit_drag: bool = True) -> Calibration:
    """Fit the calibration of the module docstring over ``window_s`` (s from the log's first
    sample), for ``vehicle`` (its mass, inertia and drag) and the logged input ``(u_t (N,),
    u (N, 6))`` (``[F_b, M_b]``, body), on the log's grid points in the window; ``fit_drag``
    False keeps the vehicle's drag on every axis.
    :class:`LogError` for a window with too few usable samples."""
    w0, w1 = window_s
    if not w0 < w1:
        raise LogError(f"--calibrate: the window must be T0:T1 with T0 < T1, got {w0:g}:{w1:g}")
    pad = SMOOTH_S
    k = kinematics(log, u_t, u, (w0 - pad, w1 + pad))
    sm = k.smooth
    m, J, g = vehicle.mass_kg, vehicle.inertia, gravity_m_s2
    sel = (k.t >= w0) & (k.t <= w1) & k.ok
    n = int(np.count_nonzero(sel))
    if n < MIN_FIT_POINTS:
        raise LogError(f"--calibrate {w0:g}:{w1:g}: only {n} usable samples of position, attitude, rate and input "
                       f"in the window (at {GRID_HZ:g} Hz; at least {MIN_FIT_POINTS} are needed)")
    R = k.R
    Fb, Mb = k.u[:, :3], k.u[:, 3:]
    v_b = np.einsum("nji,nj->ni", R, k.v_w)
    lhs = (m * (k.a_w + np.array([0.0, 0.0, g])))[sel]  # (n, 3) world
    RF = sm(np.einsum("nij,nj->ni", R, Fb))[sel]
    axis_cols = [sm(R[:, :, j])[sel] for j in range(3)]
    drag_cols = [sm(-R[:, :, j] * v_b[:, j : j + 1])[sel] for j in range(3)]
    speed_std = np.std(v_b[sel], axis=0)
    d_vehicle = vehicle.drag
    drag_fit = [fit_drag and bool(speed_std[j] >= DRAG_MIN_SPEED_STD_M_S) for j in range(3)]
    fit = _solve_force(lhs, RF, axis_cols, drag_cols, d_vehicle, drag_fit)
    # Second pass: the axes whose drag the window determines too loosely keep the vehicle's.
    loose = [drag_fit[j] and not fit.se.get(f"drag_{'xyz'[j]}", math.inf) <= DRAG_MAX_SE_N_S_M for j in range(3)]
    if any(loose):
        drag_fit = [drag_fit[j] and not loose[j] for j in range(3)]
        fit = _solve_force(lhs, RF, axis_cols, drag_cols, d_vehicle, drag_fit)
    s, d, res_after, se_of = fit.thrust_scale, fit.drag, fit.residual, fit.se
    f_b = fit.force_offset
    res_before = lhs - RF - sum((d_vehicle[j] * drag_cols[j] for j in range(3)), np.zeros_like(lhs))
    # Torque: J omega_dot + omega x J omega - s M_b, its mean over the window.
    w = k.omega_b
    tau = (k.omega_dot_b @ J.T) + np.cross(w, w @ J.T)
    res_m = (tau - sm(s * Mb))[sel]
    t_b = res_m.mean(axis=0)
    res_m_after = res_m - t_b
    res_m_before = (tau - sm(Mb))[sel]
    frac_m = _effective_fraction(res_m_after)
    se_t = np.std(res_m_after, axis=0) / math.sqrt(max(n * frac_m, 1.0))
    return Calibration(
        thrust_scale=s, drag_n_per_m_s=(d[0], d[1], d[2]), force_offset_n=f_b,
        torque_offset_nm=(float(t_b[0]), float(t_b[1]), float(t_b[2])), window_s=(float(w0), float(w1)), rule=rule,
        vehicle=vehicle.name, mass_kg=vehicle.mass_kg, log=Path(log.path.split(" + ")[0]).name,
        fitted={"thrust_scale": True, "drag_n_per_m_s": drag_fit, "force_offset_n": [True, True, False],
                "torque_offset_nm": [True, True, True]},
        standard_error={"thrust_scale": se_of["thrust_scale"],
                        "drag_n_per_m_s": [se_of.get(f"drag_{c}") for c in "xyz"],
                        "force_offset_n": [se_of["force_offset_x"], se_of["force_offset_y"], None],
                        "torque_offset_nm": [float(x) for x in se_t]},
        residual_rms_before={"force_n": _rms(res_before), "torque_nm": _rms(res_m_before)},
        residual_rms_after={"force_n": _rms(res_after), "torque_nm": _rms(res_m_after),
                            "body_speed_std_m_s": [float(x) for x in speed_std]},
        points=n)


# --- --calibrate auto ---------------------------------------------------------------------------
def true_runs(mask: BoolArray) -> list[tuple[int, int]]:
    """``[start, stop)`` index pairs of the runs of True in ``mask``."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(m))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


@dataclass(frozen=True)
class _Ground:
    """Where the vehicle stands before it flies: its height (m, world z), the span of the still,
    idle stretch that tells it (s), or ``None`` for both when the log starts in the air."""

    height_m: float | None
    span_s: tuple[float, float] | None

    def describe(self) -> str:
        if self.height_m is None or self.span_s is None:
            return "no still stretch with idle rotors: the log starts in the air"
        return (f"ground height {self.height_m:.3f} m, from the rotors idle and the vehicle still at "
                f"{self.span_s[0]:.2f}-{self.span_s[1]:.2f} s")


@dataclass(frozen=True)
class _Features:
    """What the rule of :func:`auto_window` looks at, on the log's whole grid (M,) each:
    ``t`` (s); ``speed`` (m/s), ``accel`` (m/s^2) and ``rate`` (rad/s) the norms of the
    velocity, the acceleration and the body rate; ``force`` the logged body force's norm (N);
    ``height`` the world z (m); ``ok`` every signal has a sample near."""

    t: Array
    speed: Array
    accel: Array
    rate: Array
    force: Array
    height: Array
    ok: BoolArray


def _features(log: FlightLog, u_t: Array, u: Array) -> _Features:
    """The log's :class:`_Features`, a block of its grid at a time (a long log's whole
    kinematics would take about 300 bytes per point)."""
    m = grid_points(log)
    t, speed, accel, rate, force, height = (np.empty(m) for _ in range(6))
    f = _Features(t, speed, accel, rate, force, height, np.empty(m, dtype=np.bool_))
    for k, keep, i in kinematics_blocks(log, u_t, u):
        k = k.part(keep)
        own = slice(i, i + k.t.size)
        f.t[own], f.height[own], f.ok[own] = k.t, k.r_w[:, 2], k.ok
        for out, x in ((f.speed, k.v_w), (f.accel, k.a_w), (f.rate, k.omega_b), (f.force, k.u[:, :3])):
            out[own] = np.linalg.norm(x, axis=1)
    return f


def _ground(k: _Features, idle: BoolArray, still: BoolArray) -> _Ground:
    """The first still, idle stretch of at least :data:`AUTO_GROUND_MIN_S` (the median height
    over it), or none (the vehicle is in the air when the log starts)."""
    for a, b in true_runs(idle & still & k.ok):
        if b - a >= round(AUTO_GROUND_MIN_S * GRID_HZ):
            return _Ground(float(np.median(k.height[a:b])), (float(k.t[a]), float(k.t[b - 1])))
    return _Ground(None, None)


def _best_candidate(k: _Features, airborne: BoolArray, settled: BoolArray, steady_parts: dict[str, BoolArray],
                    speed_ok: BoolArray) -> str:
    """Why no window qualified: the longest steady stretch there is, and how often each
    condition holds over the airborne flight."""
    flying = airborne & settled
    n = int(np.count_nonzero(flying))
    if n == 0:
        return "no airborne sample after the settling"
    runs = true_runs(flying & speed_ok & np.logical_and.reduce(list(steady_parts.values())))
    parts = [f"{label} on {100.0 * np.count_nonzero(m & flying) / n:.0f} %"
             for label, m in {**steady_parts, f"|v| < {AUTO_STEADY_SPEED_M_S} m/s": speed_ok}.items()]
    held = f"over the {n / GRID_HZ:.1f} s airborne, " + ", ".join(parts) + " of the samples"
    if not runs:
        return f"no sample meets them all; {held}"
    a, b = max(runs, key=lambda r: r[1] - r[0])
    return (f"the best candidate, {k.t[a]:.2f}-{k.t[b - 1]:.2f} s, lasts {(b - a) / GRID_HZ:.2f} s; {held}")


def auto_window(log: FlightLog, u_t: Array, u: Array, weight_n: float) -> tuple[tuple[float, float], str]:
    """The window of ``--calibrate auto``: the first steady hover after take-off, or after the
    log's start when it starts in the air.

    The rule, on the log resampled as for the fit (:mod:`qukf.replay.kinematics`), with ``weight_n`` the
    vehicle's weight ``m g`` (N):

    1. the rotors *idle* where the logged body force is below
       :data:`AUTO_IDLE_WEIGHT_FRACTION` of the weight; the vehicle is *still* where its speed
       is below :data:`AUTO_HOVER_SPEED_M_S` and its acceleration below
       :data:`AUTO_ACCEL_M_S2`;
    2. the *ground height* is the median height over the first still, idle stretch of at least
       :data:`AUTO_GROUND_MIN_S`. The vehicle is *airborne* where its rotors do not idle and,
       when there is a ground height, it is at least :data:`AUTO_AIRBORNE_M` above it. A log
       with no such stretch starts in the air (it may take off at once, before a ground
       stretch is logged, or never land), and every sample with the rotors above idle counts;
    3. *take-off* is the first airborne instant; the first :data:`AUTO_SETTLE_S` after it are
       skipped;
    4. a grid point is *steady* when the vehicle is airborne, its acceleration is below
       :data:`AUTO_ACCEL_M_S2` and its body rate below :data:`AUTO_RATE_RAD_S` (in norm), and
       every signal has a sample near (:data:`~qukf.replay.kinematics.MAX_GAP_S`); it is a *hover* when its speed is
       also below :data:`AUTO_HOVER_SPEED_M_S`;
    5. the window is the first run of hover points at least :data:`AUTO_MIN_S` long, cut to
       :data:`AUTO_MAX_S`. A flight that never hovers that long (the PX4 log climbs and
       descends without stopping) gets the first run of steady points with a speed below
       :data:`AUTO_STEADY_SPEED_M_S` instead (a constant-velocity climb or descent), and the
       rule says so.

    A vehicle that holds its rotors at hover thrust without moving is hovering, at whatever
    height: a log that never idles its rotors is taken as starting in the air.

    Returns ``((t0, t1), rule)``; :class:`LogError` when neither exists, naming the best
    candidate and the condition it failed.
    """
    if not (math.isfinite(weight_n) and weight_n > 0.0):
        raise LogError(f"--calibrate auto: the vehicle's weight must be > 0 N, got {weight_n!r}")
    k = _features(log, u_t, u)
    speed = k.speed
    accel_ok = k.accel < AUTO_ACCEL_M_S2
    idle_n = AUTO_IDLE_WEIGHT_FRACTION * weight_n
    idle = k.force < idle_n
    ground = _ground(k, idle, (speed < AUTO_HOVER_SPEED_M_S) & accel_ok)
    airborne = ~idle & k.ok
    if ground.height_m is not None:
        airborne &= k.height - ground.height_m >= AUTO_AIRBORNE_M
    if not np.any(airborne):
        why = (f"never rises {AUTO_AIRBORNE_M} m above its ground height ({ground.describe()})"
               if ground.height_m is not None and np.any(~idle & k.ok) else
               f"never runs its rotors above idle (a body force of {idle_n:.2f} N, "
               f"{AUTO_IDLE_WEIGHT_FRACTION:g} of its weight)")
        raise LogError(f"{log.path}: --calibrate auto: the vehicle {why}; give the window as --calibrate T0:T1")
    t_takeoff = float(k.t[np.argmax(airborne)])
    settled = k.t >= t_takeoff + AUTO_SETTLE_S
    steady_parts = {f"|a| < {AUTO_ACCEL_M_S2} m/s^2": accel_ok,
                    f"|omega| < {AUTO_RATE_RAD_S} rad/s": k.rate < AUTO_RATE_RAD_S}
    steady = airborne & settled & np.logical_and.reduce(list(steady_parts.values()))
    start = (f"take-off at {t_takeoff:.2f} s" if ground.height_m is not None
             else f"the first sample with the rotors above idle, at {t_takeoff:.2f} s")
    min_points = round(AUTO_MIN_S * GRID_HZ)
    max_points = round(AUTO_MAX_S * GRID_HZ)
    for limit, what in ((AUTO_HOVER_SPEED_M_S, "hover"), (AUTO_STEADY_SPEED_M_S, "steady flight (no hover)")):
        for a, b in true_runs(steady & (speed < limit)):
            if b - a >= min_points:
                b = min(b, a + max_points)
                height = f"above {AUTO_AIRBORNE_M} m, " if ground.height_m is not None else ""
                rule = (f"auto: the first {what} after {start} ({ground.describe()}): rotors above idle, {height}"
                        f"|v| < {limit} m/s, |a| < {AUTO_ACCEL_M_S2} m/s^2, |omega| < {AUTO_RATE_RAD_S} rad/s "
                        f"for at least {AUTO_MIN_S} s (cut at {AUTO_MAX_S} s)")
                return (float(k.t[a]), float(k.t[b - 1])), rule
    best = _best_candidate(k, airborne, settled, steady_parts, speed < AUTO_STEADY_SPEED_M_S)
    raise LogError(f"{log.path}: --calibrate auto: no steady stretch of at least {AUTO_MIN_S} s after {start} "
                   f"(|v| < {AUTO_STEADY_SPEED_M_S} m/s, |a| < {AUTO_ACCEL_M_S2} m/s^2, |omega| < "
                   f"{AUTO_RATE_RAD_S} rad/s): {best}; give the window as --calibrate T0:T1")
