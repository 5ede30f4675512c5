"""The README's ```python block runs as written (it has its own asserts), and every ``qukf``
command that the README and docs/ show names options the command line has. The pages of docs/
are run by tests/test_docs.py."""

from __future__ import annotations

import re

import pytest

from conftest import REPO

BLOCKS = re.findall(r"```python\n(.*?)```", (REPO / "README.md").read_text(), flags=re.S)


def test_readme_has_examples() -> None:
    # one short snippet; the longer examples live in docs/ (tests/test_docs.py runs them)
    assert len(BLOCKS) == 1


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_example_runs(index: int) -> None:
    exec(compile(BLOCKS[index], f"README.md[python block {index}]", "exec"), {"__name__": "readme"})


def test_readme_has_no_toml_blocks() -> None:
    """The configuration and vehicle examples live in docs/ (tests/test_docs.py loads them)."""
    assert "```toml" not in (REPO / "README.md").read_text()


def _options_of(words: list[str]) -> set[str]:
    """The long options that ``qukf WORDS...`` (a command, or ``study NAME``) accepts."""
    import argparse

    from qukf.cli import _parser

    parser = _parser(words[0])
    for word in words:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[word]
    return {s for a in parser._actions for s in a.option_strings if s.startswith("--")}


DOCUMENTS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]


def test_every_option_the_readme_shows_exists() -> None:
    """Each ``qukf ...`` line of the shell and text blocks of the README and docs/ names a command
    and options that the command line has (a renamed option cannot linger in the documentation)."""
    blocks = [block.splitlines() for doc in DOCUMENTS
              for block in re.findall(r"```(?:sh|text)\n(.*?)```", doc.read_text(), flags=re.S)]
    # a command's usage may continue on the next lines of its block (indented, starting with "["
    # or "--"); a line of anything else ends it
    commands: list[str] = []
    for block in blocks:
        continuing = False
        for ln in (ln.strip() for ln in block):
            if ln.startswith("qukf "):
                commands.append(ln.split("#")[0])
                continuing = True
            elif continuing and ln.startswith(("[", "--")):
                commands[-1] += " " + ln.split("#")[0]
            else:
                continuing = False
    assert len(commands) >= 10
    for cmd in commands:
        words = cmd.split()[1:]
        path = words[:2] if words[0] == "study" else words[:1]
        options = set(re.findall(r"(--[a-z][a-z0-9-]*)", cmd))
        missing = options - _options_of(path)
        assert not missing, f"`{cmd}`: no such option {sorted(missing)}"
