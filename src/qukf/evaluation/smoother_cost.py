"""What the fixed-lag smoother costs beside its estimator (wall time, this machine):
``python -m qukf.evaluation.smoother_cost`` prints it as a markdown table. Timing belongs to
benchmarks, not to the tests.
"""

from __future__ import annotations

import numpy as np

from qukf.estimators.fixed_lag import FixedLagSmoother

# --- the smoother's cost (outside the tests: timing belongs to benchmarks) --------------------


def smoother_cost(estimator: str = "qukf-coupled", lag_s: float = 0.5, rate_hz: float = 100.0,
                  output_hz: float | None = None, duration_s: float = 10.0, seed: int = 0,
                  repeats: int = 3) -> dict[str, float]:
    """What the fixed-lag smoother costs beside its estimator, in µs (wall time, this machine).

    The estimator hovers (the hover input held; the paper sensor set every 10 ms, noise from
    ``default_rng(seed)``) and predicts at ``rate_hz`` through ``predict_to``; the smoother
    outputs the nodes at ``output_hz`` (default: every node) with the lag ``lag_s``. Returns,
    each the lowest of ``repeats`` runs: ``estimator_us``, the median of the estimator's own
    calls per prediction; ``link_us``, the smoother's median per prediction that outputs
    nothing (the link: the prediction again and the gain, and the bookkeeping);
    ``output_us``, its median per prediction that outputs a node (the link and a backward pass
    over ``lag_s * rate_hz`` links); ``per_second_ms``, the smoother's cost per second of data
    at those medians."""
    from qukf.estimators import make_estimator
    from qukf.layout import PHYSICAL
    from qukf.quaternion import boxplus
    from qukf.runs.run import RunConfig, model_params

    config = RunConfig()
    params = model_params(config)
    x0 = np.zeros(PHYSICAL.nx)
    x0[0] = 1.0
    x0[PHYSICAL.slice("r_w")] = config.r0_m
    u = np.array([0.0, 0.0, params.mass_kg * params.gravity_m_s2, 0.0, 0.0, 0.0])
    step_ns = round(1e9 / rate_hz)
    pose_every = max(1, round(rate_hz / 100.0))
    out_every = 1 if output_hz is None else max(1, round(rate_hz / output_hz))
    n = round(duration_s * rate_hz)
    best: dict[str, float] = {}
    for _ in range(repeats):
        rng = np.random.default_rng(seed)
        est = make_estimator(estimator, params, config.estimator, x0)
        sm = FixedLagSmoother(est, lag_s, mark_all=out_every == 1)
        own: list[int] = []
        quiet: list[int] = []
        busy: list[int] = []
        for k in range(1, n + 1):
            before = sm.buffer.outputs
            sm.predict_to(k * step_ns / 1e9, u)
            f_ns, s_ns = sm.last_filter_ns, sm.last_smoother_ns
            if k % pose_every == 0:
                y = np.r_[boxplus(x0[0:4], 0.01 * rng.standard_normal(3)), x0[4:7] + 0.01 * rng.standard_normal(3),
                          0.01 * rng.standard_normal(3)]
                sm.update_all(y)
                f_ns += sm.last_filter_ns
                s_ns += sm.last_smoother_ns
            if out_every > 1 and k % out_every == 0:
                sm.mark()
            own.append(f_ns)
            (busy if sm.buffer.outputs > before else quiet).append(s_ns)
        link = float(np.median(quiet)) * 1e-3 if quiet else float("nan")
        output = float(np.median(busy)) * 1e-3
        outputs_per_s = rate_hz / out_every
        per_s = (output * outputs_per_s + (link if quiet else 0.0) * (rate_hz - outputs_per_s)) * 1e-3
        result = {"estimator_us": float(np.median(own)) * 1e-3, "link_us": link, "output_us": output,
                  "per_second_ms": per_s}
        for key, value in result.items():
            best[key] = min(best.get(key, np.inf), value)
    return best


def main() -> None:
    """``python -m qukf.evaluation.smoother_cost``: the smoother's cost at 100 Hz (lags 0.1, 0.25,
    0.5 s) and at 1 kHz (lag 0.5 s, outputs at 100 Hz and at 1 kHz), for the coupled QUKF and
    EKF, as a markdown table."""
    rows: list[tuple[str, float, float, float, dict[str, float]]] = []
    for est in ("qukf-coupled", "ekf-coupled"):
        for lag in (0.1, 0.25, 0.5):
            rows.append((est, lag, 100.0, 100.0, smoother_cost(est, lag, 100.0)))
        rows.append((est, 0.5, 1000.0, 100.0, smoother_cost(est, 0.5, 1000.0, 100.0, duration_s=5.0)))
        rows.append((est, 0.5, 1000.0, 1000.0, smoother_cost(est, 0.5, 1000.0, None, duration_s=5.0)))
    print("| estimator | lag (s) | predictions (Hz) | outputs (Hz) | links per output | estimator µs per "
          "prediction | smoother µs per prediction without / with an output | smoother ms per s of data |")
    print("|---|---|---|---|---|---|---|---|")
    for est, lag, rate, out_hz, r in rows:
        link = "—" if np.isnan(r["link_us"]) else f"{r['link_us']:.1f}"
        print(f"| {est} | {lag:g} | {rate:g} | {out_hz:g} | {lag * rate:g} | {r['estimator_us']:.1f} | "
              f"{link} / {r['output_us']:.1f} | {r['per_second_ms']:.1f} |")


if __name__ == "__main__":
    main()
