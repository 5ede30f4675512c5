"""The set-up a fresh clone gets: the Makefile installs from constraints.txt, and the pins name
an exact version of every tool and library that `make test` runs."""

from __future__ import annotations

import os
import re
import tomllib
from importlib import metadata

import pytest

from conftest import REPO

PINS = REPO / "constraints.txt"
MAKEFILE = REPO / "Makefile"
PYPROJECT = REPO / "pyproject.toml"
# What `make test` runs besides the package: the installer, the build backend, the linters
# and the test runner with its plug-ins.
TOOLS = ("pip", "setuptools", "wheel", "ruff", "mypy", "pytest", "pytest-xdist", "hypothesis")
PIN_LINE = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([A-Za-z0-9.+!_-]+)$")
# `make check-latest` runs this suite against the newest releases, on purpose off the pins.
UNPINNED_ENV = "QUKF_UNPINNED"


def canonical(name: str) -> str:
    """A distribution name as pip compares them (PEP 503)."""
    return re.sub(r"[-_.]+", "-", name).lower()


def pins() -> dict[str, str]:
    out: dict[str, str] = {}
    for n, raw in enumerate(PINS.read_text().splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        match = PIN_LINE.match(line)
        assert match, f"constraints.txt:{n}: not an exact pin 'name==version': {raw!r}"
        name = canonical(match.group(1))
        assert name not in out, f"constraints.txt:{n}: {name} pinned twice"
        out[name] = match.group(2)
    return out


def requirement_name(spec: str) -> str:
    return canonical(re.split(r"[\[<>=!~ ;]", spec, maxsplit=1)[0])


def makefile_vars() -> dict[str, str]:
    found = re.findall(r"^([A-Z_]+)\s*[:?]?=\s*(.*)$", MAKEFILE.read_text(), flags=re.M)
    return {k: v.strip() for k, v in found}


def recipe(target: str) -> list[str]:
    """The recipe lines of ``target`` in the Makefile."""
    lines = MAKEFILE.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if re.match(rf"^{re.escape(target)}\s*:", line))
    body = []
    for line in lines[start + 1:]:
        if not line.startswith("\t"):
            break
        body.append(line.strip())
    return body


def test_every_pin_is_exact_and_names_the_tools() -> None:
    pinned = pins()
    missing = [t for t in TOOLS if canonical(t) not in pinned]
    assert not missing, f"constraints.txt pins no version of {missing}"


def test_the_makefile_installs_from_the_pins() -> None:
    variables = makefile_vars()
    assert variables["PINS"] == PINS.name
    install = [line for line in recipe("$(STAMP)") if "pip install" in line]
    assert len(install) >= 2, install
    for line in install:
        assert "--constraint $(PINS)" in line, f"an install without the pins: {line}"
    assert any("--build-constraint $(PINS)" in line and "-e " in line for line in install)
    assert any(re.search(r"--constraint \$\(PINS\) pip setuptools wheel$", line) for line in install), \
        "pip and the build backend are not pinned in the venv"
    # The venv is rebuilt when the pins change.
    assert re.search(r"^\$\(STAMP\):.*\$\(PINS\)", MAKEFILE.read_text(), flags=re.M)
    for line in recipe("bench"):
        if "pip install" in line:
            assert "--constraint $(PINS)" in line, f"bench installs without the pins: {line}"


def test_make_test_runs_only_pinned_tools() -> None:
    pinned = pins()
    ran = " ".join(recipe("lint") + recipe("test"))
    for tool in ("ruff", "mypy", "pytest"):
        assert tool in ran
    assert "-n $(WORKERS)" in ran and canonical("pytest-xdist") in pinned


def test_runtime_dependencies_keep_lower_bounds_and_are_pinned() -> None:
    project = tomllib.loads(PYPROJECT.read_text())["project"]
    pinned = pins()
    extras = makefile_vars()["EXTRAS"].split(",")
    wanted = list(project["dependencies"])
    for extra in extras:
        wanted += project["optional-dependencies"][extra]
    for spec in wanted:
        assert ">=" in spec and "==" not in spec, f"pyproject.toml: {spec!r} is not a lower bound"
        assert requirement_name(spec) in pinned, f"{spec!r} is installed by make test but not pinned"


@pytest.mark.skipif(os.environ.get(UNPINNED_ENV) == "1", reason="make check-latest runs off the pins on purpose")
def test_this_environment_is_the_pinned_one() -> None:
    pinned = pins()
    off = []
    for dist in metadata.distributions():
        name = canonical(dist.metadata["Name"])
        if name == "qukf":
            continue
        if name in pinned and pinned[name] != dist.version:
            off.append(f"{name} {dist.version} (pinned {pinned[name]})")
    assert not off, "installed versions differ from constraints.txt: " + ", ".join(off)
    installed = {canonical(d.metadata["Name"]) for d in metadata.distributions()}
    assert not [t for t in TOOLS if canonical(t) not in installed]


def test_the_ros_and_mavlink_extras_are_the_bags_and_live_extras() -> None:
    extras = tomllib.loads(PYPROJECT.read_text())["project"]["optional-dependencies"]
    assert extras["ros"] == ["qukf[bags]"] and extras["mavlink"] == ["qukf[live]"]
    assert {requirement_name(s) for s in extras["bags"]} == {"rosbags", "mcap"}
    assert {requirement_name(s) for s in extras["live"]} == {"pymavlink"}
