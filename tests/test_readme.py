"""Every ```python block of the README runs as written (each block has its own asserts)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from conftest import REPO

BLOCKS = re.findall(r"```python\n(.*?)```", (REPO / "README.md").read_text(), flags=re.S)


def test_readme_has_examples() -> None:
    assert len(BLOCKS) >= 2


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_example_runs(index: int) -> None:
    exec(compile(BLOCKS[index], f"README.md[python block {index}]", "exec"), {"__name__": "readme"})


TOML_BLOCKS = re.findall(r"```toml\n(.*?)```", (REPO / "README.md").read_text(), flags=re.S)


def _toml_block(marker: str) -> str:
    """The README's one TOML block containing ``marker``."""
    found = [b for b in TOML_BLOCKS if marker in b]
    assert len(found) == 1, f"expected one TOML block with {marker!r}, found {len(found)}"
    return found[0]


def test_readme_config_and_scenario_examples_load(tmp_path: Path) -> None:
    from qukf.experiments.run import load_run_config
    from qukf.sim.scenario import load_scenario

    assert len(TOML_BLOCKS) == 3
    cfg_path, sc_path = tmp_path / "run.toml", tmp_path / "scenario.toml"
    cfg_path.write_text(_toml_block("[estimator.coupled.q]"))
    sc_path.write_text(_toml_block("[[segment]]"))
    cfg = load_run_config(cfg_path)
    assert cfg.seed == 3 and cfg.estimator.coupled.q == {"F_h": (0.2, 0.2, 0.2)}
    assert load_scenario(sc_path).segment[0].Fx == 2.0


# What the README claims of its hexacopter (issue 10): under 5 cm RMS tracking, no saturation
# after the first second, on the default scenario scaled to it, qukf-coupled in the loop.
TRACKING_RMS_LIMIT_M = 0.05
SETTLE_S = 1.0


def test_readme_vehicle_file_loads_and_flies(tmp_path: Path) -> None:
    import dataclasses

    import numpy as np

    from qukf.experiments.run import RunConfig, run_scenario, scenario_or_default
    from qukf.vehicles import load_vehicle

    path = tmp_path / "my-hexa.toml"
    path.write_text(_toml_block("[[rotor]]"))
    vehicle = load_vehicle(path)
    assert vehicle.name == "my-hexa" and vehicle.n_rotors == 6
    config = dataclasses.replace(RunConfig(), vehicle=vehicle)
    result, _ = run_scenario(config, scenario_or_default(None, config), "qukf-coupled", progress=False)
    assert result.tracking_error_rms_m() < TRACKING_RMS_LIMIT_M
    assert result.saturation_steps_after(SETTLE_S) == 0
    for series in result.estimates.values():
        assert np.all(np.isfinite(series.wrench))


def _options_of(words: list[str]) -> set[str]:
    """The long options that ``qukf WORDS...`` (a command, or ``study NAME``) accepts."""
    import argparse

    from qukf.cli import _parser

    parser = _parser(words[0])
    for word in words:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[word]
    return {s for a in parser._actions for s in a.option_strings if s.startswith("--")}


def test_every_option_the_readme_shows_exists() -> None:
    """Each ``qukf ...`` line of the README's shell blocks names a command and options that the
    command line has (a renamed option cannot linger in the documentation)."""
    text = (REPO / "README.md").read_text()
    lines = [ln.strip() for block in re.findall(r"```sh\n(.*?)```", text, flags=re.S) for ln in block.splitlines()]
    # a command's usage may continue on the next lines (indented, starting with "[" or "--")
    commands: list[str] = []
    for ln in lines:
        if ln.startswith("qukf "):
            commands.append(ln.split("#")[0])
        elif commands and ln.startswith(("[", "--")):
            commands[-1] += " " + ln.split("#")[0]
    assert len(commands) >= 10
    for cmd in commands:
        words = cmd.split()[1:]
        path = words[:2] if words[0] == "study" else words[:1]
        options = set(re.findall(r"(--[a-z][a-z0-9-]*)", cmd))
        missing = options - _options_of(path)
        assert not missing, f"README: `{cmd}`: no such option {sorted(missing)}"
