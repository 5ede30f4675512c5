"""Write docs/cli.md, the command-line reference, from the ``qukf`` argument parser.

    python tools/gen_cli_docs.py            # (re)write docs/cli.md
    python tools/gen_cli_docs.py --check    # exit 1 if docs/cli.md differs from what it would write

The page holds the ``--help`` text of ``qukf`` and of every subcommand (and of every
sub-subcommand, such as ``qukf study attitude``), in the order of the parser's help. The help is
formatted at a fixed width (:data:`WIDTH` columns), whatever the terminal, so that the page does
not depend on where it was generated.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PAGE = REPO / "docs" / "cli.md"
WIDTH = 100

HEADER = """# The command line

Generated from the argument parser by `python tools/gen_cli_docs.py`; do not edit by hand (a
test fails when this page and the parser differ). Every command below is also `qukf COMMAND
--help`. Bad input (an unknown option value, a field of a TOML file, a malformed log) ends a
command with exit status 2 and a one-line `qukf: error: ...` that names what is wrong. How the
commands fit together: [getting-started.md](getting-started.md).
"""


@contextmanager
def _columns(width: int) -> Iterator[None]:
    """argparse reads the terminal width from ``COLUMNS``: fix it while formatting."""
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(width)
    try:
        yield
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The parser's subcommands by name, in the order of its help (empty without any)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _sections(prog: str, parser: argparse.ArgumentParser) -> Iterator[tuple[str, str]]:
    """``(heading, help text)`` of ``parser`` and, depth first, of its subcommands."""
    yield prog, parser.format_help()
    for name, sub in _subcommands(parser).items():
        yield from _sections(f"{prog} {name}", sub)


def render() -> str:
    """The text of docs/cli.md."""
    from qukf.cli import PARSERS, _parser

    with _columns(WIDTH):
        parts = [HEADER, "## qukf\n\n```text\n" + _parser().format_help().rstrip() + "\n```\n"]
        for name in PARSERS:
            # the parser with only this subcommand built (the others are placeholders)
            sub = _subcommands(_parser(name))[name]
            for heading, text in _sections(f"qukf {name}", sub):
                parts.append(f"## {heading}\n\n```text\n{text.rstrip()}\n```\n")
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Write docs/cli.md from the qukf argument parser.")
    ap.add_argument("--check", action="store_true", help="exit 1 if docs/cli.md is stale, write nothing")
    args = ap.parse_args(argv)
    text = render()
    if args.check:
        current = PAGE.read_text(encoding="utf-8") if PAGE.exists() else ""
        if current != text:
            print(f"{PAGE.relative_to(REPO)} is stale: run python tools/gen_cli_docs.py", file=sys.stderr)
            return 1
        return 0
    PAGE.write_text(text, encoding="utf-8")
    print(f"wrote {PAGE.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
