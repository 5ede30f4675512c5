"""Vehicles as text for ``qukf vehicles``: the list of presets and one vehicle in full."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import TextIO

import numpy as np

from qukf.vehicles.model import (
    STANDARD_GRAVITY_M_S2,
    WRENCH_ROWS,
    Vehicle,
    authority_warnings,
    hover_authority,
    hover_thrusts_n,
)


def _num(x: float) -> str:
    return f"{x:.6g}"


def _vec(v: Sequence[float], width: int = 10) -> str:
    return "[" + ", ".join(f"{x:>{width}.6g}" for x in v) + "]"


def preset_table(vehicles: Sequence[Vehicle]) -> str:
    """One row per vehicle: name, mass, rotor count, thrust range, hover thrust, allocation."""
    head = ("name", "mass (kg)", "rotors", "thrust per rotor (N)", "max thrust / weight (-)", "allocation")
    rows = []
    for v in vehicles:
        lo, hi = float(np.min(v.thrust_min_n)), float(np.max(v.thrust_max_n))
        tw = float(np.sum(v.thrust_max_n)) / (v.mass_kg * STANDARD_GRAVITY_M_S2)
        rows.append((v.name, _num(v.mass_kg), str(v.n_rotors), f"{lo:g} to {hi:g}", f"{tw:.2f}",
                     "sub-vehicles (eq. (23))" if v.has_sub_vehicles else "minimum-norm"))
    widths = [max(len(r[i]) for r in (head, *rows)) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in (head, *rows)]
    return "\n".join(lines) + "\n"


def vehicle_text(v: Vehicle, source: str, gravity_m_s2: float = STANDARD_GRAVITY_M_S2) -> str:
    """``v`` in full: every field with its unit, the effectiveness matrix and the hover thrusts."""
    J = v.inertia
    f_hover = hover_thrusts_n(v, gravity_m_s2)
    weight = v.mass_kg * gravity_m_s2
    lines = [
        f"vehicle {v.name} ({source})",
        f"mass_kg           {_num(v.mass_kg)} kg",
        "inertia_kg_m2     " + _vec(J[0]) + "  kg m^2, about the centre of mass, body frame (FLU)",
        "                  " + _vec(J[1]),
        "                  " + _vec(J[2]),
        "drag_n_per_m_s    " + _vec(v.drag_n_per_m_s) + "  N per m/s along body x, y, z",
        f"pwm_min/max_us    {v.pwm_min_us:g} .. {v.pwm_max_us:g} µs  a motor output at command 0 .. 1 (qukf stream)",
        "allocation        " + ("sub-vehicles: each one's thrust and moments about its centre, eqs. (19)-(25)"
                                if v.has_sub_vehicles else "minimum-norm rotor thrusts (W = I)"),
        f"rotors            {v.n_rotors}",
    ]
    head = ("rotor", "position_m (m)", "axis (-)", "spin", "c (m)", "thrust_min_n (N)", "thrust_max_n (N)",
            "uav", "hover (N)")
    rows = [(str(i), _vec(r.position_m, 10), _vec(r.axis, 5), f"{r.spin:+d}", _num(r.torque_per_thrust_m),
             _num(r.thrust_min_n), _num(r.thrust_max_n), "-" if r.uav is None else str(r.uav), f"{f_hover[i]:.4g}")
            for i, r in enumerate(v.rotor)]
    widths = [max(len(r[i]) for r in (head, *rows)) for i in range(len(head))]
    lines += ["  " + "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in (head, *rows)]
    E = v.effectiveness()
    lines.append("effectiveness E   body wrench per newton of each rotor (N/N force rows, N m/N torque rows)")
    lines += [f"  {name:<3}" + " ".join(f"{x:>9.4g}" for x in E[i]) for i, name in enumerate(WRENCH_ROWS)]
    lines.append(f"hover             m g = {weight:.4g} N at g = {gravity_m_s2:g} m/s^2; the allocation asks "
                 f"{float(np.min(f_hover)):.4g} to {float(np.max(f_hover)):.4g} N per rotor; the rotors' "
                 f"maximum total {float(np.sum(v.thrust_max_n)):.4g} N "
                 f"(thrust / weight {float(np.sum(v.thrust_max_n)) / weight:.2f})")
    axes, condition = hover_authority(v, gravity_m_s2)
    lines.append("authority         what the rotors can add at hover along each axis before one reaches a limit "
                 f"(condition number of the [Fz, Mx, My, Mz] rows of E: {condition:.3g})")
    lines += [f"  {a.axis:<3} +{a.up:.4g} / -{a.down:.4g} {a.unit}  (+{a.up_per_inertia:.3g} / "
              f"-{a.down_per_inertia:.3g} {a.per_inertia_unit})" for a in axes]
    lines += [f"warning           {w}" for w in authority_warnings(v, gravity_m_s2)]
    if v.control:
        lines.append("control           " + ", ".join(f"{k} = {val!r}" for k, val in v.control.items()))
    else:
        lines.append("control           no overrides: the default gains scaled to the vehicle")
    return "\n".join(lines) + "\n"


def warn_marginal(v: Vehicle, file: TextIO | None = None) -> None:
    """One line (``qukf: warning: ...``) on ``file`` (default stderr) for each axis on which
    ``v``'s control authority at hover is marginal (:func:`~qukf.vehicles.model.authority_warnings`)."""
    for w in authority_warnings(v):
        print(f"qukf: warning: {w}", file=sys.stderr if file is None else file)
