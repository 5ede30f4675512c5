"""The Table III layout: the paper's EKF and QUKF columns beside our four estimators."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from qukf.runs.metrics import RMSE_UNITS, improvement_percent

# The paper's Table III (RMSE), for reference; the paper gives no Mx, My or attitude angle.
PAPER_TABLE_III: dict[str, tuple[float, float]] = {
    "x": (0.0040, 0.00082), "y": (0.0039, 0.00083), "z": (0.0040, 0.00082),
    "vx": (0.0495, 0.0404), "vy": (0.0489, 0.0393), "vz": (0.0497, 0.0396),
    "p": (0.0181, 0.0102), "q": (0.0652, 0.0219), "r": (0.0265, 0.0108),
    "Fx": (0.0105, 0.0100), "Fy": (0.0091, 0.0135), "Fz": (0.0149, 0.0109),
    "Mz": (0.0374, 0.0077),
}
PAPER_UPDATE_MS = 0.7656  # MATLAB, i7-1355U laptop

MODES = ("paper", "coupled")
# The convergence table counts the ramps after which the estimate settles within this time (s).
FAST_CONVERGENCE_S = 1.0
ROW_LABELS = {"att_deg": "attitude"}


def _num(v: float | None) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    if math.isinf(v):
        return "not converged"
    return f"{v:.4g}"


def _pct(v: float) -> str:
    return "—" if math.isnan(v) else f"{v:+.1f} %"


# The published columns' heads: the paper's own numbers, never a run of ours.
PUBLISHED_HEADS = ("published EKF (paper's Table III)", "published QUKF (paper's Table III)")


def table_iii_markdown(filters: Mapping[str, Mapping[str, Any]], published: bool = True) -> str:
    """Markdown table of RMSE per component: with ``published``, the paper's own EKF and QUKF
    numbers first (:data:`PUBLISHED_HEADS`; they belong to the paper's vehicle only), then this
    run's EKF and QUKF of each mode and the QUKF's improvement over the EKF of the same mode
    (``100 (EKF - QUKF)/EKF``)."""
    head = ["state (unit)", *(PUBLISHED_HEADS if published else ())]
    for mode in MODES:
        head += [f"this run: ekf-{mode}", f"this run: qukf-{mode}", f"improvement ({mode})"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for comp, unit in RMSE_UNITS.items():
        row = [f"{ROW_LABELS.get(comp, comp)} ({unit})"]
        if published:
            paper = PAPER_TABLE_III.get(comp)
            row += [_num(paper[0] if paper else None), _num(paper[1] if paper else None)]
        for mode in MODES:
            e = filters.get(f"ekf-{mode}", {}).get("rmse", {}).get(comp)
            q = filters.get(f"qukf-{mode}", {}).get("rmse", {}).get(comp)
            row += [_num(e), _num(q), _pct(improvement_percent(e, q)) if e is not None and q is not None
                    else "—"]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def _pair(filtered: float | None, raw: float | None) -> str:
    return f"{_num(filtered)} / {_num(raw)}"


def convergence_markdown(filters: Mapping[str, Mapping[str, Any]]) -> str:
    """Markdown table of the convergence times ``t_c`` (s) per wrench component (the mean over
    its ramps; "not converged" if any ramp's estimate never settles) and their mean, each as
    "filtered / raw" (``t_c`` on the error after the trailing filter, ``t_c_raw`` on the raw
    error; see :mod:`qukf.runs.metrics`)."""
    comps = sorted({c for f in filters.values() for c in f.get("t_c", {}) if c != "mean"},
                   key=lambda c: list(RMSE_UNITS).index(c))
    head = ["estimator", *[f"t_c {c} (s), filtered / raw" for c in comps], "mean t_c (s), filtered / raw",
            f"ramps with t_c < {FAST_CONVERGENCE_S:g} s, filtered / raw", "median update (µs)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def fast(ramps: list[Mapping[str, Any]], field: str) -> int:
        return sum(1 for r in ramps if r.get(field) is not None and r[field] < FAST_CONVERGENCE_S)

    for name, f in filters.items():
        tc, raw = f.get("t_c", {}), f.get("t_c_raw", {})
        ramps = f.get("t_c_ramps", [])
        cells = [_pair(tc.get(c), raw.get(c)) for c in (*comps, "mean")]
        lines.append("| " + " | ".join([name, *cells, f"{fast(ramps, 't_c')} / {fast(ramps, 't_c_raw')} of "
                                        f"{len(ramps)}", _num(f.get("update_us_median"))]) + " |")
    return "\n".join(lines) + "\n"
