"""Generated vehicle files and run configurations, valid or not in every field: a vehicle file
ends in ``qukf vehicles``'s description or in one line with exit status 2, and a configuration
loads or is refused with a :class:`ConfigError` naming the field, never another exception."""

from __future__ import annotations

import contextlib
import io
import math
from typing import Any

import pytest
import tomli_w
from hypothesis import event, given, settings
from hypothesis import strategies as st

from qukf.cli import main
from qukf.configio import ConfigError
from qukf.runs.run import load_run_config

EXIT_BAD_INPUT = 2

# Numbers a field may be given: ordinary ones, and the ones a reader must refuse.
NUMBERS = st.one_of(st.floats(min_value=-10.0, max_value=10.0), st.sampled_from([0.0, -1.0, 1e-30, 1e30, math.inf,
                                                                                  -math.inf, math.nan]))
ODD_VALUES = st.sampled_from(["x", True, [], {}, [1.0, 2.0], None])


def _damaged(draw: st.DrawFn, data: dict[str, Any]) -> dict[str, Any]:
    """``data`` with, half of the time, one field (at any depth) given an odd number or a value
    of the wrong kind, or left out (None)."""
    if draw(st.booleans()):
        return data
    paths: list[tuple[Any, ...]] = []

    def walk(node: Any, path: tuple[Any, ...]) -> None:
        items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
        for k, v in items:
            paths.append((*path, k))
            walk(v, (*path, k))

    walk(data, ())
    if not paths:
        return data
    path = draw(st.sampled_from(paths))
    node = data
    for k in path[:-1]:
        node = node[k]
    value = draw(st.one_of(NUMBERS, ODD_VALUES))
    if value is None and isinstance(node, dict):
        del node[path[-1]]
    elif value is not None:
        node[path[-1]] = value
    return data


@st.composite
def vehicle_mapping(draw: st.DrawFn) -> dict[str, Any]:
    n = draw(st.sampled_from([4, 4, 6, 8, 8, 0, 2, 3]))
    radius = draw(st.floats(0.1, 1.0))
    rotors = []
    for i in range(n):
        angle = 2 * math.pi * i / max(n, 1) + draw(st.floats(-0.2, 0.2))
        rotors.append({"position_m": [radius * math.cos(angle), radius * math.sin(angle), 0.0],
                       "axis": draw(st.sampled_from([[0.0, 0.0, 1.0], [0.0, 0.0998752, 0.9950000]])),
                       "spin": (-1) ** i, "torque_per_thrust_m": draw(st.floats(1e-4, 0.05)),
                       "thrust_min_n": 0.0, "thrust_max_n": draw(st.floats(1.0, 50.0))})
    j = draw(st.floats(1e-3, 1.0))
    data = {"name": "fuzzed", "mass_kg": draw(st.floats(0.05, 5.0)),
            "inertia_kg_m2": [[j, 0.0, 0.0], [0.0, j, 0.0], [0.0, 0.0, 2 * j]], "rotor": rotors}
    if draw(st.booleans()):
        data["drag_n_per_m_s"] = [0.1, 0.1, draw(st.floats(0.0, 1.0))]
    return _damaged(draw, data)


def _toml(data: dict[str, Any]) -> str | None:
    """The mapping as TOML, or None when TOML cannot hold it (NaN and infinities it can)."""
    try:
        return tomli_w.dumps(data)
    except (TypeError, ValueError):
        return None


@settings(max_examples=60, derandomize=True)
@given(data=vehicle_mapping())
def test_a_vehicle_file_ends_in_its_description_or_one_line(data: dict[str, Any],
                                                            tmp_path_factory: pytest.TempPathFactory) -> None:
    text = _toml(data)
    if text is None:
        return
    path = tmp_path_factory.mktemp("vehicle") / "fuzzed.toml"
    path.write_text(text)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["vehicles", str(path)])
    event("described" if code == 0 else "one line")
    assert "Traceback" not in err.getvalue()
    if code == 0:
        assert out.getvalue().startswith("vehicle fuzzed (file ")
    else:
        assert code == EXIT_BAD_INPUT and err.getvalue().startswith("qukf: error: ")
        assert err.getvalue().count("\n") == 1, err.getvalue()


@st.composite
def config_mapping(draw: st.DrawFn) -> dict[str, Any]:
    data: dict[str, Any] = {"duration_s": draw(st.floats(0.1, 60.0)), "seed": draw(st.integers(0, 10)),
                            "r0_m": [0.0, 0.0, draw(st.floats(0.5, 3.0))],
                            "plant": {"sample_time_s": draw(st.sampled_from([0.01, 0.005])),
                                      "rk4_substeps": draw(st.integers(1, 20)), "gravity_m_s2": 9.81},
                            "estimator": {"delta": draw(st.floats(1.0, 100.0))}}
    if draw(st.booleans()):
        data["smooth_lag_s"] = draw(st.floats(0.0, 2.0))
    if draw(st.integers(0, 9)) == 0:
        data[draw(st.sampled_from(["no_such_key", "plant", "estimator"]))] = {"no_such_key": 1}
    return _damaged(draw, data)


@settings(max_examples=80, derandomize=True)
@given(data=config_mapping())
def test_a_configuration_loads_or_names_the_field(data: dict[str, Any],
                                                  tmp_path_factory: pytest.TempPathFactory) -> None:
    text = _toml(data)
    if text is None:
        return
    path = tmp_path_factory.mktemp("config") / "fuzzed.toml"
    path.write_text(text)
    try:
        load_run_config(path)
        event("loaded")
    except ConfigError as exc:
        event("refused")
        assert str(exc).startswith(f"{path}: ") and "\n" not in str(exc), str(exc)
