"""The pages of docs/ run as written, cite nothing a reader cannot see, and the CLI reference
matches the argument parser.

* Every ```python block of every docs/*.md page is executed (from the repository root, each
  block in a fresh namespace; each block has its own asserts).
* Every ```sh block is run by bash as one script with ``set -e`` (so every line must succeed),
  in a temporary working directory that holds a link to the repository's ``examples/`` (the
  blocks are written to be typed at the repository root), with this environment's ``qukf``
  first on ``PATH``. A block that reads the project's sample flight logs names them through
  ``$QUKF_FLIGHT_LOGS``; it runs when the shared data folder is present and is skipped, with
  the reason, when it is not. Blocks that show commands too long for a test, or output, are
  ```text and are not run. The README's own ```sh block (``make demo``, ``make test``) is not
  run here: it would run the test suite from inside itself.
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO, SHARED_DATA

DOCS = REPO / "docs"
PAGES = sorted(DOCS.glob("*.md"))
FLIGHT_LOGS_VAR = "QUKF_FLIGHT_LOGS"
# A shell block gets this long (s) to finish: the first one to need a kernel compiles it.
SH_TIMEOUT_S = 900


def _blocks(lang: str) -> list[tuple[str, int, str]]:
    """``(page name, index on that page, text)`` of every ```lang block of docs/."""
    out = []
    for page in PAGES:
        found = re.findall(rf"```{lang}\n(.*?)```", page.read_text(encoding="utf-8"), flags=re.S)
        out += [(page.name, i, text) for i, text in enumerate(found)]
    return out


PYTHON_BLOCKS = _blocks("python")
SH_BLOCKS = _blocks("sh")
TOML_BLOCKS = _blocks("toml")


def test_docs_have_runnable_blocks() -> None:
    # the estimator example and the two generic-UKF examples that moved here from the README,
    # and the quaternion, flight-log, vehicle and model-layout ones
    assert len(PYTHON_BLOCKS) >= 6
    assert len(SH_BLOCKS) >= 5
    assert {name for name, _, _ in SH_BLOCKS} >= {"getting-started.md", "replay.md", "vehicles.md",
                                                  "configuration.md"}


@pytest.mark.parametrize(("page", "index"), [(p, i) for p, i, _ in PYTHON_BLOCKS])
def test_docs_python_block_runs(page: str, index: int, monkeypatch: pytest.MonkeyPatch) -> None:
    text = next(t for p, i, t in PYTHON_BLOCKS if (p, i) == (page, index))
    monkeypatch.chdir(REPO)
    exec(compile(text, f"docs/{page}[python block {index}]", "exec"), {"__name__": "docs"})


@pytest.mark.parametrize(("page", "index"), [(p, i) for p, i, _ in SH_BLOCKS])
def test_docs_shell_block_runs(page: str, index: int, tmp_path: Path) -> None:
    text = next(t for p, i, t in SH_BLOCKS if (p, i) == (page, index))
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["MPLBACKEND"] = "Agg"
    if FLIGHT_LOGS_VAR in text:
        if not SHARED_DATA.is_dir():
            pytest.skip(f"docs/{page} shell block {index} reads the sample flight logs, "
                        f"and the shared data folder ({SHARED_DATA.name}/ beside the repository) is absent")
        env[FLIGHT_LOGS_VAR] = str(SHARED_DATA)
    (tmp_path / "examples").symlink_to(REPO / "examples", target_is_directory=True)
    run = subprocess.run(["bash", "-e", "-c", text], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=SH_TIMEOUT_S, check=False)
    assert run.returncode == 0, (f"docs/{page} shell block {index} failed (exit {run.returncode}):\n{text}\n"
                                 f"--- stdout\n{run.stdout[-3000:]}\n--- stderr\n{run.stderr[-3000:]}")


# --- nothing a reader cannot see: no issue numbers, no specification sections, no paths outside
CITATIONS = {"an issue": re.compile(r"issue \d", re.I), "the specification": re.compile(r"SPEC"),
             "a path outside the repository": re.compile(r"\.\./shared")}
TEXTS = [REPO / "README.md", REPO / "examples" / "README.md", *PAGES]


def _cites(path: Path) -> list[str]:
    hits = []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        hits += [f"{path.relative_to(REPO)}:{n}: {what}: {line.strip()}"
                 for what, pattern in CITATIONS.items() if pattern.search(line)]
    return hits


@pytest.mark.parametrize("path", TEXTS, ids=[str(p.relative_to(REPO)) for p in TEXTS])
def test_documents_cite_nothing_the_reader_cannot_see(path: Path) -> None:
    hits = _cites(path)
    assert not hits, "\n".join(hits)


# --- the CLI reference is the parser's
def _gen_cli_docs():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("gen_cli_docs", REPO / "tools" / "gen_cli_docs.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_cli_reference_is_in_sync() -> None:
    gen = _gen_cli_docs()
    expected = gen.render()
    assert (DOCS / "cli.md").read_text(encoding="utf-8") == expected, \
        "docs/cli.md differs from the argument parser: run python tools/gen_cli_docs.py"
    assert gen.main(["--check"]) == 0
    from qukf.cli import PARSERS

    for name in PARSERS:  # every subcommand has its section
        assert f"\n## qukf {name}\n" in expected


def test_cli_check_fails_on_a_stale_page(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    gen = _gen_cli_docs()
    stale = tmp_path / "cli.md"
    stale.write_text((DOCS / "cli.md").read_text(encoding="utf-8").replace("--seed", "--sead"), encoding="utf-8")
    monkeypatch.setattr(gen, "PAGE", stale)
    monkeypatch.setattr(gen, "REPO", tmp_path)
    assert gen.main(["--check"]) == 1


# --- the TOML examples load and say what their pages say
def _toml_block(marker: str) -> str:
    """The one TOML block of docs/ containing ``marker``."""
    found = [t for _, _, t in TOML_BLOCKS if marker in t]
    assert len(found) == 1, f"expected one TOML block with {marker!r}, found {len(found)}"
    return found[0]


def test_docs_config_and_scenario_examples_load(tmp_path: Path) -> None:
    from qukf.runs.run import load_run_config
    from qukf.sim.scenario import load_scenario

    assert len(TOML_BLOCKS) == 3
    assert sorted(p for p, _, _ in TOML_BLOCKS) == ["configuration.md", "configuration.md", "vehicles.md"]
    cfg_path, sc_path = tmp_path / "run.toml", tmp_path / "scenario.toml"
    cfg_path.write_text(_toml_block("[estimator.coupled.q]"))
    sc_path.write_text(_toml_block("[[segment]]"))
    cfg = load_run_config(cfg_path)
    assert cfg.seed == 3 and cfg.estimator.coupled.q == {"F_h": (0.2, 0.2, 0.2)}
    assert load_scenario(sc_path).segment[0].Fx == 2.0


# What docs/vehicles.md claims of its hexacopter: under 5 cm RMS tracking, no saturation after
# the first second, on the default scenario scaled to it, qukf-coupled in the loop.
TRACKING_RMS_LIMIT_M = 0.05
SETTLE_S = 1.0


def test_docs_vehicle_file_loads_and_flies(tmp_path: Path) -> None:
    import dataclasses

    import numpy as np

    from qukf.runs.run import RunConfig, run_scenario, scenario_or_default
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


# --- links between the pages are relative and lead somewhere
LINK = re.compile(r"\]\(([^)\s]+)\)")


def _anchors(path: Path) -> set[str]:
    """The anchors of a markdown page: its headings as GitHub spells them, and explicit ids."""
    text = path.read_text(encoding="utf-8")
    text = re.sub(r"```.*?```", "", text, flags=re.S)  # no headings inside code blocks
    out = set(re.findall(r'<a id="([^"]+)"></a>', text))
    for heading in re.findall(r"^#+ (.+)$", text, flags=re.M):
        slug = re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
        out.add(slug)
    return out


@pytest.mark.parametrize("path", TEXTS, ids=[str(p.relative_to(REPO)) for p in TEXTS])
def test_links_resolve(path: Path) -> None:
    bad = []
    for target in LINK.findall(path.read_text(encoding="utf-8")):
        if target.startswith(("http://", "https://")):
            continue
        file, _, anchor = target.partition("#")
        dest = (path.parent / file).resolve() if file else path
        if not dest.exists() or REPO not in dest.parents:
            bad.append(f"{target}: no such file in the repository")
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            bad.append(f"{target}: no such heading or anchor")
    assert not bad, f"{path.relative_to(REPO)}: " + "; ".join(bad)
