"""The package's architecture, read from its source: the import graph of ``src/qukf`` (every
import, at module level, inside functions and under ``TYPE_CHECKING``) has no cycle, and its
imports point one way, down the layers:

    foundation  qukf, qukf._jit, qukf._clock, qukf._progress, qukf._io, qukf.configio, qukf._memory,
                qukf._cores, qukf._chi2, qukf._figures, qukf._figure_workers (the processes that draw, without
                matplotlib), qukf.dispatch, qukf.layout, qukf.names (the names a command line offers)
    0           qukf.quaternion, qukf.vehicles
    1           qukf.filters (the filter core: UKF, EKF, RTS, the linear KF), qukf.sensors, qukf.logs,
                qukf.control
    2           qukf.models, qukf.sim, qukf.ukf
    3           qukf.estimators
    4           qukf.runs (the wiring every command needs)
    5           qukf.replay, qukf.evaluation
    6           qukf.studies (research, apart from the product), qukf.live (live estimation from a
                MAVLink link, on the replay's own per-event step: above qukf.replay)
    7           qukf.commands (one module per verb)
    8           qukf.cli (dispatch only)

A module may import its own package and the layers below its own, nothing beside or above it.
The figures are drawn only where outputs are written, and matplotlib is imported at module
level only by the figures modules.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
ROOT = SRC / "qukf"

FOUNDATION = ("qukf", "qukf._jit", "qukf._clock", "qukf._progress", "qukf._io", "qukf.configio", "qukf._memory",
              "qukf._cores", "qukf._chi2", "qukf._figures", "qukf._figure_workers", "qukf.dispatch", "qukf.layout",
              "qukf.names")
LAYERS: tuple[tuple[str, ...], ...] = (
    ("qukf.quaternion", "qukf.vehicles"),
    ("qukf.filters", "qukf.sensors", "qukf.logs", "qukf.control"),
    ("qukf.models", "qukf.sim", "qukf.ukf"),
    ("qukf.estimators",),
    ("qukf.runs",),
    ("qukf.replay", "qukf.evaluation"),
    ("qukf.studies", "qukf.live"),
    ("qukf.commands",),
    ("qukf.cli",),
)
# The figures modules and the only modules that import them (the tests aside).
FIGURES = {"qukf.runs.figures": {"qukf.runs.outputs"},
           "qukf.replay.figures": {"qukf.replay.outputs", "qukf.replay.drawing"},
           "qukf._figures": {"qukf.runs.figures", "qukf.replay.figures"}}


@cache
def modules() -> dict[str, tuple[Path, bool]]:
    """Every module of the package: its dotted name -> (file, is a package's ``__init__``)."""
    out = {}
    for path in sorted(ROOT.rglob("*.py")):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        if is_package:
            parts.pop()
        out[".".join(parts)] = (path, is_package)
    return out


def _resolve(name: str) -> str | None:
    """The module of ``name`` (a module, or a name inside one): the longest known prefix."""
    mods = modules()
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name or None


@cache
def imports() -> dict[str, frozenset[str]]:
    """module -> the package's modules it imports, anywhere in its source."""
    graph = {}
    for mod, (path, is_package) in modules().items():
        package = mod if is_package else mod.rpartition(".")[0]
        deps: set[str | None] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                deps.update(_resolve(a.name) for a in node.names if a.name.split(".")[0] == "qukf")
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    source = ".".join(base + ([node.module] if node.module else []))
                else:
                    source = node.module or ""
                if source.split(".")[0] != "qukf":
                    continue
                for alias in node.names:
                    full = f"{source}.{alias.name}"
                    deps.add(full if full in modules() else _resolve(source))
        deps.discard(None)
        deps.discard(mod)
        graph[mod] = frozenset(d for d in deps if d is not None)
    return graph


def _find_cycle(graph: dict[str, frozenset[str]]) -> list[str] | None:
    """One cycle of ``graph`` as ``[a, b, ..., a]``, or None."""
    state: dict[str, int] = {}  # 1: on the path, 2: done
    path: list[str] = []

    def visit(v: str) -> list[str] | None:
        state[v] = 1
        path.append(v)
        for w in sorted(graph[v]):
            if state.get(w) == 1:
                return path[path.index(w):] + [w]
            if w not in state and (found := visit(w)) is not None:
                return found
        path.pop()
        state[v] = 2
        return None

    for v in sorted(graph):
        if v not in state and (found := visit(v)) is not None:
            return found
    return None


def _unit(mod: str) -> str:
    """The layer unit of a module: ``qukf.runs.run`` -> ``qukf.runs``; a foundation module is its own."""
    if mod in FOUNDATION:
        return mod
    for layer in LAYERS:
        for unit in layer:
            if mod == unit or mod.startswith(unit + "."):
                return unit
    raise AssertionError(f"{mod}: in no layer of tests/test_architecture.py (add it to LAYERS)")


def _rank(unit: str) -> int:
    if unit in FOUNDATION:
        return -1
    return next(i for i, layer in enumerate(LAYERS) if unit in layer)


def test_the_graph_is_read() -> None:
    graph = imports()
    assert "qukf.cli" in graph and "qukf.runs.run" in graph
    assert "qukf.commands.simulate" in graph["qukf.cli"]  # a lazy import, inside a function
    from qukf.cli import VERBS

    assert {f"qukf.commands.{verb}" for verb in VERBS} <= graph["qukf.cli"]
    assert "qukf.runs.run" in graph["qukf.commands.simulate"]


def test_the_find_cycle_helper_finds_one() -> None:
    assert _find_cycle({"a": frozenset({"b"}), "b": frozenset({"c"}), "c": frozenset({"a"})}) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": frozenset({"b"}), "b": frozenset()}) is None


def test_no_import_cycle() -> None:
    cycle = _find_cycle(dict(imports()))
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_every_module_is_in_a_layer() -> None:
    for mod in modules():
        _unit(mod)


def test_imports_point_down_the_layers() -> None:
    wrong = []
    for mod, deps in imports().items():
        unit = _unit(mod)
        for dep in deps:
            target = _unit(dep)
            if target != unit and target not in FOUNDATION and _rank(target) >= _rank(unit):
                wrong.append(f"{mod} -> {dep}")
    assert wrong == []


@pytest.mark.parametrize(("lower", "forbidden"), [
    ("qukf.filters", ("qukf.models", "qukf.sensors", "qukf.sim", "qukf.control", "qukf.estimators", "qukf.vehicles")),
    ("qukf.sim", ("qukf.filters", "qukf.models", "qukf.estimators", "qukf.ukf")),
    ("qukf.control", ("qukf.filters", "qukf.models", "qukf.estimators", "qukf.sim", "qukf.ukf")),
    ("qukf.estimators", ("qukf.sim", "qukf.control", "qukf.vehicles")),
])
def test_layer_rules(lower: str, forbidden: tuple[str, ...]) -> None:
    """The filter core knows no vehicle, model or sensor; the simulation and the controllers
    see no estimator; the estimators know nothing of the simulation or the controllers."""
    wrong = [f"{mod} -> {dep}" for mod, deps in imports().items() if _unit(mod) == lower
             for dep in deps if _unit(dep) in forbidden]
    assert wrong == []


def test_only_the_cli_imports_the_commands() -> None:
    wrong = [f"{mod} -> {dep}" for mod, deps in imports().items() for dep in deps
             if _unit(dep) == "qukf.commands" and _unit(mod) not in ("qukf.cli", "qukf.commands")]
    assert wrong == []
    assert {_unit(d) for d in imports()["qukf.cli"]} <= {"qukf.commands", "qukf.configio"}


def test_figures_are_drawn_only_where_outputs_are_written() -> None:
    for figures, allowed in FIGURES.items():
        users = {mod for mod, deps in imports().items() if figures in deps}
        assert users <= allowed, figures


def test_matplotlib_is_imported_at_module_level_only_by_figures_modules() -> None:
    for mod, (path, _) in modules().items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        top = [n for n in tree.body if isinstance(n, ast.Import | ast.ImportFrom)]
        names = [a.name for n in top if isinstance(n, ast.Import) for a in n.names]
        names += [n.module or "" for n in top if isinstance(n, ast.ImportFrom)]
        if any(name.split(".")[0] == "matplotlib" for name in names):
            assert mod in FIGURES, mod


# The most parameters a function in src/qukf may take (self and cls not counted): more travel
# together as a named record.
MAX_PARAMETERS = 12


def _parameter_counts() -> list[tuple[int, str]]:
    counts = []
    for path in sorted(ROOT.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                a = node.args
                names = [x.arg for x in (*a.posonlyargs, *a.args, *a.kwonlyargs)]
                n = len(names) + (a.vararg is not None) + (a.kwarg is not None)
                n -= bool(names) and names[0] in ("self", "cls")
                counts.append((n, f"{path.relative_to(SRC)}:{node.lineno} {node.name}"))
    return counts


def test_the_parameter_count_is_read() -> None:
    # config, scenario, in_loop, beside, progress, rng, stretches, threads, force
    simulate = [n for n, where in _parameter_counts() if where.startswith("qukf/sim/loop.py:")
                and where.endswith(" simulate")]
    assert simulate == [9]


def test_no_function_takes_more_than_twelve_parameters() -> None:
    over = [f"{where} ({n})" for n, where in _parameter_counts() if n > MAX_PARAMETERS]
    assert not over, "take more than 12 parameters: " + ", ".join(over)
