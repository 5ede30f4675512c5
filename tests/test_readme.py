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


def test_readme_config_and_scenario_examples_load(tmp_path: Path) -> None:
    from qukf.experiments.run import load_run_config
    from qukf.sim.scenario import load_scenario

    assert len(TOML_BLOCKS) == 2
    cfg_path, sc_path = tmp_path / "run.toml", tmp_path / "scenario.toml"
    cfg_path.write_text(TOML_BLOCKS[0])
    sc_path.write_text(TOML_BLOCKS[1])
    cfg = load_run_config(cfg_path)
    assert cfg.seed == 3 and cfg.estimator.coupled.q == {"F_h": (0.2, 0.2, 0.2)}
    assert load_scenario(sc_path).segment[0].Fx == 2.0
